"""Mock Franka driver node: the simulated Panda of :mod:`bioplan_executor.driver` on the graph.

`ros2 run bioplan_executor mock_franka_driver --ros-args --params-file config/mock_driver.yaml`

Subscribes
    /panda_arm_controller/joint_trajectory (trajectory_msgs/JointTrajectory, COMMAND_QOS)
    /bioplan/robot_plan (RobotPlan, latched): wMb, eMg, the first configuration
    /bioplan/limb_plan (LimbTrajectory, latched): the arm's side and where it lies at the start
    /bioplan/safety_status (SafetyStatus, latched): STOP/FAULT hold the robot (REFLEX)
Publishes (at ``rate_hz``, from the control thread, same stamp on both)
    /panda/robot_state (FrankaRobotState), /panda/zero_jacobian (ZeroJacobian)
Ground truth for tests and benchmarks (frames: base axes, wrench about the TCP; world for limb)
    ~/true_wrench (geometry_msgs/WrenchStamped, every ``ground_truth_decimation``-th cycle,
        the stamp of the robot state it belongs to), ~/limb_state (sensor_msgs/JointState: the
        arm's configuration, effort = muscle torques), ~/true_reactions (ReactionForces, while
        attached), both at ``load.rate_hz``; /diagnostics (loop statistics, 1 Hz)
Services
    ~/reset_loop_stats (std_srvs/Trigger): restart the loop statistics (benchmarks)
    ~/open_gripper (std_srvs/Trigger): the mock gripper opens and lets the arm go (the executor's
        release); the next limb plan closes it on the arm again
Also publishes /panda/grasp_state (std_msgs/Bool, latched): true while the hand holds the arm
Parameters: :class:`DriverNodeParams`, declared once (``bioplan_safety.ros.params.declare``):
every field of driver.DriverParams under its name (``rate_hz``, ``load.model``,
``faults.nan_tau`` ...), validated and changeable at run time (``ros2 param set`` is validated
the same way, and refused with the reason), ``ground_truth_decimation``, and the read-only
``initial_positions`` and ``realtime_priority``. config/mock_driver.yaml lists them all.
"""

from __future__ import annotations

import sys
import traceback
from dataclasses import dataclass
from typing import Tuple

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from bioplan_msgs.msg import (FrankaRobotState, LimbTrajectory, ReactionForces, RobotPlan,
                              SafetyStatus, ZeroJacobian)
from bioplan_safety import names
from bioplan_safety.ros.convert import (from_joint_trajectory, from_pose, ns_to_stamp,
                                        reaction_forces_msg, stamp_to_ns, wrench_msg)
from bioplan_safety.ros.lifecycle import run_node
from bioplan_safety.ros.qos import COMMAND_QOS, LATCHED_QOS, ROBOT_STATE_QOS
from bioplan_safety.ros.raw import create_publisher
from bioplan_safety.params import group, param, values_of
from bioplan_safety.ros.params import declare
from bioplan_safety.ros.rclpy_private import clock_now_ns
from bioplan_safety.robot.franka_cdr import (fill_jacobian_template, fill_state_template,
                                             jacobian_template, state_template)
from bioplan_safety.biomech import JOINT_NAMES as LIMB_JOINT_NAMES
from bioplan_safety.robot.panda import Q_NEUTRAL

from bioplan_executor import driver as ds

NODE_NAME = 'mock_franka_driver'
TCP_FRAME = 'panda_hand_tcp'


@dataclass(frozen=True)
class DriverNodeParams:
    """The node's parameters: the simulator's (:class:`driver.DriverParams`, names unprefixed)
    and the node's own."""

    driver: ds.DriverParams = group(ds.DriverParams)
    ground_truth_decimation: int = param(10, 'publish ~/true_wrench every N-th cycle; 0: never',
                                         range=(0, 100000))
    initial_positions: Tuple[float, ...] = param(Q_NEUTRAL, 'joint positions at start-up, 7 '
                                                 'values [rad]', read_only=True)
    # 40 in config/mock_driver.yaml: on a loaded 2-core machine it is what keeps the p99 period
    # jitter under 1 ms (bench.driver).
    realtime_priority: int = param(0, 'SCHED_FIFO priority of the control thread (0: normal; '
                                   'needs CAP_SYS_NICE)', range=(0, 99), read_only=True)


