"""Benchmark of the mock Franka driver: achieved publish rate and period jitter.

`robot_bench` calls :func:`run_driver_benchmark`; standalone:
`python -m bioplan_executor.bench.driver [--duration 30] [--rate 1000] [--priority 40] [--json FILE]`.

The driver runs as its own process (the installed ``mock_franka_driver``, as `ros2 run` starts it)
under a realistic load: the simulated arm is attached (robot plan + limb plan published) and the
robot carries it along a slow streamed motion of the arm's own kinematics, so every cycle samples
a trajectory and the load worker runs the limb IK of a moving, held arm. Two views of the timing:

- the driver's own loop statistics (``~/reset_loop_stats`` after a warm-up, then /diagnostics):
  period jitter |period - 1/rate|, wake-up latency and work per cycle, missed deadlines;
- a subscriber in this (another) process: arrival times and header stamps of every
  /panda/robot_state and /panda/zero_jacobian, read from the raw CDR bytes (the stamp is the
  first field after the 4-byte encapsulation header) so that the subscriber's own cost stays
  small; period jitter of the arrivals and of the stamps, gaps, latency stamp -> arrival, and
  how many states had their Jacobian with the same stamp.

Durations and rates are measured, nothing is asserted: it prints a table and returns a dict.
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import sys
import threading
import time
from typing import Optional

import numpy as np

__all__ = ['run_driver_benchmark', 'main']


def _cpu_seconds(pid: int) -> Optional[float]:
    """utime + stime of a process [s] from /proc (Linux), None elsewhere."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            parts = f.read().rsplit(')', 1)[1].split()
        return (int(parts[11]) + int(parts[12])) / os.sysconf('SC_CLK_TCK')
    except (OSError, IndexError, ValueError):
        return None


def _steal_ticks() -> Optional[int]:
    """Cumulative steal time of all CPUs [clock ticks] (time the hypervisor ran someone else)."""
    try:
        with open('/proc/stat') as f:
            return int(f.readline().split()[8])
    except (OSError, IndexError, ValueError):
        return None


def reference_sleeper(duration_s: float, rate_hz: float, priority: int) -> dict:
    """The machine's own floor: a bare Python loop that only sleeps to absolute deadlines.

    Whatever this loop suffers (preemption by other processes, hypervisor steal, timer slack)
    the driver suffers too; its figures put the driver's next to what the machine allows.
    """
    from bioplan_executor.driver import LoopStats, PeriodicLoop
    period = int(round(1e9 / rate_hz))
    stats = LoopStats(period)
    loop = PeriodicLoop('reference', lambda: period, lambda _: None, stats,
                        realtime_priority=priority).start()
    time.sleep(duration_s)
    loop.stop()
    s = stats.summary()
    return {'rate_hz': s['rate_hz'], 'missed_deadlines': s['missed_deadlines'],
            'jitter_ms': {k[:-3]: v for k, v in s['jitter'].items() if k != 'mean_ms'},
            'realtime': loop.realtime}


def _interval_stats(t_ns: np.ndarray, period_ns: float) -> dict:
    """Rate and |interval - period| percentiles [ms] of a sorted time series [ns]."""
    if len(t_ns) < 3:
        return {'count': int(len(t_ns)), 'rate_hz': 0.0}
    d = np.diff(t_ns.astype(np.float64))
    jitter = np.abs(d - period_ns) * 1e-6
    return {
        'count': int(len(t_ns)),
        'rate_hz': float((len(t_ns) - 1) / (d.sum() * 1e-9)),
        'jitter_ms': {'p50': float(np.percentile(jitter, 50)), 'p99': float(np.percentile(jitter, 99)),
                      'p999': float(np.percentile(jitter, 99.9)), 'max': float(jitter.max())},
        'gaps_over_1.5_periods': int(np.sum(d > 1.5 * period_ns)),
        'max_interval_ms': float(d.max() * 1e-6),
    }


