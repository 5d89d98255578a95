"""Stage 1 of the paper's Algorithm 1: sampling-based motion planning with OMPL (ROS-free).

The state space is the arm's joint space (a ``RealVectorStateSpace`` bounded by the range of
motion).  Everything biomechanical comes from a :class:`LimbProblem`: grasp forward kinematics
and a batched validity test (range of motion, collision, force safety).  This module only knows
OMPL.

OMPL 2 python API (nanobind) notes, checked against ompl 2.0.1:

* states come from ``si.allocState()``; a real-vector state reads as ``state[0:n]`` (a list;
  open slices do not work);
* python subclasses of ``ob.OptimizationObjective`` and ``ob.MotionValidator`` are called from
  C++ (verified by counting calls), ``setCostToGoHeuristic`` does not accept a python callable
  and ``costToGo`` is not virtual: the heuristic therefore lives in ``motionCostHeuristic``,
  which is what BIT* uses for its cost-to-come and cost-to-go estimates;
* ``Planner.solve`` takes a ``ob.PlannerTerminationCondition(fn)`` built from a python callable;
* AIT* and EIT* are compiled into libompl but not exposed by the 2.0.1 python bindings: they are
  listed in :data:`PLANNER_CLASSES` and become available by themselves in a build that binds
  them (:func:`available_planners`); requesting them here raises ``UnknownPlannerError``;
* ``ou.RNG.setSeed`` re-seeds OMPL's seed generator even after sampling started (it logs an
  error saying it might not; two runs with the same seed give the same path, see the tests).

Motion validation: an edge is the straight line in joint space.  It is checked at points no
more than ``resolution`` apart in every joint (default 1 degree, see :class:`MPConfig`), all at
once through ``LimbProblem.valid_batch`` so that the force model runs vectorised.  Using the same
resolution as the final dense re-check means an MP path passes that re-check by construction.

Objective: the paper's grasp-pose path length.  ``motionCost`` integrates it along the edge at the
same resolution (so the cost BIT* reports is the dense length of the returned path) and
``motionCostHeuristic`` returns the chord ``c_p*|dp| + c_o*angle(dR)``, an admissible lower
bound (both terms are metrics), which gives BIT* its informed ordering and pruning.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from .errors import NoSolutionError, UnknownPlannerError
from .objective import dense_path, path_cost

__all__ = [
    'LimbProblem', 'MPConfig', 'MPResult', 'PLANNER_CLASSES', 'available_planners',
    'plan_motion', 'GraspPathObjective', 'chord_lower_bound',
]

# name -> OMPL geometric class name.  Order: the list first.
PLANNER_CLASSES: dict[str, str] = {
    'bitstar': 'BITstar',
    'rrtconnect': 'RRTConnect',
    'rrtstar': 'RRTstar',
    'aitstar': 'AITstar',
    'eitstar': 'EITstar',
    'informedrrtstar': 'InformedRRTstar',
    'sorrtstar': 'SORRTstar',
}
# Not offered: PRM* builds its roadmap in a second C++ thread that calls the python validity
# checker and deadlocks on the GIL (observed); AORRTC reported a zero-cost path for a real
# problem (its cost bookkeeping ignores a python objective).


def _ompl():
    # Imported lazily: importing ompl costs ~0.2 s and prints nanobind leak warnings at exit.
    from ompl import base as ob, geometric as og, util as ou
    global _LOG_SET
    if not _LOG_SET:
        # OMPL's INFO/WARN lines (per batch, per informed sampler) would flood node logs.
        ou.setLogLevel(ou.LOG_ERROR)
        _LOG_SET = True
    return ob, og, ou


_LOG_SET = False


def available_planners() -> list[str]:
    """Planner names of :data:`PLANNER_CLASSES` that this OMPL build's python bindings expose."""
    _, og, _ = _ompl()
    return [name for name, cls in PLANNER_CLASSES.items() if hasattr(og, cls)]


