"""Time parameterisation of a joint path for the quasi-static assumption (ROS-free).

The paper's force model is quasi-static: the limb must move so slowly that inertial loads are
negligible. So the grasp moves at most ``max_grasp_speed`` (0.05 m/s by default) and
``max_grasp_angular_speed``, and every joint at most ``joint_speed_fraction`` of its Panda
velocity limit.

Trajectory semantics (what the driver must do with it): positions and velocities at the
waypoints, joined by cubic Hermite segments in time - the interpolation of ros2_control's
joint_trajectory_controller when a point carries positions and velocities. It starts and ends
at rest. Interior velocities follow a limited-tangent rule (per joint: zero when the two adjacent
segment slopes differ in sign, else the smaller slope), which makes every segment monotone, so
positions never overshoot the waypoints (joint limits hold between waypoints) and a segment's
peak speed is between 1x and 1.5x its average. Segment durations are then stretched until the
exact peak joint speed of each Hermite segment, and the grasp speed sampled inside it, respect
the limits.

Units: seconds, radians, metres. Frames: grasp positions in any fixed frame (base or world).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from bioplan_safety.params import param
from bioplan_safety.robot.panda import ARM_JOINT_NAMES, InvalidArgumentError

__all__ = ['TimingParams', 'TimedTrajectory', 'time_parameterize', 'limited_tangents',
           'hermite_peak_speed', 'check_speed_limits', 'to_joint_trajectory_points',
           'split_time']

#: Grasp speed callback: (q (M, 7), dq (M, 7)) -> (linear speed (M,), angular speed (M,)).
GraspSpeedFn = Callable[[np.ndarray, np.ndarray], Tuple[np.ndarray, np.ndarray]]


@dataclass
class TimingParams:
    """Speed limits of the quasi-static execution."""

    max_grasp_speed: float = param(0.05, 'grasp speed limit (quasi-static) [m/s]',
                                   range=(0.0, 1e9))
    #: slow rotation of the forearm as well
    max_grasp_angular_speed: float = param(0.25, 'grasp angular speed limit [rad/s]',
                                           range=(0.0, 1e9))
    joint_speed_fraction: float = param(0.2, 'joint speeds: fraction of the Panda limits',
                                        range=(0.0, 1e9))
    min_segment_duration: float = 0.01       #: [s], also for repeated waypoints
    samples_per_segment: int = 9             #: grasp-speed samples per segment (ends included)
    #: the sampled grasp speed is held to this fraction of its limit, since the true peak of a
    #: segment can lie between samples
    grasp_sample_margin: float = 0.95
    max_iterations: int = 50

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> 'TimingParams':
        """Return self if every value is admissible, else raise (naming the value)."""
        for name in ('max_grasp_speed', 'max_grasp_angular_speed', 'joint_speed_fraction',
                     'min_segment_duration'):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise InvalidArgumentError(f'TimingParams.{name} must be > 0, got {v}')
        if self.joint_speed_fraction > 1.0:
            raise InvalidArgumentError('joint_speed_fraction must be <= 1')
        if not 0.5 <= self.grasp_sample_margin <= 1.0:
            raise InvalidArgumentError('grasp_sample_margin must be in [0.5, 1]')
        if self.samples_per_segment < 2:
            raise InvalidArgumentError('samples_per_segment must be >= 2')
        return self


def split_time(t: float) -> Tuple[int, int]:
    """(sec, nanosec) of a non-negative time, as builtin_interfaces/Duration wants it."""
    ns = int(round(float(t) * 1e9))
    return ns // 1_000_000_000, ns % 1_000_000_000


@dataclass
class TimedTrajectory:
    """A joint trajectory: times (N,), positions (N, 7), velocities (N, 7), joint names."""

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    joint_names: Tuple[str, ...] = ARM_JOINT_NAMES

    @property
    def duration(self) -> float:
        return float(self.times[-1]) if len(self.times) else 0.0

    def sample(self, t: float) -> Tuple[np.ndarray, np.ndarray]:
        """(q, dq) at time t by cubic Hermite interpolation; held at the ends outside [0, T]."""
        T, P, V = self.times, self.positions, self.velocities
        if t <= T[0]:
            return P[0].copy(), np.zeros_like(P[0])
        if t >= T[-1]:
            return P[-1].copy(), np.zeros_like(P[-1])
        k = int(np.searchsorted(T, t, side='right') - 1)
        h = T[k + 1] - T[k]
        u = (t - T[k]) / h
        return _hermite(P[k], P[k + 1], V[k], V[k + 1], h, u)

    def to_points(self) -> List[Dict]:
        """Points for trajectory_msgs/JointTrajectory (see :func:`to_joint_trajectory_points`)."""
        return to_joint_trajectory_points(self)


def _hermite(p0, p1, m0, m1, h, u):
    u2, u3 = u * u, u * u * u
    q = ((2 * u3 - 3 * u2 + 1) * p0 + (u3 - 2 * u2 + u) * h * m0
         + (-2 * u3 + 3 * u2) * p1 + (u3 - u2) * h * m1)
    dq = ((6 * u2 - 6 * u) * p0 + (3 * u2 - 4 * u + 1) * h * m0
          + (-6 * u2 + 6 * u) * p1 + (3 * u2 - 2 * u) * h * m1) / h
    return q, dq


def to_joint_trajectory_points(traj: TimedTrajectory) -> List[Dict]:
    """Plain dicts the node copies into trajectory_msgs/JointTrajectoryPoint.

    Returns
    -------
    list of dict
        ``{'positions': [...], 'velocities': [...], 'time_from_start': (sec, nanosec)}``.
    """
    return [{'positions': [float(v) for v in traj.positions[k]],
             'velocities': [float(v) for v in traj.velocities[k]],
             'time_from_start': split_time(traj.times[k])} for k in range(len(traj.times))]


def limited_tangents(positions: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Waypoint velocities (N, n): zero at the ends and at slope sign changes, else the smaller
    adjacent slope (keeps each Hermite segment monotone)."""
    P = np.asarray(positions, dtype=float)
    dt = np.diff(times)[:, None]
    s = np.diff(P, axis=0) / dt                       # (N-1, n) segment slopes
    V = np.zeros_like(P)
    if len(P) > 2:
        a, b = s[:-1], s[1:]
        same = (a * b) > 0
        V[1:-1] = np.where(same, np.sign(a) * np.minimum(np.abs(a), np.abs(b)), 0.0)
    return V


