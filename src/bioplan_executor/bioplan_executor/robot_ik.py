"""Panda inverse kinematics along a grasp-pose path (ROS-free).

Frames (aMb = pose of frame b in frame a): ``b`` robot base (panda_link0), ``e`` hand TCP,
``g`` grasp frame, ``w`` world/casualty frame. The solver works on TCP targets ``bMe`` in the base
frame; :func:`tcp_targets_from_grasp_path` turns a world grasp path ``wMg`` and a base pose
``wMb`` into them (``bMe = inv(wMb) @ wMg @ gMe``).

Method: damped least squares (Levenberg-Marquardt damping that grows with the squared error)
on the SE(3) log error, Pinocchio kinematics, joint-limit projection after every step and a
null-space pull towards the seed, so that the redundant (7th) degree of freedom does not drift.
Along a path each waypoint is seeded with the previous solution; when a warm start fails the
segment is bisected in SE(3) (continuation) before the waypoint is declared unreachable. Only the
first waypoint gets restarts from several seeds; each restart is tried on the whole path, so a
first solution that leads into a joint limit later does not doom the sample.

A path solution is accepted only when, at every waypoint, the position error is <= the tolerance
(default 1 mm), the orientation error is <= the tolerance (default 0.01 rad), the joints are inside
their limits, no joint moves more than ``max_joint_step`` between consecutive waypoints (no
flips), and an optional collision callback accepts the configuration.

Failure causes (``PathIKResult.cause``): ``'ik'`` (no convergence, or the target is outside the
arm's reach), ``'joint_limits'`` (no convergence while a joint sat at a limit: the solution
would need a joint beyond it), ``'discontinuity'`` (a joint step above the bound), ``'collision'``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, List, Optional, Sequence

import numpy as np
import pinocchio as pin

from .panda import InvalidArgumentError, PandaModel

try:  # FCL for the casualty's non-capsule shapes (torso box)
    import fcl
except ImportError:  # pragma: no cover - python-fcl is in the pinned stack
    fcl = None

__all__ = ['IKParams', 'IKResult', 'PathIKResult', 'IKSolver', 'tcp_targets_from_grasp_path',
           'pose_errors', 'FAILURE_CAUSES', 'segment_distances', 'CollisionParams', 'CapsuleSet',
           'Box', 'RobotCollisionChecker']

FAILURE_CAUSES = ('ik', 'joint_limits', 'collision', 'discontinuity')

#: Collision callback: (waypoint index, q, pin.Data with oMf updated for q) -> (ok, clearance [m]).
CollisionFn = Callable[[int, np.ndarray, pin.Data], 'tuple[bool, float]']


@dataclass
class IKParams:
    """Parameters of the IK solver (defaults: the issue's accuracy bounds)."""

    position_tolerance: float = 1e-3       #: accepted TCP position error [m]
    orientation_tolerance: float = 1e-2    #: accepted TCP orientation error [rad]
    #: the iteration stops at this fraction of the tolerances, so accepted errors are well inside
    convergence_fraction: float = 0.1
    max_iterations: int = 60               #: per target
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
    min_clearance: float = float('inf')  #: smallest collision clearance reported by the callback [m]
    iterations: int = 0                #: LM iterations spent
    restarts: int = 0                  #: first-waypoint seeds tried
    causes_seen: List[str] = field(default_factory=list)  #: failure cause of every restart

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
              ) -> IKResult:
        """Solve one TCP target from a seed.

        Parameters
        ----------
        bMe : (4, 4)
            TCP target in the base frame.
        q_seed : (7,)
            Start configuration (clipped into the limits).
        q_pref : (7,), optional
            Configuration the null-space term pulls towards (default: the seed).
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
        for it in range(1, p.max_iterations + 1):
            pin.framesForwardKinematics(model, data, q)
            M = data.oMf[fid]
            dp = float(np.linalg.norm(M.translation - target.translation))
            dr = float(np.linalg.norm(pin.log3(M.rotation.T @ target.rotation)))
            if dp <= tol_p and dr <= tol_r:
                return IKResult(q, True, dp, dr, it - 1, self._at_limit(q))
            dMi = target.actInv(M)
            err = pin.log6(dMi).vector
            J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL)
            J = pin.Jlog6(dMi) @ J
            e2 = float(err @ self._W @ err)
            lam = p.damping + p.error_damping * e2
            JJt = J @ J.T + lam * eye6
            Jpinv = J.T @ np.linalg.solve(JJt, eye6)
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
        # Out of iterations: still accept what meets the real tolerances.
        ok = dp <= p.position_tolerance and dr <= p.orientation_tolerance
        return IKResult(q, ok, dp, dr, it, self._at_limit(q))

    def _at_limit(self, q: np.ndarray) -> bool:
        eps = 1e-9
        return bool(np.any(q <= self._lo + eps) or np.any(q >= self._hi - eps))

    # ----------------------------------------------------------------------------------------
    def reachable(self, bMe: np.ndarray) -> np.ndarray:
        """Cheap necessary condition per target (N,): the joint-7 origin within the arm's reach."""
        bMe = np.asarray(bMe, dtype=float)
        inv_off = np.linalg.inv(self.panda._tcp_in_j7)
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
        res = self.solve(T, q_prev)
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
            ``collision_fn(k, q, data) -> (ok, clearance)``; ``data.oMf`` holds the frames at q.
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
            if best is None or res.failed_index > best.failed_index:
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
            if collision_fn is not None:
                # solve() left data at the last iterate, which is q
                pin.framesForwardKinematics(self.panda.model, self.data, q)
                ok, clearance = collision_fn(k, q, self.data)
                min_clear = min(min_clear, clearance)
                if not ok:
                    return fail(k, 'collision', f'robot in collision at waypoint {k} '
                                f'(clearance {clearance * 1e3:.1f} mm)')
            Q[k], ep[k], er[k] = q, res.position_error, res.orientation_error
            q_prev = q
        return PathIKResult(True, Q, ep, er, None, -1, 'ok', min_clear, iters)


