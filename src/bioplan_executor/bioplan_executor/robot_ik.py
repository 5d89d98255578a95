"""Panda inverse kinematics along a grasp-pose path (ROS-free).

Frames (aMb = pose of frame b in frame a): ``b`` robot base (panda_link0), ``e`` hand TCP,
``g`` grasp frame, ``w`` world/casualty frame. The solver works on TCP targets ``bMe`` in the base
frame; :func:`tcp_targets_from_grasp_path` turns a world grasp path ``wMg`` and a base pose
``wMb`` into them (``bMe = inv(wMb) @ wMg @ gMe``).

Method: damped least squares (Levenberg-Marquardt damping that grows with the squared error)
on the SE(3) log error, Pinocchio kinematics, joint-limit projection after every step, and in
the Jacobian's null space a pull towards the seed plus a push away from the joint limits, so
that the redundant (7th) degree of freedom neither drifts nor runs into a limit later on the path.
Cheap prefilter first: a path whose joint-7 origin would leave the arm's reach sphere is rejected
before any iteration. The first waypoint is solved from several seeds (the "ready" posture
turned towards the target, elbow variants, random ones); the distinct solutions are ranked by
their joint-limit margin and the best ``path_attempts`` are carried along the whole path. Every
later waypoint is warm-started from the previous solution; when that fails the segment is
bisected in SE(3) (continuation) before the waypoint is declared unreachable.

A path solution is accepted only when, at every waypoint, the position error is <= the tolerance
(default 1 mm), the orientation error is <= the tolerance (default 0.01 rad), the joints are inside
their limits, no joint moves more than ``max_joint_step`` between consecutive waypoints (no
flips), and the optional collision callback accepts the whole joint path
(:class:`RobotCollisionChecker`: Panda capsules vs body, limb except at the grasp, ground, and the
mobile platform vs the casualty).

Failure causes (``PathIKResult.cause``): ``'ik'`` (no convergence, or the target is outside the
arm's reach), ``'joint_limits'`` (no convergence while a joint sat at a limit: the solution
would need a joint beyond it), ``'discontinuity'`` (a joint step above the bound), ``'collision'``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence

import numpy as np
import pinocchio as pin

from bioplan_safety.robot.panda import InvalidArgumentError, PandaModel

try:  # FCL for the casualty's non-capsule shapes (torso box)
    import fcl
except ImportError:  # pragma: no cover - python-fcl is in the pinned stack
    fcl = None

__all__ = ['IKParams', 'IKResult', 'PathIKResult', 'IKSolver', 'tcp_targets_from_grasp_path',
           'pose_errors', 'FAILURE_CAUSES', 'segment_distances', 'CollisionParams', 'CapsuleSet',
           'Box', 'RobotCollisionChecker']

FAILURE_CAUSES = ('ik', 'joint_limits', 'collision', 'discontinuity')

#: Collision callback on a whole joint path (N, 7) -> PathClearance (ok, slack, failed_index...).
CollisionFn = Callable[[np.ndarray], 'PathClearance']


@dataclass
class IKParams:
    """Parameters of the IK solver (defaults: the issue's accuracy bounds)."""

    position_tolerance: float = 1e-3       #: accepted TCP position error [m]
    orientation_tolerance: float = 1e-2    #: accepted TCP orientation error [rad]
    #: the iteration stops at this fraction of the tolerances, so accepted errors are well inside
    convergence_fraction: float = 0.1
    max_iterations: int = 60               #: per target from a cold seed (first waypoint)
    max_iterations_warm: int = 25          #: per target warm-started from the previous waypoint
    damping: float = 1e-6                  #: constant part of the LM damping
    error_damping: float = 1e-2            #: damping per squared (weighted) error
    max_step: float = 0.4                  #: largest joint change per iteration [rad]
    null_space_gain: float = 0.05          #: pull towards the seed in the Jacobian's null space
    #: push away from the joint limits in the null space (gradient of sum(x^8)/8, x = joint
    #: position scaled to [-1, 1] over its range: negligible mid-range, strong near a limit)
    limit_avoidance_gain: float = 0.5
    joint_limit_margin: float = 1e-3       #: solutions stay this far inside the limits [rad]
    max_joint_step: float = 0.25           #: largest joint change between waypoints [rad]
    bisection_depth: int = 3               #: continuation levels when a warm start fails
    first_waypoint_restarts: int = 8       #: seeds tried on the first waypoint
    path_attempts: int = 3                 #: distinct first-waypoint solutions run along the path
    rotation_weight: float = 0.3           #: [m/rad]: weight of the angular error in the LM norm

    def validate(self) -> 'IKParams':
        for name in ('position_tolerance', 'orientation_tolerance', 'max_step', 'max_joint_step',
                     'convergence_fraction', 'rotation_weight'):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise InvalidArgumentError(f'IKParams.{name} must be > 0, got {v}')
        if self.max_iterations < 1 or self.first_waypoint_restarts < 1 or self.bisection_depth < 0:
            raise InvalidArgumentError('IKParams iteration counts must be positive')
        return self


@dataclass
class IKResult:
    """Outcome of one IK target."""

    q: np.ndarray
    converged: bool
    position_error: float
    orientation_error: float
    iterations: int
    at_limit: bool


@dataclass
class PathIKResult:
    """Outcome of IK along a path of N targets."""

    success: bool
    q: np.ndarray                      #: (N, 7), valid up to failed_index (exclusive) on failure
    position_errors: np.ndarray        #: (N,) [m]
    orientation_errors: np.ndarray     #: (N,) [rad]
    cause: Optional[str] = None        #: one of FAILURE_CAUSES on failure
    failed_index: int = -1
    message: str = ''
    #: smallest clearance minus the required one along the path [m] (inf: no collision check)
    min_clearance: float = float('inf')
    iterations: int = 0                #: LM iterations spent
    restarts: int = 0                  #: first-waypoint seeds tried
    causes_seen: List[str] = field(default_factory=list)  #: failure cause of every restart

    @property
    def progress(self) -> int:
        """How far the attempt got: a collision comes after IK held along the whole path."""
        if self.success or self.cause == 'collision':
            return len(self.q) + (1 if self.success else 0)
        return self.failed_index

    @property
    def max_position_error(self) -> float:
        return float(np.max(self.position_errors)) if self.success else float('nan')

    @property
    def max_orientation_error(self) -> float:
        return float(np.max(self.orientation_errors)) if self.success else float('nan')


def tcp_targets_from_grasp_path(wMg: np.ndarray, wMb: np.ndarray, eMg: np.ndarray) -> np.ndarray:
    """TCP targets bMe (N, 4, 4) = inv(wMb) @ wMg[k] @ inv(eMg)."""
    wMg = np.asarray(wMg, dtype=float)
    if wMg.ndim != 3 or wMg.shape[1:] != (4, 4):
        raise InvalidArgumentError(f'grasp path must have shape (N, 4, 4), got {wMg.shape}')
    if not np.all(np.isfinite(wMg)):
        raise InvalidArgumentError('grasp path contains NaN or inf')
    bMw = np.linalg.inv(np.asarray(wMb, dtype=float))
    return np.einsum('ij,njk,kl->nil', bMw, wMg, np.linalg.inv(np.asarray(eMg, dtype=float)))


def pose_errors(M: np.ndarray, T: np.ndarray):
    """(position error [m], orientation error [rad]) between two 4x4 poses."""
    dp = float(np.linalg.norm(M[:3, 3] - T[:3, 3]))
    dR = M[:3, :3].T @ T[:3, :3]
    c = np.clip((np.trace(dR) - 1.0) * 0.5, -1.0, 1.0)
    return dp, float(np.arccos(c))


class IKSolver:
    """Damped-least-squares IK for the Panda TCP; owns its ``pin.Data`` (one solver per thread).

    Parameters
    ----------
    panda : PandaModel
    params : IKParams, optional
    """

    def __init__(self, panda: PandaModel, params: Optional[IKParams] = None):
        self.panda = panda
        self.params = (params or IKParams()).validate()
        self.data = panda.create_data()
        self._lo = panda.q_min + self.params.joint_limit_margin
        self._hi = panda.q_max - self.params.joint_limit_margin
        self._fid = panda.tcp_fid
        self._W = np.diag([1.0, 1.0, 1.0] + [self.params.rotation_weight] * 3)
        self._mid = panda.q_mid
        self._half = 0.5 * (panda.q_max - panda.q_min)

    # ----------------------------------------------------------------------------------------
    def solve(self, bMe: np.ndarray, q_seed: np.ndarray, q_pref: Optional[np.ndarray] = None,
              max_iterations: Optional[int] = None) -> IKResult:
        """Solve one TCP target from a seed.

        Parameters
        ----------
        bMe : (4, 4)
            TCP target in the base frame.
        q_seed : (7,)
            Start configuration (clipped into the limits).
        q_pref : (7,), optional
            Configuration the null-space term pulls towards (default: the seed).
        max_iterations : int, optional
            Default ``params.max_iterations``.
        """
        p = self.params
        model, data, fid = self.panda.model, self.data, self._fid
        target = pin.SE3(np.asarray(bMe, dtype=float))
        q = np.clip(np.asarray(q_seed, dtype=float), self._lo, self._hi)
        q_pref = q.copy() if q_pref is None else np.asarray(q_pref, dtype=float)
        tol_p = p.position_tolerance * p.convergence_fraction
        tol_r = p.orientation_tolerance * p.convergence_fraction
        eye6 = np.eye(6)
        dp = dr = np.inf
        it = 0
        Rt, pt = target.rotation, target.translation
        for it in range(1, (max_iterations or p.max_iterations) + 1):
            # In LOCAL_WORLD_ALIGNED, computeFrameJacobian also places the frame (data.oMf[fid])
            # at q (it does not in LOCAL): one kinematics pass per step, rotated to LOCAL below.
            Jw = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)
            M = data.oMf[fid]
            dpv = M.translation - pt
            dp = math.sqrt(float(dpv @ dpv))
            c = min(1.0, max(-1.0, 0.5 * (float(np.sum(M.rotation * Rt)) - 1.0)))
            dr = math.acos(c)
            if dp <= tol_p and dr <= tol_r:
                return IKResult(q, True, dp, dr, it - 1, self._at_limit(q))
            dMi = target.actInv(M)
            err = pin.log6(dMi).vector
            Rm_t = M.rotation.T
            J = np.vstack([Rm_t @ Jw[:3], Rm_t @ Jw[3:]])
            J = pin.Jlog6(dMi) @ J
            e2 = float(err @ self._W @ err)
            lam = p.damping + p.error_damping * e2
            JJt = J @ J.T + lam * eye6
            Jpinv = np.linalg.solve(JJt, J).T          # J^T (J J^T + lam I)^-1, JJt symmetric
            v = -Jpinv @ err
            # Redundancy: stay near the preferred posture (continuity along the path) and away
            # from the joint limits, without disturbing the task (null-space projection).
            x = (q - self._mid) / self._half
            z = p.null_space_gain * (q_pref - q) - p.limit_avoidance_gain * x ** 7 * self._half
            v += z - Jpinv @ (J @ z)
            n = float(np.max(np.abs(v)))
            if n > p.max_step:
                v *= p.max_step / n
            q = np.clip(q + v, self._lo, self._hi)
        pin.framesForwardKinematics(model, data, q)
        dp, dr = pose_errors(data.oMf[fid].homogeneous, target.homogeneous)
        # Out of iterations: still accept what meets half the real tolerances (slow convergence
        # near a singularity), keeping a margin to the bound.
        ok = dp <= 0.5 * p.position_tolerance and dr <= 0.5 * p.orientation_tolerance
        return IKResult(q, ok, dp, dr, it, self._at_limit(q))

    def _at_limit(self, q: np.ndarray) -> bool:
        eps = 1e-9
        return bool(np.any(q <= self._lo + eps) or np.any(q >= self._hi - eps))

    # ----------------------------------------------------------------------------------------
    def reachable(self, bMe: np.ndarray) -> np.ndarray:
        """Cheap necessary condition per target (N,): the joint-7 origin within the arm's reach."""
        bMe = np.asarray(bMe, dtype=float)
        inv_off = np.linalg.inv(self.panda.j7_to_tcp)
        j7 = (bMe @ inv_off)[:, :3, 3]
        d = np.linalg.norm(j7 - self.panda.shoulder_in_base, axis=1)
        _, hi = self.panda.reach_bounds()
        return d <= hi

    def first_seeds(self, bMe0: np.ndarray, rng: Optional[np.random.Generator] = None,
                    q_hint: Optional[np.ndarray] = None) -> List[np.ndarray]:
        """Seeds for the first waypoint: hint, 'ready' postures turned towards the target, random."""
        n = self.params.first_waypoint_restarts
        seeds: List[np.ndarray] = []
        if q_hint is not None:
            seeds.append(np.asarray(q_hint, dtype=float))
        x, y = bMe0[0, 3], bMe0[1, 3]
        yaw = float(np.arctan2(y, x))
        ready = self.panda.q_neutral.copy()
        ready[0] = yaw
        seeds.append(ready)
        # Elbow-up variants with a more or less stretched arm (targets near/far, high/low).
        for q2, q4 in ((0.3, -1.6), (-0.2, -2.4), (0.6, -1.2)):
            s = ready.copy()
            s[1], s[3] = q2, q4
            seeds.append(s)
        rng = rng or np.random.default_rng(0)
        while len(seeds) < n:
            s = rng.uniform(self._lo, self._hi)
            s[0] = yaw + rng.normal(0.0, 0.3)
            seeds.append(s)
        return [np.clip(s, self._lo, self._hi) for s in seeds[:n]]

    # ----------------------------------------------------------------------------------------
    def _solve_continuation(self, T_prev: np.ndarray, T: np.ndarray, q_prev: np.ndarray,
                            depth: int) -> IKResult:
        """Solve T from q_prev; on failure bisect the SE(3) segment T_prev -> T."""
        res = self.solve(T, q_prev, max_iterations=self.params.max_iterations_warm)
        if res.converged or depth <= 0:
            return res
        M0, M1 = pin.SE3(T_prev), pin.SE3(T)
        Tm = (M0 * pin.exp6(0.5 * pin.log6(M0.actInv(M1)))).homogeneous
        mid = self._solve_continuation(T_prev, Tm, q_prev, depth - 1)
        if not mid.converged:
            return mid
        res = self._solve_continuation(Tm, T, mid.q, depth - 1)
        res.iterations += mid.iterations
        return res

    def solve_path(self, bMe: np.ndarray, q_seed: Optional[np.ndarray] = None,
                   collision_fn: Optional[CollisionFn] = None,
                   rng: Optional[np.random.Generator] = None,
                   prefilter: bool = True) -> PathIKResult:
        """IK along a path of TCP targets, continuous from waypoint to waypoint.

        Parameters
        ----------
        bMe : (N, 4, 4)
            TCP targets in the base frame.
        q_seed : (7,), optional
            Tried first on waypoint 0 (e.g. the robot's current configuration).
        collision_fn : callable, optional
            ``collision_fn(Q) -> PathClearance`` for the whole joint path, called once the IK
            holds at every waypoint (e.g. a :class:`RobotCollisionChecker`).
        rng : numpy Generator, optional
            For the random first-waypoint seeds (reproducibility).
        prefilter : bool
            Reject at once when a target is outside the arm's reach sphere.

        Returns
        -------
        PathIKResult
        """
        bMe = np.asarray(bMe, dtype=float)
        if bMe.ndim != 3 or bMe.shape[1:] != (4, 4) or len(bMe) == 0:
            raise InvalidArgumentError(f'targets must have shape (N, 4, 4), N >= 1; got {bMe.shape}')
        if not np.all(np.isfinite(bMe)):
            raise InvalidArgumentError('targets contain NaN or inf')
        N = len(bMe)
        empty = PathIKResult(False, np.full((N, 7), np.nan), np.full(N, np.nan), np.full(N, np.nan))
        if prefilter:
            ok = self.reachable(bMe)
            if not np.all(ok):
                k = int(np.argmin(ok))
                empty.cause, empty.failed_index = 'ik', k
                empty.message = f'waypoint {k} is outside the arm reach'
                return empty
        best: Optional[PathIKResult] = None
        causes: List[str] = []
        total_it = 0
        # Solve the first waypoint from every seed, keep distinct solutions, most limit margin
        # first; only those are carried along the whole path.
        firsts: List[IKResult] = []
        first_fail: Optional[IKResult] = None
        for seed in self.first_seeds(bMe[0], rng, q_seed):
            r0 = self.solve(bMe[0], seed)
            total_it += r0.iterations
            if not r0.converged:
                first_fail = r0 if first_fail is None else first_fail
                continue
            if all(np.max(np.abs(r0.q - f.q)) > 0.1 for f in firsts):
                firsts.append(r0)
        if q_seed is None:
            firsts.sort(key=lambda r: -self.limit_margin(r.q))
        if not firsts:
            empty.cause = 'joint_limits' if first_fail is not None and first_fail.at_limit else 'ik'
            empty.failed_index, empty.iterations = 0, total_it
            empty.message = 'IK did not converge at waypoint 0 from any seed'
            return empty
        for i, r0 in enumerate(firsts[:self.params.path_attempts]):
            res = self._run_path(bMe, r0, collision_fn)
            total_it += res.iterations
            res.restarts = i + 1
            if res.success:
                res.iterations, res.causes_seen = total_it, causes
                return res
            causes.append(res.cause)
            if best is None or res.progress > best.progress:
                best = res
        assert best is not None
        best.iterations, best.causes_seen = total_it, causes
        # The most informative cause: the restart that got furthest along the path.
        return best

    def limit_margin(self, q: np.ndarray) -> float:
        """Smallest distance to a joint limit, as a fraction of the joint's half range."""
        return float(np.min(1.0 - np.abs((q - self._mid) / self._half)))

    def _run_path(self, bMe: np.ndarray, first: IKResult,
                  collision_fn: Optional[CollisionFn]) -> PathIKResult:
        p = self.params
        N = len(bMe)
        Q = np.full((N, 7), np.nan)
        ep = np.full(N, np.nan)
        er = np.full(N, np.nan)
        min_clear = float('inf')
        iters = 0

        def fail(k: int, cause: str, msg: str) -> PathIKResult:
            return PathIKResult(False, Q, ep, er, cause, k, msg, min_clear, iters)

        q_prev = None
        for k in range(N):
            if k == 0:
                res = first
            else:
                res = self._solve_continuation(bMe[k - 1], bMe[k], q_prev, p.bisection_depth)
            iters += res.iterations if k else 0
            if not res.converged:
                cause = 'joint_limits' if res.at_limit else 'ik'
                return fail(k, cause, f'IK did not converge at waypoint {k} '
                            f'(err {res.position_error * 1e3:.2f} mm, {res.orientation_error:.4f} rad)')
            q = res.q
            if not self.panda.within_limits(q):
                return fail(k, 'joint_limits', f'joint limit at waypoint {k}')
            if q_prev is not None:
                step = float(np.max(np.abs(q - q_prev)))
                if step > p.max_joint_step:
                    return fail(k, 'discontinuity',
                                f'joint step {step:.3f} rad > {p.max_joint_step} at waypoint {k}')
            Q[k], ep[k], er[k] = q, res.position_error, res.orientation_error
            q_prev = q
        if collision_fn is not None:
            # Once per path, vectorised over the waypoints (cheaper than per waypoint in Python).
            c = collision_fn(Q)
            min_clear = c.slack
            if not c.ok:
                return fail(c.failed_index, 'collision',
                            f'robot in collision at waypoint {c.failed_index} with the {c.worst} '
                            f'(clearance {c.slack * 1e3:.1f} mm below the required one)')
        return PathIKResult(True, Q, ep, er, None, -1, 'ok', min_clear, iters)


