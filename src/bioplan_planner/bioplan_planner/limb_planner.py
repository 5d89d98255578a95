"""Biomechanically safe limb path: OMPL motion planning then SLSQP optimisation (ROS-free).

The paper's Algorithm 1, stages 1 and 2, for the casualty's arm of :mod:`bioplan_safety.biomech`:

1. MP (:mod:`.mp`): BIT* (default) in the arm's 5-D joint space bounded by the range of motion;
   a configuration is valid when it is inside the range of motion, collision-free (body, head,
   ground; resting contact allowed) and force-safe under the chosen distribution model with the
   ground-support rule (a limb lying on the ground is carried by the ground).
2. TO (:mod:`.optimizer`): SLSQP on the MP path, same objective and constraints, dense re-check,
   never worse or less safe than the MP path.

Frames: ``world`` is the casualty frame (ground z = 0, z up); grasp poses are ``wMg``.  Joint
vectors follow ``ArmModel.joint_names`` (radians).

"Force-safe" is the core's :func:`evaluate_safety`: every value strictly below its limit, i.e.
margin = min_k (1 - value_k / limit_k) > 0; ``PlannerConfig.min_force_margin`` raises that
threshold (default 0: the paper's strict limits).

Robust planning (``PlannerConfig.mass_uncertainty`` / ``length_uncertainty`` > 0, the
casualty's estimate +- a relative error): :class:`RobustSafetyProblem` makes every state, edge,
TO constraint and re-check use the worst margin over the casualty box (the mass corners are
exact, the reactions being linear in the masses; the length corners are samples; see
:mod:`bioplan_safety.biomech.identify`). Collision stays the nominal arm's. The result reports
the nominal and the worst-case margin side by side; when no path is safe for the whole box,
:func:`plan_limb_path` plans the nominal casualty once more and says in its NoSolutionError whether
that alone would have been plannable.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields, replace
from typing import Callable, Optional, Sequence

import numpy as np

from bioplan_safety.biomech import (
    DEFAULT_FORCE_MODEL, FORCE_MODELS, ArmModel, CollisionModel, SafetyLimits, evaluate_safety,
    evaluate_safety_batch, grasp_pose, grasp_pose_batch,
)
from bioplan_safety.biomech.forces import DEFAULT_GROUND_TOLERANCE
from bioplan_safety.biomech.identify import box_values

from .errors import (GoalInvalidError, InvalidArgumentError, NoSolutionError, StartInvalidError,
                     UnknownModelError, UnknownPlannerError)
from .mp import PLANNER_CLASSES, MPConfig, available_planners, plan_motion
from .objective import PathCost, dense_path, lower_bound
from .optimizer import TOConfig, optimize_path, resample_keeping_vertices

__all__ = ['PlannerConfig', 'SafetyProblem', 'RobustSafetyProblem', 'PathStats', 'PlanResult', 'plan_limb_path',
           'validate_joints', 'DEFAULT_PLANNER', 'DEFAULT_FORCE_MODEL']

DEFAULT_PLANNER = 'bitstar'
_DEG = math.pi / 180.0


@dataclass(frozen=True)
class PlannerConfig:
    """All settings of one planning request (defaults from the paper where it has them).

    Parameters
    ----------
    planner : str
        OMPL planner (``mp.PLANNER_CLASSES``; the paper: BIT*).
    force_model : str
        Distribution model of ``bioplan_safety.biomech.FORCE_MODELS`` (the paper's choice:
        balanced).
    limits : SafetyLimits
        Biomechanical limits (paper Eq. 16).
    min_force_margin : float
        Required margin, in [0, 1): 0 is the paper's "strictly below the limits".
    c_p, c_o : float
        Objective weights [1/m], [1/rad] (paper: 1, 1).
    mp_time_budget, to_time_budget : float
        Wall-time limits of the two stages [s] (the paper allowed 120 s each).
    stall_batches, stall_rel_tol, samples_per_batch : see :class:`mp.MPConfig`.
    resolution : float
        Edge check, cost integration and dense re-check step: largest change of any joint
        between checked configurations [rad] (1 degree).
    to_enabled : bool
        Run the TO stage.
    to_waypoints, to_max_iter, to_clearance_buffer, to_margin_buffer, to_refine_rounds :
        see :class:`optimizer.TOConfig`.
    contact_tolerance : float
        Resting contact allowed against body and ground [m] (collision model).
    ground_tolerance : float
        Ground-support rule tolerance [m] (force model).
    mass_uncertainty, length_uncertainty : float
        Relative uncertainty of the casualty's segment masses / lengths, [0, 1): > 0 plans for
        the whole box (module docstring).
    """

    planner: str = DEFAULT_PLANNER
    force_model: str = DEFAULT_FORCE_MODEL
    limits: SafetyLimits = field(default_factory=SafetyLimits)
    min_force_margin: float = 0.0
    c_p: float = 1.0
    c_o: float = 1.0
    mp_time_budget: float = 1.5
    to_time_budget: float = 1.0
    stall_batches: int = 3
    stall_rel_tol: float = 0.01
    samples_per_batch: int = 100
    resolution: float = 1.0 * _DEG
    to_enabled: bool = True
    to_waypoints: int = 20
    to_max_iter: int = 100
    to_clearance_buffer: float = 0.004
    to_margin_buffer: float = 0.02
    to_refine_rounds: int = 2
    contact_tolerance: float = 0.01
    ground_tolerance: float = DEFAULT_GROUND_TOLERANCE
    mass_uncertainty: float = 0.0
    length_uncertainty: float = 0.0

    @property
    def robust(self) -> bool:
        return self.mass_uncertainty > 0.0 or self.length_uncertainty > 0.0

    def __post_init__(self) -> None:
        def _pos(name, allow_zero=False):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)
                    and (v >= 0 if allow_zero else v > 0)):
                raise InvalidArgumentError(f'{name} must be a finite number '
                                      f'{">= 0" if allow_zero else "> 0"}, got {v!r}')
        for name in ('mp_time_budget', 'to_time_budget', 'resolution', 'samples_per_batch',
                     'to_waypoints', 'to_max_iter'):
            _pos(name)
        for name in ('c_p', 'c_o', 'stall_rel_tol', 'stall_batches', 'to_clearance_buffer',
                     'to_margin_buffer', 'to_refine_rounds', 'contact_tolerance',
                     'ground_tolerance'):
            _pos(name, allow_zero=True)
        for name in ('mass_uncertainty', 'length_uncertainty'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v < 1.0):
                raise InvalidArgumentError(f'{name} must be in [0, 1), got {v!r}')
        if self.c_p + self.c_o <= 0:
            raise InvalidArgumentError('c_p + c_o must be > 0')
        if not (0.0 <= self.min_force_margin < 1.0):
            raise InvalidArgumentError(f'min_force_margin must be in [0, 1), got {self.min_force_margin}')
        if self.resolution > 10 * _DEG:
            raise InvalidArgumentError('resolution must be <= 10 deg (edges are checked at it)')
        if self.force_model not in FORCE_MODELS:
            raise UnknownModelError(f'unknown force model {self.force_model!r}; '
                               f'known: {", ".join(FORCE_MODELS)}')
        if self.planner.lower() not in PLANNER_CLASSES:
            raise UnknownPlannerError(f'unknown planner {self.planner!r}; '
                                 f'available: {", ".join(available_planners())}')

    def with_overrides(self, **kw) -> 'PlannerConfig':
        """A copy with the given fields replaced (validated); None values are ignored."""
        names = {f.name for f in fields(self)}
        bad = [k for k in kw if k not in names]
        if bad:
            raise InvalidArgumentError(f'unknown planner settings: {bad}')
        return replace(self, **{k: v for k, v in kw.items() if v is not None})

    def mp_config(self) -> MPConfig:
        return MPConfig(planner=self.planner.lower(), time_budget=self.mp_time_budget,
                        stall_batches=self.stall_batches, stall_rel_tol=self.stall_rel_tol,
                        samples_per_batch=self.samples_per_batch, resolution=self.resolution,
                        c_p=self.c_p, c_o=self.c_o)

    def to_config(self) -> TOConfig:
        return TOConfig(time_budget=self.to_time_budget, waypoints=self.to_waypoints,
                        max_iter=self.to_max_iter, clearance_buffer=self.to_clearance_buffer,
                        margin_buffer=self.to_margin_buffer, refine_rounds=self.to_refine_rounds,
                        resolution=self.resolution, c_p=self.c_p, c_o=self.c_o)


class SafetyProblem:
    """The arm, its collision model and a force model, seen as a planning problem.

    Implements :class:`mp.LimbProblem` and :class:`optimizer.TOProblem`.

    Parameters
    ----------
    arm : ArmModel
    force_model : str
    limits : SafetyLimits
    collision : CollisionModel, optional
        Default: ``CollisionModel(arm, contact_tolerance=contact_tolerance)``.
    min_force_margin : float
    contact_tolerance, ground_tolerance : float
    """

    def __init__(self, arm: ArmModel, force_model: str = DEFAULT_FORCE_MODEL,
                 limits: SafetyLimits | None = None, collision: CollisionModel | None = None,
                 min_force_margin: float = 0.0, contact_tolerance: float = 0.01,
                 ground_tolerance: float = DEFAULT_GROUND_TOLERANCE):
        if force_model not in FORCE_MODELS:
            raise UnknownModelError(f'unknown force model {force_model!r}; '
                               f'known: {", ".join(FORCE_MODELS)}')
        self.arm = arm
        self.model = force_model
        self.limits = limits or SafetyLimits()
        self.collision = collision or CollisionModel(arm, contact_tolerance=contact_tolerance)
        self._min_margin = float(min_force_margin)
        self.ground_tolerance = float(ground_tolerance)
        self.lower = np.asarray(arm.lower, float)
        self.upper = np.asarray(arm.upper, float)
        self._lim = np.array([self.limits.shoulder_force_max, self.limits.elbow_force_max,
                              self.limits.elbow_torque_max])
        self.validity_checks = 0

    @property
    def min_force_margin(self) -> float:
        return self._min_margin

    # --- kinematics ------------------------------------------------------------------------
    def fk(self, thetas: np.ndarray) -> np.ndarray:
        """Grasp poses wMg of configurations ``(N, 5) -> (N, 4, 4)``."""
        thetas = np.atleast_2d(thetas)
        if len(thetas) == 1:
            return grasp_pose(self.arm, thetas[0])[None]   # scalar path: 5x faster for one
        return grasp_pose_batch(self.arm, thetas)

    # --- validity --------------------------------------------------------------------------
    def in_rom(self, thetas: np.ndarray) -> np.ndarray:
        thetas = np.atleast_2d(thetas)
        return np.all((thetas >= self.lower - 1e-12) & (thetas <= self.upper + 1e-12), axis=1)

    def force_safe(self, thetas: np.ndarray) -> np.ndarray:
        """Force safety (margin > min_force_margin) of configurations, (N,) bool."""
        thetas = np.atleast_2d(thetas)
        if len(thetas) <= 8:   # the batched solver has ~150 us of fixed cost
            out = np.zeros(len(thetas), bool)
            for i, t in enumerate(thetas):
                s = self._safety(t)
                out[i] = s.safe and s.margin > self._min_margin
            return out
        sb = evaluate_safety_batch(self.arm, thetas, self.model, self.limits,
                                   ground_tolerance=self.ground_tolerance)
        return sb.safe & (sb.margin > self._min_margin)

    def _safety(self, theta):
        return evaluate_safety(self.arm, theta, self.model, self.limits,
                               ground_tolerance=self.ground_tolerance)

    def valid_batch(self, thetas: np.ndarray) -> np.ndarray:
        """Exact validity (ROM, collision, force); stops at the first invalid configuration.

        Collision first: for this arm near the ground it rejects far more often than the force
        model, and it is the cheaper scalar test.
        """
        thetas = np.atleast_2d(np.asarray(thetas, float))
        self.validity_checks += len(thetas)
        out = np.zeros(len(thetas), bool)
        if not np.all(self.in_rom(thetas)):
            return out
        free = self.collision.is_collision_free
        for t in thetas:
            if not free(t):
                return out
        return self.force_safe(thetas)

    # --- smooth constraint values for the optimiser ---------------------------------------------
    def force_ratios(self, thetas: np.ndarray) -> np.ndarray:
        """value_k / limit_k for |r1|, |r2|, |t2|, (N, 3); +inf where the model is ill-posed."""
        sb = evaluate_safety_batch(self.arm, np.atleast_2d(thetas), self.model, self.limits,
                                   ground_tolerance=self.ground_tolerance)
        r = sb.values / self._lim
        return np.where(sb.reactions.well_posed[:, None], r, np.inf)

    def clearance(self, thetas: np.ndarray) -> np.ndarray:
        """Collision clearance [m] (>= 0 exactly when collision-free), (N,).

        The core's :meth:`CollisionModel.clearance_batch` (body pairs vectorised).
        """
        return self.collision.clearance_batch(np.atleast_2d(thetas))

    # --- diagnostics -------------------------------------------------------------------------
    def explain(self, theta: np.ndarray) -> Optional[str]:
        """Why ``theta`` is invalid (None when valid): ROM, collision or force, with numbers."""
        theta = np.asarray(theta, float)
        for i, name in enumerate(self.arm.joint_names):
            if not (self.lower[i] - 1e-12 <= theta[i] <= self.upper[i] + 1e-12):
                return (f'{name} = {math.degrees(theta[i]):.1f} deg is outside its range of '
                        f'motion [{math.degrees(self.lower[i]):.0f}, '
                        f'{math.degrees(self.upper[i]):.0f}] deg')
        if not self.collision.is_collision_free(theta):
            d = self.collision.distances(theta)
            (part, other), sd = min(d.items(), key=lambda kv: kv[1])
            return (f'in collision: {part} penetrates {other} by {-100 * sd:.1f} cm '
                    f'(resting contact up to {100 * self.collision.contact_tolerance:.1f} cm '
                    f'allowed)')
        s = self._safety(theta)
        if not s.safe:
            return f'force-unsafe under {self.model}: {s.reason}'
        if s.margin <= self._min_margin:
            return (f'force margin {s.margin:.3f} under {self.model} is not above the required '
                    f'{self._min_margin:.3f} ({s.limiting})')
        return None


class RobustSafetyProblem(SafetyProblem):
    """:class:`SafetyProblem` whose force check is the worst corner of a casualty box.

    Parameters
    ----------
    arm : the nominal casualty's arm (collision and kinematics)
    mass_uncertainty, length_uncertainty : relative half-widths of the box, [0, 1)
    (the rest as :class:`SafetyProblem`)

    Every force query (states, edges, TO constraints, re-checks, explanations) goes through
    :func:`bioplan_safety.biomech.identify.box_values`: two solves per length corner, since
    the mass corners follow exactly from linearity.
    """

    def __init__(self, arm: ArmModel, force_model: str = DEFAULT_FORCE_MODEL,
                 limits: SafetyLimits | None = None, collision: CollisionModel | None = None,
                 min_force_margin: float = 0.0, contact_tolerance: float = 0.01,
                 ground_tolerance: float = DEFAULT_GROUND_TOLERANCE, *,
                 mass_uncertainty: float = 0.0, length_uncertainty: float = 0.0):
        super().__init__(arm, force_model, limits, collision, min_force_margin,
                         contact_tolerance, ground_tolerance)
        self.mass_uncertainty = float(mass_uncertainty)
        self.length_uncertainty = float(length_uncertainty)

    def box(self, thetas: np.ndarray):
        """:class:`BoxValues` of configurations (N, 5)."""
        return box_values(self.arm, np.atleast_2d(thetas), self.model, self.limits,
                          mass_uncertainty=self.mass_uncertainty,
                          length_uncertainty=self.length_uncertainty,
                          ground_tolerance=self.ground_tolerance)

    def force_safe(self, thetas: np.ndarray) -> np.ndarray:
        margin = self.box(thetas).margin
        return np.isfinite(margin) & (margin > 0.0) & (margin > self._min_margin)

    def force_ratios(self, thetas: np.ndarray) -> np.ndarray:
        return self.box(thetas).ratios

    def margins(self, thetas: np.ndarray) -> np.ndarray:
        """Worst-case margin over the box, (N,)."""
        return self.box(thetas).margin

    def explain(self, theta: np.ndarray) -> Optional[str]:
        why = super().explain(theta)   # ROM, collision, the nominal casualty's forces
        if why is not None:
            return why
        margin = float(self.box(np.asarray(theta, float)[None]).margin[0])
        if not margin > self._min_margin:
            return (f'force-unsafe under {self.model} for part of the casualty box (masses '
                    f'+-{100 * self.mass_uncertainty:g} %, lengths '
                    f'+-{100 * self.length_uncertainty:g} %): worst-case margin {margin:.3f}')
        return None


@dataclass
class PathStats:
    """Length and time of one stage's path (dense grasp-path measure)."""

    cost: float = 0.0
    position_length: float = 0.0      # [m]
    orientation_length: float = 0.0   # [rad]
    time: float = 0.0                 # [s]

    @classmethod
    def of(cls, pc: PathCost, t: float) -> 'PathStats':
        return cls(pc.total, pc.position, pc.orientation, float(t))


