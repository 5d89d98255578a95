"""Safety monitor node: the live check of the casualty's joint loads (thin ROS shell of monitor_core).

Interfaces
----------
- subscribes /panda/robot_state (FrankaRobotState) and /panda/zero_jacobian (ZeroJacobian), both
  ROBOT_STATE_QOS; /bioplan/robot_plan (RobotPlan) and /bioplan/limb_plan (LimbTrajectory), latched;
- publishes /bioplan/safety_status (SafetyStatus, latched) on every state change and at
  ``status_rate_hz`` (the heartbeat the executor and the driver watch), and /diagnostics
  (counters and per-sample processing time) every ``diagnostics_period`` seconds;
- publishes the run's 3D scene at ``scene_rate_hz`` (25 Hz; 0: off) while robot samples arrive
  under a robot plan: /bioplan/scene/markers (visualization_msgs/MarkerArray),
  /bioplan/scene/grasp_wrench (geometry_msgs/WrenchStamped), /bioplan/scene/limb_joints and
  /bioplan/scene/robot_joints (sensor_msgs/JointState), all in the world frame and stamped with
  the robot-state sample they show (:mod:`bioplan_safety.monitor.scene`, :mod:`bioplan_safety.monitor.scene_msgs`);
- services /safety_monitor/reset and /safety_monitor/stop (std_srvs/Trigger);
  /safety_monitor/start_recovery and /safety_monitor/end_recovery (std_srvs/Trigger): the
  recovery rule of monitor_core (the executor's recovery motions call them).

Every message leaves as canonical CDR (bioplan_safety.ros.raw.CanonicalPublisher).

Parameters: every field of :class:`~bioplan_safety.monitor.core.MonitorParams` under its name,
the limits as ``shoulder_force_max``, ``elbow_force_max``, ``elbow_torque_max``,
``warn_fraction``, the identification and predictive stop
(:class:`~bioplan_safety.monitor.casualty_tracker.TrackerParams`) as ``identify_decimation``,
``identify_batch``, ``identify_confidence``, ``identify_max_relative_se``,
``identify_min_lever``, ``predictive_stop``, ``predictive_stop_lead``, plus ``status_rate_hz`` (50), ``diagnostics_period`` (1 s) and
``realtime_priority`` (30; 0: normal scheduling; 1..99: SCHED_FIFO for every thread of the
process, which keeps the sample age low on a loaded machine, see :func:`raise_process_threads`;
needs the permission, else a warning), ``scene_rate_hz`` (25: >= 20 Hz even when a loaded host
skips a timer tick) and ``scene_force_scale`` (0.005 m/N, the force arrow's length per newton).
Defaults and their reasons in config/safety_monitor.yaml.

Why the samples bypass the executor: at 2 x 1 kHz on a 2-core machine, rclpy's cost per message
decides whether the monitor keeps up: converting a deserialized FrankaRobotState into Python
objects and each executor dispatch together take a large part of the 1 ms period (figures:
docs/decisions.md). So the two 1 kHz topics are raw subscriptions of a second, executor-less node, drained by
one thread that waits on exactly those two subscriptions, takes every queued message per wake-up
(alternating between the two so a backlog stays paired) and reads the few fields it needs
straight from the CDR bytes (:func:`parse_robot_state`, :func:`parse_zero_jacobian`; any other
encapsulation falls back to rclpy's deserializer). Plans,
services and timers run in an ordinary single-threaded executor; a lock serialises both threads'
access to the core. A state change is published from the sample thread at once, so a STOP leaves
within the processing time of the offending sample.

The scene is built off the sample path: a timer of the executor thread takes, under the lock,
only a reference to the latest :class:`~bioplan_safety.monitor.core.Measurement` (its q, tau_J,
limb configuration and wrench, immutable once made) and builds and publishes outside it. Its CPU
time is measured (``scene_cpu_fraction`` in /diagnostics and the shutdown log).
"""

