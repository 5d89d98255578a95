"""The Franka CDR codec: FrankaRobotState and ZeroJacobian bytes, decoded and encoded fast.

The 1 kHz paths never build message objects: the mock driver patches numbers into a checked
template (:class:`~bioplan_safety.robot.cdr.CdrTemplate`), and the monitor, the executor and the
bag tools read the fields they need straight from the bytes. Both halves live here so that a
change of FrankaRobotState.msg is one edit, proven by one round-trip test. Frames: poses and the
Jacobian are in ``panda_link0`` (base, ``bMe``), as libfranka's ``O_T_EE`` and zero Jacobian.
This module imports no ROS package at import time (the templates load the message classes).
"""

from __future__ import annotations

import struct
from typing import Sequence

import numpy as np

from bioplan_safety.robot.cdr import CdrTemplate

__all__ = ['robot_state_fields', 'measured_joints_fields', 'zero_jacobian_fields',
           'header_stamp_ns', 'with_header_stamp', 'state_template', 'jacobian_template',
           'fill_state_template', 'fill_jacobian_template']


# --------------------------------------------------------------------------------------------
# Decoding: fast field access in plain little-endian CDR bytes
# --------------------------------------------------------------------------------------------
_NS = 1_000_000_000
_STAMP = struct.Struct('<iI')
_U32 = struct.Struct('<I')
_F8 = np.dtype('<f8')


# Plain CDR (XCDR1): alignment counts from after the 4-byte encapsulation header (so 4-byte
# alignment is absolute, 8-byte alignment puts an offset at 4 mod 8); strings and sequences are a
# uint32 length then the items; an empty sequence adds no alignment. Written as flat functions
# because at 1 kHz every Python call counts.
def _string_end(data: bytes, pos: int) -> int:
    pos = (pos + 3) & ~3
    length = _U32.unpack_from(data, pos)[0]
    end = pos + 4 + length
    if end > len(data):
        raise ValueError('CDR string exceeds the message')
    return end


def _doubles(data: bytes, pos: int, count: int = -1) -> tuple[np.ndarray, int]:
    """A float64 sequence (count -1: read its length) or a fixed array of ``count``."""
    if count < 0:
        pos = (pos + 3) & ~3
        count = _U32.unpack_from(data, pos)[0]
        pos += 4
        if count == 0:
            return np.zeros(0), pos
    pos = ((pos + 3) & ~7) + 4 if (pos - 4) & 7 else pos
    end = pos + 8 * count
    if end > len(data):
        raise ValueError('CDR array exceeds the message')
    return np.frombuffer(data, dtype=_F8, count=count, offset=pos), end


def _joint_state(data: bytes, pos: int) -> tuple[np.ndarray, np.ndarray, int]:
    """sensor_msgs/JointState at ``pos`` -> (position, effort, end)."""
    pos = _string_end(data, ((pos + 3) & ~3) + 8)          # header: stamp, frame_id
    pos = (pos + 3) & ~3
    names = _U32.unpack_from(data, pos)[0]
    if names > len(data):
        raise ValueError('CDR sequence length exceeds the message')
    pos += 4
    for _ in range(names):
        pos = _string_end(data, pos)
    position, pos = _doubles(data, pos)
    _, pos = _doubles(data, pos)
    effort, pos = _doubles(data, pos)
    return position, effort, pos


def _check_cdr(data: bytes) -> None:
    if len(data) < 12 or data[0] != 0 or data[1] != 1:
        raise ValueError('not plain little-endian CDR')


def robot_state_fields(data: bytes) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """bioplan_msgs/FrankaRobotState CDR -> (stamp [ns], q, tau_J, o_t_ee pose (x y z qx qy qz qw)).

    Reads the fields in the order of FrankaRobotState.msg and skips the rest.

    Raises
    ------
    ValueError, struct.error
        Not plain little-endian CDR, or truncated.
    """
    _check_cdr(data)
    sec, nsec = _STAMP.unpack_from(data, 4)
    pos = _string_end(data, 12)
    q, tau, pos = _joint_state(data, pos)                 # measured_joint_state
    _, _, pos = _joint_state(data, pos)                   # desired_joint_state
    _, _, pos = _joint_state(data, pos)                   # tau_ext_hat_filtered
    pos = _string_end(data, ((pos + 3) & ~3) + 8)          # o_f_ext_hat_k header
    _, pos = _doubles(data, pos, 6)
    pos = _string_end(data, ((pos + 3) & ~3) + 8)          # o_t_ee header
    pose, _ = _doubles(data, pos, 7)
    return sec * _NS + nsec, q, tau, pose