@dataclass
class PlanResult:
    """A planned limb path and everything reported about it.

    Attributes
    ----------
    path : ndarray (K, 5)
        The returned path: TO's when it improved, else MP's.
    mp_path : ndarray (K_mp, 5)
    mp, to : PathStats
        Lengths/times of the MP path and of the returned path after TO (``to`` equals the MP
        lengths when TO did not improve, with TO's own time).
    to_improved : bool
    to_status, to_message : str
    grasp_poses : ndarray (K, 4, 4)
        wMg per waypoint.
    force_margins : ndarray (K,)
        Margin of the force model per waypoint (1 - value/limit, min over limits).
    min_force_margin : float
        Minimum over a dense re-check of ``path`` (<= ``resolution`` per joint).
    min_clearance : float
        Minimum collision clearance over the dense re-check [m].
    dense_valid : bool
        Every densely re-checked configuration is valid.
    lower_bound : float
        c_p*|p_goal - p_start| + c_o*angle(R_start^T R_goal).
    """

    path: np.ndarray
    mp_path: np.ndarray
    mp: PathStats
    to: PathStats
    to_improved: bool
    to_status: str
    to_message: str
    grasp_poses: np.ndarray
    reactions: object
    force_margins: np.ndarray
    min_force_margin: float
    min_clearance: float
    dense_valid: bool
    lower_bound: float
    planner: str
    force_model: str
    side: str
    joint_names: tuple
    seed: Optional[int]
    total_time: float
    mp_stop_reason: str = ''
    to_iterations: int = 0
    dense_samples: int = 0
    #: dense re-check margins: the nominal casualty's and the worst over the box (equal when
    #: the plan is not robust); ``min_force_margin`` is the one the plan was checked against
    nominal_min_force_margin: float = math.nan
    robust_min_force_margin: float = math.nan
    mass_uncertainty: float = 0.0
    length_uncertainty: float = 0.0