class _RawRecorder:
    """Arrival time + header stamp of raw messages into preallocated arrays (callback-cheap)."""

    def __init__(self, capacity: int):
        self.arrival = np.zeros(capacity, dtype=np.int64)
        self.arrival_wall = np.zeros(capacity, dtype=np.int64)
        self.stamp = np.zeros(capacity, dtype=np.int64)
        self.n = 0
        self.recording = False
        self.total = 0

    def __call__(self, raw: bytes) -> None:
        self.total += 1
        if not self.recording or self.n >= len(self.stamp):
            return
        sec, nanosec = struct.unpack_from('<iI', raw, 4)
        i = self.n
        self.arrival[i] = time.monotonic_ns()
        self.arrival_wall[i] = time.time_ns()
        self.stamp[i] = sec * 1_000_000_000 + nanosec
        self.n = i + 1

    def reset(self) -> None:
        self.n = 0


def _plan_messages(panda, theta):
    """RobotPlan + LimbTrajectory whose hand (at the ready pose) holds the default right arm."""
    from bioplan_msgs.msg import LimbTrajectory, RobotPlan
    from bioplan_safety import biomech
    from bioplan_safety import names
    from bioplan_safety.ros.convert import joint_trajectory_msg, pose_msg
    from bioplan_safety.robot.panda import ARM_JOINT_NAMES, default_hand_to_grasp
    arm = biomech.ArmModel.default('right')
    eMg = default_hand_to_grasp('right')
    q = panda.q_neutral
    wMb = biomech.grasp_pose(arm, theta) @ np.linalg.inv(eMg) @ np.linalg.inv(panda.tcp_pose(q))
    plan = RobotPlan(plan_id='driver_bench')
    plan.base_pose.header.frame_id = names.WORLD_FRAME
    plan.base_pose.pose = pose_msg(wMb)
    plan.hand_to_grasp = pose_msg(eMg)
    plan.joint_trajectory = joint_trajectory_msg(ARM_JOINT_NAMES, [0.0], q[None, :])
    limb = LimbTrajectory(plan_id='driver_bench', side='right', force_model='balanced')
    limb.trajectory = joint_trajectory_msg(biomech.JOINT_NAMES, [0.0], np.asarray(theta)[None, :])
    return plan, limb, q, (arm, wMb, eMg)


def _motion(panda, theta0: np.ndarray, q0: np.ndarray, frames, duration: float):
    """A slow motion the held arm can follow: the robot carries the grasp along the arm's own
    kinematics (shoulder flexion and elbow +-4 deg, 8 s period), robot IK at 0.25 s steps.

    Returns (times, positions, velocities) for the streamed trajectory (velocities by central
    differences, zero at the end).
    """
    from bioplan_safety import biomech
    from bioplan_executor.robot.ik import IKSolver
    arm, wMb, eMg = frames
    bMw, gMe = np.linalg.inv(wMb), np.linalg.inv(eMg)
    solver = IKSolver(panda)
    times = np.arange(0.25, duration + 0.25, 0.25)
    amp = np.radians([4.0, 0.0, 0.0, 4.0, 0.0])
    q, rows = q0, []
    for t in times:
        theta = theta0 + np.sin(2.0 * np.pi * t / 8.0) * amp
        q = solver.solve(bMw @ biomech.grasp_pose(arm, theta) @ gMe, q).q
        rows.append(q)
    positions = np.array(rows)
    padded = np.vstack([q0, positions, positions[-1]])
    velocities = (padded[2:] - padded[:-2]) / 0.5
    velocities[-1] = 0.0
    return times, positions, velocities


