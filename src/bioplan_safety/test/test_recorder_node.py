"""Recorder node in a real process: schemas, exact counts, latched topics, kill -9 salvage."""

import time

import pytest
import yaml

from bioplan_msgs.msg import ErrorCodes, FrankaRobotState, LimbTrajectory, SafetyStatus
from bioplan_msgs.srv import StartRecording, StopRecording
from std_msgs.msg import String

from bioplan_safety import names

from bioplan_safety.ros.convert import ns_to_stamp
from bioplan_safety.ros.qos import LATCHED_QOS, ROBOT_STATE_QOS
from bioplan_safety.ros.services import call_service
from bioplan_safety.bags.reader import open_bag
from bioplan_safety.ros.processes import wait_until


def start_recorder(node_process, bags, *extra):
    return node_process('bioplan_safety', 'recorder', '--ros-args', '-p', f'bags_dir:={bags}',
                        '-p', 'discovery_period:=0.2', *extra)


def call(node, srv, name, request, timeout=20.0):
    return call_service(node, srv, name, request, timeout=timeout)


def wait_subscribed(*publishers, timeout=30.0):
    assert wait_until(lambda: all(p.get_subscription_count() >= 1 for p in publishers), timeout), \
        'the recorder did not subscribe'


def test_bag_has_rosbag2_schemas_and_exactly_the_published_messages(node_process, ros_node,
                                                                    tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    recorder = start_recorder(node_process, tmp_path)
    plan_pub = ros_node.create_publisher(LimbTrajectory, names.LIMB_PLAN_TOPIC, LATCHED_QOS)
    state_pub = ros_node.create_publisher(FrankaRobotState, names.ROBOT_STATE_TOPIC,
                                          ROBOT_STATE_QOS)
    status_pub = ros_node.create_publisher(SafetyStatus, names.SAFETY_STATUS_TOPIC, LATCHED_QOS)
    other_pub = ros_node.create_publisher(String, '/not_recorded', 10)
    plan_pub.publish(LimbTrajectory(plan_id='before_start'))  # latched, before the bag opens
    # Latched topics are subscribed as soon as they are discovered, the others on start.
    wait_subscribed(plan_pub, status_pub)
    assert state_pub.get_subscription_count() == 0
    time.sleep(0.3)

    started = call(ros_node, StartRecording, names.RECORDER_START_SERVICE,
                   StartRecording.Request(run_id='counts'))
    assert started.success, started.message
    assert state_pub.get_subscription_count() == 1  # matched before the start returned
    assert started.bag_path == str(tmp_path / 'counts' / 'counts_0.mcap')
    busy = call(ros_node, StartRecording, names.RECORDER_START_SERVICE,
                StartRecording.Request(run_id='other'))
    assert not busy.success and busy.error_code == ErrorCodes.BUSY
    n_states, n_status = 400, 20
    for i in range(n_states):
        msg = FrankaRobotState()
        msg.time = float(i)
        msg.header.stamp = ns_to_stamp(time.time_ns())
        state_pub.publish(msg)
        other_pub.publish(String(data='x'))
        if i % 20 == 0:
            status_pub.publish(SafetyStatus(reason=f'status {i // 20}'))
        time.sleep(0.001)
    time.sleep(1.0)  # reliable delivery of the tail
    stopped = call(ros_node, StopRecording, names.RECORDER_STOP_SERVICE, StopRecording.Request())
    assert stopped.success, stopped.message
    assert stopped.message_count == n_states + n_status + 1
    assert wait_until(lambda: state_pub.get_subscription_count() == 0, 10.0)  # idle: unsubscribed
    again = call(ros_node, StopRecording, names.RECORDER_STOP_SERVICE, StopRecording.Request())
    assert not again.success and again.error_code == ErrorCodes.NOT_READY
    exists = call(ros_node, StartRecording, names.RECORDER_START_SERVICE,
                  StartRecording.Request(run_id='counts'))
    assert not exists.success and exists.error_code == ErrorCodes.INVALID_ARGUMENT
    bad = call(ros_node, StartRecording, names.RECORDER_START_SERVICE,
               StartRecording.Request(run_id='../escape'))
    assert not bad.success and bad.error_code == ErrorCodes.INVALID_ARGUMENT

    counts, schemas, times, reasons = {}, {}, [], []
    with open(stopped.bag_path, 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == 'ros2'
        assert summary.statistics.message_count == stopped.message_count
        assert summary.chunk_indexes and all(ci.message_index_length > 0
                                             for ci in summary.chunk_indexes)
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            schemas[channel.topic] = (schema.name, schema.encoding, channel.message_encoding,
                                      dict(channel.metadata))
            if channel.topic == names.ROBOT_STATE_TOPIC:
                times.append(decoded.time)
            elif channel.topic == names.SAFETY_STATUS_TOPIC:
                reasons.append(decoded.reason)
            else:
                assert decoded.plan_id == 'before_start'
    assert counts == {names.ROBOT_STATE_TOPIC: n_states, names.SAFETY_STATUS_TOPIC: n_status,
                      names.LIMB_PLAN_TOPIC: 1}
    assert times == [float(i) for i in range(n_states)]
    assert reasons == [f'status {i}' for i in range(n_status)]
    for topic, type_name in ((names.ROBOT_STATE_TOPIC, 'bioplan_msgs/msg/FrankaRobotState'),
                             (names.SAFETY_STATUS_TOPIC, 'bioplan_msgs/msg/SafetyStatus'),
                             (names.LIMB_PLAN_TOPIC, 'bioplan_msgs/msg/LimbTrajectory')):
        name, encoding, message_encoding, metadata = schemas[topic]
        assert (name, encoding, message_encoding) == (type_name, 'ros2msg', 'cdr')
        assert metadata['topic_type_hash'].startswith('RIHS01_')
        offered = yaml.safe_load(metadata['offered_qos_profiles'])
        assert offered[0]['reliability'] == 'reliable'
        latched = topic != names.ROBOT_STATE_TOPIC
        assert offered[0]['durability'] == ('transient_local' if latched else 'volatile')
    # This test's publishers are plain rclpy (rmw leaves padding unwritten and pads the payload
    # to 4 bytes): the recorder still writes every message as canonical CDR.
    from bioplan_safety.robot import cdr
    types = {names.ROBOT_STATE_TOPIC: FrankaRobotState, names.SAFETY_STATUS_TOPIC: SafetyStatus,
             names.LIMB_PLAN_TOPIC: LimbTrajectory}
    for message in open_bag(stopped.bag_path).messages:
        cdr.check_canonical(message.data, types[message.topic])
    info = yaml.safe_load((tmp_path / 'counts' / 'metadata.yaml').read_text())
    info = info['rosbag2_bagfile_information']
    assert info['message_count'] == stopped.message_count
    assert {t['topic_metadata']['name']: t['message_count']
            for t in info['topics_with_message_count']} == counts
    assert recorder.alive()


def test_kill_9_loses_at_most_the_last_second(node_process, ros_node, tmp_path):
    recorder = start_recorder(node_process, tmp_path, '-p', 'flush_period:=0.25')
    state_pub = ros_node.create_publisher(FrankaRobotState, names.ROBOT_STATE_TOPIC,
                                          ROBOT_STATE_QOS)
    started = call(ros_node, StartRecording, names.RECORDER_START_SERVICE,
                   StartRecording.Request(run_id='crash'))
    assert started.success, started.message
    assert state_pub.get_subscription_count() == 1
    sent = []
    t_kill = None
    t_end = time.time() + 4.0
    while time.time() < t_end:
        now = time.time()
        if t_kill is None and now > t_end - 1.5:
            t_kill = time.time()
            recorder.kill()  # SIGKILL: no cleanup, no summary, no footer
        msg = FrankaRobotState()
        msg.time = now
        msg.header.stamp = ns_to_stamp(time.time_ns())
        state_pub.publish(msg)
        sent.append(now)
        time.sleep(0.002)
    bag = open_bag(tmp_path / 'crash')
    assert not bag.report.complete
    recovered = {decoded.time for _, decoded in bag.decoded(names.ROBOT_STATE_TOPIC)}
    old = [t for t in sent if t < t_kill - 1.0]
    assert len(old) > 300
    missing = [t for t in old if t not in recovered]
    assert not missing, f'{len(missing)} messages older than 1 s before the kill are lost'
    assert all(t <= t_kill for t in recovered)

    # The analysis tool salvages the same bag and says so.
    from bioplan_safety.bags.analyze import analyze
    result = analyze(tmp_path / 'crash', tmp_path / 'analysis', plots=False)
    assert not result.summary['bag']['complete']
    assert result.summary['bag']['messages'] == len(bag.messages)
    assert result.summary['topics'][names.ROBOT_STATE_TOPIC] >= len(old)


def test_state_file_names_the_open_bag_and_outlives_a_kill(node_process, ros_node, tmp_path):
    """The launcher's supervisor decides restart-or-stop from this file after the recorder died."""
    state = tmp_path / 'recorder.recording'
    recorder = start_recorder(node_process, tmp_path / 'bags', '-p', f'state_file:={state}')
    refused = call(ros_node, StartRecording, names.RECORDER_START_SERVICE,
                   StartRecording.Request(run_id='bad', topics=['relative/topic']))
    assert refused.error_code == ErrorCodes.INVALID_ARGUMENT and not state.exists()
    started = call(ros_node, StartRecording, names.RECORDER_START_SERVICE,
                   StartRecording.Request(run_id='first'))
    assert started.success, started.message
    assert state.read_text().strip() == started.bag_path     # there before the start answered
    stopped = call(ros_node, StopRecording, names.RECORDER_STOP_SERVICE, StopRecording.Request())
    assert stopped.success, stopped.message
    assert not state.exists()
    started = call(ros_node, StartRecording, names.RECORDER_START_SERVICE,
                   StartRecording.Request(run_id='second'))
    assert started.success and state.read_text().strip() == started.bag_path
    recorder.kill()
    assert wait_until(lambda: recorder.returncode() is not None, 20.0)
    assert state.read_text().strip() == str(tmp_path / 'bags' / 'second' / 'second_0.mcap')


@pytest.mark.parametrize('sig', ['SIGTERM', 'SIGINT'])
def test_signal_finishes_the_open_bag(node_process, ros_node, tmp_path, sig):
    import signal
    recorder = start_recorder(node_process, tmp_path)
    state_pub = ros_node.create_publisher(FrankaRobotState, names.ROBOT_STATE_TOPIC,
                                          ROBOT_STATE_QOS)
    started = call(ros_node, StartRecording, names.RECORDER_START_SERVICE,
                   StartRecording.Request(run_id='signalled'))
    assert started.success, started.message
    for i in range(100):
        msg = FrankaRobotState()
        msg.time = float(i)
        state_pub.publish(msg)
        time.sleep(0.002)
    time.sleep(0.5)
    recorder.signal(getattr(signal, sig))
    assert wait_until(lambda: recorder.returncode() is not None, 20.0)
    assert recorder.returncode() == 0, recorder.log_text()
    bag = open_bag(tmp_path / 'signalled')
    assert bag.report.complete and len(bag.on(names.ROBOT_STATE_TOPIC)) == 100
    info = yaml.safe_load((tmp_path / 'signalled' / 'metadata.yaml').read_text())
    assert info['rosbag2_bagfile_information']['message_count'] == 100
