"""Safety monitor node in a real process, driven by the synthetic robot (also a real process)."""

import json
import threading

import numpy as np
import pytest

from bioplan_msgs.msg import SafetyStatus
from std_srvs.srv import Trigger

from bioplan_safety import names

from bioplan_safety.ros.convert import from_vector3, from_wrench, stamp_to_ns
from bioplan_safety.ros.services import call_service
from bioplan_safety.biomech import ArmModel, solve_reactions
from bioplan_safety.bench.monitor import SyntheticScene
from bioplan_safety.ros.processes import wait_until

MS = 1_000_000
# This machine is shared: generous data-health timeouts where a test is about something else.
RELAXED = ['-p', 'stale_timeout:=1.0', '-p', 'pair_timeout:=1.0', '-p', 'silence_timeout:=3.0']


class StatusLog:
    """Every SafetyStatus the test node receives."""

    def __init__(self, node):
        self.lock = threading.Lock()
        self.items = []
        node.create_subscription(SafetyStatus, names.SAFETY_STATUS_TOPIC, self._on, 1000)

    def _on(self, msg):
        with self.lock:
            self.items.append(msg)

    def where(self, predicate):
        with self.lock:
            return [m for m in self.items if predicate(m)]

    def first(self, predicate, timeout):
        found = []
        wait_until(lambda: found.extend(self.where(predicate)[:1]) or bool(found), timeout)
        return found[0] if found else None


def events(process):
    return [json.loads(line) for line in process.log_text().splitlines() if line.startswith('{')]


def start_monitor(node_process, *params):
    return node_process('bioplan_safety', 'safety_monitor', '--ros-args', *params)


def start_robot(node_process, *args, name='synthetic_robot'):
    return node_process('bioplan_safety', 'monitor_bench', 'publish', '--wait-subscribers', '1',
                        *args, log_name=name)


def trigger(node, name):
    return call_service(node, Trigger, name, Trigger.Request(), timeout=20.0)


# Latency on a shared 2-core VM: repeated (twice at most) when a host stall hits the episodes.
@pytest.mark.realtime
def test_overload_stops_within_10_ms_of_the_offending_sample(node_process, ros_node):
    """Five overload episodes; after each STOP the test resets the monitor for the next one.

    Exact: every STOP is computed from the first overloaded sample of its episode (N = 1).
    Timed: the median of the five STOP latencies (status stamp - sample stamp) is <= 10 ms; a
    median, because a shared host stalls any process now and then for far longer than that
    (docs/decisions.md), which a single event cannot tell apart.
    """
    monitor = start_monitor(node_process, *RELAXED)
    log = StatusLog(ros_node)
    assert log.first(lambda m: True, 30.0) is not None, 'no status from the monitor'
    robot = start_robot(node_process, '--duration', '7', '--overload-at', '1.5',
                        '--overload-period', '1.0', '--overload-length', '0.05')
    latencies, pos = [], 0

    def next_transition():
        """Index of the next status that turns STOP (the one computed from the sample)."""
        with log.lock:
            items = log.items
            for i in range(max(pos, 1), len(items)):
                if items[i].state == SafetyStatus.STOP and items[i - 1].state != SafetyStatus.STOP:
                    return i
        return None

    while len(latencies) < 5 and robot.returncode() is None:
        if not wait_until(lambda: next_transition() is not None, 3.0):
            continue
        i = next_transition()
        stop = log.items[i]
        sample = stamp_to_ns(stop.sample_stamp)
        starts = {e['stamp_ns'] for e in events(robot) if e['event'] == 'overload_episode'}
        assert stop.latched and 'reaches the limit' in stop.reason and stop.plan_id == 'synthetic'
        assert stop.margin <= 0.0 and stop.measured.model == 'measured'
        if sample in starts:  # (a reset inside an episode re-stops on a later sample)
            latencies.append((stamp_to_ns(stop.header.stamp) - sample) / MS)
        assert trigger(ros_node, names.MONITOR_RESET_SERVICE).success
        pos = i + 1
    print(f'STOP published {", ".join(f"{v:.2f}" for v in latencies)} ms after the offending samples')
    assert len(latencies) >= 3, f'only {len(latencies)} episodes stopped on their first sample'
    assert float(np.median(latencies)) <= 10.0, latencies
    assert log.where(lambda m: m.plan_id == 'synthetic' and m.state == SafetyStatus.OK), \
        'the monitor never was OK on the normal load'
    assert monitor.alive()


