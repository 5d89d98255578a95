"""Robot base-pose sampling by rejection (stage 3 of the paper's Algorithm 1, ROS-free).

A base pose p = (x, y, z, roll, pitch, yaw) of the robot base (panda_link0) in the world frame
is drawn from N(mu, Sigma); it is accepted when the Panda IK carries the grasp along the whole
path from that base (accuracy, joint limits, continuity: :mod:`robot.ik`; no collision:
:mod:`robot.collision`). The first feasible sample wins, as in the paper.
``wMb = T(x, y, z) Rz(yaw) Ry(pitch) Rx(roll)``.

Frames: world = casualty frame (ground z = 0, z up, body long axis +x, head towards +x, right arm
on the -y side). The Panda faces along its base +x axis (joint 1 at zero reaches forward), so a
base "faces" a point when its x axis points at it horizontally.

Defaults from the paper (Sec. IV-A): Sigma = diag(0.01, 0.0025, 1e-6, 1e-6, 1e-6, 0.07) (variances:
10 cm along x, 5 cm along y, 1 mm / 1 mrad in z, roll, pitch, 0.26 rad in yaw); mu =
(x, y, 0, 0, 0, yaw) "manually chosen to face the human body" - here derived from the grasp path
by :func:`base_mean_facing` (standoff from the path, on the limb's side of the body).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Dict, Optional, Sequence

import numpy as np

from bioplan_safety.params import param
from bioplan_safety.robot.panda import InvalidArgumentError, PandaModel, pose_from_xyz_rpy

from bioplan_executor.robot.ik import (FAILURE_CAUSES, IKSolver, PathIKResult,
                                       tcp_targets_from_grasp_path)

__all__ = ['PAPER_SIGMA_DIAG', 'BaseSamplerParams', 'BaseSampleResult', 'BaseSampleStream',
           'base_mean_facing', 'sample_base_pose', 'base_pose_matrix']

#: Paper, Sec. IV-A: diag(Sigma) over (x, y, z, roll, pitch, yaw) [m^2, rad^2].
PAPER_SIGMA_DIAG = (0.01, 0.0025, 1e-6, 1e-6, 1e-6, 0.07)

#: wMb -> collision callback on a joint path for IKSolver.solve_path (None: no collision check)
CollisionFactory = Callable[[np.ndarray], Optional[Callable]]


@dataclass
class BaseSamplerParams:
    """Parameters of the rejection sampler.

    Attributes
    ----------
    sigma : 6 variances (diagonal) or a (6, 6) covariance over (x, y, z, roll, pitch, yaw).
    max_samples : samples drawn at most.
    time_budget : wall-clock budget [s]; the sample running when it expires finishes.
    standoff : preferred horizontal distance [m] from the grasp path's centre to the base mean.
    min_standoff, max_reach : the mean is moved along its line (towards or away from the path)
        until every grasp point is at least ``min_standoff`` and at most ``max_reach``
        horizontally from it, when that is possible (long paths).
    base_height : z of panda_link0 in the world [m] (the Panda stands on its mobile platform).
    yaw_offset : added to the facing yaw [rad] (0: the base x axis points at the path centre).
    """

    sigma: Sequence = param(PAPER_SIGMA_DIAG, 'variances of the base pose over (x, y, z, roll, '
                            'pitch, yaw) [m^2, rad^2] (paper)')
    max_samples: int = param(200, 'base-pose samples tried at most (request 0)',
                             range=(1, 1_000_000))
    time_budget: float = param(10.0, 'stage-3 time budget [s] (request 0)', range=(0.0, 1e9))
    standoff: float = param(0.55, 'horizontal distance from the path centre to the base mean [m]',
                            range=(0.0, 1e9))
    min_standoff: float = 0.35
    max_reach: float = 0.70
    base_height: float = param(0.20, 'z of panda_link0 in the world [m]', range=(-10.0, 10.0))
    yaw_offset: float = param(0.0, 'added to the facing yaw of the base mean [rad]',
                              range=(-math.pi, math.pi))

    def covariance(self) -> np.ndarray:
        S = np.asarray(self.sigma, dtype=float)
        if S.shape == (6,):
            S = np.diag(S)
        if S.shape != (6, 6) or not np.all(np.isfinite(S)):
            raise InvalidArgumentError('sigma must be 6 variances or a 6x6 covariance')
        if not np.allclose(S, S.T) or np.min(np.linalg.eigvalsh(S)) < 0:
            raise InvalidArgumentError('sigma must be symmetric positive semi-definite')
        return S

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> 'BaseSamplerParams':
        """Return self if every value is admissible, else raise (naming the value)."""
        self.covariance()
        if self.max_samples < 1:
            raise InvalidArgumentError('max_samples must be >= 1')
        if not (np.isfinite(self.time_budget) and self.time_budget > 0):
            raise InvalidArgumentError('time_budget must be > 0')
        if not (np.isfinite(self.standoff) and self.standoff >= 0):
            raise InvalidArgumentError('standoff must be >= 0')
        if not (0 <= self.min_standoff < self.max_reach):
            raise InvalidArgumentError('need 0 <= min_standoff < max_reach')
        return self


@dataclass
class BaseSampleResult:
    """Outcome of the rejection sampling."""

    success: bool
    base_pose: Optional[np.ndarray]              #: (x, y, z, roll, pitch, yaw) of the accepted sample
    wMb: Optional[np.ndarray]                    #: 4x4 of the accepted sample
    ik: Optional[PathIKResult]                   #: IK of the accepted sample (or the best failure)
    mu: np.ndarray
    samples_tried: int
    rejections: Dict[str, int] = field(default_factory=lambda: {c: 0 for c in FAILURE_CAUSES})
    elapsed: float = 0.0
    message: str = ''
    eMg: Optional[np.ndarray] = None             #: hand -> grasp transform of the accepted sample


def base_pose_matrix(p: Sequence[float]) -> np.ndarray:
    """wMb from (x, y, z, roll, pitch, yaw)."""
    p = np.asarray(p, dtype=float)
    return pose_from_xyz_rpy(p[:3], p[3:])


def base_mean_facing(grasp_positions: np.ndarray, standoff: float = 0.55,
                     base_height: float = 0.20, body_axis_point: Sequence[float] = (0.0, 0.0),
                     body_axis_dir: Sequence[float] = (1.0, 0.0), side_sign: float = -1.0,
                     yaw_offset: float = 0.0, min_standoff: float = 0.35,
                     max_reach: float = 0.70) -> np.ndarray:
    """Mean base pose mu that faces the grasp path from the limb's side of the body.

    The robot stands ``standoff`` metres (horizontally) from the centre of the grasp path's
    bounding box, on the normal of the body's long axis pointing away from the body through that
    centre, and its x axis points back at the centre. For a long path the distance along that
    normal is then changed as little as possible so that every grasp point lies between
    ``min_standoff`` and ``max_reach`` (horizontally) from the base; when no distance satisfies
    both, the one with the smallest farthest point that keeps ``min_standoff`` is taken.

    Parameters
    ----------
    grasp_positions : (N, 3)
        World positions of the grasp along the path.
    body_axis_point, body_axis_dir : (2,)
        A point on the body's long axis and its direction in the ground plane (world x, y).
    side_sign : float
        +1 / -1: which side of the axis to stand on when the path centre lies on the axis itself
        (-1 = -y side for the default axis: the right arm).
    yaw_offset : float
        Added to the facing yaw [rad].

    Returns
    -------
    (6,) array: (x, y, base_height, 0, 0, yaw).
    """
    G = np.asarray(grasp_positions, dtype=float)
    if G.ndim != 2 or G.shape[1] != 3 or len(G) == 0 or not np.all(np.isfinite(G)):
        raise InvalidArgumentError('grasp_positions must be a finite (N, 3) array')
    c = 0.5 * (G[:, :2].min(axis=0) + G[:, :2].max(axis=0))
    o = np.asarray(body_axis_point, dtype=float)
    u = np.asarray(body_axis_dir, dtype=float)
    u = u / np.linalg.norm(u)
    n = np.array([-u[1], u[0]])               # left normal of the axis
    off = float((c - o) @ n)
    s = np.sign(off) if abs(off) > 1e-3 else np.sign(side_sign) or -1.0
    ts = np.arange(0.0, 1.5001, 0.005)
    pts = c[None, None, :] + (s * n)[None, None, :] * ts[:, None, None]      # (T, 1, 2)
    d = np.linalg.norm(G[None, :, :2] - pts, axis=-1)                        # (T, N)
    dmin, dmax = d.min(axis=1), d.max(axis=1)
    ok = (dmin >= min_standoff) & (dmax <= max_reach)
    if ok.any():
        t = ts[ok][np.argmin(np.abs(ts[ok] - standoff))]
    elif (dmin >= min_standoff).any():
        cand = dmin >= min_standoff
        t = ts[cand][np.argmin(dmax[cand])]
    else:
        t = standoff
    pos = c + s * n * t
    yaw = float(np.arctan2(*(c - pos)[::-1])) + yaw_offset
    return np.array([pos[0], pos[1], base_height, 0.0, 0.0, yaw])


class BaseSampleStream:
    """Draws of N(mu, cov) over (x, y, z, roll, pitch, yaw) from a seeded generator.

    ``cov`` may be singular (a fixed coordinate): the factor comes from an eigen decomposition.
    """

    def __init__(self, mu: Sequence[float], cov: np.ndarray, rng: np.random.Generator):
        self.mu = np.asarray(mu, dtype=float)
        w, V = np.linalg.eigh(np.asarray(cov, dtype=float))
        self.L = V * np.sqrt(np.clip(w, 0.0, None))      # cov = L L^T
        self.rng = rng

    def draw(self) -> np.ndarray:
        return self.mu + self.L @ self.rng.standard_normal(6)


def sample_base_pose(panda: PandaModel, wMg_path: np.ndarray, mu: Sequence[float],
                     params: Optional[BaseSamplerParams] = None,
                     solver: Optional[IKSolver] = None,
                     collision_factory: Optional[CollisionFactory] = None,
                     seed: Optional[int] = None, q_seed: Optional[np.ndarray] = None,
                     grasp_options: Optional[Sequence[np.ndarray]] = None) -> BaseSampleResult:
    """Rejection-sample a base pose from N(mu, Sigma) until the IK holds along the whole path.

    Parameters
    ----------
    panda : PandaModel
    wMg_path : (N, 4, 4)
        Grasp-frame poses in the world frame.
    mu : (6,)
        Mean (x, y, z, roll, pitch, yaw), e.g. from :func:`base_mean_facing`.
    params : BaseSamplerParams, optional
    solver : IKSolver, optional
        Reused between calls (it owns a pin.Data); default a new one.
    collision_factory : callable, optional
        ``collision_factory(wMb)`` -> collision callback on the joint path for that base
        (a :class:`robot.collision.RobotCollisionChecker`).
    seed : int, optional
        Seeds both the base samples and the IK's random restarts: same seed, same result.
    q_seed : (7,), optional
        First IK seed of every sample (e.g. the robot's current configuration).
    grasp_options : sequence of (4, 4), optional
        Equivalent hand->grasp transforms tried in turn for each sample (e.g. the parallel
        gripper turned by pi about its approach axis); default ``[panda.eMg]``. The one that
        works is kept fixed along the whole path and returned as ``eMg``.

    Returns
    -------
    BaseSampleResult
        ``success`` False when the sample count or the time budget ran out (``rejections`` counts
        each cause; the node maps that to UNREACHABLE).
    """
    p = params or BaseSamplerParams()
    mu = np.asarray(mu, dtype=float)
    if mu.shape != (6,) or not np.all(np.isfinite(mu)):
        raise InvalidArgumentError('mu must be 6 finite values')
    wMg_path = np.asarray(wMg_path, dtype=float)
    if wMg_path.ndim != 3 or wMg_path.shape[1:] != (4, 4) or len(wMg_path) == 0:
        raise InvalidArgumentError(f'grasp path must have shape (N, 4, 4), got {wMg_path.shape}')
    if not np.all(np.isfinite(wMg_path)):
        raise InvalidArgumentError('grasp path contains NaN or inf')
    solver = solver or IKSolver(panda)
    rng = np.random.default_rng(seed)
    # Separate streams: the base samples stay the same when the IK consumes more random numbers.
    ik_rng = np.random.default_rng(rng.integers(2**63))
    stream = BaseSampleStream(mu, p.covariance(), rng)
    t0 = time.perf_counter()
    rejections = {c: 0 for c in FAILURE_CAUSES}
    best: Optional[PathIKResult] = None
    tried = 0
    options = [np.asarray(e, dtype=float) for e in (grasp_options or [panda.eMg])]
    for tried in range(1, p.max_samples + 1):
        x = stream.draw()
        wMb = base_pose_matrix(x)
        cfn = collision_factory(wMb) if collision_factory is not None else None
        sample_best: Optional[PathIKResult] = None
        for eMg in options:
            targets = tcp_targets_from_grasp_path(wMg_path, wMb, eMg)
            res = solver.solve_path(targets, q_seed=q_seed, collision_fn=cfn, rng=ik_rng)
            if res.success:
                return BaseSampleResult(True, x, wMb, res, mu, tried, rejections,
                                        time.perf_counter() - t0,
                                        f'base pose found after {tried} samples', eMg.copy())
            if sample_best is None or res.progress > sample_best.progress:
                sample_best = res
        # one rejection per sample: the cause of the grasp option that got furthest
        rejections[sample_best.cause] += 1
        if best is None or sample_best.progress > best.progress:
            best = sample_best
        if time.perf_counter() - t0 > p.time_budget:
            break
    summary = ', '.join(f'{k} {v}' for k, v in rejections.items() if v)
    return BaseSampleResult(False, None, None, best, mu, tried, rejections,
                            time.perf_counter() - t0,
                            f'no feasible base pose in {tried} samples ({summary})')