# --------------------------------------------------------------------------------------------
# Robot-vs-casualty collision checking
# --------------------------------------------------------------------------------------------
def _segment_distance(a1, b1, a2, b2) -> np.ndarray:
    """Distance between segments a1-b1 and a2-b2, broadcasting over the leading axes (..., 3).

    Closest points of two segments (Ericson, Real-Time Collision Detection, 5.1.9), vectorised;
    degenerate segments (points) are handled, so spheres are capsules of zero length.
    """
    d1, d2 = b1 - a1, b2 - a2
    r = a1 - a2
    A = np.sum(d1 * d1, -1)
    E = np.sum(d2 * d2, -1)
    F = np.sum(d2 * r, -1)
    C = np.sum(d1 * r, -1)
    B = np.sum(d1 * d2, -1)
    A, E, F, C, B = np.broadcast_arrays(A, E, F, C, B)
    eps = 1e-12
    a_pt, e_pt = A <= eps, E <= eps
    denom = A * E - B * B
    with np.errstate(divide='ignore', invalid='ignore'):
        # general case (parallel segments: start from s = 0)
        s = np.where(denom > eps, np.clip((B * F - C * E) / denom, 0.0, 1.0), 0.0)
        t = (B * s + F) / E
        # t outside [0, 1]: clamp it and recompute s for the clamped t
        t_c = np.clip(t, 0.0, 1.0)
        s = np.where(t != t_c, np.clip((B * t_c - C) / A, 0.0, 1.0), s)
        # first segment a point: s = 0, t from the projection on the second
        s = np.where(a_pt, 0.0, s)
        t_c = np.where(a_pt, np.clip(F / E, 0.0, 1.0), t_c)
        # second segment a point: t = 0, s from the projection on the first
        s = np.where(e_pt & ~a_pt, np.clip(-C / A, 0.0, 1.0), s)
        t_c = np.where(e_pt, 0.0, t_c)
    p1 = a1 + d1 * s[..., None]
    p2 = a2 + d2 * t_c[..., None]
    return np.linalg.norm(p1 - p2, axis=-1)