class LimbProblem(Protocol):
    """What the motion planner needs to know about the arm.

    Attributes
    ----------
    lower, upper : ndarray, shape (n,)
        Range of motion [rad].
    """

    lower: np.ndarray
    upper: np.ndarray

    def fk(self, thetas: np.ndarray) -> np.ndarray:
        """Grasp poses wMg, ``(N, n) -> (N, 4, 4)``."""

    def valid_batch(self, thetas: np.ndarray) -> np.ndarray:
        """Per-configuration validity, ``(N, n) -> bool (N,)`` (may stop at the first invalid,
        leaving later entries False)."""


@dataclass(frozen=True)
class MPConfig:
    """Motion-planning settings.

    Parameters
    ----------
    planner : str
        Key of :data:`PLANNER_CLASSES` (default BIT*, as in the paper).
    time_budget : float
        Hard wall-time limit [s] (the paper used 120 s; we need a few).
    stall_batches : int
        Early stop: end when the best cost has not improved by more than ``stall_rel_tol``
        (relative) over this many BIT* batches (for RRT*-like planners a batch is
        ``samples_per_batch`` iterations).  Counting batches rather than seconds keeps seeded
        runs reproducible as long as the time budget is not what ends them.  0 disables it.
    stall_rel_tol : float
        Relative improvement that counts as progress.
    samples_per_batch : int
        BIT* batch size (OMPL's default is 100).
    resolution : float
        Edge-check and cost-integration step: the largest change of any joint between two
        checked points [rad].  1 degree moves the grasp at most ~8 mm (0.47 m lever), well
        inside the collision margin, and matches the final dense re-check.
    c_p, c_o : float
        Objective weights (paper: 1, 1).
    """

    planner: str = 'bitstar'
    time_budget: float = 1.5
    stall_batches: int = 3
    stall_rel_tol: float = 0.01
    samples_per_batch: int = 100
    resolution: float = math.radians(1.0)
    c_p: float = 1.0
    c_o: float = 1.0


@dataclass
class MPResult:
    """Outcome of :func:`plan_motion`.

    Attributes
    ----------
    path : ndarray, shape (K, n)
        Waypoints from start to goal (the planner's vertices).
    cost : float
        Dense grasp-path cost of ``path``.
    position_length, orientation_length : float
        Its two terms [m], [rad].
    time : float
        Wall time [s].
    planner_cost : float
        The cost OMPL reports for its solution (equal to ``cost`` up to round-off).
    iterations, batches : int
        Planner progress counters (0 where the planner has none).
    stop_reason : str
        'stall', 'time_budget', 'canceled' or 'planner' (the planner returned by itself).
    edges_checked, states_checked : int
        Calls of the motion validator and configurations it checked.
    motion_cost_calls, heuristic_calls : int
        Calls of the objective's ``motionCost`` and ``motionCostHeuristic`` from OMPL.
    """

    path: np.ndarray
    cost: float
    position_length: float
    orientation_length: float
    time: float
    planner_cost: float
    iterations: int
    batches: int
    stop_reason: str
    edges_checked: int = 0
    states_checked: int = 0
    motion_cost_calls: int = 0
    heuristic_calls: int = 0


