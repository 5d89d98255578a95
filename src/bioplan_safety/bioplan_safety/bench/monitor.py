"""Monitor benchmark and the synthetic robot publisher it drives the monitor with.

``monitor_bench [--json FILE] [--duration 30] [--rate 1000]`` starts the safety monitor and the
recorder as real processes and a synthetic robot (``monitor_bench publish``, also a real process)
that publishes consistent FrankaRobotState + ZeroJacobian pairs at ``--rate`` for ``--duration``
seconds while the recorder records the run. It reports what the monitor received and dropped,
the latency from a sample's stamp to the stamp of the status that carries it (the heartbeat at
50 Hz plus every state change; the status stamp is taken when the monitor publishes it), the
monitor's CPU use, and then the recorder's sustained throughput in a second phase (the publisher
at ``--recorder-rate`` pairs per second, i.e. twice that many messages, monitor stopped).
The monitor phase runs twice, side by side in one run: with the 3D scene off
(``scene_rate_hz:=0``, under ``without_scene``) and on (``--scene-rate``, 25 Hz), each recorded,
so the scene's own CPU (the monitor's thread-time count), the sample age p99 with and without it,
and whether the recorder still kept every 1 kHz message with the scene topics on are read off
one run.
JSON fields: rate_hz, duration_s, published, received, dropped, latency_ms {p50, p99, max},
sample_age_p99_ms, cpu_percent, scene_rate_hz, scene_cpu_percent, scene_mean_us,
scene_markers_hz, recorded {topic: messages in the bag}, without_scene {the same without the
scene}, recorder_msgs_per_s, recorder_dropped.

``monitor_bench publish [options]`` is the synthetic robot (also used by the tests): a Panda in
a fixed base pose holding the default arm at its grasp while the limb moves slowly around a
configuration. Every sample is exact: the Panda configuration solves the grasp pose of the limb
configuration (damped least squares to 1e-10), the wrench is the biomech core's prediction under
``--model``, and ``tau_J = g(q) + J^T w_on_robot`` with the monitor's conventions (base tilted as
it comes out of the construction, gravity rotated accordingly). Faults for the tests:
``--overload-at T`` (an axial push of ``--overload-push`` newtons along the humerus from T s on,
or in episodes of ``--overload-length`` every ``--overload-period`` seconds),
``--nan-at T`` (NaN in tau_J), ``--stale-at T`` (stamps ``--stale-ms`` old). Events (the stamp of the
first faulty sample, the final count) are printed on stdout as JSON lines.
"""

from __future__ import annotations

import argparse
import json
import math
import struct
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional

import numpy as np

from bioplan_safety.biomech import DEFAULT_FORCE_MODEL, FORCE_MODELS, SafetyLimits

_NS = 1_000_000_000


# --------------------------------------------------------------------------------------------
# The synthetic scene (ROS-free)
# --------------------------------------------------------------------------------------------
@dataclass
class SceneSample:
    theta: np.ndarray    # limb configuration (5)
    q: np.ndarray        # Panda joints (7)
    bMe: np.ndarray      # TCP pose (4,4)
    J: np.ndarray        # zero Jacobian (6,7)
    tau_J: np.ndarray    # measured torques (7)
    wrench: np.ndarray   # robot on forearm at G, world (6)