from __future__ import annotations

import gc
from dataclasses import dataclass
import math
import os
import struct
import sys
import threading
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from std_srvs.srv import Trigger

from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from bioplan_msgs.msg import (FrankaRobotState, LimbTrajectory, ReactionForces, RobotPlan,
                              SafetyStatus, ZeroJacobian)
from bioplan_safety import biomech
from bioplan_safety import names
from bioplan_safety.ros.convert import (duration_to_sec, from_pose, ns_to_stamp,
                                        reaction_forces_msg, safety_limits_msg)
from bioplan_safety.ros.lifecycle import run_node
from bioplan_safety.ros.qos import LATCHED_QOS, ROBOT_STATE_QOS, SCENE_QOS
from bioplan_safety.ros.raw import create_publisher
from bioplan_safety.ros.rclpy_private import RawWaitSet, clock_now_ns, take
from bioplan_safety.ros.params import declare
from bioplan_safety.params import group, param
from bioplan_safety.robot.franka_cdr import robot_state_fields, zero_jacobian_fields
from bioplan_safety.biomech.casualty import spec_from_msg

from bioplan_safety.ros.processes import raise_process_threads
from bioplan_safety.monitor.scene import SceneGeometry
from bioplan_safety.monitor.scene_msgs import SceneMessages
from bioplan_safety.robot.transforms import pose_matrix
from bioplan_safety.monitor.core import MonitorCore, MonitorParams
from bioplan_safety.monitor.wrench import MonitorError, load_panda, unpack_jacobian

_NS = 1_000_000_000
_AGE_BINS = 10_000  # 0.1 ms bins up to 1 s (the last bin holds everything older)


def _hist_percentile(hist: list, q: float) -> float:
    """The bin index below which a fraction q of the counts lie (0 when empty)."""
    total = sum(hist)
    if not total:
        return 0.0
    need, seen = q * total, 0
    for i, n in enumerate(hist):
        seen += n
        if seen >= need:
            return float(i + 1)
    return float(len(hist))


def parse_robot_state(data: bytes) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """FrankaRobotState CDR -> (stamp [ns], q, tau_J, o_t_ee pose (x y z qx qy qz qw)).

    The fast path reads plain CDR directly (bag_reader.robot_state_fields); anything else goes
    through rclpy's deserializer.
    """
    try:
        return robot_state_fields(data)
    except (ValueError, struct.error):
        msg = deserialize_message(data, FrankaRobotState)
        p = msg.o_t_ee.pose
        return (_stamp_ns(msg.header.stamp), _array(msg.measured_joint_state.position),
                _array(msg.measured_joint_state.effort),
                np.array([p.position.x, p.position.y, p.position.z, p.orientation.x,
                          p.orientation.y, p.orientation.z, p.orientation.w]))


def parse_zero_jacobian(data: bytes) -> tuple[int, np.ndarray, np.ndarray]:
    """ZeroJacobian CDR -> (stamp [ns], q (7), the 42 column-major values)."""
    try:
        return zero_jacobian_fields(data)
    except (ValueError, struct.error):
        msg = deserialize_message(data, ZeroJacobian)
        return _stamp_ns(msg.header.stamp), _array(msg.q), _array(msg.zero_jacobian)


def _array(values) -> np.ndarray:
    """A float64 array from an rclpy sequence field (array.array, numpy array or list)."""
    try:
        return np.frombuffer(values, dtype=np.float64)
    except (TypeError, ValueError):
        return np.asarray(values, dtype=np.float64)


def _stamp_ns(stamp) -> int:
    return stamp.sec * _NS + stamp.nanosec


def pose7_matrix(p: np.ndarray) -> np.ndarray:
    """(x y z qx qy qz qw) -> 4x4; NaN where the quaternion is degenerate (so the core faults)."""
    if p.shape != (7,):
        return np.full((4, 4), np.nan)
    values = p.tolist()
    n = sum(v * v for v in values[3:])
    if not math.isfinite(n) or n < 1e-12:
        return np.full((4, 4), np.nan)
    return pose_matrix(values[:3], values[3:])


