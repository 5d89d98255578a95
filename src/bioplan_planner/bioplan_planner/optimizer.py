"""Stage 2 of the paper's Algorithm 1: trajectory optimisation of the MP path with SLSQP (ROS-free).

Problem (paper Sec. III, Eq. 1 restricted to the limb):

    minimise_{theta_1..theta_{K-2}}  sum_i  c_p |p_i - p_{i-1}| + c_o angle(R_{i-1}^T R_i)
    subject to   lower <= theta_i <= upper                          (range of motion: bounds)
                 clearance(theta_i) >= clearance_buffer              (collision, every waypoint)
                 1 - value_k(theta_i) / limit_k >= m_min + buffer    (each force limit k)

with the endpoints fixed.  The waypoints are the MP path resampled to at least ``waypoints``
points *keeping every MP vertex*, so the initial guess is exactly the MP path (feasible).

Smoothness and gradients
------------------------
* objective: :func:`objective.smooth_segment_costs` (``|x| -> sqrt(x^2 + eps^2) - eps``, smooth
  at zero-length segments); gradient by central differences of the *forward kinematics only*,
  batched: every waypoint and joint is perturbed at once (``10 * (K - 2)`` poses in one
  vectorised FK call) and only the two segments adjacent to the perturbed waypoint are
  re-evaluated.  That is exact up to O(h^2) and costs one FK batch, not ``5 (K - 2)`` full
  objective evaluations.
* force constraints: the per-limit ratios of the chosen model, smooth wherever the prediction is
  defined; Jacobian by central differences with one batched force solve over all perturbed
  waypoints (each waypoint's constraints depend on its own joints only: block diagonal);
  ill-posed predictions are clipped to a finite value (-10) for the optimiser.
* collision: the body clearance (closed-form signed distances, continuous), forward differences
  per waypoint (6 evaluations each).

Acceptance (never worse, never less safe than the input)
-------------------------------------------------------
The optimised path is re-checked densely (no joint moves more than ``resolution`` between two
checked configurations) with the *exact* validity test of the motion planner, and its dense cost
is compared with the input's.  Segments that fail the re-check get their midpoint inserted as a
new waypoint and SLSQP runs again from there (``refine_rounds``); as a last resort the optimised
path is blended back towards the input (``x = (1-a) x_in + a x_opt``, a = 1/2, 1/4).  If nothing
passes, or nothing is shorter, the input path is returned unchanged with the reason.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np
from scipy.optimize import minimize

from .objective import PathCost, dense_path, path_cost, smooth_segment_costs

__all__ = ['TOProblem', 'TOConfig', 'TOResult', 'optimize_path', 'resample_keeping_vertices',
           'dense_check']


class TOProblem(Protocol):
    """What the optimiser needs (a superset of :class:`mp.LimbProblem`)."""

    lower: np.ndarray
    upper: np.ndarray

    def fk(self, thetas: np.ndarray) -> np.ndarray:
        """Grasp poses ``(N, n) -> (N, 4, 4)``."""

    def valid_batch(self, thetas: np.ndarray) -> np.ndarray:
        """Exact validity ``(N, n) -> bool (N,)``."""

    def force_ratios(self, thetas: np.ndarray) -> np.ndarray:
        """``value_k / limit_k`` per limit, ``(N, n) -> (N, L)``; +inf where undefined."""

    def clearance(self, thetas: np.ndarray) -> np.ndarray:
        """Collision clearance [m] (>= 0 exactly when collision-free), ``(N, n) -> (N,)``."""

    @property
    def min_force_margin(self) -> float:
        """A state is force-safe when ``1 - ratio > min_force_margin`` for every limit."""


@dataclass(frozen=True)
class TOConfig:
    """Trajectory-optimisation settings.

    Parameters
    ----------
    time_budget : float
        Wall-time limit [s] for everything (SLSQP runs, refinements, re-checks).
    waypoints : int
        Minimum number of waypoints (the MP vertices are always kept).
    max_iter : int
        SLSQP iterations per run.
    ftol : float
        SLSQP's precision goal on the objective.
    clearance_buffer : float
        Extra clearance required at the waypoints [m], so that the path between waypoints
        (not constrained) keeps its clearance.
    margin_buffer : float
        Extra force margin required at the waypoints (fraction of the limits), same reason.
    clearance_scale : float
        Factor applied to the clearance constraint [1/m] so it is of the order of the force
        ratios (SLSQP's merit function mixes constraints).
    clearance_cap : float
        The clearance constraint is ``min(clearance, cap) >= buffer`` [m]: equivalent, and
        waypoints farther than ``cap`` from everything need no finite differences.
    margin_cap : float
        The same for the force constraints: ``min(1 - ratio - required, cap) >= 0``.
    refine_rounds : int
        Re-optimisations after inserting midpoints of segments that failed the re-check.
    eps : float
        Smoothing width of the objective's norms [m, rad].
    fd_step : float
        Finite-difference step [rad].
    resolution : float
        Dense re-check step: largest change of any joint between checked points [rad].
    c_p, c_o : float
        Objective weights.
    """

    time_budget: float = 1.0
    waypoints: int = 20
    max_iter: int = 100
    ftol: float = 1e-5
    clearance_buffer: float = 0.004
    margin_buffer: float = 0.02
    clearance_scale: float = 20.0
    clearance_cap: float = 0.03
    margin_cap: float = 0.3
    refine_rounds: int = 2
    eps: float = 1e-4
    fd_step: float = 1e-6
    resolution: float = math.radians(1.0)
    c_p: float = 1.0
    c_o: float = 1.0


@dataclass
class TOResult:
    """Outcome of :func:`optimize_path`.

    Attributes
    ----------
    path : ndarray, shape (K, n)
        The returned path: the optimised one when ``improved``, else the input path.
    improved : bool
        True when the optimised path passed the dense re-check and is shorter.
    status : str
        'improved', 'no_improvement', 'recheck_failed', 'slsqp_failed', 'error', 'trivial'.
    message : str
        Human readable: what SLSQP said, what the re-check found.
    time : float
        Wall time [s].
    iterations : int
        SLSQP iterations over all runs.
    cost, input_cost : PathCost
        Dense cost of the returned path and of the input path.
    slsqp_success : bool
        SLSQP's own convergence flag of the last run.
    """

    path: np.ndarray
    improved: bool
    status: str
    message: str
    time: float
    iterations: int
    cost: PathCost
    input_cost: PathCost
    slsqp_success: bool = False
    rounds: list = field(default_factory=list)


def resample_keeping_vertices(path: np.ndarray, n_min: int) -> np.ndarray:
    """Insert points on the straight segments of ``path`` until it has >= ``n_min`` points.

    The extra points go to the segments in proportion to their length (largest joint change),
    every original vertex is kept, so the resampled polyline is the same curve.

    Parameters
    ----------
    path : ndarray, shape (K, n)
    n_min : int

    Returns
    -------
    ndarray, shape (max(K, n_min), n)
    """
    path = np.asarray(path, float)
    K = len(path)
    if K >= n_min or K < 2:
        return path.copy()
    seg = np.max(np.abs(np.diff(path, axis=0)), axis=1)
    total = float(seg.sum())
    extra = n_min - K
    if total <= 0:
        alloc = np.zeros(K - 1, int)
        alloc[0] = extra
    else:
        # largest-remainder apportionment of the extra points
        quota = extra * seg / total
        alloc = np.floor(quota).astype(int)
        rest = extra - int(alloc.sum())
        order = np.argsort(-(quota - alloc))
        alloc[order[:rest]] += 1
    out = [path[:1]]
    for a, b, k in zip(path[:-1], path[1:], alloc):
        t = np.arange(1, k + 2, dtype=float)[:, None] / (k + 1)
        out.append(a + t * (b - a))
    return np.concatenate(out, axis=0)


def dense_check(problem: TOProblem, path: np.ndarray, resolution: float
                ) -> tuple[bool, np.ndarray]:
    """Exact validity of a path sampled densely between its waypoints.

    Returns
    -------
    (bool, ndarray)
        Whether every sample is valid, and the indices of the segments (between waypoints
        ``i`` and ``i + 1``) containing an invalid sample.
    """
    bad_segments = []
    ok_all = True
    for i, (a, b) in enumerate(zip(path[:-1], path[1:])):
        pts = dense_path(np.stack([a, b]), resolution)
        if not np.all(problem.valid_batch(pts)):
            bad_segments.append(i)
            ok_all = False
    return ok_all, np.asarray(bad_segments, int)


def _dense_cost(problem: TOProblem, path: np.ndarray, cfg: TOConfig) -> PathCost:
    return path_cost(problem.fk(dense_path(path, cfg.resolution)), cfg.c_p, cfg.c_o)


class _SlsqpFunctions:
    """Objective, constraints and their derivatives for fixed endpoints (cached per x)."""

    def __init__(self, problem: TOProblem, start: np.ndarray, goal: np.ndarray, M: int,
                 cfg: TOConfig):
        self.p = problem
        self.start, self.goal = start, goal
        self.M = M
        self.n = start.size
        self.cfg = cfg
        self._key = None
        self._poses = None
        self._ckey = None
        self._cval = None
        self.evals = 0

    def _full(self, x: np.ndarray) -> np.ndarray:
        return np.vstack([self.start, x.reshape(self.M, self.n), self.goal])

    def _fk_full(self, x: np.ndarray) -> np.ndarray:
        key = x.tobytes()
        if key != self._key:
            self._key = key
            self._poses = self.p.fk(self._full(x))
        return self._poses

    def f(self, x: np.ndarray) -> float:
        self.evals += 1
        T = self._fk_full(x)
        return float(np.sum(smooth_segment_costs(T[:-1], T[1:], self.cfg.c_p, self.cfg.c_o,
                                                 self.cfg.eps)))

    def grad(self, x: np.ndarray) -> np.ndarray:
        M, n, h, cfg = self.M, self.n, self.cfg.fd_step, self.cfg
        T = self._fk_full(x)
        th = x.reshape(M, n)
        # (M, n, 2, n): waypoint i, joint j, sign +/- , configuration
        pert = np.repeat(th[:, None, None, :], n, axis=1).repeat(2, axis=2)
        idx = np.arange(n)
        pert[:, idx, 0, idx] += h
        pert[:, idx, 1, idx] -= h
        Tp = self.p.fk(pert.reshape(-1, n)).reshape(M, n, 2, 4, 4)
        prev = T[:-2][:, None, None]     # neighbour before interior waypoint i (index i)
        nxt = T[2:][:, None, None]       # neighbour after
        c = (smooth_segment_costs(prev, Tp, cfg.c_p, cfg.c_o, cfg.eps)
             + smooth_segment_costs(Tp, nxt, cfg.c_p, cfg.c_o, cfg.eps))
        return ((c[:, :, 0] - c[:, :, 1]) / (2.0 * h)).reshape(-1)

    # constraints: [force (M*L), clearance (M)], each >= 0
    def set_thresholds(self, x0: np.ndarray) -> None:
        """Per-waypoint requirements, relaxed where the initial path is closer than the buffer.

        The initial path is valid but may pass closer than ``buffer`` to an obstacle or a
        limit; asking more than it has would make SLSQP start infeasible and spend its first
        iterations (and cost) restoring a buffer the input never had.
        """
        th = x0.reshape(self.M, self.n)
        m_min = self.p.min_force_margin
        margin0 = 1.0 - self.p.force_ratios(th)                      # (M, L)
        self.m_req = np.minimum(m_min + self.cfg.margin_buffer, np.maximum(margin0, m_min))
        c0 = self.p.clearance(th)
        self.c_req = np.minimum(self.cfg.clearance_buffer, np.maximum(c0, 0.0))

    def _force_g(self, th: np.ndarray, req: np.ndarray) -> np.ndarray:
        # Capped like the clearance: the same constraint, zero gradient far from the limits.
        g = np.minimum(1.0 - self.p.force_ratios(th) - req, self.cfg.margin_cap)
        return np.where(np.isfinite(g), np.maximum(g, -10.0), -10.0)

    def _clear_raw(self, th: np.ndarray) -> np.ndarray:
        return self.p.clearance(th)

    def _clear_g(self, c: np.ndarray, req: np.ndarray) -> np.ndarray:
        # Capped: min(c, cap) >= req is the same constraint as c >= req, and its gradient is
        # exactly 0 far from obstacles, where no finite differences are then needed.
        return self.cfg.clearance_scale * (np.minimum(c, self.cfg.clearance_cap) - req)

    def cons(self, x: np.ndarray) -> np.ndarray:
        key = x.tobytes()
        if key != self._ckey:
            th = x.reshape(self.M, self.n)
            self._ckey = key
            self._cval = np.concatenate([self._force_g(th, self.m_req).reshape(-1),
                                         self._clear_g(self._clear_raw(th), self.c_req)])
        return self._cval

    def cons_jac(self, x: np.ndarray) -> np.ndarray:
        M, n, h = self.M, self.n, self.cfg.fd_step
        th = x.reshape(M, n)
        idx = np.arange(n)
        L = self.m_req.shape[1]
        c_all = self.cons(x)
        g_force = c_all[:M * L].reshape(M, L)
        dF = np.zeros((M, n, L))
        # Central differences of the force constraints, only at waypoints below the cap.
        near_f = np.nonzero(np.any(g_force < self.cfg.margin_cap - 1e-9, axis=1))[0]
        if near_f.size:
            k = near_f.size
            pert = np.repeat(th[near_f][:, None, None, :], n, axis=1).repeat(2, axis=2)
            pert[:, idx, 0, idx] += h
            pert[:, idx, 1, idx] -= h
            req = np.repeat(self.m_req[near_f][:, None, None, :], n, axis=1).repeat(2, axis=2)
            gp = self._force_g(pert.reshape(-1, n), req.reshape(-1, L)).reshape(k, n, 2, L)
            dF[near_f] = (gp[:, :, 0] - gp[:, :, 1]) / (2.0 * h)
        # Forward differences on the clearance, only where it is below the cap (a step of h
        # rad moves no point of the arm more than ~h * 0.5 m).
        c0 = self._clear_raw(th)
        near = np.nonzero(c0 < self.cfg.clearance_cap + 10.0 * h)[0]
        dC = np.zeros((M, n))
        if near.size:
            fw = np.repeat(th[near][:, None, :], n, axis=1)
            fw[:, idx, idx] += h
            c1 = self._clear_raw(fw.reshape(-1, n)).reshape(near.size, n)
            g0 = self._clear_g(c0[near], self.c_req[near])
            g1 = self._clear_g(c1, self.c_req[near][:, None])
            dC[near] = (g1 - g0[:, None]) / h
        J = np.zeros((M * L + M, M * n))
        for i in range(M):
            J[i * L:(i + 1) * L, i * n:(i + 1) * n] = dF[i].T
            J[M * L + i, i * n:(i + 1) * n] = dC[i]
        return J


class _Timeout(Exception):
    pass


def _run_slsqp(problem: TOProblem, path: np.ndarray, cfg: TOConfig, deadline: float):
    """One SLSQP run on the interior waypoints of ``path``.

    Returns
    -------
    (ndarray, OptimizeResult, ndarray or None)
        The final path, SciPy's result, and the cheapest iterate that satisfied every waypoint
        constraint (SLSQP's iterates are not monotone: when the time budget stops it, the last
        iterate may be worse than an earlier one).
    """
    start, goal = path[0], path[-1]
    M, n = len(path) - 2, path.shape[1]
    fun = _SlsqpFunctions(problem, start, goal, M, cfg)
    x0 = path[1:-1].reshape(-1).copy()
    lo = np.tile(np.asarray(problem.lower, float), M)
    hi = np.tile(np.asarray(problem.upper, float), M)
    x0 = np.clip(x0, lo, hi)
    fun.set_thresholds(x0)
    best = {'x': None, 'f': fun.f(x0)}

    def _callback(xk):
        xk = np.clip(np.asarray(xk, float), lo, hi)
        f = fun.f(xk)
        if f < best['f'] and np.min(fun.cons(xk)) >= -1e-9:
            best['x'], best['f'] = xk.copy(), f
        if time.monotonic() > deadline:
            raise StopIteration

    res = minimize(fun.f, x0, jac=fun.grad, method='SLSQP', bounds=list(zip(lo, hi)),
                   constraints=[{'type': 'ineq', 'fun': fun.cons, 'jac': fun.cons_jac}],
                   callback=_callback,
                   options={'maxiter': int(cfg.max_iter), 'ftol': float(cfg.ftol)})
    x = np.clip(np.asarray(res.x, float), lo, hi)

    def _path(v):
        return np.vstack([start, v.reshape(M, n), goal])

    best_path = None
    if best['x'] is not None and not np.array_equal(best['x'], x):
        best_path = _path(best['x'])
    return _path(x), res, best_path


def _insert_midpoints(path: np.ndarray, segments) -> np.ndarray:
    ins = set(int(i) for i in segments)
    rows = []
    for i in range(len(path) - 1):
        rows.append(path[i])
        if i in ins:
            rows.append(0.5 * (path[i] + path[i + 1]))
    rows.append(path[-1])
    return np.asarray(rows)


def optimize_path(problem: TOProblem, path: np.ndarray, config: TOConfig,
                  cancel: Callable[[], bool] | None = None) -> TOResult:
    """Shorten a valid joint-space path with SLSQP, keeping it valid (see module docstring).

    Parameters
    ----------
    problem : TOProblem
    path : ndarray, shape (K, n)
        Valid input path (the MP path), endpoints fixed.
    config : TOConfig
    cancel : callable, optional
        Returns True to stop early (the best verified result so far is kept).

    Returns
    -------
    TOResult
        Never a path that is longer than ``path`` or fails the dense re-check.
    """
    t0 = time.monotonic()
    deadline = t0 + config.time_budget
    path = np.asarray(path, float)
    in_cost = _dense_cost(problem, path, config)

    def _result(p, improved, status, msg, iters, success, rounds):
        cost = _dense_cost(problem, p, config) if improved else in_cost
        return TOResult(p, improved, status, msg, time.monotonic() - t0, iters, cost, in_cost,
                        success, rounds)

    if len(path) < 2 or in_cost.total <= 0.0:
        return _result(path, False, 'trivial', 'nothing to optimise', 0, True, [])

    base = resample_keeping_vertices(path, max(3, config.waypoints))
    current = base
    iters, rounds, success, msg = 0, [], False, ''
    first_opt = None
    recheck_failed = False
    for _ in range(config.refine_rounds + 1):
        if time.monotonic() >= deadline or (cancel is not None and cancel()):
            msg = msg or 'time budget used up before SLSQP could run'
            break
        try:
            opt, res, best = _run_slsqp(problem, current, config, deadline)
        except Exception as exc:  # a bug or a numerical failure: keep the MP path, say why
            return _result(path, False, 'error', f'SLSQP raised {type(exc).__name__}: {exc}',
                           iters, False, rounds)
        nit = int(getattr(res, 'nit', 0))
        iters += nit
        success = bool(res.success)
        msg = f'SLSQP: {res.message} ({nit} it)'
        if first_opt is None:
            first_opt = opt
        opt_ok, opt_bad = None, np.zeros(0, int)
        for label, cand in (('final iterate', opt), ('best feasible iterate', best)):
            if cand is None:
                continue
            ok, bad = dense_check(problem, cand, config.resolution)
            cost = _dense_cost(problem, cand, config)
            rounds.append({'candidate': label, 'waypoints': len(cand),
                           'slsqp_success': success, 'message': str(res.message),
                           'valid': bool(ok), 'bad_segments': int(bad.size),
                           'cost': cost.total})
            if cand is opt:
                opt_ok, opt_bad = ok, bad
            if ok and cost.total < in_cost.total - 1e-9:
                note = '' if cand is opt else f'; {label} kept'
                return _result(cand, True, 'improved', msg + note, iters, success, rounds)
        if opt_ok:
            break   # valid but not shorter: more rounds would start from the same point
        recheck_failed = True
        # Densify where the re-check failed and optimise again from the optimised path.
        current = _insert_midpoints(opt, opt_bad)

    if recheck_failed and first_opt is not None and len(first_opt) == len(base):
        # Last resort: blend the first optimised path back towards the input.
        for a in (0.5, 0.25):
            cand = (1.0 - a) * base + a * first_opt
            ok, _ = dense_check(problem, cand, config.resolution)
            if ok and _dense_cost(problem, cand, config).total < in_cost.total - 1e-9:
                return _result(cand, True, 'improved',
                               f'{msg}; optimised path failed the dense re-check, blend '
                               f'a={a} towards it kept', iters, success, rounds)
    if recheck_failed:
        return _result(path, False, 'recheck_failed',
                       f'{msg}; the optimised path failed the dense re-check '
                       f'(<= {math.degrees(config.resolution):.2g} deg per joint): MP path kept',
                       iters, success, rounds)
    if rounds:
        return _result(path, False, 'no_improvement',
                       f'{msg}; no valid iterate shorter than the input '
                       f'({in_cost.total:.4f}): input kept', iters, success, rounds)
    return _result(path, False, 'slsqp_failed', f'{msg}: MP path kept', iters, success, rounds)
