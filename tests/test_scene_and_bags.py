"""The recorded run as other ROS tools see it: canonical CDR for every message, and the 3D scene.

One main-job run of the whole graph (plan, robot plan, execute recorded). Its bag is read with
rosbags (an independent reader, strict about CDR) and checked against rclpy; the scene topics of
the safety monitor are checked against the mock driver's ground truth: the true arm it simulates
(~/limb_state, subscribed live, it is not recorded) and the robot state it published.
"""

from __future__ import annotations

import numpy as np
import pytest
from e2e_helpers import check_bag_with_rosbags, plan_default, read_bag

from bioplan_safety import names

from bioplan_safety.ros.convert import from_pose, stamp_to_ns
from bioplan_safety.ros.qos import ROBOT_STATE_QOS
SCENE_TOPICS = (names.SCENE_MARKERS_TOPIC, names.SCENE_WRENCH_TOPIC, names.SCENE_LIMB_JOINTS_TOPIC,
                names.SCENE_ROBOT_JOINTS_TOPIC)
RUN_TOPICS = (names.ROBOT_STATE_TOPIC, names.ZERO_JACOBIAN_TOPIC, names.SAFETY_STATUS_TOPIC,
              names.LIMB_PLAN_TOPIC, names.ROBOT_PLAN_TOPIC, names.TRAJECTORY_TOPIC)


def _marker(array, ns: str, marker_id: int):
    found = [m for m in array.markers if m.ns == ns and m.id == marker_id]
    assert len(found) == 1, (ns, marker_id, len(found))
    return found[0]


def _position(marker) -> np.ndarray:
    p = marker.pose.position
    return np.array([p.x, p.y, p.z])


@pytest.mark.realtime
def test_main_job_bag_is_canonical_and_holds_the_scene(graph, operator, ros_node):
    from sensor_msgs.msg import JointState

    from bioplan_safety.biomech import ArmModel, arm_points
    from bioplan_safety.robot.panda import PandaModel

    true_limb = []
    truth_sub = ros_node.create_subscription(
        JointState, '/mock_franka_driver/limb_state',
        lambda m: true_limb.append((stamp_to_ns(m.header.stamp), np.array(m.position))),
        ROBOT_STATE_QOS)
    plan, robot = plan_default(operator, seed=2)
    outcome = operator.execute(plan.plan_id, record=True)
    result = outcome.result
    ros_node.destroy_subscription(truth_sub)
    assert result.success, f'{result.error_code}: {result.message}'

    # 1. Every message of every topic: rosbags decodes it as rclpy does and re-serialises it to
    #    the recorded bytes (canonical CDR: no slack, zero padding).
    counts = check_bag_with_rosbags(result.bag_path)
    for topic in RUN_TOPICS + SCENE_TOPICS:
        assert counts.get(topic), f'{topic} missing from the bag: {counts}'

    topics = {}
    for topic, _, msg in read_bag(result.bag_path):
        topics.setdefault(topic, []).append(msg)
    states = {stamp_to_ns(s.header.stamp): s for s in topics[names.ROBOT_STATE_TOPIC]}
    span_s = (max(states) - min(states)) * 1e-9

    # 2. At >= 20 Hz over the run, world frame, every header stamped with a recorded robot state.
    # (a scene message recorded before the recorder's first robot state may show an earlier one)
    first = min(states)
    in_run = lambda msg: stamp_to_ns(msg.header.stamp) >= first  # noqa: E731
    arrays = [a for a in topics[names.SCENE_MARKERS_TOPIC] if in_run(a.markers[0])]
    for topic in SCENE_TOPICS:
        assert len(topics[topic]) >= 20.0 * span_s, (topic, len(topics[topic]), span_s)
    for array in arrays:
        stamps = {stamp_to_ns(m.header.stamp) for m in array.markers}
        assert len(stamps) == 1 and stamps <= set(states), 'marker stamps: not one robot state'
        assert {m.header.frame_id for m in array.markers} == {names.WORLD_FRAME}
        assert {m.ns for m in array.markers} == {'casualty', 'panda', 'grasp_path', 'base'}
    for topic in SCENE_TOPICS[1:]:
        assert all(stamp_to_ns(m.header.stamp) in states
                   for m in topics[topic] if in_run(m)), topic
        assert {m.header.frame_id for m in topics[topic]} == {names.WORLD_FRAME}, topic
    # the same (ns, id) set in every array: viewers update the objects in place
    ids = {tuple(sorted((m.ns, m.id) for m in a.markers)) for a in arrays}
    assert len(ids) == 1

    # 3. The robot: every capsule end where the recorded joints put it (world = wMb * base).
    panda = PandaModel.load()
    wMb = from_pose(topics[names.ROBOT_PLAN_TOPIC][-1].base_pose.pose)
    worst_robot = 0.0
    for array in arrays[::5]:
        state = states[stamp_to_ns(array.markers[0].header.stamp)]
        q = np.array(state.measured_joint_state.position)
        _, A, B, _ = panda.capsules_in_base(q)
        for k in range(len(A)):
            for marker_id, end in ((3 * k + 1, A[k]), (3 * k + 2, B[k])):
                world = wMb[:3, :3] @ end + wMb[:3, 3]
                drawn = _position(_marker(array, 'panda', marker_id))
                worst_robot = max(worst_robot, np.linalg.norm(drawn - world))
    assert worst_robot < 1e-3, f'robot capsules off by {1e3 * worst_robot:.3f} mm'
    for js in filter(in_run, topics[names.SCENE_ROBOT_JOINTS_TOPIC]):
        q = states[stamp_to_ns(js.header.stamp)].measured_joint_state.position
        assert np.allclose(js.position, q, atol=0.0)

    # 4. The casualty's arm: elbow and wrist where the driver's simulated arm is (its ~/limb_state,
    #    interpolated to the scene's stamps), within 1 mm.
    assert len(true_limb) > 10, 'no ground truth of the arm received'
    truth = sorted(true_limb, key=lambda x: x[0])
    t_true = np.array([t for t, _ in truth], dtype=float)
    th_true = np.vstack([th for _, th in truth])
    arm = ArmModel.default(side=topics[names.LIMB_PLAN_TOPIC][-1].side)
    worst_arm, compared = 0.0, 0
    for array in arrays:
        t = float(stamp_to_ns(array.markers[0].header.stamp))
        if not t_true[0] <= t <= t_true[-1]:
            continue
        theta = np.array([np.interp(t, t_true, th_true[:, j]) for j in range(5)])
        pts = arm_points(arm, theta)
        for marker_id, key in ((4, 'elbow'), (7, 'wrist')):
            error = np.linalg.norm(_position(_marker(array, 'casualty', marker_id)) - pts[key])
            worst_arm = max(worst_arm, error)
        compared += 1
    assert compared >= 0.8 * len(arrays), (compared, len(arrays))
    assert worst_arm < 1e-3, f'casualty arm off the true arm by {1e3 * worst_arm:.3f} mm'
    # the planned grasp path is the plan's
    path = _marker(arrays[-1], 'grasp_path', 0)
    planned = [(p.position.x, p.position.y, p.position.z) for p in plan.trajectory.grasp_poses]
    assert np.allclose([(p.x, p.y, p.z) for p in path.points], planned)