class SyntheticScene:
    """A Panda holding the casualty's arm while the limb moves on a slow sinusoid (module docstring).

    Parameters
    ----------
    model : the "true" distribution model of the wrench
    center_deg : limb configuration at the centre of the motion [deg]
    amplitude_deg : amplitude of the flexion and elbow motion [deg]
    period : period of the motion [s]; grid_hz : precomputation grid rate
    side : arm side
    """

    def __init__(self, model: str = DEFAULT_FORCE_MODEL,
                 center_deg=(60.0, 10.0, 0.0, 30.0, 0.0), amplitude_deg: float = 5.0,
                 period: float = 4.0, grid_hz: float = 1000.0, side: str = 'right') -> None:
        import pinocchio as pin
        from bioplan_safety.biomech import ArmModel, grasp_pose, solve_reactions
        from bioplan_safety.monitor.wrench import load_panda
        from bioplan_safety.robot.transforms import invert
        self.arm = ArmModel.default(side=side)
        self.model = model
        self.panda = load_panda()
        self.eMg = self.panda.eMg.copy()
        center = np.radians(np.asarray(center_deg, dtype=float))
        q0 = self.panda.q_neutral
        data = self.panda.create_data()
        bMe0 = self.panda.tcp_pose(q0, data)
        # The base pose that makes the "ready" configuration hold the limb's grasp at the centre.
        self.wMb = grasp_pose(self.arm, center) @ invert(bMe0 @ self.eMg)
        bMw = invert(self.wMb)
        pin_model = self.panda.model.copy()
        pin_model.gravity.linear = bMw[:3, :3] @ np.array([0.0, 0.0, -9.81])
        pin_data = pin_model.createData()
        n = max(2, int(round(period * grid_hz)))
        self.grid_hz = grid_hz
        self.samples: List[SceneSample] = []
        q = q0.copy()
        direction = np.radians([1.0, 0.0, 0.0, 1.0, 0.0]) * amplitude_deg
        for k in range(n):
            theta = center + direction * math.sin(2.0 * math.pi * k / n)
            bMe = bMw @ grasp_pose(self.arm, theta) @ invert(self.eMg)
            q = self._ik(bMe, q, data)
            bMe = self.panda.tcp_pose(q, data)
            J = self.panda.zero_jacobian(q, data)
            wrench = solve_reactions(self.arm, theta, model).wrench
            tau = pin.computeGeneralizedGravity(pin_model, pin_data, q).copy() + \
                J.T @ self.wrench_on_robot(wrench, bMe)
            self.samples.append(SceneSample(theta, q.copy(), bMe, J, tau, wrench))
        self._pin_model = pin_model

    def _ik(self, target: np.ndarray, q: np.ndarray, data) -> np.ndarray:
        """Damped least squares on the TCP pose (6D error: position, rotation vector)."""
        import pinocchio as pin
        q = q.copy()
        for _ in range(100):
            bMe = self.panda.tcp_pose(q, data)
            err = np.concatenate([target[:3, 3] - bMe[:3, 3],
                                  pin.log3(target[:3, :3] @ bMe[:3, :3].T)])
            if np.linalg.norm(err) < 1e-11:
                return q
            J = self.panda.zero_jacobian(q, data)
            q = q + J.T @ np.linalg.solve(J @ J.T + 1e-12 * np.eye(6), err)
        raise RuntimeError('synthetic scene: Panda IK did not converge (centre out of reach)')

    def wrench_on_robot(self, wrench_world: np.ndarray, bMe: np.ndarray) -> np.ndarray:
        """Robot-on-forearm wrench at G (world) -> the human's wrench on the robot at the TCP (base)."""
        bRw = self.wMb[:3, :3].T
        f = bRw @ wrench_world[:3]
        t_g = bRw @ wrench_world[3:]
        r = bMe[:3, :3] @ self.eMg[:3, 3]       # E -> G
        t_e = t_g + np.cross(r, f)               # about the TCP
        return -np.concatenate([f, t_e])

    def overloaded_tau(self, sample: SceneSample, push: float) -> tuple[np.ndarray, np.ndarray]:
        """(tau_J, wrench) with an extra axial push ``push`` [N] along the humerus (null space)."""
        from bioplan_safety.biomech import arm_points
        pts = arm_points(self.arm, sample.theta)
        h = pts['humerus_axis']
        lever = pts['grasp'] - pts['elbow']
        wrench = sample.wrench + np.concatenate([-push * h, push * np.cross(lever, h)])
        tau = sample.tau_J + sample.J.T @ (self.wrench_on_robot(wrench, sample.bMe)
                                           - self.wrench_on_robot(sample.wrench, sample.bMe))
        return tau, wrench

    def at(self, t: float) -> SceneSample:
        """Grid sample at time t [s] (the motion is periodic)."""
        return self.samples[int(t * self.grid_hz) % len(self.samples)]