def segment_distances(a1: np.ndarray, b1: np.ndarray, a2: np.ndarray, b2: np.ndarray) -> np.ndarray:
    """Distances between segments a1-b1 (n, 3) and a2-b2 (m, 3), all pairs -> (n, m)."""
    a1, b1 = np.asarray(a1, float)[:, None, :], np.asarray(b1, float)[:, None, :]
    a2, b2 = np.asarray(a2, float)[None, :, :], np.asarray(b2, float)[None, :, :]
    return _segment_distance(a1, b1, a2, b2)


@dataclass
class CollisionParams:
    """Clearances and exemptions of the robot-vs-casualty check."""

    body_clearance: float = 0.02      #: [m] robot capsules vs torso/head/other obstacles
    limb_clearance: float = 0.02      #: [m] robot capsules vs the limb (outside the grasp)
    ground_clearance: float = 0.01    #: [m] robot capsules above the ground plane z = 0
    #: links that hold the forearm: exempt from the forearm check (they touch it at the grasp)
    grasp_links: tuple = ('panda_link7', 'panda_hand', 'panda_leftfinger', 'panda_rightfinger')
    #: links exempt from the ground check (the base sits on its platform)
    ground_exempt_links: tuple = ('panda_link0',)
    #: footprint (x, y) [m] of the mobile platform under panda_link0, centred at
    #: ``platform_offset`` (base frame x, y); it spans from the ground up to the base. (0, 0): none
    platform_size: tuple = (0.45, 0.40)
    platform_offset: tuple = (-0.10, 0.0)
    platform_clearance: float = 0.03  #: [m] platform vs casualty (body and limb along the path)


