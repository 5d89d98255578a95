"""The graph's names and the safety states: the contract between bioplan's nodes (ROS-free).

Topic, service and action names are global, so that a remap or a namespace is the only thing a
deployment changes. Frames: ``WORLD_FRAME`` is the casualty frame (z up, ground at z = 0),
``BASE_FRAME`` the robot base (panda_link0). :class:`SafetyState` holds the values of
``bioplan_msgs/msg/SafetyStatus`` (OK, WARN, STOP, FAULT); a test checks they agree.
This module imports nothing from ROS, so the science modules can use the names too.
"""

from __future__ import annotations

import enum

__all__ = [
    'SafetyState', 'NOT_READY', 'WORLD_FRAME', 'BASE_FRAME', 'ROBOT_STATE_TOPIC', 'ZERO_JACOBIAN_TOPIC',
    'TRAJECTORY_TOPIC', 'SAFETY_STATUS_TOPIC', 'LIMB_PLAN_TOPIC', 'ROBOT_PLAN_TOPIC',
    'OPERATOR_HEARTBEAT_TOPIC', 'SCENE_MARKERS_TOPIC', 'SCENE_WRENCH_TOPIC',
    'SCENE_LIMB_JOINTS_TOPIC', 'SCENE_ROBOT_JOINTS_TOPIC', 'SCENE_TOPICS', 'PLAN_LIMB_SERVICE',
    'GET_PLAN_SERVICE', 'LIST_SCENARIOS_SERVICE', 'PLAN_ROBOT_SERVICE', 'EXECUTE_ACTION',
    'MONITOR_RESET_SERVICE', 'MONITOR_STOP_SERVICE', 'RECOVER_ACTION',
    'MONITOR_START_RECOVERY_SERVICE', 'MONITOR_END_RECOVERY_SERVICE', 'GRIPPER_OPEN_SERVICE',
    'GRASP_STATE_TOPIC', 'RECORDER_START_SERVICE', 'RECORDER_STOP_SERVICE',
]


class SafetyState(enum.IntEnum):
    """The safety monitor's verdict, as in ``SafetyStatus.state`` (ordered by severity)."""

    OK = 0
    WARN = 1
    STOP = 2
    FAULT = 3

    @property
    def halts(self) -> bool:
        """True for STOP and FAULT: the robot must hold (no motion is commanded)."""
        return self >= SafetyState.STOP

    @classmethod
    def name_of(cls, value: int) -> str:
        """The state's name for a raw value (the value itself as text when unknown)."""
        try:
            return cls(int(value)).name
        except ValueError:
            return str(value)


#: The start of ``SafetyStatus.reason`` while the monitor has judged no robot sample (from
#: start-up and after every Reset): an unlatched FAULT, never OK for data not seen.
NOT_READY = 'not ready: no robot sample judged yet'

WORLD_FRAME = 'world'
BASE_FRAME = 'panda_link0'

# Graph names (global, so that a remap or a namespace is the only thing a deployment changes).
ROBOT_STATE_TOPIC = '/panda/robot_state'
ZERO_JACOBIAN_TOPIC = '/panda/zero_jacobian'
TRAJECTORY_TOPIC = '/panda_arm_controller/joint_trajectory'
SAFETY_STATUS_TOPIC = '/bioplan/safety_status'
LIMB_PLAN_TOPIC = '/bioplan/limb_plan'
ROBOT_PLAN_TOPIC = '/bioplan/robot_plan'
OPERATOR_HEARTBEAT_TOPIC = '/bioplan/operator_heartbeat'   # std_msgs/Header, frame_id = operator id
# The run's 3D scene (safety monitor, bioplan_safety.monitor.scene_msgs): the operator GUI's interface.
SCENE_MARKERS_TOPIC = '/bioplan/scene/markers'
SCENE_WRENCH_TOPIC = '/bioplan/scene/grasp_wrench'
SCENE_LIMB_JOINTS_TOPIC = '/bioplan/scene/limb_joints'
SCENE_ROBOT_JOINTS_TOPIC = '/bioplan/scene/robot_joints'
SCENE_TOPICS = '/bioplan/scene/*'  # all of the above (a topic_matches pattern)

PLAN_LIMB_SERVICE = '/planner/plan_limb_trajectory'
GET_PLAN_SERVICE = '/planner/get_plan'
LIST_SCENARIOS_SERVICE = '/planner/list_scenarios'
PLAN_ROBOT_SERVICE = '/executor/plan_robot_motion'
EXECUTE_ACTION = '/executor/execute_plan'
MONITOR_RESET_SERVICE = '/safety_monitor/reset'
MONITOR_STOP_SERVICE = '/safety_monitor/stop'
RECOVER_ACTION = '/executor/recover'
MONITOR_START_RECOVERY_SERVICE = '/safety_monitor/start_recovery'
MONITOR_END_RECOVERY_SERVICE = '/safety_monitor/end_recovery'
GRIPPER_OPEN_SERVICE = '/mock_franka_driver/open_gripper'
GRASP_STATE_TOPIC = '/panda/grasp_state'
RECORDER_START_SERVICE = '/recorder/start'
RECORDER_STOP_SERVICE = '/recorder/stop'