def write_scene_bag(bags_dir, scene: SyntheticScene, run_id: str = 'synthetic', samples: int = 100,
                    overload: range = range(0), push: float = 600.0,
                    plan_model: str = DEFAULT_FORCE_MODEL, t0_ns: int = 1_700_000_000 * _NS,
                    period_ns: int = 1_000_000, status_at: Optional[int] = None, legacy_cdr: bool = False):
    """Write a rosbag2 MCAP bag of the scene without a running graph (tests, demos).

    Messages are canonical CDR (bioplan_safety.robot.cdr), as the recorder writes them;
    ``legacy_cdr`` writes rclpy's ``serialize_message`` buffers instead (bytes past the end,
    stray padding), the bags recorded before issue 12, so old bags stay tested.

    The bag holds the latched plans, ``samples`` state/Jacobian pairs stamped every ``period_ns``
    from ``t0_ns`` (the Jacobian first on every other sample), an axial push on the samples in
    ``overload``, and, at sample ``status_at``, one latched STOP SafetyStatus. Returns
    (bag directory, [(theta, wrench on the forearm)] per sample).
    """
    from rclpy.serialization import serialize_message as rclpy_serialize
    from trajectory_msgs.msg import JointTrajectoryPoint
    from bioplan_msgs.msg import (FrankaRobotState, LimbTrajectory, RobotPlan, SafetyStatus,
                                  ZeroJacobian)
    from bioplan_safety.robot import cdr
    from bioplan_safety import names
    from bioplan_safety.ros.convert import (ns_to_stamp, pose_msg, safety_limits_msg)
    serialize_message = rclpy_serialize if legacy_cdr else cdr.serialize
    from bioplan_safety.bags.writer import BagWriter, qos_profile_dict, qos_profiles_yaml
    latched = qos_profiles_yaml([qos_profile_dict(depth=1, durability='transient_local')])
    robot_qos = qos_profiles_yaml([qos_profile_dict(depth=100)])
    writer = BagWriter(bags_dir, run_id, chunk_size=8192)
    channels = {topic: writer.add_topic(topic, type_name, qos) for topic, type_name, qos in (
        (names.ROBOT_PLAN_TOPIC, 'bioplan_msgs/msg/RobotPlan', latched),
        (names.LIMB_PLAN_TOPIC, 'bioplan_msgs/msg/LimbTrajectory', latched),
        (names.ROBOT_STATE_TOPIC, 'bioplan_msgs/msg/FrankaRobotState', robot_qos),
        (names.ZERO_JACOBIAN_TOPIC, 'bioplan_msgs/msg/ZeroJacobian', robot_qos),
        (names.SAFETY_STATUS_TOPIC, 'bioplan_msgs/msg/SafetyStatus', latched))}
    robot_plan = RobotPlan(plan_id=run_id)
    robot_plan.base_pose.pose = pose_msg(scene.wMb)
    robot_plan.hand_to_grasp = pose_msg(scene.eMg)
    limb_plan = LimbTrajectory(plan_id=run_id, side=scene.arm.side, force_model=plan_model)
    for s in scene.samples[:samples:10]:
        limb_plan.trajectory.points.append(JointTrajectoryPoint(positions=[float(v) for v in s.theta]))
    writer.write(channels[names.ROBOT_PLAN_TOPIC], t0_ns - 10 * period_ns, serialize_message(robot_plan))
    writer.write(channels[names.LIMB_PLAN_TOPIC], t0_ns - 9 * period_ns, serialize_message(limb_plan))
    truth = []
    for k in range(samples):
        s = scene.samples[k % len(scene.samples)]
        stamp = t0_ns + k * period_ns
        tau, wrench = scene.overloaded_tau(s, push) if k in overload else (s.tau_J, s.wrench)
        state = FrankaRobotState()
        state.header.stamp = ns_to_stamp(stamp)
        state.measured_joint_state.position = [float(v) for v in s.q]
        state.measured_joint_state.effort = [float(v) for v in tau]
        state.o_t_ee.pose = pose_msg(s.bMe)
        jac = ZeroJacobian()
        jac.header.stamp = ns_to_stamp(stamp)
        jac.q = s.q.astype(float)
        jac.zero_jacobian = s.J.reshape(-1, order='F').astype(float)
        pair = [(names.ROBOT_STATE_TOPIC, state), (names.ZERO_JACOBIAN_TOPIC, jac)]
        for topic, msg in (pair if k % 2 else pair[::-1]):
            writer.write(channels[topic], stamp + period_ns // 5, serialize_message(msg))
        if status_at == k:
            status = SafetyStatus(state=SafetyStatus.STOP, latched=True, reason='test stop',
                                  plan_id=run_id)
            status.limits = safety_limits_msg(SafetyLimits())
            status.sample_stamp = ns_to_stamp(stamp)
            writer.write(channels[names.SAFETY_STATUS_TOPIC], stamp + period_ns // 3,
                         serialize_message(status))
        truth.append((s.theta, wrench))
    writer.close()
    return writer.directory, truth


# --------------------------------------------------------------------------------------------
# The publisher process
# --------------------------------------------------------------------------------------------
def _event(**fields) -> None:
    print(json.dumps(fields), flush=True)


def run_publisher(argv: Optional[List[str]] = None) -> int:
    """``monitor_bench publish``: the synthetic robot (module docstring)."""
    ap = argparse.ArgumentParser(prog='monitor_bench publish')
    ap.add_argument('--rate', type=float, default=1000.0, help='sample pairs per second')
    ap.add_argument('--duration', type=float, default=5.0, help='seconds of publishing')
    ap.add_argument('--model', default=DEFAULT_FORCE_MODEL, choices=FORCE_MODELS,
                    help='true force model of the wrench')
    ap.add_argument('--plan-model', default=DEFAULT_FORCE_MODEL, choices=FORCE_MODELS,
                    help='force_model of the published limb plan')
    ap.add_argument('--amplitude-deg', type=float, default=5.0)
    ap.add_argument('--no-plans', action='store_true', help='do not publish the latched plans')
    ap.add_argument('--plan-id', default='synthetic')
    ap.add_argument('--wait-subscribers', type=int, default=1,
                    help='wait until this many subscribers are matched on both topics')
    ap.add_argument('--wait-timeout', type=float, default=30.0)
    ap.add_argument('--settle', type=float, default=0.5, help='pause after matching [s]')
    ap.add_argument('--overload-at', type=float, default=-1.0)
    ap.add_argument('--overload-push', type=float, default=600.0)
    ap.add_argument('--overload-period', type=float, default=0.0,
                    help='repeat the overload every this many seconds (0: once, for good)')
    ap.add_argument('--overload-length', type=float, default=0.05,
                    help='length of each repeated overload episode [s]')
    ap.add_argument('--nan-at', type=float, default=-1.0)
    ap.add_argument('--stale-at', type=float, default=-1.0)
    ap.add_argument('--stale-ms', type=float, default=500.0)
    ap.add_argument('--realtime-priority', type=int, default=40,
                    help='SCHED_FIFO priority of the publishing loop, as the driver (0: normal)')
    args = ap.parse_args(argv)

    import rclpy
    from rclpy.serialization import serialize_message
    from bioplan_msgs.msg import FrankaRobotState, LimbTrajectory, RobotPlan, ZeroJacobian
    from trajectory_msgs.msg import JointTrajectoryPoint
    from bioplan_safety import names
    from bioplan_safety.ros.convert import (pose_msg, sec_to_duration)
    from bioplan_safety.ros.qos import LATCHED_QOS, ROBOT_STATE_QOS
    from bioplan_safety.robot.panda import ARM_JOINT_NAMES

    scene = SyntheticScene(model=args.model, amplitude_deg=args.amplitude_deg)
    rclpy.init(args=None)
    node = rclpy.create_node('synthetic_robot')
    state_pub = node.create_publisher(FrankaRobotState, names.ROBOT_STATE_TOPIC, ROBOT_STATE_QOS)
    jac_pub = node.create_publisher(ZeroJacobian, names.ZERO_JACOBIAN_TOPIC, ROBOT_STATE_QOS)
    latched = []
    if not args.no_plans:
        robot_plan = RobotPlan(plan_id=args.plan_id)
        robot_plan.header.frame_id = names.WORLD_FRAME
        robot_plan.base_pose.header.frame_id = names.WORLD_FRAME
        robot_plan.base_pose.pose = pose_msg(scene.wMb)
        robot_plan.hand_to_grasp = pose_msg(scene.eMg)
        limb_plan = LimbTrajectory(plan_id=args.plan_id, side=scene.arm.side,
                                   force_model=args.plan_model, planner='synthetic')
        limb_plan.header.frame_id = names.WORLD_FRAME
        limb_plan.trajectory.joint_names = list(scene.arm.joint_names)
        step = max(1, len(scene.samples) // 40)
        for i, sample in enumerate(scene.samples[::step]):
            limb_plan.trajectory.points.append(JointTrajectoryPoint(
                positions=[float(v) for v in sample.theta],
                time_from_start=sec_to_duration(i * step / scene.grid_hz)))
        for topic, msg_type, msg in ((names.ROBOT_PLAN_TOPIC, RobotPlan, robot_plan),
                                     (names.LIMB_PLAN_TOPIC, LimbTrajectory, limb_plan)):
            pub = node.create_publisher(msg_type, topic, LATCHED_QOS)
            pub.publish(msg)
            latched.append(pub)

    def build(sample: SceneSample, tau: np.ndarray) -> tuple[bytes, bytes]:
        state = FrankaRobotState()
        state.header.frame_id = names.BASE_FRAME
        js = state.measured_joint_state
        js.name = list(ARM_JOINT_NAMES)
        js.position = [float(v) for v in sample.q]
        js.velocity = [0.0] * 7
        js.effort = [float(v) for v in tau]
        state.o_t_ee.header.frame_id = names.BASE_FRAME
        state.o_t_ee.pose = pose_msg(sample.bMe)
        state.robot_mode = FrankaRobotState.ROBOT_MODE_MOVE
        jac = ZeroJacobian()
        jac.header.frame_id = names.BASE_FRAME
        jac.end_effector_frame = 'panda_hand_tcp'
        jac.q = sample.q.astype(float)
        jac.zero_jacobian = sample.J.reshape(-1, order='F').astype(float)
        return serialize_message(state), serialize_message(jac)

    # Pre-serialised samples; only the header stamp (CDR bytes 4..12) changes per message.
    normal = [build(s, s.tau_J) for s in scene.samples]

    deadline = time.monotonic() + args.wait_timeout
    while (min(state_pub.get_subscription_count(), jac_pub.get_subscription_count())
           < args.wait_subscribers):
        if time.monotonic() > deadline:
            _event(event='error', message='no subscribers matched')
            return 2
        time.sleep(0.02)
    time.sleep(args.settle)
    if args.realtime_priority > 0:
        # A real robot publishes on time (the mock driver runs at SCHED_FIFO 40). All threads:
        # DDS may hand the sample to its own sending thread.
        from bioplan_safety.ros.processes import raise_process_threads
        if not raise_process_threads(args.realtime_priority):
            _event(event='warning', message='SCHED_FIFO not permitted: normal scheduling')

    period = 1.0 / args.rate
    published = 0
    events_done = set()
    t_start = time.monotonic()
    next_t = t_start
    cpu0 = time.process_time()
    while True:
        now = time.monotonic()
        t = now - t_start
        if t >= args.duration:
            break
        if now < next_t:
            time.sleep(next_t - now)  # no busy waiting: at SCHED_FIFO that would hog a core
            continue
        next_t += period
        sample_t = published * period
        index = int(sample_t * scene.grid_hz) % len(scene.samples)
        sample = scene.samples[index]
        stamp = time.time_ns()
        state_bytes, jac_bytes = normal[index]
        fault = None
        overloaded = 0.0 <= args.overload_at <= sample_t
        if overloaded and args.overload_period > 0.0:
            phase = (sample_t - args.overload_at) % args.overload_period
            overloaded = phase < args.overload_length
            if overloaded and phase < period:  # the first sample of an episode
                _event(event='overload_episode', stamp_ns=stamp, index=published)
        if overloaded:
            tau, wrench = scene.overloaded_tau(sample, args.overload_push)
            state_bytes, _ = build(sample, tau)
            fault = 'overload'
        if 0.0 <= args.nan_at <= sample_t:
            tau = sample.tau_J.copy()
            tau[3] = math.nan
            state_bytes, _ = build(sample, tau)
            fault = 'nan'
        if 0.0 <= args.stale_at <= sample_t:
            stamp -= int(args.stale_ms * 1e6)
            fault = 'stale'
        buf_s = bytearray(state_bytes)
        buf_j = bytearray(jac_bytes)
        sec, nsec = divmod(stamp, _NS)
        struct.pack_into('<iI', buf_s, 4, sec, nsec)
        struct.pack_into('<iI', buf_j, 4, sec, nsec)
        state_pub.publish(bytes(buf_s))
        jac_pub.publish(bytes(buf_j))
        published += 1
        if fault and fault not in events_done:
            events_done.add(fault)
            _event(event=fault, stamp_ns=stamp, index=published - 1)
    elapsed = time.monotonic() - t_start
    _event(event='done', published=published, duration_s=elapsed,
           cpu_percent=100.0 * (time.process_time() - cpu0) / max(elapsed, 1e-9),
           wrench=[float(v) for v in scene.samples[0].wrench])
    time.sleep(0.3)  # let reliable writers deliver the tail
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


# --------------------------------------------------------------------------------------------
# The benchmark
# --------------------------------------------------------------------------------------------
def _read_events(path: Path) -> list:
    events = []
    if path.exists():
        for line in path.read_text(errors='replace').splitlines():
            line = line.strip()
            if line.startswith('{'):
                try:
                    events.append(json.loads(line))
                except ValueError:
                    pass
    return events


def _percentile(values: List[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else math.nan


def run_bench(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog='monitor_bench', description=__doc__.split('\n\n')[0])
    ap.add_argument('--json', help='write the results to this file')
    ap.add_argument('--duration', type=float, default=30.0, help='monitor phase [s] (>= 30 for the issue)')
    ap.add_argument('--rate', type=float, default=1000.0, help='robot sample rate [Hz]')
    ap.add_argument('--recorder-rate', type=float, default=2500.0,
                    help='pairs per second in the recorder phase (2 messages each)')
    ap.add_argument('--recorder-duration', type=float, default=10.0)
    ap.add_argument('--workdir', help='logs and bags (default: a temporary directory)')
    ap.add_argument('--scene-rate', type=float, default=25.0,
                    help="the monitor's scene rate in the second monitor phase [Hz]")
    ap.add_argument('--monitor-param', action='append', default=[], metavar='NAME:=VALUE',
                    help='a safety_monitor parameter (repeatable), e.g. identify:=false')
    args = ap.parse_args(argv)

    import psutil
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from diagnostic_msgs.msg import DiagnosticArray
    from bioplan_msgs.msg import SafetyStatus
    from bioplan_msgs.srv import StartRecording, StopRecording
    from bioplan_safety import names
    from bioplan_safety.ros.convert import stamp_to_ns
    from bioplan_safety.ros.lifecycle import BackgroundSpinner
    from bioplan_safety.ros.services import call_service
    from bioplan_safety.bags.reader import open_bag
    from bioplan_safety.ros.processes import NodeProcess

    work = Path(args.workdir or tempfile.mkdtemp(prefix='monitor_bench_'))
    work.mkdir(parents=True, exist_ok=True)
    bags = work / 'bags'
    env = {'PYTHONUNBUFFERED': '1'}
    recorder = NodeProcess('bioplan_safety', 'recorder', args=['--ros-args', '-p', f'bags_dir:={bags}'],
                           log_path=work / 'recorder.log', env=env).start()
    rclpy.init()
    node = rclpy.create_node('monitor_bench')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = BackgroundSpinner(executor, period=0.05)
    latencies: List[float] = []
    last_sample = [0]
    diag = {}
    states = []

    def on_status(msg: SafetyStatus):
        # sample stamp -> the status's own stamp (when the monitor published it): what a consumer
        # of the status can rely on, without this process's own receive delay
        sample = stamp_to_ns(msg.sample_stamp)
        states.append(msg.state)
        if sample and sample != last_sample[0]:
            last_sample[0] = sample
            latencies.append((stamp_to_ns(msg.header.stamp) - sample) / 1e6)

    def on_diag(msg: DiagnosticArray):
        for status in msg.status:
            if status.name == 'safety_monitor':
                diag.update({kv.key: kv.value for kv in status.values})

    node.create_subscription(SafetyStatus, names.SAFETY_STATUS_TOPIC, on_status, 1000)
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 10)
    results = {}
    monitor = None

    def monitor_phase(scene_rate: float, run_id: str) -> dict:
        """The monitor (scene at ``scene_rate``, 0: off) on the synthetic robot, recorded."""
        nonlocal monitor
        latencies.clear()
        diag.clear()
        last_sample[0] = 0
        extra = [a for p in args.monitor_param for a in ('-p', p)]
        monitor = NodeProcess('bioplan_safety', 'safety_monitor',
                              args=['--ros-args', '-p', f'scene_rate_hz:={scene_rate}'] + extra,
                              log_path=work / f'monitor_{run_id}.log', env=env).start()
        start = call_service(node, StartRecording, names.RECORDER_START_SERVICE,
                             StartRecording.Request(run_id=run_id), timeout=30.0)
        if not start.success:
            raise RuntimeError(f'recorder start failed: {start.message}')
        publisher = NodeProcess('bioplan_safety', 'monitor_bench',
                                args=['publish', '--rate', str(args.rate), '--duration',
                                      str(args.duration), '--wait-subscribers', '2'],
                                log_path=work / f'publisher_{run_id}.log', env=env).start()
        # CPU of the monitor while the samples flow (psutil: user + system time of the process).
        mon = psutil.Process(monitor.pid)
        cpu0 = None
        while not any(e.get('event') == 'done' for e in _read_events(publisher.log_path)):
            if not publisher.alive():
                break
            if latencies and cpu0 is None:
                cpu0 = (time.monotonic(), sum(mon.cpu_times()[:2]))
            time.sleep(0.1)
        cpu_end = (time.monotonic(), sum(mon.cpu_times()[:2]))
        publisher.stop(timeout=10.0)
        time.sleep(1.5)  # the last diagnostics
        done = next((e for e in _read_events(publisher.log_path) if e.get('event') == 'done'), {})
        published = int(done.get('published', 0))
        # received: state/Jacobian pairs that reached the monitor (its own counters)
        received = min(int(diag.get('robot_states_received', 0)),
                       int(diag.get('jacobians_received', 0)))
        t0, c0 = cpu0 or cpu_end
        cpu = 100.0 * (cpu_end[1] - c0) / max(cpu_end[0] - t0, 1e-9)
        stop = call_service(node, StopRecording, names.RECORDER_STOP_SERVICE,
                            StopRecording.Request(), timeout=30.0)
        in_bag = {}
        for message in open_bag(stop.bag_path).messages:
            in_bag[message.topic] = in_bag.get(message.topic, 0) + 1
        duration = float(done.get('duration_s', 0.0))
        phase = {
            'scene_rate_hz': scene_rate,
            'rate_hz': args.rate, 'duration_s': round(duration, 3),
            'published': published, 'received': received, 'dropped': max(0, published - received),
            'latency_ms': {'p50': round(_percentile(latencies, 50), 3),
                           'p99': round(_percentile(latencies, 99), 3),
                           'max': round(max(latencies), 3) if latencies else math.nan},
            'sample_age_p99_ms': float(diag.get('sample_age_p99_ms', 'nan')),
            'cpu_percent': round(cpu, 1),
            'scene_cpu_percent': round(100.0 * float(diag.get('scene_cpu_fraction', 'nan')), 2),
            'scene_mean_us': float(diag.get('scene_mean_us', 'nan')),
            # the recorder with the scene topics on: every 1 kHz message in the bag?
            'recorded': {topic: in_bag.get(topic, 0) for topic in (
                names.ROBOT_STATE_TOPIC, names.ZERO_JACOBIAN_TOPIC, names.SCENE_MARKERS_TOPIC,
                names.SCENE_WRENCH_TOPIC, names.SCENE_LIMB_JOINTS_TOPIC, names.SCENE_ROBOT_JOINTS_TOPIC)},
        }
        phase['scene_markers_hz'] = round(in_bag.get(names.SCENE_MARKERS_TOPIC, 0)
                                          / max(duration, 1e-9), 2)
        phase['monitor_params'] = list(args.monitor_param)
        # the monitor's own per-sample figures (its /diagnostics)
        phase['monitor_diagnostics'] = {k: diag.get(k) for k in (
            'callback_mean_us', 'callback_max_us', 'sample_age_mean_ms', 'sample_age_max_ms',
            'samples_older_than_10ms', 'identification')}
        monitor.stop()
        monitor = None
        return phase

    try:
        # Phase 1, side by side in one run: without the scene, then with it.
        baseline = monitor_phase(0.0, 'bench_monitor_no_scene')
        results.update(monitor_phase(args.scene_rate, 'bench_monitor'))
        results['without_scene'] = baseline

        # Phase 2: recorder throughput alone.
        start = call_service(node, StartRecording, names.RECORDER_START_SERVICE,
                             StartRecording.Request(run_id='bench_recorder',
                                                    topics=[names.ROBOT_STATE_TOPIC,
                                                            names.ZERO_JACOBIAN_TOPIC]),
                                timeout=30.0)
        publisher = NodeProcess('bioplan_safety', 'monitor_bench',
                                args=['publish', '--rate', str(args.recorder_rate), '--duration',
                                      str(args.recorder_duration), '--wait-subscribers', '1',
                                      '--no-plans'],
                                log_path=work / 'publisher_recorder.log', env=env).start()
        publisher.popen.wait(timeout=args.recorder_duration + 120.0)
        time.sleep(1.0)
        stop = call_service(node, StopRecording, names.RECORDER_STOP_SERVICE,
                            StopRecording.Request(), timeout=60.0)
        done = next((e for e in _read_events(work / 'publisher_recorder.log')
                     if e.get('event') == 'done'), {})
        sent = 2 * int(done.get('published', 0))
        duration = float(done.get('duration_s', args.recorder_duration))
        recorded = int(stop.message_count)
        results['recorder_msgs_per_s'] = round(recorded / max(duration, 1e-9), 1)
        results['recorder_dropped'] = max(0, sent - recorded)
    finally:
        spinner.stop()
        for process in (monitor, recorder):
            if process is not None:
                process.stop()
        node.destroy_node()
        rclpy.try_shutdown()

    base = results.get('without_scene', {})
    rows = [('rate [Hz]', results.get('rate_hz')), ('duration [s]', results.get('duration_s')),
            ('published', results.get('published')), ('received', results.get('received')),
            ('dropped', results.get('dropped')),
            ('latency p50 / p99 / max [ms]', '{p50} / {p99} / {max}'.format(**results.get(
                'latency_ms', {'p50': '-', 'p99': '-', 'max': '-'}))),
            ('monitor CPU [%]', results.get('cpu_percent')),
            ('scene: CPU [% of a core], mean [us], markers [Hz]',
             f"{results.get('scene_cpu_percent')} / {results.get('scene_mean_us', 0):.0f} / "
             f"{results.get('scene_markers_hz')}"),
            ('sample age p99 [ms]', results.get('sample_age_p99_ms')),
            ('recorded states / Jacobians / published', '{} / {} / {}'.format(
                results.get('recorded', {}).get(names.ROBOT_STATE_TOPIC),
                results.get('recorded', {}).get(names.ZERO_JACOBIAN_TOPIC), results.get('published'))),
            ('without the scene: CPU [%], latency p99 [ms], sample age p99 [ms]',
             '{} / {} / {}'.format(base.get('cpu_percent'), base.get('latency_ms', {}).get('p99'),
                                   base.get('sample_age_p99_ms'))),
            ('without the scene: recorded states / published', '{} / {}'.format(
                base.get('recorded', {}).get(names.ROBOT_STATE_TOPIC), base.get('published'))),
            ('monitor callback mean / max [us]', '{} / {}'.format(
                *(results.get('monitor_diagnostics', {}).get(k) for k in ('callback_mean_us',
                                                                          'callback_max_us')))),
            ('sample age mean / max [ms], > 10 ms', '{} / {}, {}'.format(
                *(results.get('monitor_diagnostics', {}).get(k) for k in (
                    'sample_age_mean_ms', 'sample_age_max_ms', 'samples_older_than_10ms')))),
            ('identification', results.get('monitor_diagnostics', {}).get('identification')),
            ('recorder [msgs/s]', results.get('recorder_msgs_per_s')),
            ('recorder dropped', results.get('recorder_dropped'))]
    width = max(len(r[0]) for r in rows)
    print('monitor_bench (logs and bags in %s)' % work)
    for name, value in rows:
        print(f'  {name:<{width}}  {value}')
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(results, indent=2) + '\n')
    return 0


def main(argv: Optional[List[str]] = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == 'publish':
        sys.exit(run_publisher(argv[1:]))
    sys.exit(run_bench(argv))


if __name__ == '__main__':
    main()