def _make_objective_class(ob):
    class _GraspPathObjective(ob.OptimizationObjective):
        """OMPL objective: grasp-pose path length, dense along each edge."""

        def __init__(self, si, problem: LimbProblem, n: int, c_p: float, c_o: float,
                     resolution: float):
            super().__init__(si)
            self._problem = problem
            self._n = n
            self._c_p = float(c_p)
            self._c_o = float(c_o)
            self._res = float(resolution)
            # state values -> (x, y, z, qx, qy, qz, qw); states repeat a lot in BIT*'s queues.
            self._cache: dict[tuple, tuple] = {}
            self.motion_cost_calls = 0
            self.heuristic_calls = 0

        def _pose(self, key: tuple) -> tuple:
            v = self._cache.get(key)
            if v is None:
                if len(self._cache) > 500_000:
                    self._cache.clear()
                T = self._problem.fk(np.asarray(key, float)[None])[0]
                v = tuple(float(x) for x in T[:3, 3]) + tuple(float(x) for x in T[:3, :3].ravel())
                self._cache[key] = v
            return v

        def stateCost(self, s):
            return ob.Cost(0.0)

        def motionCost(self, s1, s2):
            self.motion_cost_calls += 1
            a = np.asarray(s1[0:self._n], float)
            b = np.asarray(s2[0:self._n], float)
            pts = dense_path(np.stack([a, b]), self._res)
            return ob.Cost(path_cost(self._problem.fk(pts), self._c_p, self._c_o).total)

        def motionCostHeuristic(self, s1, s2):
            self.heuristic_calls += 1
            ka = tuple(s1[0:self._n])
            kb = tuple(s2[0:self._n])
            if ka == kb:
                # Exactly 0: BIT* prunes an in-tree vertex v when g(v) + h(v, goal) > g(goal),
                # so h(goal, goal) > 0 prunes the goal itself (issue 16).
                return ob.Cost(0.0)
            return ob.Cost(chord_lower_bound(self._pose(ka), self._pose(kb), self._c_p, self._c_o))

    return _GraspPathObjective


# Slack that keeps the chord below motionCost under round-off: the two are computed from
# different forward-kinematics calls (scalar here, batched in motionCost) and summed in different
# orders; a heuristic above the true cost, even by one ulp, lets BIT* prune a vertex of its own
# best path (issue 16).  1e-9 relative is far below anything that changes BIT*'s ordering.
HEURISTIC_REL_SLACK = 1e-9
HEURISTIC_ABS_SLACK = 1e-12


def chord_lower_bound(pa: tuple, pb: tuple, c_p: float, c_o: float) -> float:
    """Admissible chord ``c_p*|p_b - p_a| + c_o*angle(R_a^T R_b)`` of two cached grasp poses.

    Parameters
    ----------
    pa, pb : tuple of 12 floats
        ``(x, y, z, r00, r01, ..., r22)``: position and row-major rotation of wMg.
    c_p, c_o : float
        Weights.

    Returns
    -------
    float
        The chord lowered by :data:`HEURISTIC_REL_SLACK` and :data:`HEURISTIC_ABS_SLACK` (never
        below 0), so that it stays at or below :func:`objective.path_cost` of any dense path
        between the two poses despite round-off.  The angle is ``atan2(|skew|, cos)`` of
        ``R_a^T R_b`` (:func:`objective.rotation_angle`): exactly 0 for equal rotations, where
        ``2*acos(|q_a . q_b|)`` returns ~3e-8 for a quaternion whose norm rounds below 1.
    """
    d = math.sqrt((pb[0] - pa[0]) ** 2 + (pb[1] - pa[1]) ** 2 + (pb[2] - pa[2]) ** 2)
    a, b = pa[3:], pb[3:]
    # M = R_a^T R_b: M[i][j] = sum_k a[3k+i] * b[3k+j]
    def m(i, j):
        return a[i] * b[j] + a[3 + i] * b[3 + j] + a[6 + i] * b[6 + j]
    vx = m(2, 1) - m(1, 2)
    vy = m(0, 2) - m(2, 0)
    vz = m(1, 0) - m(0, 1)
    ang = math.atan2(0.5 * math.sqrt(vx * vx + vy * vy + vz * vz),
                     0.5 * (m(0, 0) + m(1, 1) + m(2, 2) - 1.0))
    h = c_p * d + c_o * ang
    return max(0.0, h * (1.0 - HEURISTIC_REL_SLACK) - HEURISTIC_ABS_SLACK)


