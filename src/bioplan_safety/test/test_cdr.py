"""Canonical CDR (bioplan_safety.robot.cdr) against rclpy and rosbags, and the start-up check."""

from __future__ import annotations

import numpy as np
import pytest

from bioplan_safety.robot import cdr


def _messages():
    from geometry_msgs.msg import Point
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
    from visualization_msgs.msg import Marker, MarkerArray

    from bioplan_msgs.msg import FrankaRobotState, SafetyStatus, ZeroJacobian
    js = JointState(name=['a', 'bb', 'ccc'], position=[1.0, 2.0, 3.0], effort=[np.nan, 0.5, -1.0])
    js.header.frame_id = 'w'
    marker = Marker(ns='casualty', id=7, type=Marker.LINE_STRIP, text='é',
                    points=[Point(x=1.0), Point(y=-2.0)])
    marker.mesh_file.data = b'\x01\x02\x03'
    status = SafetyStatus(state=2, latched=True, reason='measured |r1| 151 N > 150 N',
                          limb_joints=[0.1, 0.2, 0.3, 0.4, 0.5])
    state = FrankaRobotState(robot_mode=5)
    state.measured_joint_state.name = ['panda_joint1']
    state.measured_joint_state.position = [0.5]
    jac = ZeroJacobian(end_effector_frame='tcp', zero_jacobian=np.arange(42.0), q=np.ones(7))
    traj = JointTrajectory(joint_names=['j1'], points=[JointTrajectoryPoint(positions=[1.0])])
    return [js, MarkerArray(markers=[marker, Marker(ns='x')]), status, state, jac, traj]


def _typestore(store):
    """rosbags' Jazzy store with bioplan's messages (their installed .msg text)."""
    from rosbags.typesys import get_types_from_msg

    from bioplan_safety.bags.writer import MessageDefinitionSource
    source = MessageDefinitionSource()
    types = {}
    for name in ('FrankaRobotState', 'SafetyStatus', 'ZeroJacobian', 'ReactionForces',
                 'SafetyLimits'):
        full = f'bioplan_msgs/msg/{name}'
        types.update(get_types_from_msg(source.msg_text(full), full))
    store.register(types)
    return store


@pytest.mark.parametrize('index', range(6))
def test_serialize_equals_rclpy_and_rosbags_bytes(index):
    from rclpy.serialization import deserialize_message, serialize_message
    from rosbags.typesys import Stores, get_typestore
    msg = _messages()[index]
    data = cdr.serialize(msg)
    cdr.check_canonical(data, type(msg))
    back = deserialize_message(data, type(msg))
    assert cdr.serialize(back) == data
    # rclpy's own buffer decodes to the same message but is not canonical in these wheels
    assert cdr.serialize(deserialize_message(serialize_message(msg), type(msg))) == data
    store = _typestore(get_typestore(Stores.ROS2_JAZZY))
    name = f'{type(msg).__module__.split(".")[0]}/msg/{type(msg).__name__}'
    assert bytes(store.serialize_cdr(store.deserialize_cdr(data, name), name)) == data


def test_check_fails_on_slack_and_dirty_padding():
    from sensor_msgs.msg import JointState
    msg = JointState(name=['ab'], position=[1.0])
    data = cdr.serialize(msg)
    cdr.check_canonical(data, JointState)
    with pytest.raises(cdr.CdrError, match='past the end'):
        cdr.check_canonical(data + b'\x00', JointState)
    with pytest.raises(cdr.CdrError, match='past the end'):
        cdr.check_canonical(data + b'xyz', JointState)
    # header: stamp (8) at 4, frame_id length at 12, '' + NUL at 16, names count at 20 (padding
    # 17..19), 'ab' + NUL at 28..30, padding 31, positions count at 32, 1.0 at 36 (8-aligned
    # after the 4-byte encapsulation header)
    assert data[17:20] == b'\x00\x00\x00' and data[31] == 0
    for at, reported in ((17, 17), (19, 17), (31, 31)):
        dirty = bytearray(data)
        dirty[at] = 0x41
        with pytest.raises(cdr.CdrError, match=f'dirty padding at byte {reported} '):
            cdr.check_canonical(bytes(dirty), JointState)
    with pytest.raises(cdr.CdrError, match='needs'):
        cdr.check_canonical(data[:-1], JointState)
    with pytest.raises(cdr.CdrError, match='header'):
        cdr.check_canonical(b'\x00\x00' + data[2:], JointState)


def test_template_check_rejects_what_rclpy_returns():
    """The start-up check of a CdrTemplate is the same walk: rclpy's own buffer fails it."""
    from rclpy.serialization import serialize_message
    from bioplan_msgs.msg import FrankaRobotState
    msg = FrankaRobotState()
    msg.header.frame_id = 'panda_link0'
    msg.measured_joint_state.name = [f'panda_joint{i}' for i in range(1, 8)]
    with pytest.raises(cdr.CdrError):
        cdr.check_canonical(serialize_message(msg), FrankaRobotState)
    t = cdr.CdrTemplate(msg, {'stamp': (lambda m, v: setattr(m.header.stamp, 'sec', v[0]) or
                                        setattr(m.header.stamp, 'nanosec', v[1]), 'stamp')})
    t.check()
    t.set_stamp('stamp', 5_000_000_007)
    t.check()
    t.buffer = np.concatenate([t.buffer, np.zeros(3, np.uint8)])  # slack
    with pytest.raises(cdr.CdrError, match='past the end'):
        t.check()


def test_canonicalizer_trims_the_transport_padding_and_zeroes_stray_bytes():
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    c = cdr.Canonicalizer(JointState)
    shapes = [JointState(name=['a' * k], position=[float(k)] * (k % 3)) for k in range(1, 9)]
    for msg in shapes * 2:  # the second round hits the layout cache
        canonical = cdr.serialize(msg)
        assert c.canonical(canonical) is canonical           # nothing to do, no copy
        padded = canonical + b'\x00' * (-len(canonical) % 4)  # what the DDS transport delivers
        assert c.canonical(padded) == canonical
        assert c.canonical(serialize_message(msg)) == canonical   # rclpy's slack, dirty padding
    assert c.invalid == 0 and c.changed > 0
    # same length, another shape: the cached layout must not be taken for it
    a, b = JointState(name=['abc', 'defg']), JointState(name=['abcdefg', ''])
    assert len(cdr.serialize(a)) == len(cdr.serialize(b))
    assert c.canonical(cdr.serialize(a) + b'\x00') == cdr.serialize(a)
    assert c.canonical(cdr.serialize(b) + b'\x00') == cdr.serialize(b)
    garbage = cdr.ENCAPSULATION + b'\xff' * 20
    assert c.canonical(garbage) == garbage and c.invalid == 1   # kept as received
