"""Message conversions shared by the nodes: time, geometry, trajectories, reaction forces,
messages to plain data.

Frames: vectors and poses keep the frame they came in (``header.frame_id``); ``WORLD_FRAME`` is the
casualty frame (z up, ground at z = 0) and ``BASE_FRAME`` the robot base (panda_link0). Poses are
4x4 ``aMb`` matrices on the numpy side.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Point, Pose, Quaternion, Vector3, Wrench
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from bioplan_safety.robot.transforms import pose_matrix, quaternion_from_matrix

from bioplan_safety.names import WORLD_FRAME


# --- time -------------------------------------------------------------------------------------
def stamp_to_sec(stamp: Time) -> float:
    """builtin_interfaces/Time -> seconds (float)."""
    return stamp.sec + 1e-9 * stamp.nanosec


def stamp_to_ns(stamp: Time) -> int:
    """builtin_interfaces/Time -> integer nanoseconds (exact, for pairing by stamp)."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_stamp(nanoseconds: int) -> Time:
    """Integer nanoseconds -> builtin_interfaces/Time."""
    return Time(sec=int(nanoseconds // 1_000_000_000), nanosec=int(nanoseconds % 1_000_000_000))


def sec_to_duration(seconds: float) -> Duration:
    """Seconds -> builtin_interfaces/Duration (rounded to the nanosecond)."""
    nanoseconds = int(round(seconds * 1e9))
    return Duration(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


def duration_to_sec(duration: Duration) -> float:
    """builtin_interfaces/Duration -> seconds."""
    return duration.sec + 1e-9 * duration.nanosec


# --- geometry -------------------------------------------------------------------------------------
def vector3(values: Sequence[float]) -> Vector3:
    """numpy (3) -> geometry_msgs/Vector3."""
    return Vector3(x=float(values[0]), y=float(values[1]), z=float(values[2]))


def from_vector3(msg: Vector3 | Point) -> np.ndarray:
    """geometry_msgs/Vector3 or Point -> numpy (3)."""
    return np.array([msg.x, msg.y, msg.z])


def wrench_msg(wrench: Sequence[float]) -> Wrench:
    """numpy (6: force then torque) -> geometry_msgs/Wrench."""
    return Wrench(force=vector3(wrench[:3]), torque=vector3(wrench[3:6]))


def from_wrench(msg: Wrench) -> np.ndarray:
    """geometry_msgs/Wrench -> numpy (6: force then torque)."""
    return np.concatenate([from_vector3(msg.force), from_vector3(msg.torque)])


def pose_msg(matrix: np.ndarray) -> Pose:
    """4x4 transform aMb -> geometry_msgs/Pose of b in a."""
    q = quaternion_from_matrix(matrix[:3, :3])
    return Pose(position=Point(x=float(matrix[0, 3]), y=float(matrix[1, 3]), z=float(matrix[2, 3])),
                orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))


def from_pose(msg: Pose) -> np.ndarray:
    """geometry_msgs/Pose -> 4x4 transform."""
    o = msg.orientation
    return pose_matrix((msg.position.x, msg.position.y, msg.position.z), (o.x, o.y, o.z, o.w))


# --- trajectories -----------------------------------------------------------------------------------
def joint_trajectory_msg(joint_names: Sequence[str], times: Sequence[float],
                         positions: np.ndarray, velocities: np.ndarray | None = None,
                         frame_id: str = '') -> JointTrajectory:
    """Arrays (N times, N x n positions/velocities) -> trajectory_msgs/JointTrajectory.

    The header stamp stays zero: joint_trajectory_controller then starts the trajectory on receipt.
    """
    msg = JointTrajectory()
    msg.header.frame_id = frame_id
    msg.joint_names = list(joint_names)
    for i, t in enumerate(times):
        point = JointTrajectoryPoint()
        point.positions = [float(v) for v in positions[i]]
        if velocities is not None:
            point.velocities = [float(v) for v in velocities[i]]
        point.time_from_start = sec_to_duration(float(t))
        msg.points.append(point)
    return msg


def from_joint_trajectory(msg: JointTrajectory) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """trajectory_msgs/JointTrajectory -> (names, times (N), positions (N x n), velocities (N x n)).

    Velocities missing in the message come back as zeros.
    """
    n = len(msg.joint_names)
    times = np.array([duration_to_sec(p.time_from_start) for p in msg.points])
    positions = np.array([list(p.positions) for p in msg.points], dtype=float).reshape(-1, n)
    velocities = np.array([list(p.velocities) if len(p.velocities) == n else [0.0] * n
                           for p in msg.points], dtype=float).reshape(-1, n)
    return list(msg.joint_names), times, positions, velocities


# --- reaction forces ------------------------------------------------------------------------------------
def safety_limits_msg(limits: Any):
    """A core SafetyLimits (bioplan_safety.biomech) -> bioplan_msgs/SafetyLimits."""
    from bioplan_msgs.msg import SafetyLimits as SafetyLimitsMsg
    return SafetyLimitsMsg(shoulder_force_max=float(limits.shoulder_force_max),
                           elbow_force_max=float(limits.elbow_force_max),
                           elbow_torque_max=float(limits.elbow_torque_max),
                           warn_fraction=float(limits.warn_fraction))


def reaction_forces_msg(result: Any, model: str, stamp: Time | None = None,
                        frame_id: str = WORLD_FRAME, axis: Sequence[float] | None = None):
    """A core reaction result (bioplan_safety.biomech) -> bioplan_msgs/ReactionForces.

    Reads the attributes the core's results carry (``shoulder_force``, ``elbow_force``,
    ``elbow_torque``, ``wrench``, ``well_posed``, ``condition``, and where present
    ``ground_supported``, ``residual``, ``axial_band``); ``axis`` is the elbow torque axis.
    """
    from bioplan_msgs.msg import ReactionForces
    msg = ReactionForces()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.model = model
    msg.shoulder_force = vector3(result.shoulder_force)
    msg.elbow_force = vector3(result.elbow_force)
    msg.elbow_torque = float(result.elbow_torque)
    if axis is not None:
        msg.elbow_torque_axis = vector3(axis)
    msg.wrench = wrench_msg(result.wrench)
    msg.well_posed = bool(result.well_posed)
    msg.condition = float(result.condition) if math.isfinite(result.condition) else float('inf')
    msg.ground_supported = bool(getattr(result, 'ground_supported', False))
    msg.residual = float(getattr(result, 'residual', 0.0))
    band = getattr(result, 'axial_band', None)
    if band is not None:
        msg.axial_push_min, msg.axial_push_max = float(band[0]), float(band[1])
    return msg


# --- generic message -> plain data (JSON output of the operator, bag analysis) -----------------------
def message_to_dict(msg: Any) -> Any:
    """A ROS message (recursively) as dicts, lists and numbers, ready for json.dumps.

    rosidl_runtime_py.message_to_ordereddict does the same on a full ROS install; the wheels lack it.
    """
    if hasattr(msg, 'get_fields_and_field_types'):
        return {name: message_to_dict(getattr(msg, name)) for name in msg.get_fields_and_field_types()}
    if hasattr(msg, 'tolist'):  # numpy arrays (fixed-size fields) and array.array (sequences)
        return [message_to_dict(v) for v in msg.tolist()]
    if isinstance(msg, (list, tuple)):
        return [message_to_dict(v) for v in msg]
    if isinstance(msg, bytes):
        return list(msg)
    if isinstance(msg, float) and not math.isfinite(msg):
        return None if math.isnan(msg) else (1e308 if msg > 0 else -1e308)
    return msg
