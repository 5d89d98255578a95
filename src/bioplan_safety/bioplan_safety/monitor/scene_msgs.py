"""The scene of :mod:`bioplan_safety.monitor.scene` as ROS messages, in canonical CDR (no rclpy here).

Topics (the interface the operator GUI and the Foxglove layout read; names in bioplan_safety.names):

- ``/bioplan/scene/markers`` visualization_msgs/MarkerArray, frame ``world``, one Marker per
  :class:`~bioplan_safety.monitor.scene.SceneObject` (namespaces casualty, panda, grasp_path, base; ids
  stable within each), action ADD, lifetime 0, every header stamped with the robot-state sample
  the scene was computed from;
- ``/bioplan/scene/grasp_wrench`` geometry_msgs/WrenchStamped, frame ``world``: the measured
  wrench of the robot ON the forearm, force and torque about the grasp point (not about the
  world origin), world axes;
- ``/bioplan/scene/limb_joints`` and ``/bioplan/scene/robot_joints`` sensor_msgs/JointState: the
  limb configuration the monitor reconstructed (5 joints) and the Panda's measured joints
  (position, effort = tau_J).

The MarkerArray is a :class:`~bioplan_safety.robot.cdr.CdrTemplate` built once per plan: each update
writes the poses, arrow points and stamps into the serialized buffer with two numpy fancy-index
assignments (~30 us for ~50 markers instead of ~3 ms through the message classes).
"""

from __future__ import annotations

import struct
from typing import Sequence

import numpy as np
from geometry_msgs.msg import Point, WrenchStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from bioplan_safety.robot import cdr
from bioplan_safety.monitor.scene import SceneGeometry, SceneState

__all__ = ['SceneMessages']

_NS = 1_000_000_000


def _stamp_bytes(stamp_ns: int) -> np.ndarray:
    return np.frombuffer(struct.pack('<iI', stamp_ns // _NS, stamp_ns % _NS), dtype=np.uint8)


class SceneMessages:
    """Serialized scene messages of one :class:`SceneGeometry` (module docstring).

    Parameters
    ----------
    geometry : the plan's scene
    limb_joint_names, robot_joint_names : JointState names (5 and 7)
    frame_id : frame of every message ("world")
    """

    def __init__(self, geometry: SceneGeometry, limb_joint_names: Sequence[str],
                 robot_joint_names: Sequence[str], frame_id: str = 'world') -> None:
        self.geometry = geometry
        markers = []
        fields = {}
        objects = geometry.objects
        for i, o in enumerate(objects):
            m = Marker()
            m.header.frame_id = frame_id
            m.ns, m.id, m.type, m.action = o.ns, int(o.id), int(o.shape), Marker.ADD
            m.scale.x, m.scale.y, m.scale.z = (float(v) for v in o.scale)
            m.color = ColorRGBA(r=float(o.color[0]), g=float(o.color[1]), b=float(o.color[2]),
                                a=float(o.color[3]))
            if i == geometry.path_index:
                m.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))
                            for p in geometry.grasp_path]
            if i in (geometry.force_index,):
                m.points = [Point(), Point()]
                fields[f'arrow{i}'] = (self._arrow_setter(i), 6)
            markers.append(m)
            fields[f'stamp{i}'] = (self._stamp_setter(i), 'stamp')
            fields[f'pose{i}'] = (self._pose_setter(i), 7)
        self._array = MarkerArray(markers=markers)
        self.template = cdr.CdrTemplate(self._array, fields)
        # the static poses (torso, head, path, base) go into the template once
        base = geometry.state(np.zeros(5), geometry.panda.q_neutral)
        n = len(objects)
        offs = self.template.offsets
        self._pose_index = (np.array([offs[f'pose{i}'] for i in range(n)])[:, None]
                            + np.arange(56)[None, :])
        self._stamp_index = (np.array([offs[f'stamp{i}'] for i in range(n)])[:, None]
                             + np.arange(8)[None, :])
        self._arrow_offsets = {i: offs[f'arrow{i}'] for i in base.arrows}
        self._write_poses(base)
        self.template.check()
        self.limb = JointState(name=list(limb_joint_names))
        self.limb.header.frame_id = frame_id
        self.robot = JointState(name=list(robot_joint_names))
        self.robot.header.frame_id = frame_id
        self.wrench = WrenchStamped()
        self.wrench.header.frame_id = frame_id

    # setters used once, to locate the fields in the template
    def _stamp_setter(self, i):
        def setter(msg, v):
            msg.markers[i].header.stamp.sec, msg.markers[i].header.stamp.nanosec = v
        return setter

    def _pose_setter(self, i):
        def setter(msg, v):
            p = msg.markers[i].pose
            p.position.x, p.position.y, p.position.z = (float(x) for x in v[:3])
            o = p.orientation
            o.x, o.y, o.z, o.w = (float(x) for x in v[3:])
        return setter

    def _arrow_setter(self, i):
        def setter(msg, v):
            msg.markers[i].points = [Point(x=float(v[0]), y=float(v[1]), z=float(v[2])),
                                     Point(x=float(v[3]), y=float(v[4]), z=float(v[5]))]
        return setter

    def _write_poses(self, state: SceneState) -> None:
        buf = self.template.buffer
        raw = np.ascontiguousarray(state.poses, dtype='<f8').view(np.uint8)
        buf[self._pose_index] = raw.reshape(len(state.poses), 56)
        for i, ends in state.arrows.items():
            self.template.set_floats_at(self._arrow_offsets[i], ends.ravel())

    def markers(self, state: SceneState, stamp_ns: int) -> bytes:
        """The MarkerArray of ``state``, every marker stamped ``stamp_ns`` (canonical CDR)."""
        self._write_poses(state)
        self.template.buffer[self._stamp_index] = _stamp_bytes(int(stamp_ns))
        return self.template.bytes()

    def limb_joints(self, theta: Sequence[float], stamp_ns: int) -> bytes:
        m = self.limb
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(stamp_ns), _NS)
        m.position = [float(v) for v in theta]
        return cdr.serialize(m)

    def robot_joints(self, q: Sequence[float], tau_J: Sequence[float], stamp_ns: int) -> bytes:
        m = self.robot
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(stamp_ns), _NS)
        m.position = [float(v) for v in q]
        m.effort = [float(v) for v in tau_J]
        return cdr.serialize(m)

    def grasp_wrench(self, wrench: Sequence[float], stamp_ns: int) -> bytes:
        m = self.wrench
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(stamp_ns), _NS)
        w = [float(v) for v in wrench]
        m.wrench.force.x, m.wrench.force.y, m.wrench.force.z = w[:3]
        m.wrench.torque.x, m.wrench.torque.y, m.wrench.torque.z = w[3:]
        return cdr.serialize(m)
