"""Safety monitor core (ROS-free): from the Panda's measurements to a latched OK/WARN/STOP/FAULT.

Frames and conventions (aMb = pose of frame b in frame a, 4x4; see bioplan_safety.robot.transforms)
------------------------------------------------------------------------------------------------
- ``w`` world (casualty frame, z up, gravity (0, 0, -9.81)), ``b`` robot base (panda_link0),
  ``e`` hand TCP (the frame of ``o_t_ee`` and of the zero Jacobian), ``g`` grasp frame.
- ``wMb`` is RobotPlan.base_pose, ``eMg`` RobotPlan.hand_to_grasp; the grasp held by the robot is
  ``wMg = wMb @ bMe @ eMg`` with ``bMe`` the measured TCP pose.
- Zero Jacobian ``J`` (6x7): base axes, rows (v, w), linear rows at the TCP; it arrives
  column-major as libfranka hands it out (``J[r, c] = data[6 c + r]``).

The wrench on the human and the limb configuration come from
:class:`~bioplan_safety.monitor.wrench.WrenchEstimator` (torques, Jacobian, grasp).

Data health and the state machine (:class:`MonitorCore`)
--------------------------------------------------------
Robot states and Jacobians are paired by identical stamps (either may arrive first; the caller
runs :meth:`MonitorCore.check_pairs` once it has fed in everything queued). FAULT, with
the reason, on: a non-finite value; a sample older than ``stale_timeout`` when it arrives, or
stamped more than ``future_tolerance`` ahead of the monitor's clock; a stamp that does not
advance (out of order or repeated) on either stream; a state or Jacobian left without its partner
for longer than ``pair_timeout`` of stamp time, or a Jacobian computed at another q (mismatched);
no sample for ``silence_timeout`` once data were flowing; an ill-conditioned Jacobian. STOP when
the measured reactions reach a limit on ``stop_samples`` consecutive samples (strict limits: a
value equal to its limit is over). WARN above ``warn_fraction`` of a limit, or when the measured
grasp is farther from the limb model than the IK tolerances (the reactions are then not judged).
STOP and FAULT latch until :meth:`MonitorCore.reset`; an operator stop latches STOP. Before any
plan is known the monitor checks data health only and reports OK (idle) once it has processed a
sample (not ready before, see below).

Not ready: from start-up and after every :meth:`MonitorCore.reset` (also the one inside
:meth:`MonitorCore.start_recovery`) until a paired sample has been processed, the state is an
unlatched FAULT whose reason starts with ``not ready`` (:data:`NOT_READY`): OK is never reported
for data the monitor has not seen (issue 21, I2). A monitor that receives nothing (its inputs
remapped, the driver hung before its first sample) therefore holds the driver and refuses every
execution; the first healthy sample clears it without a Reset, any bad one latches as always.

The recovery rule (:meth:`MonitorCore.start_recovery` .. :meth:`MonitorCore.end_recovery`): a
recovery motion (retreat, recover) that starts after an overload STOP must be possible, since
lowering the arm is how the load goes away, but must not make it worse. It clears the latch and
judges each quantity against ``max(limit, value at the start + recovery_tolerance * limit)``
instead of its limit: a quantity within its limit at the start keeps its limit, one over it may
not grow beyond where it was. STOP otherwise (latched, as always); data-health FAULTs unchanged.
:meth:`reset` and :meth:`end_recovery` return to the plain limits.

The plan's prediction (LimbTrajectory.force_model at the measured limb configuration) is
reported alongside, computed only when a status is built (:meth:`MonitorCore.predicted`).
Every prediction uses the arm the plan was made for (LimbTrajectory.casualty,
:func:`bioplan_safety.biomech.casualty.arm_of`), never a default.

The casualty the robot actually carries (:mod:`bioplan_safety.monitor.casualty_tracker`): attached
samples feed an online identification of the two segment masses (decimated and batched, so the
per-sample cost is an append), and after each update the rest of the plan is checked under the
plan's force model for the masses' upper confidence bound. A predicted crossing is a WARN naming
the waypoint and the lead time; when that waypoint is the next one or the lead time drops below
``tracker.stop_lead`` the monitor latches STOP (predictive stop), before the limit is reached. A
measured crossing STOPs as before, and takes precedence.

Times are integer nanoseconds of the ROS clock (``now_ns`` is passed in, so the core is testable
without a clock).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from bioplan_safety import biomech
from bioplan_safety.biomech import (ArmModel, Reactions, SafetyLimits, evaluate_reactions,
                                    solve_reactions)
from bioplan_safety.biomech.casualty import CasualtySpec, arm_of
from bioplan_safety.monitor.casualty_tracker import CasualtyTracker, TrackerParams
from bioplan_safety.params import group, param
from bioplan_safety.biomech.limb_reference import LimbReference
from bioplan_safety.robot.panda import PandaModel
from bioplan_safety.names import NOT_READY, SafetyState
from bioplan_safety.monitor.wrench import (Measurement, MonitorError, WrenchEstimator, _finite,
                                           load_panda)

__all__ = ['OK', 'WARN', 'STOP', 'FAULT', 'MonitorParams', 'MonitorCore']

OK, WARN, STOP, FAULT = SafetyState  # short names for the transitions below
_NS = 1_000_000_000
_WAYPOINT_SLACK = 1e-3  # [rad] how much farther the "progress" waypoint may be than the nearest


#: How long one stream may wait for the other's first sample (discovery at startup) [s].
STARTUP_GRACE_S = 1.0
#: Both streams count as unpaired-and-flowing (a mismatch) only while the smaller buffer of
#: unpaired samples holds more than 1/_MISMATCH_RATIO of the larger: a lopsided pair of buffers
#: is samples lost on one stream, not two clocks (observed: docs/decisions.md).
_MISMATCH_RATIO = 10


@dataclass(frozen=True)
class MonitorParams:
    """Monitor parameters (ROS parameters of the node under the same names).

    limits : SafetyLimits (paper Eq. 16 defaults, warn_fraction 0.8)
    stop_samples : consecutive over-limit samples that trigger STOP (N, default 1)
    stale_timeout : a sample older than this on arrival is stale [s]
    future_tolerance : a sample stamped this much ahead of the monitor's clock is invalid [s]
    silence_timeout : no robot data for this long (once flowing) is a FAULT [s]
    pair_timeout : a state/Jacobian without its partner for this much stamp time is a FAULT [s]
    q_match_tolerance : max |ZeroJacobian.q - state q| of a pair [rad]
    jacobian_condition_max : above this condition number of J the wrench is not recoverable
    ik_position_tolerance, ik_orientation_tolerance : grasp-to-limb-model residuals [m], [rad]
        above which the grasp is "off the limb" (WARN, reactions not judged)
    ik_step_tolerance : the warm-started limb IK stops when its joint step is below this [rad].
        1e-4 rad: at quasi-static speed one Gauss-Newton step per 1 kHz sample, which lands
        ~1e-6 rad from the exact configuration and moves the reactions by ~1e-7 N
        (test_monitor_core; the core's default 1e-10 takes two to three steps per sample)
    default_model : prediction model when the limb plan names none (or an unknown one)
    default_side : arm side before a limb plan is known
    torque_sign : sign convention of tau_J (module docstring), +1 or -1
    rest_timeout : stale/silence limit while the robot is at rest [s] (>= the two above)
    rest_speed : the robot is moving while any joint is faster than this, and for
        ``rest_timeout`` after [rad/s]
    tracker : TrackerParams of the identification and the predictive stop
    ik_reference_weight : pull of the limb IK towards the reference configuration
        (:mod:`bioplan_safety.biomech.limb_reference`: the executed plan at the measured grasp, else
        the last well-observed estimate) [m/rad]; it fixes the straight arm's rotation /
        pronation split, which the grasp cannot (0: off)
    recovery_tolerance : during a recovery a quantity over its limit at the recovery's start
        may not exceed its start value by more than this fraction of its limit
    """

    limits: SafetyLimits = group(SafetyLimits)
    stop_samples: int = param(1, 'STOP after this many consecutive over-limit samples',
                              range=(1, 10000))
    # 250 ms: the driver's watchdog; at the quasi-static grasp speed (<= 5 cm/s) that is
    # <= 12 mm of motion, and it rides out the scheduling stalls of a loaded machine.
    stale_timeout: float = param(0.25, 'a sample older than this on arrival is stale [s]',
                                 range=(0.001, 60.0))
    future_tolerance: float = param(0.05, "a sample stamped this far ahead of the monitor's clock "
                                    'is invalid [s]', range=(0.001, 60.0))
    silence_timeout: float = param(0.25, 'no robot data for this long (once flowing) is a FAULT [s]',
                                   range=(0.001, 60.0))
    pair_timeout: float = param(0.1, 'states and Jacobians not pairing for this long (stamp time) '
                                'is a FAULT [s]', range=(0.001, 60.0))
    q_match_tolerance: float = param(1e-6, 'max |ZeroJacobian.q - state q| of a pair [rad]',
                                     range=(1e-12, 1.0))
    jacobian_condition_max: float = param(1e3, 'above this condition number of J the wrench is '
                                          'not recoverable (FAULT)', range=(1.001, 1e12))
    ik_position_tolerance: float = param(0.02, 'grasp farther than this from the limb model: off '
                                         'the limb (WARN) [m]', range=(1e-6, 1.0))
    ik_orientation_tolerance: float = param(0.2, 'grasp rotated more than this from the limb '
                                            'model: off the limb [rad]', range=(1e-6, 3.1416))
    ik_step_tolerance: float = param(1e-4, 'warm-started limb IK stops below this joint step '
                                     '[rad]', range=(1e-12, 1e-3))
    default_model: str = param(biomech.DEFAULT_FORCE_MODEL, 'prediction model when the limb plan '
                               'names none', choices=biomech.FORCE_MODELS)
    default_side: str = param('right', 'arm side before a limb plan is known',
                              choices=biomech.SIDES)
    torque_sign: float = param(1.0, 'tau_J convention: +1 the mock driver (tau_J - g = J^T '
                               'w_on_robot), -1 link-side torques of a real Panda',
                               range=(-1.0, 1.0))
    # A robot holding still is not endangered by a late sample; a data gap there is most often
    # the host stalling (observed: docs/decisions.md), so at rest the monitor waits
    # longer before it latches FAULT. In motion the tight limits above apply.
    rest_timeout: float = param(1.0, 'stale/silence limit while the robot is at rest [s] (a '
                                'stall of the host there endangers no one)', range=(0.001, 60.0))
    rest_speed: float = param(0.01, 'the robot moves while a joint is faster than this, and for '
                              'rest_timeout after [rad/s]', range=(1e-6, 10.0))
    tracker: TrackerParams = group(TrackerParams)
    ik_reference_weight: float = param(0.01, 'pull of the limb IK towards the executed plan at the '
                                       'measured grasp (straight-arm null space) [m/rad]; 0: off',
                                       range=(0.0, 1.0))
    recovery_tolerance: float = param(0.05, 'recovery rule: a quantity over its limit may exceed '
                                      'its value at the start by this fraction of the limit',
                                      range=(0.0, 1.0))

    def __post_init__(self) -> None:
        if int(self.stop_samples) != self.stop_samples or self.stop_samples < 1:
            raise MonitorError(f'stop_samples must be an integer >= 1, got {self.stop_samples}')
        for name in ('stale_timeout', 'future_tolerance', 'silence_timeout', 'pair_timeout',
                     'q_match_tolerance', 'ik_position_tolerance', 'ik_orientation_tolerance',
                     'ik_step_tolerance', 'rest_timeout', 'rest_speed'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise MonitorError(f'{name} must be finite and > 0, got {value}')
        for name in ('ik_reference_weight', 'recovery_tolerance'):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 1.0):
                raise MonitorError(f'{name} must be in [0, 1], got {value}')
        if not (self.jacobian_condition_max > 1.0):
            raise MonitorError('jacobian_condition_max must be > 1')
        if self.torque_sign not in (1.0, -1.0, 1, -1):
            raise MonitorError(f'torque_sign must be +1 or -1, got {self.torque_sign}')
        try:
            biomech.check_model(self.default_model)
        except biomech.UnknownModelError as exc:
            raise MonitorError(str(exc), 'UNKNOWN_MODEL') from exc
        if self.default_side not in biomech.SIDES:
            raise MonitorError(f'default_side must be right or left, got {self.default_side!r}',
                               'UNKNOWN_SIDE')


# --------------------------------------------------------------------------------------------
# The monitor
# --------------------------------------------------------------------------------------------
@dataclass
class LimbPlanInfo:
    plan_id: str
    side: str
    force_model: str
    waypoints: np.ndarray  # (N, 5) limb joints of the plan
    arm: ArmModel          # the arm the plan was made for (its casualty model)
    times: Optional[np.ndarray] = None   # (N,) time_from_start of the waypoints [s]


class MonitorCore:
    """The monitor's state machine over paired samples (module docstring).

    Feed it :meth:`on_robot_state`, :meth:`on_jacobian`, then :meth:`check_pairs` after each
    batch, and periodically :meth:`check_silence`; each returns True when the published state (state, latched, reason) changed, so the node
    publishes at once. The latest numbers are the attributes ``measurement``, ``margin``,
    ``sample_stamp_ns``, ``waypoint``.
    """

    def __init__(self, params: MonitorParams = MonitorParams(),
                 panda: Optional[PandaModel] = None) -> None:
        self.params = params
        self.panda = panda or load_panda()
        self.robot_plan_id = ''
        self.limb_plan: Optional[LimbPlanInfo] = None
        self._wMb: Optional[np.ndarray] = None
        self._eMg: Optional[np.ndarray] = None
        self.estimator: Optional[WrenchEstimator] = None
        self.tracker: Optional[CasualtyTracker] = None
        # Not ready until the first processed sample (module docstring): never OK unseen.
        self.state = FAULT
        self.latched = False
        self.reason = f'{NOT_READY} (since start-up)'
        self.measurement: Optional[Measurement] = None
        self.samples_processed = 0
        self.unpaired_dropped = 0  # samples whose partner never came (lost under load, startup)
        self.sample_stamp_ns = 0
        self._waypoint = -1
        self._waypoint_theta: Optional[np.ndarray] = None
        self._off_model = False   # the latest sample's grasp is off the limb model
        self._over = 0
        self.recovery_limits: Optional[SafetyLimits] = None   # caps while a recovery runs
        # counters (diagnostics)
        self.states_received = 0
        self.jacobians_received = 0
        self.samples_processed = 0
        self._reset_streams()

    # ---------------------------------------------------------------------------- plans
    @property
    def plan_id(self) -> str:
        if self.limb_plan is not None:
            return self.limb_plan.plan_id
        return self.robot_plan_id

    @property
    def model(self) -> str:
        """The prediction model of the current limb plan (or the default)."""
        if self.limb_plan is not None:
            return self.limb_plan.force_model
        return self.params.default_model

    def arm(self) -> ArmModel:
        """The plan's arm (its casualty); before any limb plan, Table I on the default side."""
        if self.limb_plan is not None:
            return self.limb_plan.arm
        return ArmModel.default(side=self.params.default_side)

    def set_robot_plan(self, plan_id: str, wMb: np.ndarray, eMg: np.ndarray) -> None:
        """The executed RobotPlan: base pose and hand-to-grasp transform.

        Raises
        ------
        MonitorError
            If a pose is not a finite transform.
        """
        self._wMb, self._eMg = np.asarray(wMb, float), np.asarray(eMg, float)
        self.robot_plan_id = plan_id
        self._rebuild()

    def set_limb_plan(self, plan_id: str, side: str, force_model: str,
                      waypoints: np.ndarray, casualty: Optional[CasualtySpec] = None,
                      times: Optional[np.ndarray] = None) -> str:
        """The executed LimbTrajectory; returns a warning ('' if none) about its contents.

        ``casualty`` is LimbTrajectory.casualty (None or empty: Table I, a plan from before
        casualty models), ``times`` the waypoints' time_from_start [s].
        """
        note = ''
        if side not in biomech.SIDES:
            note = f'limb plan side {side!r} unknown, using {self.params.default_side}'
            side = self.params.default_side
        try:
            biomech.check_model(force_model)
        except biomech.UnknownModelError:
            note = (f'limb plan force model {force_model!r} unknown, predicting with '
                    f'{self.params.default_model}')
            force_model = self.params.default_model
        wp = np.asarray(waypoints, dtype=float).reshape(-1, 5) if len(waypoints) else np.zeros((0, 5))
        try:
            arm = arm_of(casualty or CasualtySpec(), side)
        except ValueError as exc:   # a malformed model in the plan: say so, judge with Table I
            note = f'limb plan casualty model invalid ({exc}); using Table I'
            arm = ArmModel.default(side=side)
        self.limb_plan = LimbPlanInfo(plan_id, side, force_model, wp, arm,
                                      None if times is None else np.asarray(times, float))
        self.waypoint = -1
        self._rebuild()
        return note

    def _rebuild(self) -> None:
        if self._wMb is None:
            self.estimator = None
            return
        arm = self.arm()
        plan = self.limb_plan.waypoints if self.limb_plan is not None else None
        previous = self.estimator.theta if self.estimator is not None else None
        reference = LimbReference(arm, plan)
        if plan is None and previous is not None:
            reference.observed = previous.copy()
        self.estimator = WrenchEstimator(self.panda, self._wMb, self._eMg, arm,
                                         self.params.torque_sign, self.params.ik_step_tolerance,
                                         reference, self.params.ik_reference_weight)
        self.tracker = None
        if self.limb_plan is not None and len(self.limb_plan.waypoints):
            self.estimator.theta = self.limb_plan.waypoints[0].copy()
            lp = self.limb_plan
            if self.params.tracker.enabled:
                self.tracker = CasualtyTracker(lp.arm, lp.waypoints, lp.times, lp.force_model,
                                               self.params.limits, self.params.tracker)

    # ---------------------------------------------------------------------------- state machine
    def _set(self, state: int, reason: str, latch: bool = False) -> bool:
        if self.latched:
            return False
        changed = state != self.state or reason != self.reason or latch
        self.state, self.reason = state, reason
        self.latched = latch
        return changed

    def fault(self, reason: str) -> bool:
        """Latch FAULT with ``reason`` (no-op when already latched)."""
        return self._set(FAULT, reason, latch=True)

    def operator_stop(self, reason: str = 'operator stop') -> bool:
        """Latch STOP on the operator's request (no-op when already latched)."""
        return self._set(STOP, reason, latch=True)

    def reset(self) -> str:
        """Clear a latched STOP/FAULT; returns what was cleared ('' if nothing was latched).

        The monitor is then not ready (an unlatched FAULT) until its next processed sample.
        """
        cleared = f'{self.state.name}: {self.reason}' if self.latched else ''
        self.latched = False
        # Not OK before a sample after the reset either: the streams are forgotten below, so
        # nothing the monitor saw before vouches for the robot now.
        self.state, self.reason = FAULT, f'{NOT_READY} (since the reset)'
        self._over = 0
        self.recovery_limits = None
        self._reset_streams()
        return cleared

    def start_recovery(self) -> str:
        """Enter the recovery rule (module docstring): clear a latch and cap each quantity at
        ``max(limit, latest measured value + recovery_tolerance * limit)``; returns a description."""
        lim = self.params.limits
        tol = self.params.recovery_tolerance
        m = self.measurement
        values = (0.0, 0.0, 0.0)
        if m is not None and m.reactions is not None and m.attached(self.params):
            rx = m.reactions
            values = (float(np.linalg.norm(rx.shoulder_force)), float(np.linalg.norm(rx.elbow_force)),
                      abs(float(rx.elbow_torque)))
            values = tuple(v if math.isfinite(v) else 0.0 for v in values)
        maxima = (lim.shoulder_force_max, lim.elbow_force_max, lim.elbow_torque_max)
        caps = [max(limit, v + tol * limit) for v, limit in zip(values, maxima)]
        cleared = self.reset()
        self.recovery_limits = SafetyLimits(caps[0], caps[1], caps[2], lim.warn_fraction)
        text = (f'recovery rule: caps |r1| {caps[0]:.1f} N, |r2| {caps[1]:.1f} N, |t2| {caps[2]:.2f} '
                f'N*m (at the start {values[0]:.1f} N, {values[1]:.1f} N, {values[2]:.2f} N*m)')
        return text + (f'; cleared {cleared}' if cleared else '')

    def end_recovery(self) -> str:
        """Back to the plain limits (a quantity still over its limit then latches STOP)."""
        was = self.recovery_limits is not None
        self.recovery_limits = None
        return 'recovery rule ended: plain limits' if was else 'no recovery was running'

    def _reset_streams(self) -> None:
        self._last_state_ns: Optional[int] = None
        self._last_jacobian_ns: Optional[int] = None
        self._first_state_ns: Optional[int] = None
        self._first_jacobian_ns: Optional[int] = None
        self._last_pair_ns: Optional[int] = None
        self._motion_ref: Optional[tuple] = None
        self._moving_until_ns = -1
        self._states: dict = {}
        self._jacobians: dict = {}
        self._last_arrival_ns: Optional[int] = None

    # ---------------------------------------------------------------------------- input
    def _check_time(self, what: str, stamp_ns: int, last_ns: Optional[int], now_ns: int) -> str:
        if last_ns is not None and stamp_ns <= last_ns:
            kind = 'repeated' if stamp_ns == last_ns else 'out of order'
            return (f'{what} stamp {kind}: {stamp_ns / _NS:.6f} s after '
                    f'{last_ns / _NS:.6f} s')
        age = (now_ns - stamp_ns) / _NS
        limit = self._data_timeout(self.params.stale_timeout)
        if age > limit:
            return f'stale {what}: {1e3 * age:.1f} ms old (limit {1e3 * limit:.0f} ms)'
        if -age > self.params.future_tolerance:
            return f'{what} stamped {-1e3 * age:.1f} ms in the future (clock mismatch)'
        return ''

    def moving(self) -> bool:
        """True while the robot moves, or moved within rest_timeout (stamp time)."""
        return self._last_state_ns is not None and self._last_state_ns <= self._moving_until_ns

    def _data_timeout(self, in_motion: float) -> float:
        return in_motion if self.moving() else max(in_motion, self.params.rest_timeout)

    def _note_motion(self, stamp_ns: int, q: np.ndarray) -> None:
        if self._motion_ref is not None:
            previous_ns, previous_q = self._motion_ref
            dt = (stamp_ns - previous_ns) / _NS
            if dt > 0.0 and float(np.max(np.abs(q - previous_q))) > self.params.rest_speed * dt:
                self._moving_until_ns = stamp_ns + int(self.params.rest_timeout * _NS)
        self._motion_ref = (stamp_ns, q.copy())

    def on_robot_state(self, stamp_ns: int, q: np.ndarray, tau_J: np.ndarray, bMe: np.ndarray,
                       now_ns: int) -> bool:
        """A FrankaRobotState sample (q, tau_J, measured TCP pose bMe); True if the state changed."""
        self.states_received += 1
        self._last_arrival_ns = now_ns
        if q.shape != (7,) or tau_J.shape != (7,):
            return self.fault(f'robot state has {q.size} positions and {tau_J.size} efforts, expected 7')
        if not (_finite(q) and _finite(tau_J) and _finite(bMe)):
            return self.fault(f'non-finite value in the robot state at {stamp_ns / _NS:.6f} s '
                              f'(q, tau_J or o_t_ee)')
        problem = self._check_time('robot state', stamp_ns, self._last_state_ns, now_ns)
        if problem:
            return self.fault(problem)
        self._note_motion(stamp_ns, q)
        self._last_state_ns = stamp_ns
        if self._first_state_ns is None:
            self._first_state_ns = stamp_ns
        partner = self._jacobians.pop(stamp_ns, None)
        if partner is None:
            self._states[stamp_ns] = (q, tau_J, bMe)
            return False
        self._last_pair_ns = stamp_ns
        return self._process(stamp_ns, q, tau_J, bMe, partner[0], partner[1])

    def on_jacobian(self, stamp_ns: int, q: np.ndarray, jacobian: np.ndarray, now_ns: int) -> bool:
        """A ZeroJacobian sample (q it was computed at, 6x7 J); True if the state changed."""
        self.jacobians_received += 1
        self._last_arrival_ns = now_ns
        if jacobian.shape != (6, 7) or q.shape != (7,):
            return self.fault('zero Jacobian must be 6x7 (42 values) with 7 joint positions')
        if not (_finite(jacobian) and _finite(q)):
            return self.fault(f'non-finite value in the zero Jacobian at {stamp_ns / _NS:.6f} s')
        problem = self._check_time('zero Jacobian', stamp_ns, self._last_jacobian_ns, now_ns)
        if problem:
            return self.fault(problem)
        self._last_jacobian_ns = stamp_ns
        if self._first_jacobian_ns is None:
            self._first_jacobian_ns = stamp_ns
        partner = self._states.pop(stamp_ns, None)
        if partner is None:
            self._jacobians[stamp_ns] = (q, jacobian)
            return False
        self._last_pair_ns = stamp_ns
        return self._process(stamp_ns, partner[0], partner[1], partner[2], q, jacobian)

    def check_pairs(self) -> bool:
        """FAULT when states and Jacobians stop pairing: both streams flow but no state and
        Jacobian with the same stamp has arrived for more than pair_timeout of stamp time.

        Each stream is in stamp order (checked on arrival), so a sample older than the last pair,
        or older than the other stream's first sample, can never be paired: its partner was lost
        (a reader queue overflowing under load) or published before the other subscription
        matched (startup). Those are dropped and counted in ``unpaired_dropped``, not faulted;
        lost data shows up as silence or staleness. A partner stream that never starts gets
        STARTUP_GRACE_S.

        Call it after everything queued has been fed in (not after every message): a reader that
        drains one stream's backlog before the other's would otherwise see partners as missing.
        """
        stamps = [s for s in (self._last_state_ns, self._last_jacobian_ns) if s is not None]
        if not stamps:
            return False
        newest_ns = max(stamps)
        both_started = self._first_state_ns is not None and self._first_jacobian_ns is not None
        if both_started:
            pairable_from = max(self._first_state_ns, self._first_jacobian_ns)
            if self._last_pair_ns is not None:
                pairable_from = max(pairable_from, self._last_pair_ns)
            for buffer in (self._states, self._jacobians):
                for stamp in [s for s in buffer if s < pairable_from]:
                    del buffer[stamp]
                    self.unpaired_dropped += 1
            allowed_ns = int(self.params.pair_timeout * _NS)
        else:
            pairable_from = self._first_state_ns if self._first_state_ns is not None else self._first_jacobian_ns
            allowed_ns = int(max(self.params.pair_timeout, STARTUP_GRACE_S) * _NS)
        if not (self._states or self._jacobians) or newest_ns - pairable_from <= allowed_ns:
            return False
        oldest = min(list(self._states) + list(self._jacobians))
        if newest_ns - oldest <= allowed_ns:
            return False
        n_states, n_jacobians = len(self._states), len(self._jacobians)
        if both_started and min(n_states, n_jacobians) * _MISMATCH_RATIO < max(n_states, n_jacobians):
            # One stream has (almost) no unpaired samples: it is late or lost some samples, not
            # mismatched (its reader is behind, e.g. the larger robot-state messages under load,
            # and a straggler whose partner was lost is no evidence of two clocks). Lateness is
            # judged by the staleness limit, like any late data. A real mismatch leaves both
            # streams' samples unpaired at the same rate.
            late = 'robot state' if n_states < n_jacobians else 'zero Jacobian'
            lag_ns = newest_ns - pairable_from
            limit = self._data_timeout(self.params.stale_timeout)
            if lag_ns <= int(limit * _NS):
                return False
            self._states.clear()
            self._jacobians.clear()
            return self.fault(f'stale {late}: none for {1e3 * lag_ns / _NS:.0f} ms while the other '
                              f'stream arrives (limit {1e3 * limit:.0f} ms)')
        if not both_started:
            missing = 'zero Jacobian' if self._first_jacobian_ns is None else 'robot state'
            reason = (f'mismatched data: no {missing} at all {1e3 * (newest_ns - pairable_from) / _NS:.0f} ms '
                      f'after the first sample of the other stream')
        else:
            reason = (f'mismatched data: no robot state and zero Jacobian with the same stamp for '
                      f'{1e3 * (newest_ns - pairable_from) / _NS:.0f} ms ({len(self._states)} states, '
                      f'{len(self._jacobians)} Jacobians unpaired)')
        self._states.clear()
        self._jacobians.clear()
        return self.fault(reason)

    def check_silence(self, now_ns: int) -> bool:
        """FAULT when data were flowing and nothing arrived for silence_timeout."""
        if self._last_arrival_ns is None:
            return False
        silent = (now_ns - self._last_arrival_ns) / _NS
        if silent > self._data_timeout(self.params.silence_timeout):
            self._last_arrival_ns = None  # report once; re-armed by the next sample
            return self.fault(f'stale: no robot data for {1e3 * silent:.0f} ms')
        return False

    # ---------------------------------------------------------------------------- processing
    def _process(self, stamp_ns, q, tau_J, bMe, q_jacobian, J) -> bool:
        self.samples_processed += 1
        self.sample_stamp_ns = stamp_ns
        dq = float(np.max(np.abs(q - q_jacobian)))
        if dq > self.params.q_match_tolerance:
            return self.fault(f'mismatched data: the zero Jacobian at {stamp_ns / _NS:.6f} s was '
                              f'computed at another q (|dq| = {dq:.2e} rad)')
        if self.estimator is None:
            self.measurement = None
            self.margin = math.nan
            self.waypoint = -1
            return self._set(OK, '')
        limits = self.params.limits
        m = self.estimator.measure(q, tau_J, J, bMe, limits)
        m.stamp_ns = stamp_ns
        self.measurement = m
        if m.condition > self.params.jacobian_condition_max:
            return self.fault(f'zero Jacobian ill-conditioned (condition {m.condition:.3g} > '
                              f'{self.params.jacobian_condition_max:g}): wrench not recoverable')
        # The waypoint is found when asked (status rate), and only from a reconstruction that is
        # the limb's: off the model, the IK's nearest fit names a waypoint the arm is not at.
        self._off_model = not m.attached(self.params)
        self._waypoint_theta = None if self._off_model else m.theta
        if self._off_model:
            self.margin = math.nan
            self._over = 0
            return self._set(WARN, f'grasp off the limb model by {1e3 * m.ik_position_error:.0f} mm'
                                   f' / {math.degrees(m.ik_orientation_error):.1f} deg: '
                                   'reactions not judged')
        judged = self.recovery_limits or limits
        verdict = evaluate_reactions(m.reactions, judged)
        self.margin = verdict.margin
        tracker = self.tracker
        if tracker is not None:
            tracker.add(stamp_ns, m.theta, m.wrench)
        if not verdict.safe:
            self._over += 1
            if self._over >= self.params.stop_samples:
                count = f' ({self._over} consecutive samples)' if self.params.stop_samples > 1 else ''
                rule = ' (recovery rule: above its level at the start)' if self.recovery_limits else ''
                return self._set(STOP, f'measured {verdict.reason}{count}{rule}', latch=True)
            return self._set(WARN, f'measured {verdict.reason} ({self._over} of '
                                   f'{self.params.stop_samples} samples)')
        self._over = 0
        level, predicted = (tracker.level, tracker.reason) if tracker is not None else (0, '')
        if level == 2:
            return self._set(STOP, predicted, latch=True)
        if verdict.warn or level == 1:
            reasons = [r for r in (f'measured {verdict.reason}' if verdict.warn else '',
                                   predicted) if r]
            return self._set(WARN, '; '.join(reasons))
        return self._set(OK, '')

    @property
    def waypoint(self) -> int:
        """Plan waypoint nearest to the latest measured limb configuration.

        -1 without a plan, before a sample, and while the grasp is off the limb model (the limb
        configuration is not reconstructed then; the last judged waypoint is kept for the
        progress tie-break of the next one).
        """
        if self._off_model:
            return -1
        if self._waypoint_theta is not None:
            self._waypoint = self._nearest_waypoint(self._waypoint_theta)
            self._waypoint_theta = None
        return self._waypoint

    @waypoint.setter
    def waypoint(self, value: int) -> None:
        self._waypoint = int(value)
        self._waypoint_theta = None
        self._off_model = False

    def _nearest_waypoint(self, theta: Optional[np.ndarray]) -> int:
        """Index of the plan waypoint nearest to ``theta`` in joint space. A path may pass the
        same configuration twice: among the waypoints within ``_WAYPOINT_SLACK`` of the nearest
        distance, the one closest in index to the previous waypoint wins (progress, no jumps)."""
        if theta is None or self.limb_plan is None or not len(self.limb_plan.waypoints):
            return -1
        d = self.limb_plan.waypoints - theta
        dist = np.sqrt(np.einsum('ij,ij->i', d, d))
        near = np.flatnonzero(dist <= dist.min() + _WAYPOINT_SLACK)
        previous = max(self._waypoint, 0)
        # index distance to the previous waypoint, going back counts a little more than forward
        cost = np.abs(near - previous) + 0.5 * (near < previous)
        return int(near[np.argmin(cost)])

    def predicted(self) -> Optional[tuple[Reactions, float]]:
        """The plan's prediction at the latest measured limb configuration and its margin."""
        m = self.measurement
        if m is None or m.theta is None or self.estimator is None:
            return None
        rx = solve_reactions(self.estimator.arm, m.theta, self.model, limits=self.params.limits)
        return rx, evaluate_reactions(rx, self.params.limits).margin
