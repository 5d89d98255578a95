"""The paper's objective: the length of the path the grasp pose travels (ROS-free).

Frames: ``wMg`` is the pose of the grasp frame g (on the forearm near the wrist) in the
casualty/world frame w (ground z = 0, z up), as a 4x4 homogeneous matrix.  Arrays of poses are
``(..., 4, 4)``.

For a sequence of grasp poses ``wMg_0 .. wMg_T`` the paper (Sec. III-A) minimises

    J = sum_i  c_p * |p_i - p_{i-1}|  +  c_o * angle(R_{i-1}^T R_i)

where ``angle`` is the rotation angle (in [0, pi]) of the relative rotation.  Both terms are
metrics (the Euclidean one on positions, the geodesic one on SO(3)), so for any path between two
poses ``J >= c_p*|p_b - p_a| + c_o*angle(R_a^T R_b)``: that chord is the admissible lower bound
used as BIT*'s heuristic and as the benchmark's reference.

The joint-space path between two waypoints is the straight line in the arm's joint angles (what
OMPL interpolates and what the executor tracks), so its grasp-space length is measured by
sampling that line densely (:func:`dense_path`); :func:`segment_costs` is the chord sum used on
already dense samples.

:func:`smooth_segment_costs` is a differentiable version for SLSQP: ``|x|`` is replaced by
``sqrt(|x|^2 + eps^2) - eps``, which is smooth at 0 (where the exact term has a kink: two
consecutive waypoints with the same pose) and under-estimates the exact term by at most eps.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

__all__ = [
    'rotation_angle',
    'pose_distance',
    'segment_costs',
    'path_cost',
    'PathCost',
    'smooth_segment_costs',
    'dense_path',
    'lower_bound',
]

FkBatch = Callable[[np.ndarray], np.ndarray]
"""Grasp forward kinematics over a batch: ``(N, n_joints) -> (N, 4, 4)`` wMg."""


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Rotation angle of rotation matrices, robust over the whole range [0, pi].

    ``atan2(sin, cos)`` with ``sin`` from the skew part and ``cos`` from the trace: unlike
    ``arccos((tr - 1) / 2)`` it keeps full precision near 0 (consecutive waypoints).

    Parameters
    ----------
    R : ndarray, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (...)
        Angle in radians.
    """
    R = np.asarray(R, dtype=float)
    vx = R[..., 2, 1] - R[..., 1, 2]
    vy = R[..., 0, 2] - R[..., 2, 0]
    vz = R[..., 1, 0] - R[..., 0, 1]
    s = 0.5 * np.sqrt(vx * vx + vy * vy + vz * vz)
    c = 0.5 * (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0)
    return np.arctan2(s, c)