class SampleReader:
    """A thread that drains the raw 1 kHz subscriptions of an executor-less node (module docstring).

    ``on_state(data, info)`` / ``on_jacobian(data, info)`` are called for every message in
    arrival order per topic (all queued states, then all queued Jacobians, per wake-up).
    """

    def __init__(self, node: Node, on_state, on_jacobian, realtime_priority: int = 0) -> None:
        self.node = node
        self.realtime_priority = int(realtime_priority)
        self.realtime = False
        self.state_sub = node.create_subscription(FrankaRobotState, names.ROBOT_STATE_TOPIC,
                                                  lambda *_: None, ROBOT_STATE_QOS, raw=True)
        self.jacobian_sub = node.create_subscription(ZeroJacobian, names.ZERO_JACOBIAN_TOPIC,
                                                     lambda *_: None, ROBOT_STATE_QOS, raw=True)
        self._handlers = ((self.state_sub, on_state), (self.jacobian_sub, on_jacobian))
        self._stop = threading.Event()
        self.started = threading.Event()
        self._thread = threading.Thread(target=self._run, name='monitor_samples', daemon=True)

    def start(self) -> 'SampleReader':
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        if self.realtime_priority > 0:
            try:  # SCHED_FIFO for this thread only (pid 0 = the calling thread on Linux)
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(min(99, self.realtime_priority)))
                self.realtime = True
            except (OSError, AttributeError):
                self.realtime = False
        self.started.set()
        context = self.node.context
        waiter = RawWaitSet(context)
        state_sub, jacobian_sub = self.state_sub, self.jacobian_sub
        (_, on_state), (_, on_jacobian) = self._handlers
        while not self._stop.is_set() and context.ok():
            with waiter.wait((state_sub, jacobian_sub), 50_000_000):  # 50 ms, to notice stop()
                # Alternate between the streams so that a backlog stays paired, until both are empty.
                busy = True
                while busy:
                    busy = False
                    taken = take(state_sub)
                    if taken is not None:
                        on_state(*taken)
                        busy = True
                    taken = take(jacobian_sub)
                    if taken is not None:
                        on_jacobian(*taken)
                        busy = True
            self.on_drained()

    def on_drained(self) -> None:
        """Called after every wake-up, once both queues are empty (replaced by the node)."""


@dataclass(frozen=True)
class MonitorNodeParams:
    """The monitor node's parameters: the core's (:class:`MonitorParams`) and the node's own."""

    core: MonitorParams = group(MonitorParams)
    status_rate_hz: float = param(50.0, 'heartbeat rate of the safety status [Hz]',
                                  range=(1.0, 1000.0))
    diagnostics_period: float = param(1.0, '/diagnostics period [s]', range=(0.05, 3600.0))
    # SCHED_FIFO 30 for the sample thread: below the driver's 40 (docs/decisions.md: sample age)
    realtime_priority: int = param(30, 'SCHED_FIFO priority of the sample thread (0: normal '
                                   'scheduling)', range=(0, 99))
    scene_rate_hz: float = param(25.0, 'rate of the 3D scene topics /bioplan/scene/* [Hz]; 0: off',
                                 range=(0.0, 100.0))
    scene_force_scale: float = param(0.005, "length of the scene's force arrow per newton [m/N]",
                                     range=(0.0, 1.0))


