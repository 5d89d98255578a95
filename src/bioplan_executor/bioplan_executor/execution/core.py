"""Execution supervisor of the executor node (ROS-free).

What the executor node does with a robot plan, minus the messages: validate the request, build
the commanded joint trajectory (an approach from the measured joints to the plan's first
waypoint, then the plan slowed down by ``1 / speed_scale``), and, while the driver follows it,
decide every supervision tick whether to go on, succeed, or stop and with which
``bioplan_msgs/ErrorCodes`` name. The node only translates: it polls the latest robot state and
safety status, hands them over as an :class:`Observation`, and acts on the :class:`Decision`.

Time: every time here is the executor's own monotonic clock [s]. Ages ("how long ago was the
latest driver state / monitor status received") are measured on the receiving machine, never
from message stamps, so a clock offset between machines cannot make a dead node look alive.

Trajectory semantics: the commanded trajectory is a list of waypoints (time, q, dq) joined by
cubic Hermite segments, which is how ros2_control's joint_trajectory_controller (and the mock
driver) interpolate points that carry positions and velocities. The first point is the
measured configuration at rest at t = 0, so the approach is explicit and does not depend on how
a driver blends from its current state. Joint vectors follow the plan's joint-name order.

Supervision rules (checked in this order every tick, the first that applies wins):

1. monitor status older than ``monitor_timeout``                 -> NO_MONITOR
2. monitor state STOP                                            -> SAFETY_STOP
3. monitor state FAULT: hold at once; DRIVER_STALE if the driver turns out stale within
   ``driver_timeout`` (the monitor faults on stale data before the executor's own timeout
   expires, and the dead driver is the cause worth reporting), else SAFETY_FAULT
4. driver state older than ``driver_timeout``                    -> DRIVER_STALE
5. a goal with an operator deadman: the operator's heartbeat older than its deadman timeout
   (a closed GUI tab, a dropped network, a frozen operator process) -> OPERATOR_LOST
6. cancel requested by the operator                              -> CANCELED
7. non-finite measured joint positions or velocities             -> SAFETY_FAULT
8. measured joints further than ``path_tolerance`` from the commanded ones -> TRACKING_ERROR
9. after the nominal end: at the goal (``goal_tolerance``, at rest) -> SUCCESS; not there
   ``goal_time_tolerance`` after the end                          -> TRACKING_ERROR

Every stop except success asks the node to send a hold: one point reached after
``hold_duration`` with zero velocity, placed where a constant deceleration from the measured
velocity brings the robot (:func:`hold_target`), so the robot stops without turning back.

Staleness (rules 1, 3, 4 and 5) must be seen at two consecutive ticks: when the whole executor
process has been descheduled, the supervisor thread can wake before the middleware thread has
taken in the samples that queued meanwhile, and one look would mistake its own stall for a dead
peer. The reaction bound is therefore ``timeout + 2 / supervise_rate``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

import numpy as np

from bioplan_safety.errors import BioplanError
from bioplan_safety.params import param
from bioplan_safety.names import NOT_READY, SafetyState

from bioplan_executor.robot.timing import TimedTrajectory

__all__ = [
    'STALENESS_CODES', 'ExecutionError', 'ExecutorParams',
    'effective_speed_scale', 'ExecutionTrajectory', 'build_execution_trajectory', 'approach_duration',
    'hold_target',
    'Observation', 'Decision', 'preflight', 'ExecutionSupervisor', 'reorder_joints',
]


class ExecutionError(BioplanError):
    """A refusal or failure of an execution; ``code`` is a bioplan_msgs/ErrorCodes constant name."""

    def __init__(self, code: str, message: str):
        super().__init__(message, code)


@dataclass
class ExecutorParams:
    """Parameters of the executor's supervision (see the module docstring for the rules).

    Attributes
    ----------
    monitor_timeout : a monitor status older than this [s] means no live monitor.
    driver_timeout : a robot state older than this [s] means a stale driver.
    supervise_rate : supervision ticks per second [Hz]; a cause is acted on within
        ``timeout + 1 / supervise_rate``.
    feedback_rate : action feedback per second [Hz].
    approach_speed_fraction : the approach moves each joint at most this fraction of its
        velocity limit (peak of the rest-to-rest cubic).
    min_approach_duration : shortest approach [s] (also when the robot is already at the start).
    max_approach_distance : refuse (NOT_READY) when a joint is further than this [rad] from the
        plan's first waypoint: a long joint-space move is not collision-checked.
    hold_duration : time_from_start [s] of the single hold point sent on a stop.
    path_tolerance : largest joint deviation [rad] from the commanded trajectory (<= 0: off).
    goal_tolerance : largest joint error [rad] at the goal for success.
    rest_velocity : joint speed [rad/s] below which the robot counts as at rest.
    goal_time_tolerance : time [s] after the nominal end to reach the goal.
    stop_settle_timeout : after a cancel or a safety stop, wait at most this long [s] for the
        robot to come to rest before answering.
    startup_wait : when no status / state was ever received, wait this long [s] for a first one
        (discovery) before refusing.
    start_wait : when the robot is not at the plan start (``goal_tolerance``), wait this long [s]
        for it to get there before approaching (a simulated driver places its robot at a new
        plan's start asynchronously; a real robot simply approaches after the wait).
    record_tail : keep recording this long [s] after the end (the bag shows the robot at rest).
    service_timeout : timeout [s] of calls to the recorder and of a GetPlan during goal checks.
    plan_fetch_timeout : timeout [s] of the GetPlan call of the robot-motion service.
    max_stored_plans : robot plans kept (least recently used dropped first).
    deadman_timeout : for goals with an operator deadman that do not set their own timeout: an
        operator heartbeat older than this [s] stops the run (OPERATOR_LOST).
    max_deadman_timeout : a goal's own deadman timeout must not exceed this [s].
    """

    # Timeout + two ticks + the hold (0.1 s) must stay inside the 500 ms reaction budget:
    # 0.3 + 0.04 + 0.1 s. The silences of the Python driver and the gaps of the monitor's
    # heartbeat that the timeouts were set against: docs/decisions.md.
    monitor_timeout: float = param(0.3,
        'a safety status older than this [s] means no live monitor (NO_MONITOR)', range=(0.0, 1e9))
    driver_timeout: float = param(0.25,
        'a robot state older than this [s] means a stale driver (DRIVER_STALE)', range=(0.0, 1e9))
    supervise_rate: float = param(50.0, 'supervision ticks per second [Hz]', range=(0.0, 1e9))
    feedback_rate: float = param(10.0, 'action feedback messages per second [Hz]', range=(0.0, 1e9))
    approach_speed_fraction: float = param(0.1,
        'approach to the plan start: peak joint speed as a fraction of the limits', range=(0.0, 1e9))
    min_approach_duration: float = param(0.5,
        'shortest approach to the plan start [s]', range=(0.0, 1e9))
    max_approach_distance: float = param(0.5,
        'refuse (NOT_READY) if a joint is further than this from the plan start [rad]', range=(0.0, 1e9))
    hold_duration: float = param(0.1,
        'time_from_start of the hold point sent on a stop [s]', range=(0.0, 1e9))
    path_tolerance: float = param(0.2,
        'largest joint deviation from the commanded trajectory [rad] (<= 0: off)')
    goal_tolerance: float = param(0.01,
        'largest joint error at the goal for success [rad]', range=(0.0, 1e9))
    rest_velocity: float = param(0.05,
        'joint speed below which the robot is at rest [rad/s]', range=(0.0, 1e9))
    goal_time_tolerance: float = param(2.0,
        'time allowed after the nominal end to reach the goal [s]', range=(0.0, 1e9))
    stop_settle_timeout: float = param(1.0,
        'after a stop, wait at most this long for the robot to rest [s]', range=(0.0, 1e9))
    startup_wait: float = param(2.0,
        'wait this long for a first status / robot state after start-up [s]', range=(0.0, 1e9))
    start_wait: float = param(0.3,
        'wait this long for the robot to be at the plan start before approaching it [s]', range=(0.0, 1e9))
    record_tail: float = param(0.5,
        'keep recording this long after the end of a run [s]', range=(0.0, 1e9))
    service_timeout: float = param(5.0,
        'timeout of recorder calls and plan look-ups [s]', range=(0.0, 1e9))
    plan_fetch_timeout: float = param(10.0,
        'timeout of the GetPlan call of the robot-motion service [s]', range=(0.0, 1e9))
    max_stored_plans: int = param(100,
        'robot plans kept in memory (least recently used dropped)', range=(1, 1_000_000))
    deadman_timeout: float = param(1.0,
        'goals with an operator deadman (timeout 0): hold when its heartbeat is older than '
        'this [s] (OPERATOR_LOST)', range=(0.0, 1e9))
    max_deadman_timeout: float = param(10.0,
        'largest deadman timeout a goal may ask for [s]', range=(0.0, 1e9))

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> 'ExecutorParams':
        """Check every value; raise ExecutionError(INVALID_ARGUMENT) naming the first bad one."""
        positive = ('monitor_timeout', 'driver_timeout', 'supervise_rate', 'feedback_rate',
                    'approach_speed_fraction', 'min_approach_duration', 'max_approach_distance',
                    'hold_duration', 'goal_tolerance', 'rest_velocity', 'service_timeout',
                    'plan_fetch_timeout', 'deadman_timeout', 'max_deadman_timeout')
        non_negative = ('goal_time_tolerance', 'stop_settle_timeout', 'startup_wait', 'start_wait',
                        'record_tail')
        for name in positive + non_negative + ('path_tolerance',):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ExecutionError('INVALID_ARGUMENT', f'{name} must be finite, got {value}')
        for name in positive:
            if getattr(self, name) <= 0:
                raise ExecutionError('INVALID_ARGUMENT', f'{name} must be > 0, got {getattr(self, name)}')
        for name in non_negative:
            if getattr(self, name) < 0:
                raise ExecutionError('INVALID_ARGUMENT', f'{name} must be >= 0, got {getattr(self, name)}')
        if self.approach_speed_fraction > 1.0:
            raise ExecutionError('INVALID_ARGUMENT', 'approach_speed_fraction must be <= 1')
        if self.max_stored_plans < 1:
            raise ExecutionError('INVALID_ARGUMENT', 'max_stored_plans must be >= 1')
        if self.deadman_timeout > self.max_deadman_timeout:
            raise ExecutionError('INVALID_ARGUMENT', 'deadman_timeout must be <= max_deadman_timeout')
        return self

    def resolve_deadman_timeout(self, requested: float) -> float:
        """A goal's deadman timeout as used: 0 means ``deadman_timeout``.

        Raises
        ------
        ExecutionError
            INVALID_ARGUMENT when not finite, negative or above ``max_deadman_timeout``.
        """
        t = float(requested)
        if not math.isfinite(t) or t < 0.0 or t > self.max_deadman_timeout:
            raise ExecutionError('INVALID_ARGUMENT', f'deadman_timeout must be in [0, '
                                 f'{self.max_deadman_timeout:g}] s (0 = {self.deadman_timeout:g} s), '
                                 f'got {requested}')
        return self.deadman_timeout if t == 0.0 else t

    @property
    def supervise_period(self) -> float:
        return 1.0 / self.supervise_rate


def effective_speed_scale(speed_scale: float) -> float:
    """The goal's speed_scale as used: 0 means 1 (the plan's own quasi-static timing).

    Raises
    ------
    ExecutionError
        INVALID_ARGUMENT outside (0, 1] (after the 0 -> 1 rule) or not finite.
    """
    s = float(speed_scale)
    if not math.isfinite(s) or s < 0.0 or s > 1.0:
        raise ExecutionError('INVALID_ARGUMENT',
                             f'speed_scale must be in (0, 1] (0 = 1), got {speed_scale}')
    return 1.0 if s == 0.0 else s


def reorder_joints(names: Sequence[str], values: Sequence[float],
                   wanted: Sequence[str]) -> np.ndarray:
    """Values of joints ``wanted`` from a (names, values) pair; no names means ``wanted`` order.

    Raises
    ------
    ExecutionError
        INVALID_ARGUMENT when a wanted joint is missing or the sizes disagree.
    """
    values = np.asarray(values, dtype=float)
    if len(names) == 0:
        if values.shape != (len(wanted),):
            raise ExecutionError('INVALID_ARGUMENT',
                                 f'expected {len(wanted)} joint values, got {values.size}')
        return values.copy()
    if len(names) != len(values):
        raise ExecutionError('INVALID_ARGUMENT', f'{len(names)} joint names but {len(values)} values')
    index = {n: i for i, n in enumerate(names)}
    missing = [n for n in wanted if n not in index]
    if missing:
        raise ExecutionError('INVALID_ARGUMENT', f'joints {missing} missing (have {list(names)})')
    return values[[index[n] for n in wanted]]


def hold_target(q: Sequence[float], dq: Optional[Sequence[float]], age: float, hold_duration: float,
                q_min: Optional[Sequence[float]] = None,
                q_max: Optional[Sequence[float]] = None) -> np.ndarray:
    """Where to hold a robot measured at (q, dq) ``age`` seconds ago: a smooth stop.

    The driver blends from its current state (about q + dq * age, moving at dq) to the hold
    point in ``hold_duration`` T with a cubic ending at rest. With the point at
    ``q + dq * (age + T / 2)`` that cubic is exactly a constant deceleration dq / T: no reversal,
    the least peak deceleration for the time. Clipped to the joint limits when given. An age
    beyond T is not extrapolated: so old a sample says little about where the robot is now.
    """
    q = np.asarray(q, dtype=float)
    v = np.zeros_like(q) if dq is None else np.nan_to_num(np.asarray(dq, dtype=float))
    age = min(float(age), float(hold_duration)) if math.isfinite(age) and age > 0 else 0.0
    target = q + v * (age + 0.5 * float(hold_duration))
    if q_min is not None and q_max is not None:
        target = np.clip(target, q_min, q_max)
    return target


def approach_duration(q_from: np.ndarray, q_to: np.ndarray, dq_max: np.ndarray,
                      params: ExecutorParams) -> float:
    """Duration [s] of the rest-to-rest cubic from q_from to q_to under the approach speed limit.

    A rest-to-rest cubic Hermite peaks at 1.5x its average speed, hence the factor.
    """
    vmax = params.approach_speed_fraction * np.asarray(dq_max, dtype=float)
    distance = np.abs(np.asarray(q_to, dtype=float) - np.asarray(q_from, dtype=float))
    return max(params.min_approach_duration, float(np.max(1.5 * distance / vmax)))


@dataclass
class ExecutionTrajectory:
    """The commanded trajectory: the approach point (t = 0) then the scaled plan.

    Attributes
    ----------
    commanded : TimedTrajectory
        What is sent to the driver: point 0 = measured q at rest, points 1.. = the plan.
    approach_duration : float
        Time [s] at which the plan's first waypoint is reached.
    speed_scale : float
        Plan times are divided by it, velocities multiplied.
    waypoint_count : int
        Number of plan waypoints (the feedback's waypoint indexes them).
    """

    commanded: TimedTrajectory
    approach_duration: float
    speed_scale: float
    waypoint_count: int

    @property
    def duration(self) -> float:
        return self.commanded.duration

    @property
    def joint_names(self) -> Tuple[str, ...]:
        return tuple(self.commanded.joint_names)

    @property
    def final_positions(self) -> np.ndarray:
        return self.commanded.positions[-1]

    def sample(self, t: float) -> Tuple[np.ndarray, np.ndarray]:
        """Commanded (q, dq) at time t [s] since the start (held at the ends)."""
        return self.commanded.sample(t)

    def progress(self, t: float) -> float:
        """Fraction 0..1 of the whole commanded duration (approach included) elapsed at t."""
        if self.duration <= 0:
            return 1.0
        return float(min(1.0, max(0.0, t / self.duration)))

    def waypoint_at(self, t: float) -> int:
        """Index of the last plan waypoint whose time has passed at t (0 during the approach)."""
        plan_times = self.commanded.times[1:]
        k = int(np.searchsorted(plan_times, t, side='right')) - 1
        return int(min(max(k, 0), self.waypoint_count - 1))


def build_execution_trajectory(q_now: Sequence[float], plan: TimedTrajectory, speed_scale: float,
                               dq_max: Sequence[float], params: ExecutorParams) -> ExecutionTrajectory:
    """Approach from the measured joints, then the plan with times scaled by 1 / speed_scale.

    Parameters
    ----------
    q_now : (n,)
        Measured joint positions [rad], in the plan's joint order.
    plan : TimedTrajectory
        The robot plan (times from its first point, which is at rest).
    speed_scale : float
        In (0, 1] (see :func:`effective_speed_scale`).
    dq_max : (n,)
        Joint velocity limits [rad/s] for the approach speed.
    params : ExecutorParams

    Raises
    ------
    ExecutionError
        INVALID_ARGUMENT for malformed plans or joints; NOT_READY when the robot is further than
        ``max_approach_distance`` from the plan's first waypoint.
    """
    s = effective_speed_scale(speed_scale)
    P = np.asarray(plan.positions, dtype=float)
    V = np.asarray(plan.velocities, dtype=float)
    T = np.asarray(plan.times, dtype=float)
    if P.ndim != 2 or len(P) < 1 or V.shape != P.shape or T.shape != (len(P),):
        raise ExecutionError('INVALID_ARGUMENT', 'the robot plan has no usable joint trajectory')
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(V)) and np.all(np.isfinite(T))):
        raise ExecutionError('INVALID_ARGUMENT', 'the robot plan contains NaN or inf')
    if len(T) > 1 and np.any(np.diff(T) <= 0):
        raise ExecutionError('INVALID_ARGUMENT', 'the robot plan times are not strictly increasing')
    q0 = np.asarray(q_now, dtype=float)
    if q0.shape != (P.shape[1],) or not np.all(np.isfinite(q0)):
        raise ExecutionError('INVALID_ARGUMENT', f'measured joints must be {P.shape[1]} finite values')
    dq_max = np.asarray(dq_max, dtype=float)
    if dq_max.shape != q0.shape or np.any(dq_max <= 0):
        raise ExecutionError('INVALID_ARGUMENT', 'dq_max must be positive, one per joint')
    gap = np.abs(P[0] - q0)
    if float(np.max(gap)) > params.max_approach_distance:
        j = int(np.argmax(gap))
        raise ExecutionError(
            'NOT_READY', f'the robot is {gap[j]:.3f} rad from the plan start at joint '
            f'{plan.joint_names[j] if j < len(plan.joint_names) else j} (limit '
            f'{params.max_approach_distance:.3f} rad): bring it to the start first')
    t_a = approach_duration(q0, P[0], dq_max, params)
    times = np.concatenate([[0.0], t_a + (T - T[0]) / s])
    positions = np.vstack([q0, P])
    velocities = np.vstack([np.zeros_like(q0), V * s])
    # The plan starts at rest by construction; if it did not, the approach would end with a jump
    # in velocity, so force rest at the junction (the plan's first segment absorbs it).
    velocities[1] = 0.0
    commanded = TimedTrajectory(times, positions, velocities, tuple(plan.joint_names))
    return ExecutionTrajectory(commanded, t_a, s, len(P))


@dataclass
class Observation:
    """What the executor knows at one supervision tick.

    Attributes
    ----------
    now : executor clock [s].
    driver_age : time since the latest robot state was received [s] (inf: never).
    q, dq : latest measured joint positions / velocities, plan joint order (None: never).
    monitor_age : time since the latest safety status was received [s] (inf: never).
    safety_state : latest SafetyStatus state (None: never).
    safety_reason : its reason text.
    cancel_requested : the operator asked to cancel.
    operator_age : time since the operator's latest deadman heartbeat was received [s] (inf:
        never); None for a goal without a deadman.
    """

    now: float
    driver_age: float = math.inf
    q: Optional[np.ndarray] = None
    dq: Optional[np.ndarray] = None
    monitor_age: float = math.inf
    safety_state: Optional[int] = None
    safety_reason: str = ''
    cancel_requested: bool = False
    operator_age: Optional[float] = None


@dataclass
class Decision:
    """Outcome of one supervision tick.

    Attributes
    ----------
    done : the execution is over (``code`` says how).
    code : ErrorCodes name ('SUCCESS' on success; '' while running).
    message : human-readable reason.
    send_hold : the node must send a hold now (set once per execution).
    """

    done: bool = False
    code: str = ''
    message: str = ''
    send_hold: bool = False

    @property
    def success(self) -> bool:
        return self.done and self.code == 'SUCCESS'


#: Codes of a peer that went silent (confirmed over two ticks, see the module docstring).
STALENESS_CODES = frozenset({'NO_MONITOR', 'DRIVER_STALE', 'OPERATOR_LOST'})


def _monitor_problem(obs: Observation, params: ExecutorParams) -> Optional[ExecutionError]:
    if obs.safety_state is None or not obs.monitor_age <= params.monitor_timeout:
        age = 'no status ever received' if obs.safety_state is None or math.isinf(obs.monitor_age) \
            else f'last status {obs.monitor_age * 1e3:.0f} ms ago'
        return ExecutionError('NO_MONITOR', f'no live safety monitor ({age}; '
                              f'limit {params.monitor_timeout * 1e3:.0f} ms)')
    if obs.safety_state == SafetyState.STOP:
        return ExecutionError('SAFETY_STOP', f'safety monitor STOP: {obs.safety_reason or "(no reason)"}')
    if obs.safety_state == SafetyState.FAULT:
        return ExecutionError('SAFETY_FAULT', f'safety monitor FAULT: {obs.safety_reason or "(no reason)"}')
    return None


def _driver_problem(obs: Observation, params: ExecutorParams) -> Optional[ExecutionError]:
    if obs.q is None or not obs.driver_age <= params.driver_timeout:
        age = 'no robot state ever received' if obs.q is None or math.isinf(obs.driver_age) \
            else f'last robot state {obs.driver_age * 1e3:.0f} ms ago'
        return ExecutionError('DRIVER_STALE', f'robot driver stale ({age}; '
                              f'limit {params.driver_timeout * 1e3:.0f} ms)')
    return None


def _operator_problem(obs: Observation, deadman_timeout: Optional[float]) -> Optional[ExecutionError]:
    if deadman_timeout is None or obs.operator_age is None:
        return None
    if not obs.operator_age <= deadman_timeout:
        age = 'no heartbeat ever received' if math.isinf(obs.operator_age) \
            else f'last heartbeat {obs.operator_age * 1e3:.0f} ms ago'
        return ExecutionError('OPERATOR_LOST', f'operator presence lost ({age}; deadman limit '
                              f'{deadman_timeout * 1e3:.0f} ms): holding the robot')
    return None


def preflight(obs: Observation, params: ExecutorParams,
              deadman_timeout: Optional[float] = None) -> None:
    """Refuse to move unless a live monitor reports OK/WARN, the driver is live and, for a goal
    with a deadman (``deadman_timeout`` given), the operator's heartbeat is fresh.

    Raises
    ------
    ExecutionError
        NO_MONITOR, SAFETY_STOP, SAFETY_FAULT (latched: reset the monitor first), DRIVER_STALE,
        OPERATOR_LOST, SAFETY_FAULT for non-finite measured joint positions or velocities.
    """
    problem = (_monitor_problem(obs, params) or _driver_problem(obs, params)
               or _operator_problem(obs, deadman_timeout))
    if problem is not None:
        if problem.code == 'SAFETY_FAULT' and obs.safety_reason.startswith(NOT_READY):
            problem = ExecutionError(problem.code, f'{problem} (the monitor has judged no robot '
                                     'sample: check the driver and the monitor\'s input topics)')
        elif problem.code in ('SAFETY_STOP', 'SAFETY_FAULT'):
            problem = ExecutionError(problem.code, f'{problem} (latched: reset the monitor first)')
        raise problem
    bad = _nonfinite_joints(obs)
    if bad:
        raise ExecutionError('SAFETY_FAULT', f'the driver reports non-finite joint {bad}')


def _nonfinite_joints(obs: Observation) -> str:
    """'positions' / 'velocities' when the observation's q / dq hold a NaN or inf, else ''.

    A NaN velocity must not pass for "at rest" (``nan <= limit`` is False, ``nan > limit`` too):
    every non-finite value the chain reads is a fault (issue 21, I10).
    """
    if obs.q is not None and not np.all(np.isfinite(obs.q)):
        return 'positions'
    if obs.dq is not None and not np.all(np.isfinite(obs.dq)):
        return 'velocities'
    return ''


class ExecutionSupervisor:
    """The state machine of one execution: running -> (success | aborted | canceled).

    Call :meth:`start` when the trajectory has been sent, then :meth:`step` every tick with
    the latest :class:`Observation` until a decision is ``done``. Not thread-safe (one per run).

    Parameters
    ----------
    trajectory : ExecutionTrajectory
    params : ExecutorParams
    deadman_timeout : the goal's operator deadman timeout [s] (rule 5); None: no deadman.
    """

    def __init__(self, trajectory: ExecutionTrajectory, params: ExecutorParams,
                 deadman_timeout: Optional[float] = None):
        self.trajectory = trajectory
        self.params = params
        self.deadman_timeout = deadman_timeout
        self.t_start: Optional[float] = None
        self.hold_sent = False
        self.fault_since: Optional[float] = None
        self.fault_reason = ''
        self.final: Optional[Decision] = None
        self.min_margin = math.inf
        self.last_elapsed = 0.0
        self._stale_seen: set = set()    # staleness codes seen at the previous tick

    def start(self, now: float) -> None:
        """The commanded trajectory was sent at ``now``."""
        self.t_start = float(now)

    def elapsed(self, now: float) -> float:
        return 0.0 if self.t_start is None else max(0.0, now - self.t_start)

    def progress(self, now: float) -> float:
        return self.trajectory.progress(self.elapsed(now))

    def waypoint(self, now: float) -> int:
        return self.trajectory.waypoint_at(self.elapsed(now))

    def note_margin(self, margin: float) -> None:
        """Record a measured force margin from a safety status received during the run."""
        if margin is not None and math.isfinite(margin):
            self.min_margin = min(self.min_margin, float(margin))

    def _stop(self, code: str, message: str) -> Decision:
        decision = Decision(done=True, code=code, message=message, send_hold=not self.hold_sent)
        self.hold_sent = True
        self.final = decision
        return decision

    def step(self, obs: Observation) -> Decision:
        """Decide at one tick (rules in the module docstring)."""
        if self.final is not None:
            return Decision(True, self.final.code, self.final.message, False)
        if self.t_start is None:
            raise RuntimeError('ExecutionSupervisor.step before start')
        p = self.params
        t = self.elapsed(obs.now)
        self.last_elapsed = t

        monitor = _monitor_problem(obs, p)
        driver = _driver_problem(obs, p)
        operator = _operator_problem(obs, self.deadman_timeout)
        stale = {e.code for e in (monitor, driver, operator)
                 if e is not None and e.code in STALENESS_CODES}
        unconfirmed = stale - self._stale_seen
        self._stale_seen = stale
        if monitor is not None and monitor.code in unconfirmed:
            monitor = None
        if driver is not None and driver.code in unconfirmed:
            driver = None
        if operator is not None and operator.code in unconfirmed:
            operator = None
        if monitor is not None and monitor.code != 'SAFETY_FAULT':
            return self._stop(monitor.code, monitor.message)
        if monitor is not None:  # FAULT: hold now, name the cause once it is clear
            if driver is not None:
                return self._stop(driver.code, f'{driver.message}; the monitor reported: {monitor.message}')
            if self.fault_since is None:
                self.fault_since = obs.now
                self.fault_reason = monitor.message
                self.hold_sent = True
                return Decision(send_hold=True, message=monitor.message)
            if obs.now - self.fault_since >= p.driver_timeout:
                return self._stop('SAFETY_FAULT', self.fault_reason)
            return Decision(message=monitor.message)
        if self.fault_since is not None:
            # The FAULT vanished (a reset) after the hold: the motion is not resumed.
            if driver is not None:
                return self._stop(driver.code, f'{driver.message}; the monitor reported: {self.fault_reason}')
            return self._stop('SAFETY_FAULT', self.fault_reason)
        if driver is not None:
            return self._stop(driver.code, driver.message)
        if operator is not None:
            return self._stop(operator.code, operator.message)
        if obs.cancel_requested:
            return self._stop('CANCELED', f'canceled by the operator at {100 * self.progress(obs.now):.0f} %')
        bad = _nonfinite_joints(obs)
        if bad:
            return self._stop('SAFETY_FAULT', f'the driver reports non-finite joint {bad}')
        q = np.asarray(obs.q, dtype=float)
        # The measured sample is driver_age old: compare it with the command of that time.
        q_des, _ = self.trajectory.sample(max(0.0, t - obs.driver_age))
        deviation = np.abs(q - q_des)
        if p.path_tolerance > 0 and float(np.max(deviation)) > p.path_tolerance:
            j = int(np.argmax(deviation))
            return self._stop('TRACKING_ERROR',
                              f'joint {self.trajectory.joint_names[j]} is {deviation[j]:.3f} rad off the '
                              f'commanded trajectory (tolerance {p.path_tolerance:.3f} rad) at '
                              f't = {t:.2f} s')
        if t >= self.trajectory.duration:
            error = float(np.max(np.abs(q - self.trajectory.final_positions)))
            speed = 0.0 if obs.dq is None else float(np.max(np.abs(obs.dq)))
            if error <= p.goal_tolerance and speed <= p.rest_velocity:
                self.final = Decision(True, 'SUCCESS', f'goal reached in {t:.2f} s '
                                      f'(final joint error {error:.4f} rad)')
                return self.final
            if t > self.trajectory.duration + p.goal_time_tolerance:
                return self._stop('TRACKING_ERROR',
                                  f'goal not reached {p.goal_time_tolerance:.1f} s after the end '
                                  f'(joint error {error:.4f} rad, speed {speed:.4f} rad/s)')
        return Decision()