def measured_joints_fields(data: bytes) -> tuple[int, tuple, np.ndarray, np.ndarray]:
    """bioplan_msgs/FrankaRobotState CDR -> (stamp [ns], joint names, position, velocity) of
    measured_joint_state, for a supervisor that needs only those (reads nothing after them).

    Raises
    ------
    ValueError, struct.error, UnicodeDecodeError
        Not plain little-endian CDR, or truncated.
    """
    _check_cdr(data)
    sec, nsec = _STAMP.unpack_from(data, 4)
    pos = _string_end(data, 12)                            # header.frame_id
    pos = _string_end(data, ((pos + 3) & ~3) + 8)          # measured_joint_state header
    pos = (pos + 3) & ~3
    count = _U32.unpack_from(data, pos)[0]
    if count > len(data):
        raise ValueError('CDR sequence length exceeds the message')
    pos += 4
    names = []
    for _ in range(count):
        start = (pos + 3) & ~3
        pos = _string_end(data, pos)
        names.append(data[start + 4:pos - 1].decode())     # length includes the NUL
    position, pos = _doubles(data, pos)
    velocity, _ = _doubles(data, pos)
    return sec * _NS + nsec, tuple(names), position, velocity


def zero_jacobian_fields(data: bytes) -> tuple[int, np.ndarray, np.ndarray]:
    """bioplan_msgs/ZeroJacobian CDR -> (stamp [ns], q (7), the 42 column-major values)."""
    _check_cdr(data)
    sec, nsec = _STAMP.unpack_from(data, 4)
    pos = _string_end(data, _string_end(data, 12))        # frame_id, end_effector_frame
    q, pos = _doubles(data, pos, 7)
    values, _ = _doubles(data, pos, 42)
    return sec * _NS + nsec, q, values


def header_stamp_ns(data: bytes) -> int:
    """Stamp of a message whose first field is a std_msgs/Header (plain CDR) [ns]."""
    _check_cdr(data)
    sec, nsec = _STAMP.unpack_from(data, 4)
    return sec * _NS + nsec


def with_header_stamp(data: bytes, stamp_ns: int) -> bytes:
    """A copy of a plain-CDR message whose first field is a std_msgs/Header, restamped."""
    _check_cdr(data)
    out = bytearray(data)
    sec, nsec = divmod(int(stamp_ns), _NS)
    _STAMP.pack_into(out, 4, sec, nsec)
    return bytes(out)