class SafetyMonitorNode(Node):
    """See the module docstring."""

    def __init__(self, **kwargs) -> None:
        super().__init__('safety_monitor', **kwargs)
        p = declare(self, MonitorNodeParams)  # frozen; run_node reports a bad value in one line
        self.params = p.core
        rate = p.status_rate_hz

        self.core = MonitorCore(self.params, load_panda())
        lim = self.params.limits
        self._limits_msg = safety_limits_msg(lim)
        self._clock = self.get_clock()
        self._proc_total = 0.0
        self._proc_max = 0.0
        self._proc_count = 0
        self._lag_total = 0.0   # sample age when its callback ran [s]
        self._lag_max = 0.0
        self._late = 0          # samples older than 10 ms when processed
        self._age_hist = [0] * _AGE_BINS   # sample age in 0.1 ms bins (p99 without a sort)
        self.status_pub = create_publisher(self, SafetyStatus, names.SAFETY_STATUS_TOPIC,
                                           LATCHED_QOS)
        self.diag_pub = create_publisher(self, DiagnosticArray, '/diagnostics', 10)
        self._scene = _ScenePublisher(self, p.scene_force_scale)
        self._lock = threading.Lock()
        # The 1 kHz subscriptions live on their own node, outside any executor (module docstring).
        self.sample_node = rclpy.create_node('safety_monitor_samples', context=self.context)
        self.reader = SampleReader(self.sample_node, self._on_state, self._on_jacobian,
                                   p.realtime_priority)
        self.reader.on_drained = self._on_drained
        self.create_subscription(RobotPlan, names.ROBOT_PLAN_TOPIC, self._on_robot_plan, LATCHED_QOS)
        self.create_subscription(LimbTrajectory, names.LIMB_PLAN_TOPIC, self._on_limb_plan,
                                 LATCHED_QOS)
        self.create_service(Trigger, names.MONITOR_RESET_SERVICE, self._on_reset)
        self.create_service(Trigger, names.MONITOR_STOP_SERVICE, self._on_stop)
        self.create_service(Trigger, names.MONITOR_START_RECOVERY_SERVICE, self._on_start_recovery)
        self.create_service(Trigger, names.MONITOR_END_RECOVERY_SERVICE, self._on_end_recovery)
        self.create_timer(1.0 / rate, self._heartbeat)
        self.create_timer(p.diagnostics_period, self._diagnostics)
        scene_rate = p.scene_rate_hz
        if scene_rate > 0.0:
            self.create_timer(1.0 / scene_rate, self._publish_scene)
        with self._lock:
            self.publish_status()
        self.reader.start()
        self.reader.started.wait(2.0)
        priority = self.reader.realtime_priority
        if priority > 0 and not self.reader.realtime:
            self.get_logger().warn(f'realtime_priority {priority}: SCHED_FIFO not permitted, the '
                                   'sample thread runs with normal scheduling')
        elif priority > 0:
            raise_process_threads(priority)
        self.get_logger().info(
            f'safety monitor ready: limits {lim.shoulder_force_max:g} N / {lim.elbow_force_max:g} N '
            f'/ {lim.elbow_torque_max:g} N*m, warn at {lim.warn_fraction:.0%}, STOP after '
            f'{self.params.stop_samples} sample(s), heartbeat {rate:g} Hz')
        # Everything loaded so far (numpy, Pinocchio, rclpy, the Panda model) lives for the whole
        # run: move it out of the collector's sight, so that a full collection triggered by the
        # per-sample garbage scans only new objects instead of stalling the sample thread for
        # tens of ms.
        gc.collect()
        gc.freeze()

    def shutdown(self) -> None:
        """Stop the sample thread and log what it did (run_node calls this on SIGINT/SIGTERM)."""
        self.reader.stop()
        s = self._stats()
        self.get_logger().info(
            f"processed {s['samples_processed']} samples ({s['robot_states_received']} states, "
            f"{s['jacobians_received']} Jacobians); callback mean {s['callback_mean_us']:.0f} us, "
            f"max {s['callback_max_us']:.0f} us; sample age mean {s['sample_age_mean_ms']:.1f} ms, "
            f"p99 {s['sample_age_p99_ms']:.1f} ms, max {s['sample_age_max_ms']:.1f} ms, "
            f"{s['samples_older_than_10ms']} older than 10 ms; "
            f"scene: {s['scene_published']} published, mean {s['scene_mean_us']:.0f} us, "
            f"{100 * s['scene_cpu_fraction']:.2f} % of a core")

    def destroy_node(self) -> None:
        self.sample_node.destroy_node()
        super().destroy_node()

    def _stats(self) -> dict:
        """Counters and timing of the sample path (diagnostics and the shutdown log)."""
        core = self.core
        count = self._proc_count
        return {
            'robot_states_received': core.states_received,
            'jacobians_received': core.jacobians_received,
            'samples_processed': core.samples_processed,
            'callback_mean_us': 1e6 * self._proc_total / count if count else 0.0,
            'callback_max_us': 1e6 * self._proc_max,
            'sample_age_mean_ms': 1e3 * self._lag_total / max(1, count),
            'sample_age_max_ms': 1e3 * self._lag_max,
            'samples_older_than_10ms': self._late,
            'sample_age_p99_ms': _hist_percentile(self._age_hist, 0.99) * 0.1,
            **self._scene.stats(),
        }

    def _now_ns(self) -> int:
        return clock_now_ns(self._clock)

    # ---------------------------------------------------------------------------- samples
    def _timed(self, fn, *args) -> None:
        t0 = time.perf_counter()
        with self._lock:
            try:
                changed = fn(*args)
            except Exception as exc:  # a bug must not silence the monitor: fail safe, keep serving
                self.get_logger().error(f'monitor processing failed: {exc!r}')
                changed = self.core.fault(f'internal error in the monitor: {exc}')
            if changed:
                self.publish_status()
                self._log_change()
        dt = time.perf_counter() - t0
        self._proc_total += dt
        self._proc_count += 1
        if dt > self._proc_max:
            self._proc_max = dt
        lag = (args[-1] - args[0]) * 1e-9  # (stamp, ..., now)
        self._lag_total += lag
        if lag > self._lag_max:
            self._lag_max = lag
        if lag > 0.01:
            self._late += 1
        self._age_hist[min(_AGE_BINS - 1, max(0, int(lag * 1e4)))] += 1

    def _on_drained(self) -> None:
        with self._lock:
            if self.core.check_pairs():
                self.publish_status()
                self._log_change()

    def _on_state(self, data: bytes, info) -> None:
        try:
            stamp, q, tau, pose = parse_robot_state(data)
        except Exception as exc:  # undecodable sample: that is bad data
            with self._lock:
                if self.core.fault(f'undecodable robot state: {exc}'):
                    self.publish_status()
            return
        self._timed(self.core.on_robot_state, stamp, q, tau, pose7_matrix(pose), self._now_ns())

    def _on_jacobian(self, data: bytes, info) -> None:
        try:
            stamp, q, values = parse_zero_jacobian(data)
        except Exception as exc:
            with self._lock:
                if self.core.fault(f'undecodable zero Jacobian: {exc}'):
                    self.publish_status()
            return
        jacobian = unpack_jacobian(values) if values.size == 42 else np.zeros((0, 0))
        self._timed(self.core.on_jacobian, stamp, q, jacobian, self._now_ns())

    def _on_robot_plan(self, msg: RobotPlan) -> None:
        with self._lock:
            try:
                self.core.set_robot_plan(msg.plan_id, from_pose(msg.base_pose.pose),
                                         from_pose(msg.hand_to_grasp))
            except (MonitorError, ValueError) as exc:
                self.get_logger().error(f'robot plan {msg.plan_id!r} rejected: {exc}')
                if self.core.fault(f'invalid robot plan {msg.plan_id!r}: {exc}'):
                    self.publish_status()
                return
            self.publish_status()
        self.get_logger().info(f'robot plan {msg.plan_id!r}: base at '
                               f'{np.round(from_pose(msg.base_pose.pose)[:3, 3], 3).tolist()}')

    def _on_limb_plan(self, msg: LimbTrajectory) -> None:
        self._scene.grasp_path = np.array([[p.position.x, p.position.y, p.position.z]
                                           for p in msg.grasp_poses], dtype=float).reshape(-1, 3)
        points = msg.trajectory.points
        points = [pt for pt in points if len(pt.positions) == 5]
        waypoints = np.array([list(pt.positions) for pt in points], dtype=float).reshape(-1, 5)
        times = np.array([duration_to_sec(pt.time_from_start) for pt in points])
        with self._lock:
            note = self.core.set_limb_plan(msg.plan_id, msg.side or self.params.default_side,
                                           msg.force_model or self.params.default_model, waypoints,
                                           spec_from_msg(msg.casualty), times)
            self.publish_status()
        if note:
            self.get_logger().warn(note)
        arm = self.core.arm()
        self.get_logger().info(f'limb plan {msg.plan_id!r}: {len(waypoints)} waypoints, '
                               f'prediction model {self.core.model}, casualty '
                               f'{msg.casualty.source or "default"}: upper arm {arm.upper_mass:.2f} '
                               f'kg, forearm+hand {arm.fore_mass:.2f} kg')

    # ---------------------------------------------------------------------------- scene
    def _publish_scene(self) -> None:
        """Scene timer (executor thread): a reference to the latest measurement under the lock,
        everything else outside it."""
        with self._lock:
            m = self.core.measurement
            estimator = self.core.estimator
        try:
            self._scene.publish(m, estimator, self.core.panda, self.params)
        except Exception as exc:  # a drawing problem must never touch the safety function
            self.get_logger().error(f'scene not published: {exc!r}', throttle_duration_sec=5.0)

    # ---------------------------------------------------------------------------- status
    def publish_status(self) -> None:
        """Publish the current status (call with the lock held).

        The silence watchdog is looked at first: a status published between two heartbeats (a
        plan, a service) must not say OK for data that stopped longer ago than the limit
        (issue 21, I2; found by the lockstep harness).
        """
        core = self.core
        if core.check_silence(self._now_ns()):
            self._log_change()
        msg = SafetyStatus()
        msg.header.stamp = self._clock.now().to_msg()
        msg.header.frame_id = names.WORLD_FRAME
        msg.sample_stamp = ns_to_stamp(core.sample_stamp_ns)
        msg.state = int(core.state)  # a plain int: the CDR writer is slower on an IntEnum
        msg.latched = core.latched
        msg.reason = core.reason
        msg.plan_id = core.plan_id
        msg.waypoint = core.waypoint
        msg.limits = self._limits_msg
        m = core.measurement
        msg.margin = float(core.margin) if m is not None else math.nan
        msg.predicted_margin = math.nan
        if m is not None and m.reactions is not None:
            msg.measured = reaction_forces_msg(m.reactions, 'measured', stamp=msg.sample_stamp,
                                               axis=m.reactions.elbow_torque_axis)
        else:
            msg.measured = ReactionForces(model='measured')
        if m is not None and m.theta is not None:
            msg.limb_joints = [float(v) for v in m.theta]
        predicted = None
        try:
            predicted = core.predicted()
        except Exception as exc:  # a prediction problem must not stop the heartbeat
            self.get_logger().warn(f'prediction failed: {exc}', throttle_duration_sec=5.0)
        if predicted is not None:
            rx, margin = predicted
            msg.predicted = reaction_forces_msg(rx, core.model, stamp=msg.sample_stamp,
                                                axis=rx.elbow_torque_axis)
            msg.predicted_margin = float(margin)
        else:
            msg.predicted = ReactionForces(model=core.model)
        self._fill_identification(msg)
        caps = core.recovery_limits
        msg.recovery = caps is not None
        if caps is not None:
            msg.recovery_limits = safety_limits_msg(caps)
        self.status_pub.publish(msg)

    def _fill_identification(self, msg: SafetyStatus) -> None:
        """The identified casualty and the predictive check (NaN / -1 without a plan)."""
        tracker = self.core.tracker
        nan = math.nan
        msg.predicted_crossing_waypoint = -1
        msg.predicted_lead_time = nan
        if tracker is None:
            msg.identified_upper_mass = msg.identified_fore_mass = nan
            msg.identified_upper_mass_se = msg.identified_fore_mass_se = nan
            msg.identification_residual = nan
            return
        e = tracker.estimate
        msg.identified_upper_mass = float(e.upper_mass)
        msg.identified_fore_mass = float(e.fore_mass)
        msg.identified_upper_mass_se = float(e.upper_se)
        msg.identified_fore_mass_se = float(e.fore_se)
        msg.identification_samples = int(e.samples)
        msg.upper_mass_observable = bool(e.upper_observable)
        msg.fore_mass_observable = bool(e.fore_observable)
        msg.identification_residual = float(e.residual_rms)
        p = tracker.prediction
        if p.waypoint >= 0:
            msg.predicted_crossing_waypoint = int(p.waypoint)
            msg.predicted_lead_time = float(p.lead_time)

    def _log_change(self) -> None:
        core = self.core
        text = f'{core.state.name}{" (latched)" if core.latched else ""}: {core.reason}'
        if core.state.halts:
            self.get_logger().error(text)
        elif core.state == 1:
            self.get_logger().warn(text, throttle_duration_sec=1.0)
        else:
            self.get_logger().info(text)

    def _heartbeat(self) -> None:
        with self._lock:
            if self.core.check_silence(self._now_ns()):
                self._log_change()
            self.publish_status()

    def _diagnostics(self) -> None:
        core = self.core
        status = DiagnosticStatus(name='safety_monitor', hardware_id='bioplan')
        status.level = DiagnosticStatus.ERROR if core.state.halts else (
            DiagnosticStatus.WARN if core.state == 1 else DiagnosticStatus.OK)
        status.message = f'{core.state.name} {core.reason}'.strip()
        values = {'state': core.state.name, 'latched': core.latched,
                  **{k: round(v, 2) if isinstance(v, float) else v
                     for k, v in self._stats().items()},
                  'plan_id': core.plan_id}
        if core.tracker is not None:
            e, p = core.tracker.estimate, core.tracker.prediction
            values.update({'identification': e.explain(),
                           'identified_upper_mass_kg': round(e.upper_mass, 3),
                           'identified_upper_mass_se_kg': round(e.upper_se, 3),
                           'identified_fore_mass_kg': round(e.fore_mass, 3),
                           'identified_fore_mass_se_kg': round(e.fore_se, 3),
                           'identification_samples': e.samples,
                           'identification_residual_nm': round(e.residual_rms, 4),
                           'upper_lever_m': round(e.upper_lever, 4),
                           'fore_lever_m': round(e.fore_lever, 4),
                           'predicted_crossing_waypoint': p.waypoint,
                           'predicted_lead_time_s': round(p.lead_time, 2)})
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self._clock.now().to_msg()
        self.diag_pub.publish(array)

    # ---------------------------------------------------------------------------- services
    def _on_reset(self, request, response):
        with self._lock:
            cleared = self.core.reset()
            self.publish_status()
        response.success = True
        response.message = f'reset; cleared {cleared}' if cleared else 'reset; nothing was latched'
        self.get_logger().info(response.message)
        return response

    def _on_start_recovery(self, request, response):
        with self._lock:
            response.message = self.core.start_recovery()
            self.publish_status()
        response.success = True
        self.get_logger().warn(response.message)
        return response

    def _on_end_recovery(self, request, response):
        with self._lock:
            response.message = self.core.end_recovery()
            self.publish_status()
        response.success = True
        self.get_logger().info(response.message)
        return response

    def _on_stop(self, request, response):
        with self._lock:
            changed = self.core.operator_stop()
            response.message = ('STOP latched (operator stop)' if changed else
                                f'already latched: {self.core.state.name} {self.core.reason}')
            if changed:
                self._log_change()
            self.publish_status()
        response.success = True
        return response


