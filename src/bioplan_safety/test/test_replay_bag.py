"""replay_bag: republishes a bag with its timing so that a live monitor re-runs on it."""

import threading
import time

import numpy as np
import pytest

from bioplan_msgs.msg import SafetyStatus
from diagnostic_msgs.msg import DiagnosticArray

from bioplan_safety import names

from bioplan_safety.ros.convert import stamp_to_ns
from bioplan_safety.ros.qos import LATCHED_QOS, ROBOT_STATE_QOS
from bioplan_safety.biomech import solve_reactions
from bioplan_safety.bench.monitor import SyntheticScene, write_scene_bag
from bioplan_safety.ros.processes import wait_until

# Fewer pairs than the depth of the monitor's 1 kHz reader queues and of the replayed writers'
# history (100, ROBOT_STATE_QOS): a host stall during the 90 ms replay then delays the samples
# but cannot overflow a queue (with more pairs a stalled CI run dropped states, by design, as the
# oldest of a full queue: docs/decisions.md). Loss under overload is the monitor tests' subject.
N = 90


@pytest.fixture(scope='module')
def scene():
    return SyntheticScene(model='balanced', period=0.2, amplitude_deg=5.0)


# Reruns after a pause, the assertions unchanged: it has failed in the full suite but not alone
# (open, docs/decisions.md).
@pytest.mark.realtime
@pytest.mark.parametrize('legacy_cdr', [False, True], ids=['canonical', 'legacy'])
def test_replay_keeps_timing_and_the_live_monitor_reruns(scene, node_process, ros_node, tmp_path,
                                                          legacy_cdr):
    """On a bag as the recorder writes it and on one from before issue 12 (rclpy's buffers:
    slack and stray padding), which replay_bag sends as canonical CDR."""
    from bioplan_safety.bags.reader import open_bag
    from bioplan_safety.robot import cdr
    from bioplan_safety.robot.cdr import message_type
    bag, truth = write_scene_bag(tmp_path, scene, 'replayed', samples=N, period_ns=2_000_000,
                                 legacy_cdr=legacy_cdr)
    monitor = node_process('bioplan_safety', 'safety_monitor', '--ros-args',
                           '-p', 'stale_timeout:=0.5', '-p', 'silence_timeout:=5.0',
                           '-p', 'diagnostics_period:=0.2')
    lock = threading.Lock()
    statuses, diagnostics = [], {}

    def on_status(msg):
        with lock:
            statuses.append(msg)

    def on_diagnostics(msg):
        for status in msg.status:
            if status.name == 'safety_monitor':
                with lock:
                    diagnostics.update({kv.key: kv.value for kv in status.values})

    # The test takes every replayed topic raw, beside the monitor, to check what went out.
    replayed = {name: topic.type for name, topic in open_bag(bag).topics.items()
                if topic.message_count}
    assert sorted(replayed) == sorted([names.LIMB_PLAN_TOPIC, names.ROBOT_PLAN_TOPIC,
                                       names.ROBOT_STATE_TOPIC, names.ZERO_JACOBIAN_TOPIC])
    raw = {name: [] for name in replayed}
    for name, type_name in replayed.items():
        qos = ROBOT_STATE_QOS if name in (names.ROBOT_STATE_TOPIC, names.ZERO_JACOBIAN_TOPIC) \
            else LATCHED_QOS
        ros_node.create_subscription(message_type(type_name), name, raw[name].append, qos, raw=True)
    ros_node.create_subscription(SafetyStatus, names.SAFETY_STATUS_TOPIC, on_status, 100)
    ros_node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)
    assert wait_until(lambda: ros_node.count_publishers(names.SAFETY_STATUS_TOPIC) > 0, 30.0)
    t_start = time.time_ns()
    # replay_bag starts once every topic has two subscribers: the monitor and this test (whose
    # own subscriptions can match seconds after the monitor's: docs/decisions.md)
    replay = node_process('bioplan_safety', 'replay_bag', str(bag), '--rate', '2.0',
                          '--wait-subscribers', '20', '--subscribers', '2')
    assert wait_until(lambda: replay.returncode() is not None, 60.0)
    assert replay.returncode() == 0, replay.log_text()
    assert f'replayed {2 + 2 * N} messages' in replay.log_text()  # 2 plans + N pairs
    # Every sample reached the live monitor and paired (same restamped stamp on both topics).
    assert wait_until(lambda: diagnostics.get('samples_processed') == str(N), 10.0), diagnostics

    with lock:
        seen = [s for s in statuses if s.plan_id == 'replayed' and len(s.limb_joints) == 5]
    assert seen, 'the monitor never reported on the replayed plan'
    assert all(s.state in (SafetyStatus.OK, SafetyStatus.WARN) for s in seen), \
        [(s.state, s.reason) for s in seen if s.state > 1]
    # Restamped: fresh stamps, on the recorded 2 ms grid replayed at 2x, i.e. 1 ms apart.
    stamps = sorted({stamp_to_ns(s.sample_stamp) for s in seen})
    assert stamps[0] >= t_start and stamps[-1] <= time.time_ns()
    assert all((b - a) % 1_000_000 == 0 for a, b in zip(stamps, stamps[1:]))
    last = seen[-1]
    theta = min((t for t, _ in truth), key=lambda t: np.linalg.norm(t - np.array(last.limb_joints)))
    assert np.allclose(last.limb_joints, theta, atol=1e-6)
    expected = solve_reactions(scene.arm, theta, 'balanced')
    assert last.measured.elbow_force.z == pytest.approx(expected.elbow_force[2], abs=1e-5)
    assert monitor.alive()
    assert 'fewer than' not in replay.log_text(), replay.log_text()
    # What went out is canonical CDR: apart from the transport's padding to 4 bytes (zeros
    # after the end), nothing to trim and no stray byte in the padding.
    assert wait_until(lambda: all(len(raw[name]) == (N if name in (names.ROBOT_STATE_TOPIC, names.ZERO_JACOBIAN_TOPIC)
                                                      else 1) for name in raw), 5.0), \
        ({name: len(m) for name, m in raw.items()}, replay.log_text())
    for name, messages in raw.items():
        canonicalizer = cdr.Canonicalizer(message_type(replayed[name]))
        for data in messages:
            canonical = canonicalizer.canonical(data)
            assert data[:len(canonical)] == canonical, name
            assert data[len(canonical):] == b'\x00' * (-len(canonical) % 4), name


