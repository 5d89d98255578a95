"""Trajectory following with ros2_control joint_trajectory_controller semantics (ROS-free).

A new command replaces the current one; ``time_from_start`` counts from the header stamp, or
from receipt when the stamp is zero; the current state is prepended when the first point lies in
the future; cubic Hermite interpolation where velocities are given, linear otherwise; after the
last point the robot holds; an empty command holds at once. Joint vectors are in the Panda's
joint order (:data:`ARM_JOINT_NAMES`) once :func:`build_spline` has matched the columns by name.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from bioplan_safety.robot.panda import ARM_JOINT_NAMES, PandaModel

from .errors import TrajectoryRejectedError

__all__ = ['TrajectoryCommand', 'JointSpline', 'build_spline']


@dataclass(frozen=True)
class TrajectoryCommand:
    """A streamed joint trajectory, decoded from trajectory_msgs/JointTrajectory.

    Attributes
    ----------
    joint_names : names of the columns of positions/velocities (any order)
    times : (N,) time_from_start of each point [s]
    positions : (N, n) [rad]
    velocities : (N, n) [rad/s] or None when the message has none
    start_ns : header stamp [ns], None when zero (start on receipt)
    """

    joint_names: Tuple[str, ...]
    times: np.ndarray
    positions: np.ndarray
    velocities: Optional[np.ndarray] = None
    start_ns: Optional[int] = None


class JointSpline:
    """Piecewise cubic (Hermite) or linear joint trajectory; holds its last point afterwards.

    Parameters
    ----------
    times : (N,) strictly increasing, times[0] = 0 [s]
    positions, velocities : (N, 7); velocities None -> linear segments
    """

    def __init__(self, times: np.ndarray, positions: np.ndarray,
                 velocities: Optional[np.ndarray] = None):
        self.times = np.asarray(times, dtype=float)
        self.positions = np.asarray(positions, dtype=float)
        self.duration = float(self.times[-1])
        n_seg = len(self.times) - 1
        self._coef = np.zeros((max(n_seg, 1), 4, self.positions.shape[1]))
        for i in range(n_seg):
            h = self.times[i + 1] - self.times[i]
            p0, p1 = self.positions[i], self.positions[i + 1]
            if velocities is None:
                self._coef[i, 0], self._coef[i, 1] = p0, (p1 - p0) / h
            else:
                v0, v1 = velocities[i], velocities[i + 1]
                # Hermite: p(s) = p0 + v0 s + c2 s^2 + c3 s^3 matching p1, v1 at s = h.
                self._coef[i, 0], self._coef[i, 1] = p0, v0
                self._coef[i, 2] = (3.0 * (p1 - p0) / h - 2.0 * v0 - v1) / h
                self._coef[i, 3] = (2.0 * (p0 - p1) / h + v0 + v1) / (h * h)
        self._segment = 0
        self._zero = np.zeros(self.positions.shape[1])

    def sample(self, t: float) -> Tuple[np.ndarray, np.ndarray, bool]:
        """(q, dq, finished) at time t [s] from the start (t < 0: the first point, at rest)."""
        if t >= self.duration:
            return self.positions[-1], self._zero, True
        if t <= 0.0:
            return self.positions[0], self._coef[0, 1] if t == 0.0 else self._zero, False
        times = self.times
        i = self._segment
        # Time only moves forward in the loop, so the segment cursor advances (O(1) per cycle).
        if not times[i] <= t < times[i + 1]:
            i = int(np.searchsorted(times, t, side='right')) - 1
            self._segment = i
        s = t - times[i]
        c = self._coef[i]
        q = ((c[3] * s + c[2]) * s + c[1]) * s + c[0]
        dq = (3.0 * c[3] * s + 2.0 * c[2]) * s + c[1]
        return q, dq, False


def build_spline(cmd: TrajectoryCommand, q_now: np.ndarray, dq_now: np.ndarray,
                 panda: PandaModel, interpolation: str = 'cubic',
                 start_tolerance: float = 0.01) -> Optional[JointSpline]:
    """Validate a command and turn it into a spline that starts at the current state.

    Returns None for an empty command (hold). Raises TrajectoryRejectedError with the reason.

    joint_trajectory_controller semantics: the columns are matched by name (all seven Panda
    joints, any order); when the first point lies in the future, the current state is prepended
    at t = 0; a first point at t = 0 replaces the current position only if it is within
    ``start_tolerance`` (a larger jump would be a Franka discontinuity reflex).
    """
    n_pts = len(cmd.times)
    if n_pts == 0:
        return None
    names = tuple(cmd.joint_names)
    if sorted(names) != sorted(ARM_JOINT_NAMES) or len(set(names)) != 7:
        raise TrajectoryRejectedError(f'joint_names must be the 7 Panda joints {list(ARM_JOINT_NAMES)},'
                                 f' got {list(names)}')
    order = [names.index(n) for n in ARM_JOINT_NAMES]
    times = np.asarray(cmd.times, dtype=float)
    pos = np.asarray(cmd.positions, dtype=float)
    if pos.shape != (n_pts, 7):
        raise TrajectoryRejectedError(f'positions: expected {n_pts} x 7 values, got shape {pos.shape}')
    pos = pos[:, order]
    vel = None
    if cmd.velocities is not None and interpolation == 'cubic':
        vel = np.asarray(cmd.velocities, dtype=float)
        if vel.shape != (n_pts, 7):
            raise TrajectoryRejectedError(f'velocities: expected {n_pts} x 7 values, got {vel.shape}')
        vel = vel[:, order]
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(pos))
            and (vel is None or np.all(np.isfinite(vel)))):
        raise TrajectoryRejectedError('trajectory contains NaN or inf')
    if times[0] < 0.0 or np.any(np.diff(times) <= 0.0):
        raise TrajectoryRejectedError('time_from_start must be >= 0 and strictly increasing')
    tol = 1e-6
    if np.any(pos < panda.q_min - tol) or np.any(pos > panda.q_max + tol):
        j = int(np.argmax(np.any((pos < panda.q_min - tol) | (pos > panda.q_max + tol), axis=0)))
        raise TrajectoryRejectedError(f'positions outside the joint limits ({ARM_JOINT_NAMES[j]})')
    if vel is not None and np.any(np.abs(vel) > panda.dq_max * (1.0 + 1e-6)):
        raise TrajectoryRejectedError('velocities exceed the Panda joint velocity limits')
    if times[0] > 0.0:
        times = np.concatenate([[0.0], times])
        pos = np.vstack([q_now, pos])
        if vel is not None:
            vel = np.vstack([dq_now, vel])
    else:
        jump = float(np.max(np.abs(pos[0] - q_now)))
        if jump > start_tolerance:
            raise TrajectoryRejectedError(f'first point at t = 0 is {jump:.4f} rad from the current '
                                     f'position (tolerance {start_tolerance} rad)')
        pos = pos.copy()
        pos[0] = q_now
    if len(times) >= 2:
        speed = np.abs(np.diff(pos, axis=0)) / np.diff(times)[:, None]
        if np.any(speed > panda.dq_max * (1.0 + 1e-6)):
            raise TrajectoryRejectedError('a segment needs joint speeds above the Panda limits')
    else:  # a single point at t = 0 (at the current position): hold there
        return None
    return JointSpline(times, pos, vel)