class _ScenePublisher:
    """The four scene topics of the monitor (module docstring); geometry in bioplan_safety.monitor.scene."""

    def __init__(self, node: Node, force_scale: float) -> None:
        self.node = node
        self.force_scale = force_scale
        self.grasp_path = np.zeros((0, 3))
        self.markers_pub = create_publisher(node, MarkerArray, names.SCENE_MARKERS_TOPIC,
                                            SCENE_QOS)
        self.wrench_pub = create_publisher(node, WrenchStamped, names.SCENE_WRENCH_TOPIC,
                                           SCENE_QOS)
        self.limb_pub = create_publisher(node, JointState, names.SCENE_LIMB_JOINTS_TOPIC,
                                         SCENE_QOS)
        self.robot_pub = create_publisher(node, JointState, names.SCENE_ROBOT_JOINTS_TOPIC,
                                          SCENE_QOS)
        self._key = None              # (estimator, grasp path) the messages were built for
        self._messages: SceneMessages | None = None
        self._last_stamp = None
        self._theta_held = None       # the limb while the hand is off it (where it was left)
        self.published = 0
        self._cpu = 0.0
        self._wall = 0.0
        self._t0 = time.monotonic()

    def stats(self) -> dict:
        elapsed = max(1e-9, time.monotonic() - self._t0)
        return {'scene_published': self.published,
                'scene_mean_us': 1e6 * self._wall / self.published if self.published else 0.0,
                'scene_cpu_fraction': self._cpu / elapsed}

    def publish(self, m, estimator, panda, params) -> None:
        """Publish the scene of measurement ``m`` (nothing without a new one under a plan)."""
        if m is None or estimator is None or m.q is None or m.stamp_ns == self._last_stamp:
            return
        c0, t0 = time.thread_time(), time.perf_counter()
        # the objects themselves, not their ids (an id can be reused once an object is gone)
        key = (estimator, self.grasp_path)
        if self._key is None or key[0] is not self._key[0] or key[1] is not self._key[1]:
            geometry = SceneGeometry(panda, estimator.arm, estimator.wMb, self.grasp_path,
                                     self.force_scale)
            self._messages = SceneMessages(geometry, biomech.JOINT_NAMES, panda.joint_names,
                                           names.WORLD_FRAME)
            self._key = key
            self._theta_held = None
        msgs = self._messages
        theta = None
        if m.theta is not None and m.attached(params):
            theta = self._theta_held = m.theta
        elif self._theta_held is not None:
            theta = self._theta_held
        elif estimator.theta is not None:
            theta = estimator.theta
        stamp = m.stamp_ns
        self._last_stamp = stamp
        if theta is not None:
            state = msgs.geometry.state(theta, m.q, m.wrench, m.wMg[:3, 3])
            self.markers_pub.publish(msgs.markers(state, stamp))
            self.limb_pub.publish(msgs.limb_joints(theta, stamp))
        self.robot_pub.publish(msgs.robot_joints(m.q, m.tau_J, stamp))
        if np.all(np.isfinite(m.wrench)):
            self.wrench_pub.publish(msgs.grasp_wrench(m.wrench, stamp))
        self.published += 1
        self._wall += time.perf_counter() - t0
        self._cpu += time.thread_time() - c0


def main(args=None) -> int:
    # The sample thread must not wait the default 5 ms for the GIL while the executor thread
    # builds a heartbeat: switch every 0.5 ms.
    sys.setswitchinterval(0.0005)
    return run_node('safety_monitor', SafetyMonitorNode, SingleThreadedExecutor, args=args,
                    period=0.05)


if __name__ == '__main__':
    sys.exit(main())