@dataclass
class CapsuleSet:
    """World-frame capsules: end points a, b (n, 3), radii (n,), a name per capsule."""

    a: np.ndarray
    b: np.ndarray
    radius: np.ndarray
    names: List[str] = field(default_factory=list)

    @staticmethod
    def empty() -> 'CapsuleSet':
        return CapsuleSet(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), [])

    def __len__(self) -> int:
        return len(self.radius)


@dataclass
class Box:
    """A box obstacle: pose wMbox (4x4, centre and axes) and full edge lengths size (3,)."""

    wMbox: np.ndarray
    size: np.ndarray
    name: str = 'box'


def _capsule_transform(a: np.ndarray, b: np.ndarray):
    """(R, centre) placing an FCL capsule (axis z, centred) on segment a-b."""
    d = b - a
    L = math.sqrt(float(d @ d))
    z = d / L if L > 1e-12 else np.array([0.0, 0.0, 1.0])
    # any unit x perpendicular to z
    x = np.array([0.0, -z[2], z[1]]) if abs(z[0]) < 0.9 else np.array([z[2], 0.0, -z[0]])
    x /= math.sqrt(float(x @ x))
    y = np.array([z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2], z[0] * x[1] - z[1] * x[0]])
    return np.column_stack([x, y, z]), 0.5 * (a + b)


