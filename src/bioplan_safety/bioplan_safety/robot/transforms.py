"""Rigid-transform helpers shared by every bioplan package (ROS-free, numpy only).

Conventions
-----------
- A pose ``aMb`` is the 4x4 homogeneous transform of frame b expressed in frame a:
  ``p_a = aMb @ p_b``. Compose as ``aMc = aMb @ bMc``.
- Quaternions are ``(x, y, z, w)``, the order of geometry_msgs/Quaternion, unit norm, and
  ``quaternion_from_matrix`` returns the representative with ``w >= 0``.
- Angles in radians.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    'matrix_from_quaternion', 'rotation_rows', 'quaternion_from_matrix', 'pose_matrix', 'invert',
    'rotation_angle', 'rpy_matrix', 'rpy_from_matrix',
]


def rotation_rows(qx: float, qy: float, qz: float, qw: float) -> tuple:
    """Rows of the rotation of the quaternion (x, y, z, w) normalised; NaN rows for a zero or
    non-finite one. Plain floats: the monitor converts a measured pose at 1 kHz (and the operator
    station ~50 markers per frame), and this costs a few microseconds where numpy's per-call
    overhead costs ~10."""
    n = qx * qx + qy * qy + qz * qz + qw * qw
    if not (0.0 < n < float('inf')):
        nan = float('nan')
        return ((nan,) * 3,) * 3
    s = 2.0 / n   # normalises the quaternion
    return ((1.0 - s * (qy * qy + qz * qz), s * (qx * qy - qz * qw), s * (qx * qz + qy * qw)),
            (s * (qx * qy + qz * qw), 1.0 - s * (qx * qx + qz * qz), s * (qy * qz - qx * qw)),
            (s * (qx * qz - qy * qw), s * (qy * qz + qx * qw), 1.0 - s * (qx * qx + qy * qy)))


def matrix_from_quaternion(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (3x3) of a quaternion ``(x, y, z, w)``; the quaternion is normalised
    (NaN for a zero or non-finite quaternion)."""
    return np.array(rotation_rows(*np.asarray(q, dtype=float).tolist()))


def quaternion_from_matrix(rotation: np.ndarray) -> np.ndarray:
    """Quaternion ``(x, y, z, w)`` with ``w >= 0`` of a rotation matrix (Shepperd's method)."""
    m = np.asarray(rotation, dtype=float)[:3, :3]
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    # Pick the largest of (w, x, y, z) as pivot so the division is well conditioned.
    candidates = (trace, m[0, 0], m[1, 1], m[2, 2])
    k = int(np.argmax(candidates))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = np.array([(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s,
                      (m[1, 0] - m[0, 1]) / s, 0.25 * s])
    elif k == 1:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([0.25 * s, (m[0, 1] + m[1, 0]) / s,
                      (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s])
    elif k == 2:
        s = 2.0 * np.sqrt(1.0 - m[0, 0] + m[1, 1] - m[2, 2])
        q = np.array([(m[0, 1] + m[1, 0]) / s, 0.25 * s,
                      (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 - m[0, 0] - m[1, 1] + m[2, 2])
        q = np.array([(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s,
                      0.25 * s, (m[1, 0] - m[0, 1]) / s])
    q /= np.linalg.norm(q)
    return q if q[3] >= 0.0 else -q


def pose_matrix(position: np.ndarray, quaternion: np.ndarray) -> np.ndarray:
    """4x4 transform from a position (3) and a quaternion ``(x, y, z, w)`` (normalised)."""
    x, y, z = np.asarray(position, dtype=float).tolist()
    r0, r1, r2 = rotation_rows(*np.asarray(quaternion, dtype=float).tolist())
    return np.array((r0 + (x,), r1 + (y,), r2 + (z,), (0.0, 0.0, 0.0, 1.0)))


def invert(pose: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (``bMa`` from ``aMb``) without a general matrix inverse."""
    inverse = np.eye(4)
    rotation_t = pose[:3, :3].T
    inverse[:3, :3] = rotation_t
    inverse[:3, 3] = -rotation_t @ pose[:3, 3]
    return inverse


def rotation_angle(rotation: np.ndarray) -> float:
    """Angle (rad, in [0, pi]) of a rotation matrix, robust near 0 and pi."""
    m = np.asarray(rotation)[:3, :3]
    # atan2 of (|axis * sin|, cos) stays accurate where arccos of the trace loses digits.
    sin_part = 0.5 * np.linalg.norm([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
    cos_part = 0.5 * (np.trace(m) - 1.0)
    return float(np.arctan2(sin_part, cos_part))


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (the URDF/ROS fixed-axis convention)."""
    cr, sr, cp, sp, cy, sy = (np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch),
                              np.cos(yaw), np.sin(yaw))
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def rpy_from_matrix(rotation: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rpy_matrix` (pitch in [-pi/2, pi/2])."""
    m = np.asarray(rotation)[:3, :3]
    pitch = np.arctan2(-m[2, 0], np.hypot(m[0, 0], m[1, 0]))
    roll = np.arctan2(m[2, 1], m[2, 2])
    yaw = np.arctan2(m[1, 0], m[0, 0])
    return np.array([roll, pitch, yaw])