def GraspPathObjective(si, problem: LimbProblem, n: int, c_p: float = 1.0, c_o: float = 1.0,
                       resolution: float = math.radians(1.0)):
    """Build the OMPL optimisation objective of the grasp-pose path length.

    Parameters
    ----------
    si : ompl.base.SpaceInformation
    problem : LimbProblem
        Provides the grasp forward kinematics.
    n : int
        Number of joints.
    c_p, c_o : float
        Weights.
    resolution : float
        Per-joint step used to integrate the cost along an edge [rad].

    Returns
    -------
    ompl.base.OptimizationObjective
    """
    ob, _, _ = _ompl()
    return _make_objective_class(ob)(si, problem, n, c_p, c_o, resolution)


def _make_motion_validator_class(ob):
    class _BatchMotionValidator(ob.MotionValidator):
        """Straight joint-space edge, checked at <= resolution per joint, in one batch."""

        def __init__(self, si, problem: LimbProblem, n: int, resolution: float):
            super().__init__(si)
            self._problem = problem
            self._n = n
            self._res = float(resolution)
            self.calls = 0
            self.states_checked = 0

        def checkMotion(self, s1, s2):
            # OMPL's contract: s1 is already known valid; check everything after it.
            self.calls += 1
            a = np.asarray(s1[0:self._n], float)
            b = np.asarray(s2[0:self._n], float)
            pts = dense_path(np.stack([a, b]), self._res)[1:]
            # Bisection order finds a blocked edge with fewer checks when the batch stops early.
            pts = pts[_bisection_order(len(pts))]
            self.states_checked += len(pts)
            return bool(np.all(self._problem.valid_batch(pts)))

    return _BatchMotionValidator


_ORDER_CACHE: dict[int, np.ndarray] = {}


def _bisection_order(k: int) -> np.ndarray:
    """Indices 0..k-1, the edge's end first, then coarse-to-fine (by the lowest set bit of
    i + 1), so that a batch that stops at its first invalid point meets it early."""
    order = _ORDER_CACHE.get(k)
    if order is None:
        rest = sorted(range(k - 1), key=lambda i: (-((i + 1) & -(i + 1)), i))
        order = np.asarray([k - 1] + rest, dtype=int)
        _ORDER_CACHE[k] = order
    return order


def _set_seed(ou, seed: int | None) -> None:
    if seed is None or seed < 0:
        return
    level = ou.getLogLevel()
    # setSeed logs an error once sampling has started in this process, although re-seeding
    # the generator does make the following runs deterministic (tested).
    ou.setLogLevel(ou.LOG_NONE)
    try:
        ou.RNG.setSeed(int(seed) % (2**31 - 2) + 1)
    finally:
        ou.setLogLevel(level)