def hermite_peak_speed(p0, p1, m0, m1, h) -> np.ndarray:
    """Exact max |dq/dt| over each cubic Hermite segment (vectorised over segments and joints)."""
    h = np.asarray(h, dtype=float)
    if h.ndim == 1 and np.ndim(p0) == 2:
        h = h[:, None]
    d = p1 - p0
    # dq/du = a u^2 + b u + c
    a = -6 * d + 3 * h * m0 + 3 * h * m1
    b = 6 * d - 4 * h * m0 - 2 * h * m1
    c = h * m0
    ends = np.maximum(np.abs(c), np.abs(a + b + c))
    with np.errstate(divide='ignore', invalid='ignore'):
        us = np.where(np.abs(a) > 1e-15, -b / (2 * a), -1.0)
    inside = (us > 0) & (us < 1)
    us = np.where(inside, us, 0.0)
    mid = np.where(inside, np.abs(a * us * us + b * us + c), 0.0)
    return np.maximum(ends, mid) / h


def _grasp_peaks(P, V, times, fn: GraspSpeedFn, n_samples: int):
    """Max (linear, angular) grasp speed sampled in each segment."""
    us = np.linspace(0.0, 1.0, n_samples)
    h = np.diff(times)
    Q, DQ = [], []
    for u in us:
        q, dq = _hermite(P[:-1], P[1:], V[:-1], V[1:], h[:, None], u)
        Q.append(q)
        DQ.append(dq)
    Q = np.concatenate(Q)
    DQ = np.concatenate(DQ)
    lin, ang = fn(Q, DQ)
    m = len(h)
    return (np.asarray(lin).reshape(n_samples, m).max(axis=0),
            np.asarray(ang).reshape(n_samples, m).max(axis=0))