def test_without_restamping_the_monitor_sees_stale_data(scene, node_process, ros_node, tmp_path):
    bag, _ = write_scene_bag(tmp_path, scene, 'old', samples=40)
    node_process('bioplan_safety', 'safety_monitor')
    faults = []
    ros_node.create_subscription(
        SafetyStatus, names.SAFETY_STATUS_TOPIC,
        lambda msg: faults.append(msg.reason) if msg.state == SafetyStatus.FAULT and msg.latched
        else None, 100)   # not the unlatched 'not ready' FAULT before the first sample
    assert wait_until(lambda: ros_node.count_publishers(names.SAFETY_STATUS_TOPIC) > 0, 30.0)
    replay = node_process('bioplan_safety', 'replay_bag', str(bag), '--no-restamp',
                          '--wait-subscribers', '10')
    assert wait_until(lambda: replay.returncode() is not None, 60.0)
    assert wait_until(lambda: bool(faults), 10.0)
    assert 'stale' in faults[0]


def test_unreadable_bag_exits_2(node_process, tmp_path):
    replay = node_process('bioplan_safety', 'replay_bag', str(tmp_path / 'missing'))
    assert wait_until(lambda: replay.returncode() is not None, 30.0)
    assert replay.returncode() == 2 and 'does not exist' in replay.log_text()


def test_a_negative_subscriber_count_is_refused(node_process, tmp_path):
    replay = node_process('bioplan_safety', 'replay_bag', str(tmp_path / 'any'), '--subscribers', '-1')
    assert wait_until(lambda: replay.returncode() is not None, 30.0)
    assert replay.returncode() == 2 and '--subscribers must be >= 0' in replay.log_text()