@dataclass
class PathClearance:
    """Result of a collision check along a joint path."""

    ok: bool
    slack: float                 #: smallest clearance minus the required one [m] (< 0: collision)
    failed_index: int = -1       #: first waypoint in collision (-1: none)
    worst: str = ''              #: obstacle group of the smallest slack
    per_group: Dict[str, float] = field(default_factory=dict)  #: smallest clearance per group [m]


class RobotCollisionChecker:
    """Clearance of the Panda capsules against the casualty, the ground and the robot's platform.

    Parameters
    ----------
    panda : PandaModel
    wMb : (4, 4)
        Robot base in the world frame (ground plane z = 0 of the world).
    body : CapsuleSet
        Static casualty geometry (head, the other arm...) as capsules in the world frame.
    limb : callable, optional
        ``limb(k) -> (upper_arm: CapsuleSet, forearm: CapsuleSet)`` at waypoint k, world frame.
    params : CollisionParams, optional
    boxes : sequence of Box, optional
        Box obstacles (the torso), checked with FCL.
    limb_sweep : CapsuleSet, optional
        The limb's segments at every waypoint: the mobile platform must clear all of them.

    Notes
    -----
    Robot capsules (from panda_collision.urdf) against capsules and spheres: exact
    segment-segment distances minus the radii, vectorised over the whole path. Against boxes:
    FCL distance queries, only where a bounding-sphere bound cannot already prove the clearance
    (box clearances above ``body_clearance + 0.05`` m are therefore lower bounds, not exact).
    The platform (a box from the ground up to panda_link0) is checked with the closed-form
    segment-box distance of bioplan_safety.biomech.collision. Checked at the waypoints: the path
    must be dense (bounded joint steps) for the clearances to cover the motion in between.
    Use as ``collision_fn`` of :meth:`IKSolver.solve_path` (``check_path``).
    """

    def __init__(self, panda: PandaModel, wMb: np.ndarray, body: CapsuleSet,
                 limb: Optional[Callable[[int], 'tuple[CapsuleSet, CapsuleSet]']] = None,
                 params: Optional[CollisionParams] = None, boxes: Sequence[Box] = (),
                 limb_sweep: Optional[CapsuleSet] = None):
        self.panda = panda
        self.wMb = np.asarray(wMb, dtype=float)
        self.body = body
        self.limb = limb
        self.p = params or CollisionParams()
        self.boxes = list(boxes)
        self.limb_sweep = limb_sweep
        self._platform: Optional[float] = None
        if self.boxes and fcl is None:
            raise InvalidArgumentError('box obstacles need python-fcl')
        self._box_objs = []
        for bx in self.boxes:
            M = np.asarray(bx.wMbox, dtype=float)
            obj = fcl.CollisionObject(fcl.Box(*np.asarray(bx.size, dtype=float)),
                                      fcl.Transform(M[:3, :3], M[:3, 3]))
            self._box_objs.append((obj, M[:3, 3], 0.5 * float(np.linalg.norm(bx.size))))
        self._cap_objs = [fcl.CollisionObject(fcl.Capsule(c.radius, float(np.linalg.norm(c.b - c.a))))
                          for c in panda.capsules] if self.boxes else []
        self._req = fcl.DistanceRequest(enable_signed_distance=True) if fcl is not None else None
        names = [c.link for c in panda.capsules]
        self.names = names
        self._ground_mask = np.array([n not in self.p.ground_exempt_links for n in names])
        self._forearm_mask = np.array([n not in self.p.grasp_links for n in names])
        self._radius = np.array([c.radius for c in panda.capsules])
        self._fids = [c.frame_id for c in panda.capsules]
        self._ca = np.array([c.a for c in panda.capsules])
        self._cb = np.array([c.b for c in panda.capsules])
        self._data = panda.create_data()

    # ----------------------------------------------------------------------------------------
    def robot_capsules(self, data: pin.Data) -> CapsuleSet:
        """The robot capsules in the world frame (data.oMf must hold the configuration)."""
        names, A, B, R = self.panda.capsules_from_data(data)
        Rw, pw = self.wMb[:3, :3], self.wMb[:3, 3]
        return CapsuleSet(A @ Rw.T + pw, B @ Rw.T + pw, R, names)

    def capsules_along(self, Q: np.ndarray):
        """World capsule end points along a path: A, B of shape (N, C, 3)."""
        m, d = self.panda.model, self._data
        N, C = len(Q), len(self._fids)
        A = np.empty((N, C, 3))
        B = np.empty((N, C, 3))
        Rw, pw = self.wMb[:3, :3], self.wMb[:3, 3]
        for k, q in enumerate(Q):
            pin.framesForwardKinematics(m, d, q)
            Rs = np.array([d.oMf[f].rotation for f in self._fids])      # (C, 3, 3)
            ps = np.array([d.oMf[f].translation for f in self._fids])   # (C, 3)
            A[k] = np.einsum('cij,cj->ci', Rs, self._ca) + ps
            B[k] = np.einsum('cij,cj->ci', Rs, self._cb) + ps
        return A @ Rw.T + pw, B @ Rw.T + pw

    def path_clearances(self, Q: np.ndarray) -> Dict[str, np.ndarray]:
        """Clearance [m] per obstacle group and waypoint: dict of (N,) arrays."""
        Q = np.asarray(Q, dtype=float)
        N = len(Q)
        A, B = self.capsules_along(Q)
        r = self._radius
        out: Dict[str, np.ndarray] = {}
        if self._ground_mask.any():
            z = np.minimum(A[..., 2], B[..., 2]) - r
            out['ground'] = z[:, self._ground_mask].min(axis=1)
        body = np.full(N, np.inf)
        if len(self.body):
            d = _segment_distance(A[:, :, None], B[:, :, None], self.body.a[None, None],
                                  self.body.b[None, None])
            body = np.minimum(body, (d - r[None, :, None] - self.body.radius[None, None]).min(axis=(1, 2)))
        if self._box_objs:
            body = np.minimum(body, self._box_clearances(A, B))
        if len(self.body) or self._box_objs:
            out['body'] = body
        if self.limb is not None:
            ups = [self.limb(k) for k in range(N)]
            for key, idx, mask in (('upper_arm', 0, None), ('forearm', 1, self._forearm_mask)):
                if not len(ups[0][idx]):
                    continue
                la = np.array([u[idx].a for u in ups])      # (N, L, 3)
                lb = np.array([u[idx].b for u in ups])
                lr = np.array([u[idx].radius for u in ups])  # (N, L)
                Am, Bm, rm = (A, B, r) if mask is None else (A[:, mask], B[:, mask], r[mask])
                if Am.shape[1] == 0:
                    continue
                d = _segment_distance(Am[:, :, None], Bm[:, :, None], la[:, None], lb[:, None])
                out[key] = (d - rm[None, :, None] - lr[:, None, :]).min(axis=(1, 2))
        return out

    def _box_clearances(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        N, C = A.shape[:2]
        best = np.full(N, np.inf)
        r = self._radius
        margin = self.p.body_clearance + 0.05
        for obj, centre, half_diag in self._box_objs:
            # Lower bound: segment-to-box-centre distance minus the box's half diagonal.
            lb = _segment_distance(A, B, centre, centre) - r[None, :] - half_diag
            best = np.minimum(best, np.where(lb >= margin, lb, np.inf).min(axis=1))
            for k, i in zip(*np.nonzero(lb < margin)):
                R, c = _capsule_transform(A[k, i], B[k, i])
                cap = self._cap_objs[i]
                cap.setTransform(fcl.Transform(R, c))
                d = float(fcl.distance(cap, obj, self._req, fcl.DistanceResult()))
                if d < best[k]:
                    best[k] = d
        return best

    # ----------------------------------------------------------------------------------------
    def platform_box(self) -> Optional[Box]:
        """The mobile platform as a world-frame box (None: no platform / base on the ground)."""
        sx, sy = self.p.platform_size
        h = float(self.wMb[2, 3])
        if sx <= 0 or sy <= 0 or h <= 1e-3:
            return None
        bMp = np.eye(4)
        bMp[:3, 3] = (self.p.platform_offset[0], self.p.platform_offset[1], -0.5 * h)
        return Box(self.wMb @ bMp, np.array([sx, sy, h]), 'platform')

    def platform_clearance(self) -> float:
        """Clearance [m] of the platform from the casualty (static shapes, boxes, limb sweep)."""
        if self._platform is not None:
            return self._platform
        from bioplan_safety.biomech.collision import segment_box_signed_distance

        box = self.platform_box()
        best = np.inf
        if box is not None:
            R, c = box.wMbox[:3, :3], box.wMbox[:3, 3]
            half = 0.5 * box.size
            sets = [self.body] + ([self.limb_sweep] if self.limb_sweep is not None else [])
            for cs in sets:
                if not len(cs):
                    continue
                # cheap reject: bounding-sphere bound of the box against each capsule
                lb = (_segment_distance(cs.a, cs.b, c, c) - cs.radius
                      - float(np.linalg.norm(half)))
                A = (cs.a - c) @ R          # into the platform frame
                B = (cs.b - c) @ R
                for a, b, rad, low in zip(A, B, cs.radius, lb):
                    if low >= min(best, 0.2):
                        best = min(best, low)
                        continue
                    best = min(best, segment_box_signed_distance(a, b, (0.0, 0.0, 0.0), half) - rad)
            if self.boxes:
                obj = fcl.CollisionObject(fcl.Box(*box.size), fcl.Transform(R, c))
                for o, _, _ in self._box_objs:
                    best = min(best, float(fcl.distance(obj, o, self._req, fcl.DistanceResult())))
        self._platform = float(best)
        return self._platform

    def required(self) -> Dict[str, float]:
        return {'ground': self.p.ground_clearance, 'body': self.p.body_clearance,
                'upper_arm': self.p.limb_clearance, 'forearm': self.p.limb_clearance,
                'platform': self.p.platform_clearance}

    def check_path(self, Q: np.ndarray) -> PathClearance:
        """Check a whole joint path (N, 7); the first failing waypoint and the worst slack."""
        need = self.required()
        plat = self.platform_clearance()
        per = {'platform': plat}
        if plat - need['platform'] < 0.0:
            return PathClearance(False, plat - need['platform'], 0, 'platform', per)
        cl = self.path_clearances(Q)
        slack = np.full(len(Q), plat - need['platform'])
        worst = np.full(len(Q), 'platform', dtype=object)
        for key, v in cl.items():
            per[key] = float(np.min(v))
            s = v - need[key]
            worse = s < slack
            slack = np.where(worse, s, slack)
            worst[worse] = key
        bad = np.nonzero(slack < 0.0)[0]
        k = int(bad[0]) if len(bad) else -1
        j = k if k >= 0 else int(np.argmin(slack))
        return PathClearance(len(bad) == 0, float(slack.min()), k, str(worst[j]), per)

    def __call__(self, Q: np.ndarray) -> PathClearance:
        return self.check_path(Q)