def test_stop_is_latched_and_a_reset_during_overload_stops_again(node_process, ros_node):
    start_monitor(node_process, *RELAXED)
    log = StatusLog(ros_node)
    start_robot(node_process, '--duration', '5', '--overload-at', '1.0')
    stop = log.first(lambda m: m.state == SafetyStatus.STOP, 60.0)
    assert stop is not None and stop.latched
    # Latched: the heartbeat keeps saying STOP.
    n = len(log.where(lambda m: True))
    assert wait_until(lambda: len(log.where(lambda m: True)) > n + 10, 10.0)
    assert log.where(lambda m: True)[-1].state == SafetyStatus.STOP
    # A reset while the overload goes on: the next sample stops again.
    reset = trigger(ros_node, names.MONITOR_RESET_SERVICE)
    assert reset.success and 'cleared STOP' in reset.message
    assert log.first(lambda m: m.state == SafetyStatus.STOP and
                     stamp_to_ns(m.sample_stamp) > stamp_to_ns(stop.sample_stamp) and
                     stamp_to_ns(m.header.stamp) > stamp_to_ns(stop.header.stamp), 20.0)


def test_forces_equal_the_core_and_operator_stop(node_process, ros_node):
    start_monitor(node_process, *RELAXED)
    log = StatusLog(ros_node)
    start_robot(node_process, '--duration', '4', '--model', 'min_reaction',
                '--plan-model', 'balanced')
    assert wait_until(lambda: len(log.where(lambda m: len(m.limb_joints) == 5)) >= 20, 60.0)
    scene = SyntheticScene(model='min_reaction')  # the publisher's scene, rebuilt here
    arm = ArmModel.default('right')
    thetas = np.array([s.theta for s in scene.samples])
    checked = 0
    for status in log.where(lambda m: len(m.limb_joints) == 5)[:40]:
        assert status.state == SafetyStatus.OK, status.reason
        theta = np.array(status.limb_joints)
        k = int(np.argmin(np.linalg.norm(thetas - theta, axis=1)))
        assert np.allclose(theta, thetas[k], atol=1e-6)
        measured = solve_reactions(arm, thetas[k], 'min_reaction')  # the "true" load
        predicted = solve_reactions(arm, thetas[k], 'balanced')     # the plan's model
        got = status.measured
        assert np.allclose(from_vector3(got.shoulder_force), measured.shoulder_force, atol=1e-5)
        assert np.allclose(from_vector3(got.elbow_force), measured.elbow_force, atol=1e-5)
        assert np.allclose(from_wrench(got.wrench), measured.wrench, atol=1e-5)
        assert got.residual < 1e-5 and got.model == 'measured'
        assert status.predicted.model == 'balanced'
        assert np.allclose(from_vector3(status.predicted.elbow_force), predicted.elbow_force,
                           atol=1e-5)
        checked += 1
    assert checked >= 20
    stop = trigger(ros_node, names.MONITOR_STOP_SERVICE)
    assert stop.success
    latched = log.first(lambda m: m.state == SafetyStatus.STOP and m.reason == 'operator stop', 10.0)
    assert latched is not None and latched.latched
    assert trigger(ros_node, names.MONITOR_RESET_SERVICE).success
    # Reset clears the latch: OK while samples still flow, 'not ready' (unlatched) once the
    # synthetic robot has ended, never OK without a sample judged after the Reset.
    cleared = log.first(lambda m: not m.latched and
                        stamp_to_ns(m.header.stamp) > stamp_to_ns(latched.header.stamp), 10.0)
    assert cleared is not None
    assert cleared.state == SafetyStatus.OK or cleared.reason.startswith('not ready'), \
        cleared.reason


