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
(:class:`robot.collision.RobotCollisionChecker`: Panda capsules vs body, limb except at the
grasp, ground, and the mobile platform vs the casualty).

Failure causes (``PathIKResult.cause``): ``'ik'`` (no convergence, or the target is outside the
arm's reach), ``'joint_limits'`` (no convergence while a joint sat at a limit: the solution
would need a joint beyond it), ``'discontinuity'`` (a joint step above the bound), ``'collision'``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable, List, Optional

import numpy as np
import pinocchio as pin

from bioplan_safety.robot.panda import InvalidArgumentError, PandaModel

if TYPE_CHECKING:  # the callback's result type only (robot.collision does not need the IK)
    from bioplan_executor.robot.collision import PathClearance

__all__ = ['IKParams', 'IKResult', 'PathIKResult', 'IKSolver', 'tcp_targets_from_grasp_path',
           'pose_errors', 'FAILURE_CAUSES']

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

    def __post_init__(self) -> None:
        self.validate()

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