def validate_joints(values: Sequence[float], n: int, what: str) -> np.ndarray:
    """Finite joint vector of length n, else :class:`InvalidArgumentError` naming ``what``."""
    try:
        arr = np.asarray(list(values), dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidArgumentError(f'{what}: not a list of numbers ({exc})') from None
    if arr.shape != (n,):
        raise InvalidArgumentError(f'{what}: expected {n} joint values, got {arr.size}')
    if not np.all(np.isfinite(arr)):
        raise InvalidArgumentError(f'{what}: values must be finite, got {arr.tolist()}')
    return arr


def _summarise(problem: SafetyProblem, path: np.ndarray, resolution: float):
    """Dense re-check of a path: (valid, min margin, min clearance, samples)."""
    dense = dense_path(path, resolution)
    valid = bool(np.all(problem.valid_batch(dense)))
    sb = evaluate_safety_batch(problem.arm, dense, problem.model, problem.limits,
                               ground_tolerance=problem.ground_tolerance)
    nominal = float(np.min(sb.margin))
    robust = (float(np.min(problem.margins(dense))) if isinstance(problem, RobustSafetyProblem)
              else nominal)
    return valid, nominal, robust, float(np.min(problem.clearance(dense))), len(dense)


def plan_limb_path(arm: ArmModel, start: Sequence[float], goal: Sequence[float],
                   config: PlannerConfig | None = None, seed: Optional[int] = None,
                   collision: CollisionModel | None = None,
                   cancel: Callable[[], bool] | None = None) -> PlanResult:
    """Plan a biomechanically safe path of the arm from ``start`` to ``goal`` (MP then TO).

    Parameters
    ----------
    arm : ArmModel
    start, goal : sequence of 5 floats
        Joint values [rad] in ``arm.joint_names`` order.
    config : PlannerConfig, optional
    seed : int, optional
        >= 0: reproducible MP (the same seed gives the same path while the early stop, not the
        time budget, ends the search); None or < 0: random.
    collision : CollisionModel, optional
        E.g. with robot obstacles added; default: the body, head and ground of ``arm.body``.
    cancel : callable, optional
        Returns True to abort (MP then fails with NoSolutionError, TO keeps the MP path).

    Returns
    -------
    PlanResult

    Raises
    ------
    InvalidArgumentError
        Start/goal not finite or not 5 values.
    UnknownModelError, UnknownPlannerError
        Bad names in ``config``.
    StartInvalidError, GoalInvalidError
        Outside the range of motion, in collision, or force-unsafe (the message says which).
    NoSolutionError
        No safe path within the MP budget.
    """
    config = config or PlannerConfig()
    if not config.robust:
        return _plan(arm, start, goal, config, seed, collision, cancel)
    try:
        return _plan(arm, start, goal, config, seed, collision, cancel)
    except (NoSolutionError, StartInvalidError, GoalInvalidError) as exc:
        box = (f'masses +-{100 * config.mass_uncertainty:g} %, lengths '
               f'+-{100 * config.length_uncertainty:g} %')
        nominal = replace(config, mass_uncertainty=0.0, length_uncertainty=0.0)
        try:
            r = _plan(arm, start, goal, nominal, seed, collision, cancel)
        except (NoSolutionError, StartInvalidError, GoalInvalidError) as nominal_exc:
            # not even the nominal casualty: that is the answer (START/GOAL_INVALID keep their code)
            err = type(nominal_exc)(
                f'{nominal_exc.message} (and no plan is safe for the whole casualty box, '
                f'{box}: {exc.message}); the nominal casualty alone is not plannable either')
            err.nominal_plannable = False
            raise err from None
        err = NoSolutionError(f'no plan is safe for the whole casualty box ({box}): {exc.message}; '
                         f'the nominal casualty alone is plannable (min force margin '
                         f'{r.min_force_margin:.3f})')
        err.nominal_plannable = True
        raise err from None


def _direct_path_hint(arm: ArmModel, start: np.ndarray, goal: np.ndarray,
                      config: PlannerConfig) -> str:
    """Why a search may have failed, for NO_SOLUTION's message: the first force limit that the
    straight joint-space path crosses for the nominal casualty (e.g. a heavy arm whose held goal
    is safe but whose lift-off is not), or '' when it crosses none."""
    dense = dense_path(np.stack([start, goal]), config.resolution)
    batch = evaluate_safety_batch(arm, dense, config.force_model, config.limits,
                                  ground_tolerance=config.ground_tolerance)
    bad = np.flatnonzero(~np.isfinite(batch.margin) | (batch.margin <= 0.0))
    if not bad.size:
        return ''
    k = int(bad[0])
    reason = evaluate_safety(arm, dense[k], config.force_model, config.limits,
                             ground_tolerance=config.ground_tolerance).reason
    where = ', '.join(f'{math.degrees(v):.0f}' for v in dense[k])
    return (f'; the direct path crosses a force limit for this casualty at [{where}] deg: '
            f'{reason}')


def _plan(arm, start, goal, config: PlannerConfig, seed, collision, cancel) -> PlanResult:
    t0 = time.monotonic()
    n = len(arm.joint_names)
    start = validate_joints(start, n, 'start')
    goal = validate_joints(goal, n, 'goal')
    if config.robust:
        problem = RobustSafetyProblem(arm, config.force_model, config.limits, collision,
                                      config.min_force_margin, config.contact_tolerance,
                                      config.ground_tolerance,
                                      mass_uncertainty=config.mass_uncertainty,
                                      length_uncertainty=config.length_uncertainty)
    else:
        problem = SafetyProblem(arm, config.force_model, config.limits, collision,
                                config.min_force_margin, config.contact_tolerance,
                                config.ground_tolerance)
    name = config.planner.lower()
    if name not in available_planners():
        raise UnknownPlannerError(
            f'planner {config.planner!r} is not available: the installed OMPL python bindings '
            f'do not expose {PLANNER_CLASSES[name]}; available: {", ".join(available_planners())}')
    why = problem.explain(start)
    if why is not None:
        raise StartInvalidError(f'start is invalid: {why}')
    why = problem.explain(goal)
    if why is not None:
        raise GoalInvalidError(f'goal is invalid: {why}')

    T_s, T_g = problem.fk(start[None])[0], problem.fk(goal[None])[0]
    lb = lower_bound(T_s, T_g, config.c_p, config.c_o)

    if np.max(np.abs(goal - start)) < 1e-9:
        mp_path = np.stack([start, goal])
        mp_stats = PathStats(0.0, 0.0, 0.0, 0.0)
        final, to_stats = mp_path, PathStats(0.0, 0.0, 0.0, 0.0)
        to_improved, to_status, to_msg, to_iters, stop = False, 'trivial', 'start equals goal', 0, 'trivial'
    else:
        try:
            mp = plan_motion(problem, start, goal, config.mp_config(), seed=seed, cancel=cancel)
        except NoSolutionError as exc:
            raise NoSolutionError(f'no safe path under {config.force_model} with {name}: '
                             f'{exc.message}{_direct_path_hint(arm, start, goal, config)}'
                             ) from None
        mp_path, stop = mp.path, mp.stop_reason
        mp_stats = PathStats(mp.cost, mp.position_length, mp.orientation_length, mp.time)
        ok, bad = _dense_ok(problem, mp_path, config.resolution)
        if not ok:
            # Cannot happen while the edge check and the re-check share the resolution; if it
            # does, refuse rather than return an unsafe path.
            raise NoSolutionError(f'the MP path failed the dense re-check on segments {bad.tolist()}')
        if config.to_enabled:
            to = optimize_path(problem, mp_path, config.to_config(), cancel=cancel)
            final = to.path
            to_stats = PathStats(to.cost.total, to.cost.position, to.cost.orientation, to.time)
            to_improved, to_status, to_msg, to_iters = (to.improved, to.status, to.message,
                                                        to.iterations)
        else:
            final = mp_path
            to_stats = replace(mp_stats, time=0.0)
            to_improved, to_status, to_msg, to_iters = False, 'disabled', 'TO disabled', 0

    # Same polyline, at least to_waypoints points: the per-waypoint forces and grasp poses of
    # the answer then sample the whole motion (the executor densifies further for IK).
    final = resample_keeping_vertices(final, config.to_waypoints)
    valid, nominal_margin, robust_margin, min_clear, n_dense = _summarise(problem, final,
                                                                          config.resolution)
    min_margin = robust_margin
    if not valid:
        # Both stages only return densely re-checked paths: this is a bug, never ship it.
        raise NoSolutionError('internal: the returned path failed the final dense re-check')
    sb = evaluate_safety_batch(arm, final, config.force_model, config.limits,
                               ground_tolerance=config.ground_tolerance)
    return PlanResult(
        path=final, mp_path=mp_path, mp=mp_stats, to=to_stats, to_improved=to_improved,
        to_status=to_status, to_message=to_msg, grasp_poses=problem.fk(final),
        reactions=sb.reactions, force_margins=np.asarray(sb.margin, float),
        min_force_margin=min_margin, min_clearance=min_clear, dense_valid=valid,
        lower_bound=lb, planner=name, force_model=config.force_model, side=arm.side,
        joint_names=tuple(arm.joint_names), seed=seed, total_time=time.monotonic() - t0,
        mp_stop_reason=stop, to_iterations=to_iters, dense_samples=n_dense,
        nominal_min_force_margin=nominal_margin, robust_min_force_margin=robust_margin,
        mass_uncertainty=config.mass_uncertainty, length_uncertainty=config.length_uncertainty)


def _dense_ok(problem: SafetyProblem, path: np.ndarray, resolution: float):
    from .optimizer import dense_check
    return dense_check(problem, path, resolution)
