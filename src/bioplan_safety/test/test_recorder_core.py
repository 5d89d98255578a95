"""Recorder core and bag reader (ROS-free parts): schemas, QoS YAML, run ids, salvage."""

import os

import pytest
import yaml

from bioplan_safety.bags.reader import BagReadError, open_bag, starts_with_header
from bioplan_safety.bags.writer import (BagExistsError, BagWriter, InvalidRunIdError,
                                          MessageDefinitionSource,
                                          parse_qos_profiles_yaml, qos_profile_dict,
                                          qos_profiles_yaml, topic_matches, validate_run_id)


def test_full_definition_text_has_every_dependency_once_and_parses():
    from mcap_ros2._dynamic import generate_dynamic
    text = MessageDefinitionSource().full_text('bioplan_msgs/msg/SafetyStatus')
    deps = [line[5:] for line in text.splitlines() if line.startswith('MSG: ')]
    assert sorted(set(deps)) == sorted(deps)
    assert {'bioplan_msgs/ReactionForces', 'bioplan_msgs/SafetyLimits', 'std_msgs/Header',
            'builtin_interfaces/Time', 'geometry_msgs/Vector3', 'geometry_msgs/Wrench'} <= set(deps)
    assert all(line == '=' * 80 for line in text.splitlines() if line.startswith('='))
    types = generate_dynamic('bioplan_msgs/msg/SafetyStatus', text)
    assert 'bioplan_msgs/msg/SafetyStatus' in types


def test_type_hash_comes_from_the_generated_description():
    h = MessageDefinitionSource().type_hash('bioplan_msgs/msg/FrankaRobotState')
    assert h.startswith('RIHS01_') and len(h) == len('RIHS01_') + 64
    assert MessageDefinitionSource().type_hash('no_such_pkg/msg/X') == ''


def test_dependencies_of_field_lines():
    text = ('# comment std_msgs/Header h\nint32 A=3\nstring<=5 name\nfloat64[7] q\n'
            'Pose[] poses\ngeometry_msgs/Point[<=3] p\nstd_msgs/Header header  # trailing\n')
    assert MessageDefinitionSource.dependencies(text, 'mypkg') == [
        'geometry_msgs/Point', 'mypkg/Pose', 'std_msgs/Header']


def test_qos_yaml_round_trip_in_rosbag2_form():
    profiles = [qos_profile_dict(depth=1, durability='transient_local'),
                qos_profile_dict(history='keep_all', reliability='best_effort', deadline=1_500_000_000)]
    text = qos_profiles_yaml(profiles)
    data = yaml.safe_load(text)
    assert data[0]['durability'] == 'transient_local' and data[0]['depth'] == 1
    assert data[0]['deadline'] == {'sec': 9223372036, 'nsec': 854775807}  # infinite
    assert data[1]['deadline'] == {'sec': 1, 'nsec': 500_000_000}
    assert parse_qos_profiles_yaml(text) == profiles
    legacy = parse_qos_profiles_yaml('- {history: 1, depth: 5, reliability: 2, durability: 1, '
                                     'liveliness: 1}\n')
    assert legacy[0]['reliability'] == 'best_effort' and legacy[0]['durability'] == 'transient_local'


@pytest.mark.parametrize('run_id', ['', '../x', 'a/b', '.', '-x', 'x' * 129, 'a b'])
def test_bad_run_ids_are_rejected(run_id):
    with pytest.raises(InvalidRunIdError):
        validate_run_id(run_id)


def test_topic_patterns():
    patterns = ['/bioplan/*', '/panda/*', '/panda_arm_controller/joint_trajectory']
    assert topic_matches('/bioplan/safety_status', patterns)
    assert topic_matches('/panda/robot_state', patterns)
    assert not topic_matches('/panda/a/b', patterns)
    assert not topic_matches('/rosout', patterns)
    assert topic_matches('/a/b/c', ['/a/**'])


def test_writer_refuses_to_overwrite_and_reader_salvages_every_cut(tmp_path):
    from rclpy.serialization import serialize_message  # test-side serialisation only
    from bioplan_msgs.msg import ZeroJacobian
    writer = BagWriter(tmp_path, 'r1', chunk_size=4096, compression='zstd')
    channel = writer.add_topic('/panda/zero_jacobian', 'bioplan_msgs/msg/ZeroJacobian')
    for i in range(300):
        msg = ZeroJacobian()
        msg.header.stamp.sec = i
        writer.write(channel, 1_000_000_000 + i, serialize_message(msg))
        if i % 50 == 49:
            writer.flush()
    summary = writer.close()
    assert summary.message_count == 300 and summary.topics == {'/panda/zero_jacobian': 300}
    with pytest.raises(BagExistsError):
        BagWriter(tmp_path, 'r1')
    meta = yaml.safe_load((tmp_path / 'r1' / 'metadata.yaml').read_text())
    info = meta['rosbag2_bagfile_information']
    assert info['message_count'] == 300 and info['version'] == 9
    assert info['relative_file_paths'] == ['r1_0.mcap']

    bag = open_bag(tmp_path / 'r1')
    assert bag.report.complete and len(bag.messages) == 300 and bag.profile == 'ros2'
    assert bag.topics['/panda/zero_jacobian'].type == 'bioplan_msgs/msg/ZeroJacobian'
    assert 'serialized_metadata' in bag.metadata['rosbag2']
    data = bag.path.read_bytes()
    previous = -1
    for cut in range(0, len(data), max(1, len(data) // 60)):
        (tmp_path / 'cut.mcap').write_bytes(data[:cut])
        if cut < 8:
            with pytest.raises(BagReadError):
                open_bag(tmp_path / 'cut.mcap')
            continue
        salvaged = open_bag(tmp_path / 'cut.mcap')
        assert not salvaged.report.complete and salvaged.report.stopped_because
        stamps = [m.log_time_ns - 1_000_000_000 for m in salvaged.messages]
        assert stamps == list(range(len(stamps)))  # a prefix, in order
        assert len(stamps) >= previous  # more file, never fewer messages
        previous = len(stamps)
        for message, decoded in salvaged.decoded('/panda/zero_jacobian'):
            assert decoded.header.stamp.sec == message.log_time_ns - 1_000_000_000
    assert previous >= 250  # only the last, unflushed chunk may be lost


def test_not_a_bag(tmp_path):
    (tmp_path / 'x.mcap').write_bytes(b'hello world, no mcap here')
    with pytest.raises(BagReadError):
        open_bag(tmp_path / 'x.mcap')
    with pytest.raises(BagReadError):
        open_bag(tmp_path / 'missing')
    os.mkdir(tmp_path / 'empty_dir')
    with pytest.raises(BagReadError):
        open_bag(tmp_path / 'empty_dir')


def test_starts_with_header():
    assert starts_with_header('uint8 OK=0\n# c\nstd_msgs/Header header\nfloat64 x\n')
    assert not starts_with_header('string name\nstd_msgs/Header header\n')