class MockFrankaDriver(Node):
    """Thin ROS wrapper around :class:`driver.DriverRuntime` (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        # Declared once; every later `ros2 param set` is re-validated and handed to _on_params.
        node_params = declare(self, DriverNodeParams, on_change=self._on_params)
        self.params = node_params
        params = node_params.driver
        self.sim = ds.DriverSim(ds.PandaModel.load(), params, node_params.initial_positions)
        self._cycle = 0
        self._last_mode = None
        self._plan_id = ''
        # The robot is placed at a robot plan's start only together with the arm at its limb
        # plan's start (same plan id): placed before the driver knows where the arm is, the hand
        # would hold nothing at a raised grasp, which the monitor reads as the whole arm's
        # weight on the shoulder. (plan_id, wMb, eMg, first_q) waiting for its limb plan:
        self._limb_plan_id = ''
        self._waiting_placement = None

        self._make_messages()
        # Canonical CDR on every topic (bioplan_safety.ros.raw.CanonicalPublisher): the 1 kHz ones publish
        # their checked templates' bytes, the others are serialised by bioplan_safety.robot.cdr.
        pub = lambda *a: create_publisher(self, *a)  # noqa: E731
        self.state_pub = pub(FrankaRobotState, names.ROBOT_STATE_TOPIC, ROBOT_STATE_QOS)
        self.jacobian_pub = pub(ZeroJacobian, names.ZERO_JACOBIAN_TOPIC, ROBOT_STATE_QOS)
        self.true_wrench_pub = pub(WrenchStamped, '~/true_wrench', ROBOT_STATE_QOS)
        self.limb_pub = pub(JointState, '~/limb_state', ROBOT_STATE_QOS)
        self.reactions_pub = pub(ReactionForces, '~/true_reactions', ROBOT_STATE_QOS)
        self.diag_pub = pub(DiagnosticArray, '/diagnostics', QoSProfile(depth=10))
        self.create_subscription(JointTrajectory, names.TRAJECTORY_TOPIC, self._on_trajectory,
                                 COMMAND_QOS)
        self.create_subscription(RobotPlan, names.ROBOT_PLAN_TOPIC, self._on_robot_plan,
                                 LATCHED_QOS)
        self.create_subscription(LimbTrajectory, names.LIMB_PLAN_TOPIC, self._on_limb_plan,
                                 LATCHED_QOS)
        self.create_subscription(SafetyStatus, names.SAFETY_STATUS_TOPIC, self._on_status,
                                 LATCHED_QOS)
        self.create_service(Trigger, '~/reset_loop_stats', self._on_reset_stats)
        self.create_service(Trigger, '~/open_gripper', self._on_open_gripper)
        self.grasp_pub = self.create_publisher(Bool, names.GRASP_STATE_TOPIC, LATCHED_QOS)
        self._grasped = None
        self.create_timer(0.05, self._drain_events)
        self.create_timer(1.0, self._publish_diagnostics)

        priority = node_params.realtime_priority
        # The executor thread (this one) two steps below the control loop (see DriverRuntime).
        main_rt = ds.set_realtime_priority(max(1, priority - 2)) if priority > 0 else False
        clock = self.get_clock()
        self.runtime = ds.DriverRuntime(
            self.sim, self._publish, clock_ns=lambda: clock_now_ns(clock),
            on_error=self._on_loop_error,
            realtime_priority=priority, on_load=self._publish_load).start()
        if priority > 0 and not main_rt:
            self.get_logger().warning(f'realtime_priority {priority} not permitted (needs '
                                      'CAP_SYS_NICE or an rtprio limit): normal scheduling')
        self.get_logger().info(
            f'mock Franka driver at {params.rate_hz:.0f} Hz, true load model '
            f"'{params.load.model}', noise {params.tau_noise_std} N*m, watchdog "
            f"{params.monitor_timeout_ms:.0f} ms (0: off)")

    # ---------------------------------------------------------------- messages (reused)
    def _make_messages(self) -> None:
        self.state_cdr, self._mode_offset = state_template(FrankaRobotState(), ds.ARM_JOINT_NAMES,
                                                           names.BASE_FRAME)
        self.jac_cdr = jacobian_template(ZeroJacobian(), names.BASE_FRAME, TCP_FRAME)
        self.wrench_msg = WrenchStamped()
        self.wrench_msg.header.frame_id = names.BASE_FRAME

    def _publish(self, s: ds.RobotSample, plan: ds.PublishPlan) -> None:
        """Control thread: patch the serialized templates and publish them (publish copies)."""
        self._cycle += 1
        if plan.state:
            self.state_pub.publish(fill_state_template(self.state_cdr, self._mode_offset, s,
                                                       plan.state_stamp_ns))
        if plan.jacobian:
            self.jacobian_pub.publish(fill_jacobian_template(self.jac_cdr, s,
                                                             plan.jacobian_stamp_ns))
        decimation = self.params.ground_truth_decimation
        if plan.state and decimation > 0 and self._cycle % decimation == 0:
            g = self.wrench_msg
            g.header.stamp.sec = int(plan.state_stamp_ns // 1_000_000_000)
            g.header.stamp.nanosec = int(plan.state_stamp_ns % 1_000_000_000)
            g.wrench = wrench_msg(s.wrench_true)
            self.true_wrench_pub.publish(g)
        if s.robot_mode != self._last_mode:
            self._last_mode = s.robot_mode
            self.sim.events.append(('info', f'robot_mode {ds.ROBOT_MODE_NAMES[s.robot_mode]}'))

    def _publish_load(self, state: ds.LoadState) -> None:
        """Load worker: the arm's configuration and its true reactions (ground truth)."""
        if self.sim.params.faults.silence:
            return
        if state.attached != self._grasped:
            self._grasped = state.attached
            self.grasp_pub.publish(Bool(data=bool(state.attached)))
        stamp = ns_to_stamp(state.stamp_ns)
        js = JointState()
        js.header.stamp = stamp
        js.header.frame_id = names.WORLD_FRAME
        js.name = list(LIMB_JOINT_NAMES)
        js.position = [float(v) for v in state.theta]
        js.effort = [float(v) for v in state.muscle_torques]
        self.limb_pub.publish(js)
        if state.reactions is not None:
            self.reactions_pub.publish(reaction_forces_msg(
                state.reactions, self.sim.params.load.model, stamp=stamp,
                axis=state.reactions.elbow_torque_axis))

    # ---------------------------------------------------------------- inputs
    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_trajectory(self, msg: JointTrajectory) -> None:
        try:
            joints, times, positions, velocities = from_joint_trajectory(msg)
            n = len(joints)
            has_vel = bool(msg.points) and all(len(p.velocities) == n for p in msg.points)
            stamp_ns = stamp_to_ns(msg.header.stamp)
            cmd = ds.TrajectoryCommand(tuple(joints), times, positions,
                                       velocities if has_vel else None, stamp_ns or None)
            self.sim.command(cmd, self._now_ns())
        except ds.MotionLockedError as exc:
            self.get_logger().warning(f'trajectory ignored: {exc}')
        except (ds.DriverSimError, ValueError) as exc:
            self.get_logger().error(f'trajectory rejected: {exc}')

    def _on_robot_plan(self, msg: RobotPlan) -> None:
        try:
            wMb = from_pose(msg.base_pose.pose)
            eMg = from_pose(msg.hand_to_grasp)
            first_q = None
            traj = msg.joint_trajectory
            if traj.points:
                joints = list(traj.joint_names)
                q = list(traj.points[0].positions)
                if sorted(joints) == sorted(ds.ARM_JOINT_NAMES) and len(q) == 7:
                    first_q = [q[joints.index(n)] for n in ds.ARM_JOINT_NAMES]
            new = msg.plan_id != self._plan_id
            wait = new and first_q is not None and msg.plan_id != self._limb_plan_id
            placed = self.sim.set_robot_plan(wMb, eMg, first_q if new and not wait else None)
            self._plan_id = msg.plan_id
            self._waiting_placement = (msg.plan_id, wMb, eMg, first_q) if wait else None
            self.get_logger().info(f"robot plan '{msg.plan_id}': base at "
                                   f'{np.round(wMb[:3, 3], 3).tolist()}'
                                   + (', robot placed at its first configuration' if placed else '')
                                   + (', placement waits for its limb plan' if wait else ''))
        except (ds.DriverSimError, ValueError) as exc:
            self.get_logger().error(f'robot plan ignored: {exc}')

    def _on_limb_plan(self, msg: LimbTrajectory) -> None:
        try:
            theta = None
            traj = msg.trajectory
            if traj.points:
                joints = list(traj.joint_names)
                q = list(traj.points[0].positions)
                if sorted(joints) == sorted(LIMB_JOINT_NAMES):
                    theta = [q[joints.index(n)] for n in LIMB_JOINT_NAMES]
                elif len(q) == 5:
                    theta = q
            self.sim.set_limb_plan(msg.side, theta)
            self._limb_plan_id = msg.plan_id
            self.get_logger().info(f"limb plan '{msg.plan_id}': {msg.side} arm"
                                   + (f' starting at {np.round(theta, 3).tolist()}' if theta else ''))
            waiting, self._waiting_placement = self._waiting_placement, None
            if waiting is not None and waiting[0] == msg.plan_id:
                if self.sim.set_robot_plan(*waiting[1:]):
                    self.get_logger().info(f"robot plan '{msg.plan_id}': robot placed at its "
                                           'first configuration, with the arm')
        except (ds.DriverSimError, ValueError) as exc:
            self.get_logger().error(f'limb plan ignored: {exc}')

    def _on_status(self, msg: SafetyStatus) -> None:
        self.sim.on_safety_status(int(msg.state), msg.reason, self._now_ns())

    def _on_open_gripper(self, _request, response):
        response.message = self.sim.open_gripper()
        response.success = True
        self.get_logger().info(response.message)
        return response

    def _on_reset_stats(self, _request, response):
        self.runtime.stats.reset()
        self.runtime.load_stats.reset()
        response.success = True
        response.message = 'loop statistics reset'
        return response

    def _on_params(self, new: DriverNodeParams) -> None:
        """A validated `ros2 param set` (ros.params.declare refused the invalid ones)."""
        old, self.params = values_of(self.params), new
        self.sim.set_params(new.driver)
        changed = {k: v for k, v in values_of(new).items() if v != old[k]}
        self.get_logger().info('parameters set: ' + (', '.join(f'{k}={v}' for k, v in changed.items())
                                                     or 'nothing changed'))

    # ---------------------------------------------------------------- housekeeping
    def _on_loop_error(self, exc: Exception) -> None:
        self.sim.events.append(('error', 'control cycle failed: ' + ''.join(
            traceback.format_exception_only(type(exc), exc)).strip()))

    def _drain_events(self) -> None:
        log = self.get_logger()
        events = self.sim.events
        while events:
            level, text = events.popleft()
            # One call site per severity: rclpy refuses a severity change at the same call site.
            if level == 'error':
                log.error(text)
            elif level == 'warn':
                log.warning(text)
            else:
                log.info(text)

    def loop_summary(self) -> dict:
        return self.runtime.stats.summary()

    def _publish_diagnostics(self) -> None:
        s = self.runtime.stats.summary()
        status = DiagnosticStatus(name=f'{self.get_fully_qualified_name()}: control loop',
                                  hardware_id='panda (simulated)')
        nominal = s['nominal_rate_hz']
        ok = s['cycles'] > 0 and abs(s['rate_hz'] - nominal) < 0.02 * nominal
        status.level = DiagnosticStatus.OK if ok else DiagnosticStatus.WARN
        status.message = (f"{s['rate_hz']:.1f} Hz, p99 jitter {s['jitter']['p99_ms']:.3f} ms, "
                          f"{s['missed_deadlines']} missed")
        kv = [('rate_hz', s['rate_hz']), ('nominal_rate_hz', nominal), ('cycles', s['cycles']),
              ('missed_deadlines', s['missed_deadlines']), ('elapsed_s', s['elapsed_s'])]
        for key in ('jitter', 'latency', 'work'):
            for stat, v in s[key].items():
                kv.append((f'{key}_{stat}', v))
        load = self.runtime.load_stats.summary()
        kv += [('load_rate_hz', load['rate_hz']), ('load_work_p50_ms', load['work']['p50_ms']),
               ('load_work_p99_ms', load['work']['p99_ms'])]
        kv.append(('robot_mode', ds.ROBOT_MODE_NAMES.get(self.sim.sample.robot_mode, '?')))
        kv.append(('arm_attached', self.sim.load_state.attached))
        kv.append(('realtime', self.runtime.control.realtime))
        status.values = [KeyValue(key=k, value=str(v)) for k, v in kv]
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [status]
        self.diag_pub.publish(msg)

    def shutdown(self) -> None:
        """Stop the threads (the robot then simply stops publishing, like a powered-off driver)."""
        self.runtime.stop()


def main(args=None) -> int:
    # The control thread must get the GIL back promptly after its sleep: the default 5 ms switch
    # interval would let a busy executor callback delay a 1 ms cycle by up to 5 ms.
    sys.setswitchinterval(0.0002)
    return run_node('mock_franka_driver', MockFrankaDriver, SingleThreadedExecutor, args=args)


if __name__ == '__main__':
    sys.exit(main())