def plan_motion(problem: LimbProblem, start: np.ndarray, goal: np.ndarray, config: MPConfig,
                seed: int | None = None,
                cancel: Callable[[], bool] | None = None) -> MPResult:
    """Plan a valid joint-space path from ``start`` to ``goal`` minimising the grasp path length.

    Parameters
    ----------
    problem : LimbProblem
    start, goal : ndarray, shape (n,)
        Valid configurations (the caller checks and reports invalid ones).
    config : MPConfig
    seed : int, optional
        >= 0 re-seeds OMPL's random generator for a reproducible run.
    cancel : callable, optional
        Returns True to abort (e.g. node shutdown); treated like the end of the budget.

    Returns
    -------
    MPResult

    Raises
    ------
    UnknownPlannerError
        ``config.planner`` is not available.
    NoSolutionError
        No exact solution within the budget.
    """
    ob, og, ou = _ompl()
    name = config.planner.lower()
    cls_name = PLANNER_CLASSES.get(name)
    if cls_name is None or not hasattr(og, cls_name):
        raise UnknownPlannerError(
            f'planner {config.planner!r} is not available; available: {available_planners()}'
            + ('' if cls_name is None else
               f' ({cls_name} exists in OMPL but the installed python bindings do not expose it)'))

    start = np.asarray(start, float)
    goal = np.asarray(goal, float)
    n = start.size
    t0 = time.monotonic()
    _set_seed(ou, seed)

    space = ob.RealVectorStateSpace(n)
    bounds = ob.RealVectorBounds(n)
    for i in range(n):
        bounds.setLow(i, float(problem.lower[i]))
        bounds.setHigh(i, float(problem.upper[i]))
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)

    def _valid(state) -> bool:
        return bool(problem.valid_batch(np.asarray(state[0:n], float)[None])[0])

    si.setStateValidityChecker(_valid)
    mv = _make_motion_validator_class(ob)(si, problem, n, config.resolution)
    si.setMotionValidator(mv)
    si.setup()

    objective = GraspPathObjective(si, problem, n, config.c_p, config.c_o, config.resolution)
    pdef = ob.ProblemDefinition(si)
    s, g = si.allocState(), si.allocState()
    for i in range(n):
        s[i] = float(start[i])
        g[i] = float(goal[i])
    pdef.setStartAndGoalStates(s, g)
    pdef.setOptimizationObjective(objective)

    planner = getattr(og, cls_name)(si)
    if name == 'bitstar':
        planner.setSamplesPerBatch(int(config.samples_per_batch))
    if hasattr(planner, 'setRange') and name in ('rrtconnect', 'rrtstar', 'informedrrtstar',
                                                 'sorrtstar'):
        # Step of the tree extension: a fifth of the joint-space diagonal, OMPL's own default
        # heuristic, spelled out so it does not depend on the (python-invisible) setup order.
        planner.setRange(0.2 * si.getMaximumExtent())
    planner.setProblemDefinition(pdef)
    planner.setup()

    has_best = hasattr(planner, 'bestCost')
    has_batches = hasattr(planner, 'numBatches')
    has_iters = hasattr(planner, 'numIterations')
    state = {'stop': 'planner', 'tick': -1, 'best': math.inf, 'last_improve_tick': 0}

    def _progress_tick() -> int:
        if has_batches:
            return planner.numBatches()
        if has_iters:
            return planner.numIterations() // max(1, config.samples_per_batch)
        return int((time.monotonic() - t0) / 0.1)   # planners without counters: 0.1 s ticks

    def _terminate() -> bool:
        if time.monotonic() - t0 >= config.time_budget:
            state['stop'] = 'time_budget'
            return True
        if cancel is not None and cancel():
            state['stop'] = 'canceled'
            return True
        if config.stall_batches <= 0 or not has_best:
            return False
        tick = _progress_tick()
        if tick == state['tick']:
            return False
        state['tick'] = tick
        best = planner.bestCost().value()
        if not math.isfinite(best):
            state['last_improve_tick'] = tick
            return False
        if best < state['best'] * (1.0 - config.stall_rel_tol):
            state['best'] = best
            state['last_improve_tick'] = tick
            return False
        if tick - state['last_improve_tick'] >= config.stall_batches:
            state['stop'] = 'stall'
            return True
        return False

    status = planner.solve(ob.PlannerTerminationCondition(_terminate))
    elapsed = time.monotonic() - t0
    exact = pdef.hasExactSolution()
    if not exact:
        raise NoSolutionError(
            f'{cls_name} found no exact solution in {elapsed:.2f} s (budget '
            f'{config.time_budget:.2f} s, status: {status}, edges checked: {mv.calls})')

    sol = pdef.getSolutionPath()
    path = np.array([sol.getState(i)[0:n] for i in range(sol.getStateCount())], float)
    # OMPL copies start/goal into its own states; pin them to the caller's exact values.
    path[0], path[-1] = start, goal
    planner_cost = float(sol.cost(objective).value())
    dense = dense_path(path, config.resolution)
    pc = path_cost(problem.fk(dense), config.c_p, config.c_o)
    return MPResult(
        path=path, cost=pc.total, position_length=pc.position, orientation_length=pc.orientation,
        time=elapsed, planner_cost=planner_cost,
        iterations=planner.numIterations() if has_iters else 0,
        batches=planner.numBatches() if has_batches else 0,
        stop_reason=state['stop'], edges_checked=mv.calls, states_checked=mv.states_checked,
        motion_cost_calls=objective.motion_cost_calls, heuristic_calls=objective.heuristic_calls)
