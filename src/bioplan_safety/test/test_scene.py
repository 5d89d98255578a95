"""The scene geometry (bioplan_safety.monitor.scene) and its messages (scene_msgs): no ROS graph needed."""

from __future__ import annotations

import numpy as np
import pytest

from bioplan_safety.monitor import scene
from bioplan_safety.biomech import JOINT_NAMES, ArmModel, arm_points
from bioplan_safety.robot.panda import PandaModel
from bioplan_safety.robot.transforms import pose_matrix


@pytest.fixture(scope='module')
def panda():
    return PandaModel.load()


def _wMb():
    wMb = np.eye(4)
    c, s = np.cos(1.2), np.sin(1.2)
    wMb[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    wMb[:3, 3] = (0.1, -0.85, 0.05)
    return wMb


def _rotate_z(quaternion):
    return pose_matrix([0, 0, 0], list(quaternion))[:3, 2]


def test_quaternion_z_to_turns_z_onto_each_direction():
    rng = np.random.default_rng(1)
    d = rng.normal(size=(200, 3))
    d = np.vstack([d / np.linalg.norm(d, axis=1)[:, None], [[0, 0, 1], [0, 0, -1], [1e-13, 0, -1]]])
    d /= np.linalg.norm(d, axis=1)[:, None]
    q = scene.quaternion_z_to(d)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    for qi, di in zip(q, d):
        assert np.allclose(_rotate_z(qi), di, atol=1e-9)


def test_scene_objects_follow_the_arm_and_the_robot(panda):
    arm = ArmModel.default('left')
    path = np.array([[0.0, 0.3, 0.2], [0.1, 0.35, 0.3], [0.2, 0.4, 0.4]])
    geometry = scene.SceneGeometry(panda, arm, _wMb(), path)
    objects = geometry.objects
    assert {o.ns for o in objects} == {'casualty', 'panda', 'grasp_path', 'base'}
    assert len({(o.ns, o.id) for o in objects}) == len(objects)
    theta = np.array([0.7, 0.3, -0.2, 0.9, 0.4])
    q = panda.q_neutral + 0.1
    wrench = np.array([3.0, -4.0, 20.0, 0.1, 0.2, 0.3])
    st = geometry.state(theta, q, wrench)
    index = {(o.ns, o.id): i for i, o in enumerate(objects)}
    pts = arm_points(arm, theta)
    pose = lambda key: st.poses[index[key]]  # noqa: E731
    assert np.allclose(pose(('casualty', 4))[:3], pts['elbow'])
    assert np.allclose(pose(('casualty', 7))[:3], pts['wrist'])
    # a cylinder: centre mid-segment, z axis along it, its length the segment's
    upper = pose(('casualty', 2))
    assert np.allclose(upper[:3], 0.5 * (pts['shoulder'] + pts['elbow']))
    assert np.allclose(_rotate_z(upper[3:]), pts['humerus_axis'])
    assert objects[index[('casualty', 2)]].scale[2] == pytest.approx(arm.upper_length)
    # the force arrow starts at the grasp and points along the force
    ends = st.arrows[index[('casualty', 8)]]
    assert np.allclose(ends[0], pts['grasp'])
    assert np.allclose(ends[1] - ends[0], geometry.force_scale * wrench[:3])
    # the robot's capsules: world = wMb * base, the cylinder as long as the capsule's segment
    _, A, B, R = panda.capsules_in_base(q)
    wMb = _wMb()
    for k in range(len(A)):
        a = wMb[:3, :3] @ A[k] + wMb[:3, 3]
        b = wMb[:3, :3] @ B[k] + wMb[:3, 3]
        assert np.allclose(pose(('panda', 3 * k + 1))[:3], a)
        assert np.allclose(pose(('panda', 3 * k + 2))[:3], b)
        cyl = objects[index[('panda', 3 * k)]]
        assert cyl.scale[0] == pytest.approx(2 * R[k])
        assert cyl.scale[2] == pytest.approx(np.linalg.norm(b - a))
    # the base box's top is the base frame, its bottom the ground
    base = objects[index[('base', 0)]]
    assert pose(('base', 0))[2] + 0.5 * base.scale[2] == pytest.approx(wMb[2, 3])


def test_scene_messages_are_canonical_and_carry_the_state(panda):
    from rclpy.serialization import deserialize_message
    from visualization_msgs.msg import Marker, MarkerArray

    from bioplan_safety.robot import cdr
    from bioplan_safety.monitor.scene_msgs import SceneMessages
    arm = ArmModel.default('right')
    path = np.random.default_rng(2).uniform(size=(30, 3))
    geometry = scene.SceneGeometry(panda, arm, _wMb(), path)
    msgs = SceneMessages(geometry, JOINT_NAMES, panda.joint_names)
    theta = np.array([0.2, 0.1, 0.0, 0.5, -0.3])
    st = geometry.state(theta, panda.q_neutral, np.array([1.0, 2.0, 3.0, 0, 0, 0]))
    stamp = 1_797_000_000_123_456_789
    data = msgs.markers(st, stamp)
    cdr.check_canonical(data, MarkerArray)
    decoded = deserialize_message(data, MarkerArray)
    assert len(decoded.markers) == len(geometry.objects)
    for marker, obj, pose in zip(decoded.markers, geometry.objects, st.poses):
        assert (marker.ns, marker.id, marker.type) == (obj.ns, obj.id, obj.shape)
        assert marker.header.frame_id == 'world' and marker.action == Marker.ADD
        assert marker.header.stamp.sec * 10**9 + marker.header.stamp.nanosec == stamp
        p, o = marker.pose.position, marker.pose.orientation
        assert np.allclose([p.x, p.y, p.z, o.x, o.y, o.z, o.w], pose, atol=0.0)
    line = decoded.markers[geometry.path_index]
    assert np.allclose([(p.x, p.y, p.z) for p in line.points], geometry.grasp_path)
    for data, ty in ((msgs.limb_joints(theta, stamp), 'JointState'),
                     (msgs.robot_joints(panda.q_neutral, np.ones(7), stamp), 'JointState'),
                     (msgs.grasp_wrench(np.arange(6.0), stamp), 'WrenchStamped')):
        from sensor_msgs.msg import JointState
        from geometry_msgs.msg import WrenchStamped
        cdr.check_canonical(data, {'JointState': JointState, 'WrenchStamped': WrenchStamped}[ty])