def test_nan_then_stale_then_silence_give_fault(node_process, ros_node):
    start_monitor(node_process, '-p', 'stale_timeout:=1.0', '-p', 'pair_timeout:=1.0',
                  '-p', 'silence_timeout:=1.5')
    log = StatusLog(ros_node)

    def after(status):
        return lambda m: stamp_to_ns(m.header.stamp) > stamp_to_ns(status.header.stamp)

    robot = start_robot(node_process, '--duration', '2', '--nan-at', '0.8', name='robot_nan')
    # the first latched FAULT (before any sample the monitor is not ready: an unlatched FAULT)
    fault = log.first(lambda m: m.state == SafetyStatus.FAULT and m.latched, 60.0)
    assert fault is not None and 'non-finite' in fault.reason, \
        fault and fault.reason
    assert wait_until(lambda: robot.returncode() is not None, 30.0)
    reset = trigger(ros_node, names.MONITOR_RESET_SERVICE)
    assert reset.success and 'non-finite' in reset.message

    def not_ready(m):   # issue 21, I2: never OK for data not seen; unlatched until data come
        return m.state == SafetyStatus.FAULT and not m.latched and m.reason.startswith('not ready')

    # Nothing flows after the reset: not ready (an unlatched FAULT), never OK.
    ready = log.first(lambda m: not_ready(m) and after(fault)(m), 10.0)
    assert ready is not None
    assert not log.where(lambda m: m.state == SafetyStatus.OK and after(fault)(m))

    # every sample 3 s old (a later onset would first show as stamps going backwards)
    robot = start_robot(node_process, '--duration', '2', '--stale-at', '0', '--stale-ms',
                        '3000', name='robot_stale')
    stale = log.first(lambda m: m.state == SafetyStatus.FAULT and m.latched and after(ready)(m),
                      60.0)
    assert stale is not None and 'stale' in stale.reason, stale and stale.reason
    assert wait_until(lambda: robot.returncode() is not None, 30.0)
    assert trigger(ros_node, names.MONITOR_RESET_SERVICE).success
    ready = log.first(lambda m: not_ready(m) and after(stale)(m), 10.0)
    assert ready is not None

    # Data flow (OK), then stop: silence is a latched FAULT.
    robot = start_robot(node_process, '--duration', '1', name='robot_quiet')
    ok = log.first(lambda m: m.state == SafetyStatus.OK and after(ready)(m), 60.0)
    assert ok is not None
    assert wait_until(lambda: robot.returncode() is not None, 60.0)
    silent = log.first(lambda m: m.state == SafetyStatus.FAULT and m.latched and after(ok)(m), 20.0)
    assert silent is not None and 'no robot data' in silent.reason, silent and silent.reason


def test_heartbeat_and_idle_before_any_plan(node_process, ros_node):
    start_monitor(node_process, '-p', 'status_rate_hz:=50.0')
    log = StatusLog(ros_node)
    first = log.first(lambda m: True, 30.0)
    # No robot data: not ready (an unlatched FAULT, issue 21 I2), idle (no plan).
    assert first is not None and first.state == SafetyStatus.FAULT and not first.latched
    assert first.reason.startswith('not ready') and first.plan_id == ''
    assert first.waypoint == -1 and first.limits.elbow_force_max == 400.0
    n = len(log.where(lambda m: True))
    assert wait_until(lambda: len(log.where(lambda m: True)) >= n + 25, 10.0)
    stamps = [stamp_to_ns(m.header.stamp) for m in log.where(lambda m: True)]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))  # fresh stamps: a live heartbeat


def test_invalid_parameter_exits(node_process):
    monitor = start_monitor(node_process, '-p', 'stop_samples:=0')
    assert wait_until(lambda: monitor.returncode() is not None, 30.0)
    assert monitor.returncode() != 0 and 'stop_samples' in monitor.log_text()


def test_pose7_matrix_is_the_pose_of_the_normalised_quaternion():
    from scipy.spatial.transform import Rotation
    from bioplan_safety.monitor.node import pose7_matrix
    from bioplan_safety.robot.transforms import matrix_from_quaternion
    rng = np.random.default_rng(5)
    for _ in range(50):
        p = np.concatenate([rng.normal(size=3), rng.normal(size=4) * rng.uniform(0.1, 10.0)])
        M = pose7_matrix(p)
        np.testing.assert_allclose(M[:3, :3], Rotation.from_quat(p[3:]).as_matrix(), atol=1e-12)
        np.testing.assert_array_equal(M[:3, 3], p[:3])
        np.testing.assert_array_equal(M[3], [0.0, 0.0, 0.0, 1.0])
    for bad in (np.zeros(7), np.r_[0.0, 0.0, 0.0, np.nan, 0.0, 0.0, 1.0], np.zeros(6)):
        assert np.all(np.isnan(pose7_matrix(bad)))
    for bad in ([0.0, 0.0, 0.0, 0.0], [np.inf, 0.0, 0.0, 1.0]):
        assert np.all(np.isnan(matrix_from_quaternion(bad)))