def run_driver_benchmark(duration_s: float = 30.0, rate_hz: float = 1000.0,
                         warmup_s: float = 3.0, log_dir: Optional[str] = None,
                         extra_params: Optional[dict] = None,
                         realtime_priority: int = 0, subscriber_priority: Optional[int] = None,
                         reference_s: float = 5.0) -> dict:
    """Run the driver in its own process for ``duration_s`` at ``rate_hz`` and measure it.

    Parameters
    ----------
    duration_s : measurement window [s] (after ``warmup_s``)
    rate_hz : the driver's rate_hz
    log_dir : where the driver's log goes (default: a temporary directory)
    extra_params : more driver parameters, e.g. ``{'load.rate_hz': 200.0}``
    realtime_priority : the driver's realtime_priority (SCHED_FIFO; 0: normal scheduling)
    subscriber_priority : SCHED_FIFO priority of this process's receiving thread (default: the
        driver's), so that the subscriber's own scheduling does not dominate what it measures
    reference_s : afterwards, run :func:`reference_sleeper` this long (0: skip)

    Returns
    -------
    dict with "rate_hz", "duration_s", "driver" (its own loop statistics), "subscriber"
    ("state", "jacobian" arrival statistics, "state_stamps", "latency_ms", "paired_fraction"),
    "driver_cpu_percent" (of one core), "load_attached", "environment" (load average, hypervisor
    steal during the window, the reference sleeper's figures).
    """
    import tempfile

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from std_srvs.srv import Trigger

    from bioplan_msgs.msg import FrankaRobotState, ZeroJacobian
    from bioplan_safety import names
    from trajectory_msgs.msg import JointTrajectory
    from bioplan_safety.ros.convert import joint_trajectory_msg
    from bioplan_safety.ros.qos import COMMAND_QOS, LATCHED_QOS, ROBOT_STATE_QOS
    from bioplan_safety.ros.processes import NodeProcess, wait_until
    from bioplan_safety.robot.panda import ARM_JOINT_NAMES, PandaModel

    panda = PandaModel.load()
    period_ns = 1e9 / rate_hz
    params = {'rate_hz': float(rate_hz), 'tau_noise_std': 0.05, 'seed': 1,
              'realtime_priority': int(realtime_priority)}
    params.update(extra_params or {})
    args = ['--ros-args']
    for k, v in params.items():
        v = ('true' if v else 'false') if isinstance(v, bool) else v
        args += ['-p', f'{k}:={v}']
    log_dir = log_dir or tempfile.mkdtemp(prefix='driver_bench_')
    driver = NodeProcess('bioplan_executor', 'mock_franka_driver', args=args,
                         log_path=os.path.join(log_dir, 'mock_franka_driver.log'))

    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = rclpy.create_node(f'driver_bench_{os.getpid()}', context=context)
    capacity = int(rate_hz * (duration_s + 5.0)) + 1000
    states, jacobians = _RawRecorder(capacity), _RawRecorder(capacity)
    node.create_subscription(FrankaRobotState, names.ROBOT_STATE_TOPIC, states, ROBOT_STATE_QOS,
                             raw=True)
    node.create_subscription(ZeroJacobian, names.ZERO_JACOBIAN_TOPIC, jacobians, ROBOT_STATE_QOS,
                             raw=True)
    diagnostics = []
    node.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, 10)
    traj_pub = node.create_publisher(JointTrajectory, names.TRAJECTORY_TOPIC, COMMAND_QOS)
    from bioplan_msgs.msg import LimbTrajectory, RobotPlan
    plan_pub = node.create_publisher(RobotPlan, names.ROBOT_PLAN_TOPIC, LATCHED_QOS)
    limb_pub = node.create_publisher(LimbTrajectory, names.LIMB_PLAN_TOPIC, LATCHED_QOS)
    reset = node.create_client(Trigger, '/mock_franka_driver/reset_loop_stats')
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    from bioplan_executor.driver import set_realtime_priority
    sub_prio = realtime_priority if subscriber_priority is None else subscriber_priority
    sub_rt = []

    def spin_target():
        sub_rt.append(set_realtime_priority(sub_prio))
        executor.spin()
    spin = threading.Thread(target=spin_target, daemon=True)
    spin.start()
    result: dict = {'rate_hz': float(rate_hz), 'duration_s': float(duration_s),
                    'realtime_priority': int(realtime_priority),
                    'subscriber_priority': int(sub_prio)}
    try:
        driver.start()
        if not wait_until(lambda: states.total > 10 and reset.service_is_ready()
                          and traj_pub.get_subscription_count() > 0, 30.0):
            raise RuntimeError(f'driver did not come up; log in {log_dir}')
        theta = np.radians([45.0, 10.0, 0.0, 30.0, 0.0])
        plan, limb, q0, frames = _plan_messages(panda, theta)
        limb_pub.publish(limb)
        plan_pub.publish(plan)
        time.sleep(0.5)
        times, positions, velocities = _motion(panda, theta, q0, frames,
                                               duration_s + warmup_s + 2.0)
        traj_pub.publish(joint_trajectory_msg(ARM_JOINT_NAMES, times, positions, velocities))
        time.sleep(warmup_s)
        future = reset.call_async(Trigger.Request())
        wait_until(future.done, 5.0)
        states.reset()
        jacobians.reset()
        states.recording = jacobians.recording = True
        cpu0, t0, steal0 = _cpu_seconds(driver.pid), time.monotonic(), _steal_ticks()
        time.sleep(duration_s)
        states.recording = jacobians.recording = False
        cpu1, t1, steal1 = _cpu_seconds(driver.pid), time.monotonic(), _steal_ticks()
        n_diag = len(diagnostics)
        wait_until(lambda: len(diagnostics) > n_diag, 3.0)
        driver_stats = _driver_stats(diagnostics)
    finally:
        driver.stop()
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        spin.join(timeout=2.0)

    st_arr = np.sort(states.arrival[:states.n])
    jc_arr = np.sort(jacobians.arrival[:jacobians.n])
    stamps = states.stamp[:states.n]
    latency = (states.arrival_wall[:states.n] - stamps) * 1e-6
    paired = np.isin(stamps, jacobians.stamp[:jacobians.n]).mean() if states.n else 0.0
    result['driver'] = driver_stats
    result['subscriber'] = {
        'state': _interval_stats(st_arr, period_ns),
        'jacobian': _interval_stats(jc_arr, period_ns),
        'state_stamps': _interval_stats(np.sort(stamps), period_ns),
        'latency_ms': ({'p50': float(np.percentile(latency, 50)),
                        'p99': float(np.percentile(latency, 99)), 'max': float(latency.max())}
                       if states.n else {}),
        'paired_fraction': float(paired),
        'expected': int(round(duration_s * rate_hz)),
    }
    if cpu0 is not None and cpu1 is not None:
        result['driver_cpu_percent'] = 100.0 * (cpu1 - cpu0) / (t1 - t0)
    env = {'load_average': list(os.getloadavg()), 'cpus': os.cpu_count()}
    if steal0 is not None and steal1 is not None:
        env['steal_ms_per_s'] = 1000.0 * (steal1 - steal0) / os.sysconf('SC_CLK_TCK') / (t1 - t0)
    if reference_s > 0:
        env['reference_sleeper'] = reference_sleeper(reference_s, rate_hz, int(realtime_priority))
    result['environment'] = env
    result['load_attached'] = driver_stats.get('arm_attached') == 'True'
    result['driver_realtime'] = driver_stats.get('realtime') == 'True'
    result['subscriber_realtime'] = bool(sub_rt and sub_rt[0])
    result['log'] = driver.log_path and str(driver.log_path)
    return result