# --------------------------------------------------------------------------------------------
# Robot-vs-casualty collision checking
# --------------------------------------------------------------------------------------------
def segment_distances(a1: np.ndarray, b1: np.ndarray, a2: np.ndarray, b2: np.ndarray) -> np.ndarray:
    """Distances between segments a1-b1 (n, 3) and a2-b2 (m, 3), all pairs -> (n, m).

    Closest points of two segments (Ericson, Real-Time Collision Detection, 5.1.9), vectorised;
    degenerate segments (points) are handled, so spheres are capsules of zero length.
    """
    a1, b1 = np.asarray(a1, float)[:, None, :], np.asarray(b1, float)[:, None, :]
    a2, b2 = np.asarray(a2, float)[None, :, :], np.asarray(b2, float)[None, :, :]
    d1, d2 = b1 - a1, b2 - a2
    r = a1 - a2
    A = np.sum(d1 * d1, -1)
    E = np.sum(d2 * d2, -1)
    F = np.sum(d2 * r, -1)
    C = np.sum(d1 * r, -1)
    B = np.sum(d1 * d2, -1)
    eps = 1e-12
    A_, E_ = np.broadcast_to(A, B.shape), np.broadcast_to(E, B.shape)
    denom = A_ * E_ - B * B
    with np.errstate(divide='ignore', invalid='ignore'):
        s = np.where(denom > eps, np.clip((B * F - C * E_) / denom, 0.0, 1.0), 0.0)
        s = np.where(A_ > eps, s, 0.0)
        t = np.where(E_ > eps, (B * s + F) / E_, 0.0)
        # t outside [0, 1]: clamp it and recompute s for the clamped t
        t_c = np.clip(t, 0.0, 1.0)
        s = np.where((t != t_c) & (A_ > eps), np.clip((B * t_c - C) / A_, 0.0, 1.0), s)
    t = t_c
    p1 = a1 + d1 * s[..., None]
    p2 = a2 + d2 * t[..., None]
    return np.linalg.norm(p1 - p2, axis=-1)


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
    L = float(np.linalg.norm(d))
    z = d / L if L > 1e-12 else np.array([0.0, 0.0, 1.0])
    x = np.cross(z, [1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z]), 0.5 * (a + b)


