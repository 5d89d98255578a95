"""The executor's on-demand reads of the graph: latest messages, operator heartbeats, joints.

The supervisor takes the 1 kHz robot state and the safety status each tick from subscriptions
that no executor spins (:class:`LatestMessage`, through :mod:`bioplan_safety.ros.rclpy_private`):
1 kHz callbacks would cost a Python executor most of a core. And :class:`StoredPlan`, what the
node keeps of a plan.
"""
from __future__ import annotations

import math
import struct
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, NamedTuple, Optional

import numpy as np
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message
from std_msgs.msg import Header

from bioplan_msgs.msg import FrankaRobotState, LimbTrajectory, RobotPlan
from bioplan_safety.ros.qos import HEARTBEAT_QOS
from bioplan_safety.ros.rclpy_private import take_all
from bioplan_safety.robot.franka_cdr import measured_joints_fields


from bioplan_executor.robot.timing import TimedTrajectory


__all__ = ['LatestMessage', 'HeartbeatWatch', 'MeasuredJoints', 'measured_joints', 'StoredPlan']


# --- latest message on demand -------------------------------------------------------------------
class LatestMessage:
    """The latest message(s) of a topic, taken when asked from a subscription no executor spins.

    Parameters
    ----------
    node : rclpy Node
        A node that is not added to any executor (its subscription must not be taken by one).
    msg_type, topic, qos :
        As for ``create_subscription``.
    decode : bytes -> what ``latest()`` returns; default the deserialized message
    """

    def __init__(self, node: Node, msg_type, topic: str, qos: QoSProfile,
                 decode: Optional[Callable[[bytes], Any]] = None):
        self._decode = decode or (lambda raw: deserialize_message(raw, msg_type))
        self._sub = node.create_subscription(msg_type, topic, lambda _: None, qos, raw=True)
        self._lock = threading.Lock()
        self._raw: Optional[bytes] = None
        self._msg = None
        self._received_ns: Optional[int] = None

    def poll(self, keep_all: bool = False) -> list:
        """Take every pending sample; return them decoded when ``keep_all`` (else decode the last)."""
        taken = []
        with self._lock:
            for raw, info in take_all(self._sub):
                received = int(info.get('received_timestamp', 0)) or time.time_ns()
                self._raw, self._received_ns, self._msg = raw, received, None
                if keep_all:
                    self._msg = self._decode(raw)
                    taken.append(self._msg)
            return taken

    def latest(self):
        """(message or None, age [s] or inf) of the latest sample taken so far."""
        with self._lock:
            if self._raw is None:
                return None, math.inf
            if self._msg is None:
                self._msg = self._decode(self._raw)
            return self._msg, max(0.0, (time.time_ns() - self._received_ns) * 1e-9)


class HeartbeatWatch:
    """Age of the latest operator heartbeat (std_msgs/Header) carrying one operator's id.

    Several operators may beat on one topic: only headers whose ``frame_id`` is ``operator_id``
    count. Polled like :class:`LatestMessage` (no executor callback), at every supervision tick.
    """

    def __init__(self, node: Node, topic: str, operator_id: str):
        self._id = operator_id
        self._latest = LatestMessage(node, Header, topic, HEARTBEAT_QOS)
        self._node = node
        self._received: Optional[float] = None   # monotonic time of the latest matching beat
        self._lock = threading.Lock()

    def age(self) -> float:
        """Seconds since the latest heartbeat of this operator was received (inf: never)."""
        with self._lock:
            for header in self._latest.poll(keep_all=True):
                if header.frame_id == self._id:
                    self._received = time.monotonic()
            return math.inf if self._received is None else time.monotonic() - self._received

    def destroy(self) -> None:
        self._node.destroy_subscription(self._latest._sub)


class MeasuredJoints(NamedTuple):
    """What the supervisor reads of a FrankaRobotState: measured_joint_state's names, q, dq."""
    names: tuple
    position: np.ndarray
    velocity: np.ndarray


def measured_joints(raw: bytes) -> MeasuredJoints:
    """FrankaRobotState CDR -> MeasuredJoints: read straight from the bytes (~5 us; rclpy's
    deserializer takes ~110 us for the whole message, at every supervision tick), any other
    encapsulation through rclpy."""
    try:
        _, names, position, velocity = measured_joints_fields(raw)
    except (ValueError, struct.error, UnicodeDecodeError):
        js = deserialize_message(raw, FrankaRobotState).measured_joint_state
        names, position, velocity = (tuple(js.name), np.asarray(js.position, dtype=float),
                                     np.asarray(js.velocity, dtype=float))
    return MeasuredJoints(names, position, velocity)


@dataclass
class StoredPlan:
    limb: LimbTrajectory
    robot: RobotPlan
    trajectory: TimedTrajectory