# --------------------------------------------------------------------------------------------
# Encoding: checked templates, patched per sample (the mock driver's 1 kHz path)
# --------------------------------------------------------------------------------------------
def state_template(m, joint_names: Sequence[str], base_frame: str) -> tuple:
    """(CdrTemplate of FrankaRobotState, offset of robot_mode), names and frames filled in.

    ``m`` is a blank ``bioplan_msgs/FrankaRobotState`` (the caller's message class: this module
    imports no message package). Canonical CDR (bioplan_safety.robot.cdr), checked once here;
    the per-cycle patches write only numbers at fixed offsets, so every sample stays canonical.
    """
    m.header.frame_id = base_frame
    names = list(joint_names)
    for js in (m.measured_joint_state, m.desired_joint_state, m.tau_ext_hat_filtered):
        js.name = names
    for stamped in (m.o_f_ext_hat_k, m.o_t_ee, m.o_t_ee_d):
        stamped.header.frame_id = base_frame

    def stamp(get):
        def setter(msg, v):
            get(msg).sec, get(msg).nanosec = v
        return setter

    def floats(obj, attr):
        def setter(msg, v):
            setattr(obj(msg), attr, [float(x) for x in v])
        return setter

    def pose(get):
        def setter(msg, v):
            p = get(msg)
            p.position.x, p.position.y, p.position.z = (float(x) for x in v[:3])
            p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = (float(x) for x in v[3:])
        return setter

    def wrench(msg, v):
        w = msg.o_f_ext_hat_k.wrench
        w.force.x, w.force.y, w.force.z = (float(x) for x in v[:3])
        w.torque.x, w.torque.y, w.torque.z = (float(x) for x in v[3:])

    def scalars(msg, v):
        msg.time, msg.control_command_success_rate = float(v[0]), float(v[1])

    def mode(msg, v):
        msg.robot_mode = int(v)

    fields = {
        'stamp': (stamp(lambda x: x.header.stamp), 'stamp'),
        'stamp_mjs': (stamp(lambda x: x.measured_joint_state.header.stamp), 'stamp'),
        'stamp_djs': (stamp(lambda x: x.desired_joint_state.header.stamp), 'stamp'),
        'stamp_ext': (stamp(lambda x: x.tau_ext_hat_filtered.header.stamp), 'stamp'),
        'stamp_wrench': (stamp(lambda x: x.o_f_ext_hat_k.header.stamp), 'stamp'),
        'stamp_ee': (stamp(lambda x: x.o_t_ee.header.stamp), 'stamp'),
        'stamp_ee_d': (stamp(lambda x: x.o_t_ee_d.header.stamp), 'stamp'),
        'q': (floats(lambda x: x.measured_joint_state, 'position'), 7),
        'dq': (floats(lambda x: x.measured_joint_state, 'velocity'), 7),
        'tau_J': (floats(lambda x: x.measured_joint_state, 'effort'), 7),
        'q_d': (floats(lambda x: x.desired_joint_state, 'position'), 7),
        'dq_d': (floats(lambda x: x.desired_joint_state, 'velocity'), 7),
        'tau_J_d': (floats(lambda x: x.desired_joint_state, 'effort'), 7),
        'tau_ext': (floats(lambda x: x.tau_ext_hat_filtered, 'effort'), 7),
        'o_f_ext': (wrench, 6),
        'o_t_ee': (pose(lambda x: x.o_t_ee.pose), 7),
        'o_t_ee_d': (pose(lambda x: x.o_t_ee_d.pose), 7),
        'time': (scalars, 2),
        'robot_mode': (mode, 'uint8'),
    }
    t = CdrTemplate(m, fields)
    return t, t.offsets['robot_mode']


def jacobian_template(m, base_frame: str, ee_frame: str) -> CdrTemplate:
    """CdrTemplate of a blank ``bioplan_msgs/ZeroJacobian`` ``m`` (base and end-effector frames)."""
    m.header.frame_id = base_frame
    m.end_effector_frame = ee_frame

    def stamp(msg, v):
        msg.header.stamp.sec, msg.header.stamp.nanosec = v

    def q(msg, v):
        msg.q = np.asarray(v, dtype=float)

    def jac(msg, v):
        msg.zero_jacobian = np.asarray(v, dtype=float)
    return CdrTemplate(m, {'stamp': (stamp, 'stamp'), 'q': (q, 7), 'J': (jac, 42)})


def fill_state_template(t: CdrTemplate, mode_offset: int, s, stamp_ns: int,
                        success_rate: float = 1.0) -> bytes:
    """Serialized FrankaRobotState of a sample (see :class:`CdrTemplate`)."""
    for name in ('stamp', 'stamp_mjs', 'stamp_djs', 'stamp_ext', 'stamp_wrench', 'stamp_ee',
                 'stamp_ee_d'):
        t.set_stamp(name, stamp_ns)
    t.set_floats('q', s.q)
    t.set_floats('dq', s.dq)
    t.set_floats('tau_J', s.tau_J)
    t.set_floats('q_d', s.q_d)
    t.set_floats('dq_d', s.dq_d)
    t.set_floats('tau_J_d', s.tau_J_d)
    t.set_floats('tau_ext', s.tau_ext)
    t.set_floats('o_f_ext', s.o_f_ext)
    t.set_floats('o_t_ee', s.ee_pose)
    t.set_floats('o_t_ee_d', s.ee_pose_d)
    t.set_floats('time', np.array([s.time_s, success_rate]))
    t.set_byte(mode_offset, s.robot_mode)
    return t.bytes()


def fill_jacobian_template(t: CdrTemplate, s, stamp_ns: int) -> bytes:
    """Serialized ZeroJacobian of a sample (column-major, libfranka's layout)."""
    t.set_stamp('stamp', stamp_ns)
    t.set_floats('q', s.q)
    t.set_floats('J', s.J.ravel(order='F'))
    return t.bytes()