def _driver_stats(diagnostics) -> dict:
    """The driver's last loop statistics from /diagnostics (as numbers where they are numbers)."""
    for msg in reversed(diagnostics):
        for status in msg.status:
            if 'mock_franka_driver' in status.name:
                out = {}
                for kv in status.values:
                    try:
                        out[kv.key] = float(kv.value)
                    except ValueError:
                        out[kv.key] = kv.value
                return out
    return {}


def format_table(r: dict) -> str:
    """Human-readable table of a :func:`run_driver_benchmark` result."""
    d, s = r.get('driver', {}), r['subscriber']
    rows = [('target rate [Hz]', f"{r['rate_hz']:.0f}"),
            ('SCHED_FIFO driver / subscriber', f"{r.get('realtime_priority', 0)} "
             f"({'on' if r.get('driver_realtime') else 'off'}) / {r.get('subscriber_priority', 0)} "
             f"({'on' if r.get('subscriber_realtime') else 'off'})"),
            ('driver loop rate [Hz]', f"{d.get('rate_hz', float('nan')):.1f}"),
            ('driver period jitter p50/p99/max [ms]',
             f"{d.get('jitter_p50_ms', float('nan')):.3f} / {d.get('jitter_p99_ms', float('nan')):.3f}"
             f" / {d.get('jitter_max_ms', float('nan')):.3f}"),
            ('driver wake latency p99 [ms]', f"{d.get('latency_p99_ms', float('nan')):.3f}"),
            ('driver work per cycle p50/p99 [ms]',
             f"{d.get('work_p50_ms', float('nan')):.3f} / {d.get('work_p99_ms', float('nan')):.3f}"),
            ('driver missed deadlines', f"{d.get('missed_deadlines', float('nan')):.0f}"),
            ('load worker (limb IK + reactions) rate [Hz], work p50/p99 [ms]',
             f"{d.get('load_rate_hz', float('nan')):.1f}, {d.get('load_work_p50_ms', float('nan')):.3f}"
             f" / {d.get('load_work_p99_ms', float('nan')):.3f}")]
    for key, label in (('state', 'robot_state'), ('jacobian', 'zero_jacobian'),
                       ('state_stamps', 'robot_state stamps')):
        x = s[key]
        if 'jitter_ms' in x:
            rows.append((f'subscriber {label}: rate [Hz], n',
                         f"{x['rate_hz']:.1f}, {x['count']} of {s['expected']}"))
            rows.append((f'subscriber {label}: jitter p50/p99/max [ms]',
                         f"{x['jitter_ms']['p50']:.3f} / {x['jitter_ms']['p99']:.3f} / "
                         f"{x['jitter_ms']['max']:.3f}"))
            rows.append((f'subscriber {label}: gaps > 1.5 periods', str(x['gaps_over_1.5_periods'])))
    if s.get('latency_ms'):
        rows.append(('latency stamp -> arrival p50/p99 [ms]',
                     f"{s['latency_ms']['p50']:.3f} / {s['latency_ms']['p99']:.3f}"))
    rows.append(('states paired with their Jacobian', f"{100 * s['paired_fraction']:.2f} %"))
    if 'driver_cpu_percent' in r:
        rows.append(('driver CPU [% of one core]', f"{r['driver_cpu_percent']:.1f}"))
    rows.append(('arm attached (load simulated)', str(r.get('load_attached'))))
    env = r.get('environment', {})
    if env:
        rows.append(('machine load average (1/5/15 min)',
                     ' / '.join(f'{v:.2f}' for v in env['load_average'])))
        if 'steal_ms_per_s' in env:
            rows.append(('hypervisor steal [ms/s]', f"{env['steal_ms_per_s']:.1f}"))
        ref = env.get('reference_sleeper')
        if ref:
            rows.append(('reference bare sleep loop: rate [Hz], missed',
                         f"{ref['rate_hz']:.1f}, {ref['missed_deadlines']}"))
            rows.append(('reference bare sleep loop: jitter p50/p99/max [ms]',
                         f"{ref['jitter_ms']['p50']:.3f} / {ref['jitter_ms']['p99']:.3f} / "
                         f"{ref['jitter_ms']['max']:.3f}"))
    width = max(len(a) for a, _ in rows)
    return '\n'.join(f'{a:<{width}}  {b}' for a, b in rows)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--duration', type=float, default=30.0, help='measurement window [s]')
    parser.add_argument('--rate', type=float, default=1000.0, help='driver rate_hz')
    parser.add_argument('--priority', type=int, default=40,
                        help="the driver's realtime_priority (SCHED_FIFO; 0: normal scheduling)")
    parser.add_argument('--json', help='write the result to this file')
    args = parser.parse_args(argv)
    result = run_driver_benchmark(args.duration, args.rate, realtime_priority=args.priority)
    print(format_table(result))
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(result, f, indent=2)
    return 0


if __name__ == '__main__':
    sys.exit(main())