class RobotCollisionChecker:
    """Signed clearance of the Panda capsules against the casualty and the ground.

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
    segment-segment distances minus the radii. Against boxes: FCL distance queries, skipped when a
    bounding-sphere bound already proves the clearance. The call signature matches
    ``IKSolver.solve_path``'s ``collision_fn``. Checked at the waypoints only: the path must be
    dense enough (bounded joint steps) for the clearances to cover the motion in between.
    """

    def __init__(self, panda: PandaModel, wMb: np.ndarray, body: CapsuleSet,
                 limb: Optional[Callable[[int], 'tuple[CapsuleSet, CapsuleSet]']] = None,
                 params: Optional[CollisionParams] = None, boxes: Sequence[Box] = (),
                 limb_sweep: Optional[CapsuleSet] = None):
        self.panda = panda
        self.limb_sweep = limb_sweep
        self._platform: Optional[float] = None
        self.wMb = np.asarray(wMb, dtype=float)
        self.body = body
        self.limb = limb
        self.p = params or CollisionParams()
        self.boxes = list(boxes)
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
        self._req = fcl.DistanceRequest(enable_signed_distance=True) if self.boxes else None
        names = [c.link for c in panda.capsules]
        self._ground_mask = np.array([n not in self.p.ground_exempt_links for n in names])
        self._forearm_mask = np.array([n not in self.p.grasp_links for n in names])

    def robot_capsules(self, data: pin.Data) -> CapsuleSet:
        """The robot capsules in the world frame (data.oMf must hold the configuration)."""
        names, A, B, R = self.panda.capsules_from_data(data)
        Rw, pw = self.wMb[:3, :3], self.wMb[:3, 3]
        return CapsuleSet(A @ Rw.T + pw, B @ Rw.T + pw, R, names)

    def clearances(self, k: int, data: pin.Data) -> dict:
        """Clearance [m] (distance minus radii minus nothing) per obstacle group at waypoint k."""
        rc = self.robot_capsules(data)
        out = {}
        z = np.minimum(rc.a[:, 2], rc.b[:, 2]) - rc.radius
        out['ground'] = float(np.min(z[self._ground_mask])) if self._ground_mask.any() else np.inf
        if len(self.body):
            d = segment_distances(rc.a, rc.b, self.body.a, self.body.b)
            out['body'] = float(np.min(d - rc.radius[:, None] - self.body.radius[None, :]))
        if self._box_objs:
            out['body'] = min(out.get('body', np.inf), self._box_clearance(rc))
        if self.limb is not None:
            upper, fore = self.limb(k)
            if len(upper):
                d = segment_distances(rc.a, rc.b, upper.a, upper.b)
                out['upper_arm'] = float(np.min(d - rc.radius[:, None] - upper.radius[None, :]))
            if len(fore) and self._forearm_mask.any():
                m = self._forearm_mask
                d = segment_distances(rc.a[m], rc.b[m], fore.a, fore.b)
                out['forearm'] = float(np.min(d - rc.radius[m][:, None] - fore.radius[None, :]))
        return out

    def _box_clearance(self, rc: CapsuleSet) -> float:
        best = np.inf
        centres = np.array([c for _, c, _ in self._box_objs])
        # Lower bound: segment-to-box-centre distance minus the box's half diagonal.
        lb = (segment_distances(rc.a, rc.b, centres, centres) - rc.radius[:, None]
              - np.array([r for _, _, r in self._box_objs])[None, :])
        for j, (obj, _, _) in enumerate(self._box_objs):
            for i in range(len(rc)):
                if lb[i, j] >= min(best, self.p.body_clearance + 0.05):
                    best = min(best, lb[i, j])
                    continue
                R, c = _capsule_transform(rc.a[i], rc.b[i])
                cap = self._cap_objs[i]
                cap.setTransform(fcl.Transform(R, c))
                d = fcl.distance(cap, obj, self._req, fcl.DistanceResult())
                best = min(best, float(d))
        return best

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
                A = (cs.a - c) @ R          # into the platform frame
                B = (cs.b - c) @ R
                for a, b, r in zip(A, B, cs.radius):
                    best = min(best, segment_box_signed_distance(a, b, (0.0, 0.0, 0.0), half) - r)
            if self.boxes:
                obj = fcl.CollisionObject(fcl.Box(*box.size), fcl.Transform(R, c))
                for o, _, _ in self._box_objs:
                    best = min(best, float(fcl.distance(obj, o, self._req, fcl.DistanceResult())))
        self._platform = float(best)
        return self._platform

    def __call__(self, k: int, q: np.ndarray, data: pin.Data):
        """(ok, smallest clearance above the required one [m]) at waypoint k."""
        plat = self.platform_clearance() - self.p.platform_clearance
        if plat < 0.0:
            return False, float(plat)
        c = self.clearances(k, data)
        need = {'ground': self.p.ground_clearance, 'body': self.p.body_clearance,
                'upper_arm': self.p.limb_clearance, 'forearm': self.p.limb_clearance}
        slack = min(min((v - need[key] for key, v in c.items()), default=np.inf), plat)
        return slack >= 0.0, float(slack)