def _relative(Ta: np.ndarray, Tb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position difference and relative rotation ``R_a^T R_b`` of two pose arrays."""
    dp = Tb[..., :3, 3] - Ta[..., :3, 3]
    Rr = np.einsum('...ji,...jk->...ik', Ta[..., :3, :3], Tb[..., :3, :3])
    return dp, Rr


def pose_distance(Ta: np.ndarray, Tb: np.ndarray, c_p: float = 1.0,
                  c_o: float = 1.0) -> np.ndarray:
    """Weighted pose distance ``c_p*|p_b - p_a| + c_o*angle(R_a^T R_b)``.

    Parameters
    ----------
    Ta, Tb : ndarray, shape (..., 4, 4)
        Poses (broadcast against each other).
    c_p : float
        Weight of the position term [1/m].
    c_o : float
        Weight of the orientation term [1/rad].

    Returns
    -------
    ndarray, shape (...)
    """
    dp, Rr = _relative(np.asarray(Ta, float), np.asarray(Tb, float))
    return c_p * np.linalg.norm(dp, axis=-1) + c_o * rotation_angle(Rr)


class PathCost(tuple):
    """``(total, position_length, orientation_length)`` of a grasp path."""

    __slots__ = ()

    def __new__(cls, total: float, position: float, orientation: float) -> 'PathCost':
        return super().__new__(cls, (float(total), float(position), float(orientation)))

    @property
    def total(self) -> float:
        return self[0]

    @property
    def position(self) -> float:
        """Position length [m]."""
        return self[1]

    @property
    def orientation(self) -> float:
        """Orientation length [rad]."""
        return self[2]


def segment_costs(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-segment position and orientation lengths of a pose sequence.

    Parameters
    ----------
    poses : ndarray, shape (T+1, 4, 4)

    Returns
    -------
    (ndarray, ndarray)
        Position lengths [m] and rotation angles [rad], each of shape (T,).
    """
    poses = np.asarray(poses, float)
    dp, Rr = _relative(poses[:-1], poses[1:])
    return np.linalg.norm(dp, axis=-1), rotation_angle(Rr)


def path_cost(poses: np.ndarray, c_p: float = 1.0, c_o: float = 1.0) -> PathCost:
    """The paper's objective J of a grasp pose sequence (chord sum, exact for the samples).

    Parameters
    ----------
    poses : ndarray, shape (T+1, 4, 4)
        wMg at each sample.
    c_p, c_o : float
        Weights of the position and orientation terms.

    Returns
    -------
    PathCost
    """
    if len(poses) < 2:
        return PathCost(0.0, 0.0, 0.0)
    pos, ori = segment_costs(poses)
    P, O = float(pos.sum()), float(ori.sum())
    return PathCost(c_p * P + c_o * O, P, O)


def lower_bound(Ta: np.ndarray, Tb: np.ndarray, c_p: float = 1.0, c_o: float = 1.0) -> float:
    """Admissible lower bound of J over every path from pose ``Ta`` to ``Tb`` (the chord)."""
    return float(pose_distance(Ta, Tb, c_p, c_o))


def _soft_norm(x2: np.ndarray, eps: float) -> np.ndarray:
    """``sqrt(x^2 + eps^2) - eps`` from ``x^2``: smooth, 0 at 0, within eps of |x|."""
    return np.sqrt(x2 + eps * eps) - eps


def smooth_segment_costs(Ta: np.ndarray, Tb: np.ndarray, c_p: float, c_o: float,
                         eps: float = 1e-4) -> np.ndarray:
    """Differentiable segment cost for gradient-based optimisation.

    ``c_p * soft|dp| + c_o * atan2(soft|s|, c)`` with ``s = sin(angle)`` (skew part of the relative
    rotation) and ``c = cos(angle)``; ``soft|x| = sqrt(|x|^2 + eps^2) - eps``.

    Parameters
    ----------
    Ta, Tb : ndarray, shape (..., 4, 4)
    c_p, c_o : float
    eps : float
        Smoothing width [m] and [rad]; the result under-estimates :func:`pose_distance` by at
        most ``(c_p + c_o) * eps`` per segment.

    Returns
    -------
    ndarray, shape (...)
    """
    dp, Rr = _relative(Ta, Tb)
    vx = Rr[..., 2, 1] - Rr[..., 1, 2]
    vy = Rr[..., 0, 2] - Rr[..., 2, 0]
    vz = Rr[..., 1, 0] - Rr[..., 0, 1]
    s = _soft_norm(0.25 * (vx * vx + vy * vy + vz * vz), eps)
    c = 0.5 * (Rr[..., 0, 0] + Rr[..., 1, 1] + Rr[..., 2, 2] - 1.0)
    return c_p * _soft_norm(np.einsum('...i,...i->...', dp, dp), eps) + c_o * np.arctan2(s, c)


def dense_path(thetas: np.ndarray, resolution: float) -> np.ndarray:
    """Interpolate a joint-space polyline so that no joint moves more than ``resolution``.

    Parameters
    ----------
    thetas : ndarray, shape (K, n)
        Waypoints; consecutive waypoints are joined by straight lines in joint space.
    resolution : float
        Maximum step of any single joint between two consecutive samples [rad].

    Returns
    -------
    ndarray, shape (M, n)
        Samples including every original waypoint, in order.
    """
    thetas = np.atleast_2d(np.asarray(thetas, float))
    if resolution <= 0 or not math.isfinite(resolution):
        raise ValueError(f'resolution must be positive and finite, got {resolution}')
    out = [thetas[:1]]
    for a, b in zip(thetas[:-1], thetas[1:]):
        k = max(1, int(math.ceil(float(np.max(np.abs(b - a))) / resolution - 1e-12)))
        t = np.arange(1, k + 1, dtype=float)[:, None] / k
        out.append(a + t * (b - a))
    return np.concatenate(out, axis=0)