def time_parameterize(positions: np.ndarray, dq_max: Sequence[float],
                      params: Optional[TimingParams] = None,
                      grasp_positions: Optional[np.ndarray] = None,
                      grasp_angles: Optional[np.ndarray] = None,
                      grasp_speed_fn: Optional[GraspSpeedFn] = None,
                      joint_names: Sequence[str] = ARM_JOINT_NAMES) -> TimedTrajectory:
    """Times and velocities for a joint path under the quasi-static speed limits.

    Parameters
    ----------
    positions : (N, n)
        Joint waypoints [rad].
    dq_max : (n,)
        Joint velocity limits [rad/s]; joints move at most ``params.joint_speed_fraction`` of it.
    params : TimingParams, optional
    grasp_positions : (N, 3), optional
        Grasp point at each waypoint [m]: initial durations from the chord lengths.
    grasp_angles : (N-1,), optional
        Rotation angle of the grasp frame over each segment [rad].
    grasp_speed_fn : callable, optional
        Exact grasp (linear, angular) speed for joint states (q, dq); with it the limits are
        enforced on samples inside each Hermite segment, not only on chords.
    joint_names : sequence of str

    Returns
    -------
    TimedTrajectory

    Raises
    ------
    InvalidArgumentError
        Bad shapes, NaN, fewer than one waypoint.
    """
    p = params or TimingParams()
    P = np.asarray(positions, dtype=float)
    if P.ndim != 2 or len(P) < 1 or not np.all(np.isfinite(P)):
        raise InvalidArgumentError('positions must be a finite (N, n) array with N >= 1')
    vmax = p.joint_speed_fraction * np.asarray(dq_max, dtype=float)
    if vmax.shape != (P.shape[1],) or np.any(vmax <= 0):
        raise InvalidArgumentError('dq_max must be positive with one entry per joint')
    N = len(P)
    if N == 1:
        return TimedTrajectory(np.zeros(1), P.copy(), np.zeros_like(P), tuple(joint_names))
    dt = np.max(np.abs(np.diff(P, axis=0)) / vmax, axis=1)
    if grasp_positions is not None:
        G = np.asarray(grasp_positions, dtype=float)
        if G.shape != (N, 3) or not np.all(np.isfinite(G)):
            raise InvalidArgumentError('grasp_positions must be a finite (N, 3) array')
        dt = np.maximum(dt, np.linalg.norm(np.diff(G, axis=0), axis=1) / p.max_grasp_speed)
    if grasp_angles is not None:
        A = np.asarray(grasp_angles, dtype=float)
        if A.shape != (N - 1,) or not np.all(np.isfinite(A)):
            raise InvalidArgumentError('grasp_angles must be a finite (N-1,) array')
        dt = np.maximum(dt, np.abs(A) / p.max_grasp_angular_speed)
    dt = np.maximum(dt, p.min_segment_duration)
    for _ in range(p.max_iterations):
        times = np.concatenate([[0.0], np.cumsum(dt)])
        V = limited_tangents(P, times)
        peak = hermite_peak_speed(P[:-1], P[1:], V[:-1], V[1:], dt)
        ratio = np.max(peak / vmax, axis=1)
        if grasp_speed_fn is not None:
            lin, ang = _grasp_peaks(P, V, times, grasp_speed_fn, p.samples_per_segment)
            m = p.grasp_sample_margin
            ratio = np.maximum(ratio, np.maximum(lin / (m * p.max_grasp_speed),
                                                 ang / (m * p.max_grasp_angular_speed)))
        if np.all(ratio <= 1.0 + 1e-9):
            break
        # A longer segment lowers its own speeds; neighbours may rise (smaller shared tangent)
        # by at most 1.5x, so the iteration settles within a few rounds.
        dt = np.where(ratio > 1.0, dt * ratio * (1.0 + 1e-6), dt)
    else:
        # Fall back to the safe bound: the 1.5x Hermite peak factor on every segment.
        dt = dt * 1.5
    times = np.concatenate([[0.0], np.cumsum(dt)])
    V = limited_tangents(P, times)
    return TimedTrajectory(times, P.copy(), V, tuple(joint_names))


def check_speed_limits(traj: TimedTrajectory, dq_max: Sequence[float],
                       params: Optional[TimingParams] = None,
                       grasp_speed_fn: Optional[GraspSpeedFn] = None,
                       samples_per_segment: int = 21) -> Dict[str, np.ndarray]:
    """Per-segment speed use of a trajectory (value / limit; <= 1 means within the limit).

    Returns
    -------
    dict
        ``'joint'`` (N-1,) exact peak joint-speed ratio per segment; with ``grasp_speed_fn`` also
        ``'grasp_linear'`` and ``'grasp_angular'`` sampled ratios per segment.
    """
    p = params or TimingParams()
    vmax = p.joint_speed_fraction * np.asarray(dq_max, dtype=float)
    P, V, T = traj.positions, traj.velocities, traj.times
    out: Dict[str, np.ndarray] = {}
    if len(T) < 2:
        out['joint'] = np.zeros(0)
        return out
    peak = hermite_peak_speed(P[:-1], P[1:], V[:-1], V[1:], np.diff(T))
    out['joint'] = np.max(peak / vmax, axis=1)
    if grasp_speed_fn is not None:
        lin, ang = _grasp_peaks(P, V, T, grasp_speed_fn, samples_per_segment)
        out['grasp_linear'] = lin / p.max_grasp_speed
        out['grasp_angular'] = ang / p.max_grasp_angular_speed
    return out
