"""The safety chain in lockstep: driver simulator, monitor core and executor cores on one clock.

What the graph does between its processes, minus the processes: :class:`Lockstep` owns the mock
driver's simulator (:class:`~bioplan_executor.driver.sim.DriverSim`), the safety monitor's core
(:class:`~bioplan_safety.monitor.core.MonitorCore`, which owns the casualty tracker), the
execution supervisor (:class:`~bioplan_executor.execution.core.ExecutionSupervisor`, driven by the
goal machine of :mod:`.goal`) and the recovery core
(:mod:`~bioplan_executor.execution.recovery_core`), and wires them the way their nodes do, with
every message replaced by a direct call delivered in the same tick:

- every tick (1 ms): the driver steps (``DriverRuntime._control_step``: ``step`` then the fault
  injector's :class:`~bioplan_executor.driver.faults.PublishPlan`); the robot state and the zero
  Jacobian go to the monitor (``on_robot_state``, ``on_jacobian``, then ``check_pairs`` as the
  node's sample thread does once its queues are drained) and the robot state to the executor's
  latest-message slot; a status change is published at once (to the driver's
  ``on_safety_status`` and the executor's slot);
- every ``load_ticks``: the driver's load worker (``update_load``, 100 Hz);
- every ``heartbeat_ticks``: the monitor's heartbeat (``check_silence``, then a status);
- every ``supervise_ticks``: the executor's goal, if one runs (:mod:`.goal`).

Within a tick the order is the one a quiet machine shows: the driver's cycle, the monitor's
samples, the heartbeat, the executor. A trajectory or a status handed to the driver takes effect
at its next cycle, as in the real driver. Every timeout is the product's own parameter, compared
with the simulated clock, so it is counted in ticks; nothing reads a wall clock.

Frames (aMb = pose of frame b in frame a, 4x4): ``w`` world (the casualty frame, z up),
``b`` robot base (panda_link0), ``e`` hand TCP, ``g`` grasp frame on the forearm. The plan's
``wMb`` puts the Panda's ready pose on the limb's grasp at the start of the limb path; the
robot path is the Panda's IK of ``wMg(theta_k)`` along the limb path; ``eMg`` is the default
hand-to-grasp transform of the arm's side.

Seeded and deterministic: the only randomness is the driver's torque noise (``DriverParams.seed``).
"""

from __future__ import annotations

import collections
import functools
import math
from dataclasses import dataclass, field, replace
from typing import Callable, Optional, Tuple

import numpy as np

from bioplan_safety import biomech
from bioplan_safety.monitor.core import MonitorCore, MonitorParams
from bioplan_safety.names import SafetyState
from bioplan_safety.params import replace_values
from bioplan_safety.robot.panda import ARM_JOINT_NAMES, PandaModel, default_hand_to_grasp
from bioplan_safety.robot.transforms import invert

from bioplan_executor import driver as ds
from bioplan_executor.execution.core import ExecutorParams
from bioplan_executor.execution.recovery_core import HeldContext, RecoveryParams, RecoveryPlanner
from bioplan_executor.robot.timing import TimedTrajectory

__all__ = ['TICK_NS', 'PlanSpec', 'LockstepPlan', 'build_plan', 'LockstepParams', 'Status',
           'WireFaults', 'Ledger', 'Lockstep']

TICK_NS = 1_000_000          # one control cycle of the Panda: 1 ms
_T0_NS = 1_000 * 1_000_000_000   # the simulated clock starts at 1000 s (stamps are never 0)


# ------------------------------------------------------------------------------------ the plan
@dataclass(frozen=True)
class PlanSpec:
    """The limb motion of the harness's plan: a straight joint-space lift of the arm.

    Attributes
    ----------
    plan_id : the plan's id on every "topic"
    center_deg : limb configuration at the start [deg] (shoulder flexion, abduction, rotation,
        elbow flexion, pronation); the default holds the arm up, off the ground
    delta_deg : the motion from the start to the goal [deg]
    waypoints : waypoints of the limb path (>= 2)
    duration : time of the plan [s] (quasi-static: a few cm/s at the grasp)
    side, force_model : the arm and the plan's prediction model
    """

    plan_id: str = 'lockstep'
    center_deg: Tuple[float, ...] = (60.0, 10.0, 0.0, 30.0, 0.0)
    delta_deg: Tuple[float, ...] = (4.0, 0.0, 0.0, 4.0, 0.0)
    waypoints: int = 6
    duration: float = 1.0
    side: str = 'right'
    force_model: str = 'balanced'


@dataclass(frozen=True)
class LockstepPlan:
    """A limb plan and its robot plan, as the executor publishes them (ROS-free).

    Attributes
    ----------
    spec : what it was built from
    limb_path : (N, 5) limb waypoints [rad]; limb_times : (N,) their time_from_start [s]
    wMb, eMg : base pose in the world and hand-to-grasp transform (4x4)
    trajectory : the robot plan's joint trajectory (plan joint order = ARM_JOINT_NAMES)
    arm : the casualty's arm the plan was made for (Table I)
    """

    spec: PlanSpec
    limb_path: np.ndarray
    limb_times: np.ndarray
    wMb: np.ndarray
    eMg: np.ndarray
    trajectory: TimedTrajectory
    arm: biomech.ArmModel

    def held_context(self) -> HeldContext:
        """What the executor holds once it executed this plan (``node_recovery._held_context``)."""
        return HeldContext(self.spec.plan_id, self.spec.side, self.wMb, self.eMg,
                           np.asarray(self.trajectory.positions), self.limb_path,
                           tuple(self.trajectory.joint_names), self.arm)


def _tcp_ik(panda: PandaModel, target: np.ndarray, q: np.ndarray, data) -> np.ndarray:
    """Damped least squares on the TCP pose (position, rotation vector), warm-started at q."""
    import pinocchio as pin
    q = q.copy()
    for _ in range(100):
        bMe = panda.tcp_pose(q, data)
        err = np.concatenate([target[:3, 3] - bMe[:3, 3],
                              pin.log3(target[:3, :3] @ bMe[:3, :3].T)])
        if np.linalg.norm(err) < 1e-11:
            return q
        J = panda.zero_jacobian(q, data)
        q = q + J.T @ np.linalg.solve(J @ J.T + 1e-12 * np.eye(6), err)
    raise RuntimeError('lockstep plan: Panda IK did not converge (limb path out of reach)')


def build_plan(panda: PandaModel, spec: PlanSpec = PlanSpec()) -> LockstepPlan:
    """The plan of ``spec``: the base pose, the limb path and the robot path along it.

    Stage 3 with the base chosen instead of sampled (the ready pose holds the grasp at the
    start) and the timing uniform: the harness needs a plan the robot can follow with the arm
    attached, not the planner's.
    """
    arm = biomech.ArmModel.default(side=spec.side)
    eMg = default_hand_to_grasp(spec.side)
    data = panda.create_data()
    q = panda.q_neutral.copy()
    start = np.radians(np.asarray(spec.center_deg, dtype=float))
    delta = np.radians(np.asarray(spec.delta_deg, dtype=float))
    wMb = biomech.grasp_pose(arm, start) @ invert(panda.tcp_pose(q, data) @ eMg)
    bMw = invert(wMb)
    s = np.linspace(0.0, 1.0, max(2, int(spec.waypoints)))
    limb = start[None, :] + s[:, None] * delta[None, :]
    Q = []
    for theta in limb:
        q = _tcp_ik(panda, bMw @ biomech.grasp_pose(arm, theta) @ invert(eMg), q, data)
        Q.append(q.copy())
    Q = np.array(Q)
    times = s * float(spec.duration)
    V = np.zeros_like(Q)
    if len(Q) > 2:   # central differences inside, at rest at both ends (a Hermite trajectory)
        V[1:-1] = (Q[2:] - Q[:-2]) / (times[2:] - times[:-2])[:, None]
    trajectory = TimedTrajectory(times, Q, V, tuple(ARM_JOINT_NAMES))
    return LockstepPlan(spec, limb, times, wMb, eMg, trajectory, arm)


@functools.lru_cache(maxsize=8)
def _cached_plan(spec: PlanSpec) -> LockstepPlan:
    return build_plan(_cached_panda(), spec)


@functools.lru_cache(maxsize=1)
def _cached_panda() -> PandaModel:
    return PandaModel.load()


# ------------------------------------------------------------------------------ parameters
@dataclass(frozen=True)
class LockstepParams:
    """Everything the harness is configured by: the cores' own parameters and the wiring's rates.

    Attributes
    ----------
    driver, monitor, executor, recovery : the cores' parameters (the products' defaults, the
        driver seeded)
    plan : the plan of the run
    heartbeat_ticks : the monitor's status heartbeat period [ticks] (``status_rate_hz`` 50)
    supervise_ticks : the executor's supervision period [ticks] (``supervise_rate`` 50)
    load_ticks : the driver's load-worker period [ticks] (``load.rate_hz`` 100)
    operator_ticks : the operator's deadman heartbeat period [ticks] (the station's 10 Hz)
    events : how many lines of the event log are kept
    """

    driver: ds.DriverParams = ds.DriverParams(seed=1)
    monitor: MonitorParams = MonitorParams()
    executor: ExecutorParams = field(default_factory=ExecutorParams)
    recovery: RecoveryParams = field(default_factory=RecoveryParams)
    plan: PlanSpec = PlanSpec()
    heartbeat_ticks: int = 20
    supervise_ticks: int = 20
    load_ticks: int = 10
    operator_ticks: int = 100
    events: int = 400

    @classmethod
    def fast(cls, seed: int = 1) -> 'LockstepParams':
        """Every duration of the chain divided by 5, the rates kept: the same interplay of
        timeouts in 5x fewer ticks (the suite's profile; ``safety_fuzz --profile product`` runs
        the products' own values).

        Scaled: the monitor's stale/silence/rest/pair limits, the executor's timeouts, waits,
        approach and hold, the deadman, the plan's duration. Kept: the 1 kHz clock, the 50 Hz
        heartbeat and supervision, the 100 Hz load worker (rates, not limits) and the monitor's
        start-up grace for a partner stream (a module constant, 1 s).
        """
        m = MonitorParams()
        e = ExecutorParams()
        k = 0.2
        monitor = replace(m, stale_timeout=m.stale_timeout * k, silence_timeout=m.silence_timeout * k,
                          rest_timeout=m.rest_timeout * k, pair_timeout=m.pair_timeout * k)
        executor = replace(e, monitor_timeout=e.monitor_timeout * k, driver_timeout=e.driver_timeout * k,
                           min_approach_duration=e.min_approach_duration * k,
                           hold_duration=e.hold_duration * k,
                           goal_time_tolerance=e.goal_time_tolerance * k,
                           stop_settle_timeout=e.stop_settle_timeout * k,
                           startup_wait=e.startup_wait * k, start_wait=e.start_wait * k,
                           deadman_timeout=e.deadman_timeout * k)
        return cls(driver=ds.DriverParams(seed=seed), monitor=monitor, executor=executor.validate(),
                   plan=replace(PlanSpec(), duration=PlanSpec().duration * k), operator_ticks=20)


# ---------------------------------------------------------------------------------- messages
@dataclass(frozen=True)
class Status:
    """What a SafetyStatus carries that the driver and the executor read (``publish_status``).

    Attributes
    ----------
    state, latched, reason : the monitor's verdict
    sample_stamp_ns : stamp of the sample it was computed from (0: none)
    margin : measured force margin (NaN without a measurement)
    limb_joints : reconstructed limb configuration (None without one)
    ground_supported : the measured reactions' ground-support flag
    recovery : the recovery rule is in force
    published_ns : when the monitor published it (simulated clock)
    """

    state: int
    latched: bool
    reason: str
    sample_stamp_ns: int
    margin: float
    limb_joints: Optional[np.ndarray]
    ground_supported: bool
    recovery: bool
    published_ns: int


@dataclass
class WireFaults:
    """Faults of the "wires" between the cores, beside the driver's own (``faults.*``).

    Attributes
    ----------
    blind_monitor : the monitor receives no robot data (its input topics remapped or mistyped)
    monitor_dead : no status reaches the driver or the executor (the monitor process hung)
    nan_dq : the executor reads NaN joint velocities in the robot state (a corrupt field)
    """

    blind_monitor: bool = False
    monitor_dead: bool = False
    nan_dq: bool = False


@dataclass
class Ledger:
    """What the invariants need to know about the past (filled by the harness as it runs).

    Attributes
    ----------
    judged_ns : when the monitor last judged a sample with forces, OK or WARN near a limit
        (None: never since the harness started)
    processed_ns : when the monitor last processed a healthy paired sample (None: never)
    processed_since_reset : a healthy sample was processed since start-up or the last Reset
    published : the statuses published during the current step
    latch_clears : (now, by whom, the cleared state, its reason, the goal running or None) of
        every latch cleared
    nan_delivered : a non-finite robot state reached the monitor during the current step
    admissions : (now, what, q and dq finite) of every motion the executor let start
    nonfinite_steps : (now, decision code, holding) of every supervision tick whose
        observation had a non-finite q or dq
    outcomes : (now, goal kind, code, message, the Goal or None) of every goal that ended
    """

    judged_ns: Optional[int] = None
    processed_ns: Optional[int] = None
    processed_since_reset: bool = False
    published: list = field(default_factory=list)
    latch_clears: list = field(default_factory=list)
    nan_delivered: bool = False
    admissions: list = field(default_factory=list)
    nonfinite_steps: list = field(default_factory=list)
    outcomes: list = field(default_factory=list)

    def new_step(self) -> None:
        """Forget what belongs to the previous step only."""
        self.published.clear()
        self.nan_delivered = False


# ---------------------------------------------------------------------------------- harness
class Lockstep:
    """The driver simulator, the monitor core and the executor cores on one simulated clock.

    Parameters
    ----------
    params : LockstepParams
    panda : PandaModel (shared between the cores as the processes share the URDF; loaded once
        per process when not given)
    plan : LockstepPlan (built from ``params.plan`` and cached when not given)

    Attributes
    ----------
    now_ns : the simulated clock [ns]; ticks : control cycles so far
    driver, monitor : the cores themselves (read them; command through the methods below)
    wire : WireFaults; ledger : Ledger; events : recent events (text)
    goal : the executor's running goal (:class:`~.goal.Goal`) or None
    held : what the executor holds (recovery_core.HeldContext) or None
    """

    def __init__(self, params: Optional[LockstepParams] = None, panda: Optional[PandaModel] = None,
                 plan: Optional[LockstepPlan] = None) -> None:
        self.params = params or LockstepParams()
        self.panda = panda or _cached_panda()
        self.plan = plan or (_cached_plan(self.params.plan) if panda is None
                             else build_plan(self.panda, self.params.plan))
        p = self.params
        self.now_ns = _T0_NS
        self.ticks = 0
        self.driver = ds.DriverSim(self.panda, p.driver)
        self.monitor = MonitorCore(p.monitor, self.panda)
        # Release is planned without the collision check (no casualty scene in the harness).
        self.recovery = RecoveryPlanner(self.panda, p.recovery, check_collisions=False)
        self.wire = WireFaults()
        self.ledger = Ledger()
        self.events: collections.deque = collections.deque(maxlen=p.events)
        # The executor's latest-message slots: (value, received at [ns]).
        self.status: Optional[Status] = None
        self.status_rx_ns: Optional[int] = None
        self.state_rx: Optional[Tuple[np.ndarray, np.ndarray]] = None
        self.state_rx_ns: Optional[int] = None
        self.operator_present = True
        self.operator_rx_ns: Optional[int] = None
        self.robot_plan_known = False   # the executor stored the robot plan (plan_robot_motion)
        self.goal = None
        self.held: Optional[HeldContext] = None
        self.gripper_opened = False
        # The driver node's placement bookkeeping (plan ids of the last robot and limb plans).
        self._driver_plan_id = ''
        self._driver_limb_plan_id = ''
        self._processed = 0
        self.driver.update_load()          # DriverRuntime.start
        self._publish_status()             # the monitor node publishes once at start-up

    # ------------------------------------------------------------------------- the clock
    def advance(self, ms: int) -> None:
        """Run ``ms`` control cycles."""
        for _ in range(int(ms)):
            self.tick()

    def tick(self) -> None:
        """One control cycle of the whole chain (module docstring for the order)."""
        p = self.params
        self.now_ns += TICK_NS
        self.ticks += 1
        now, k = self.now_ns, self.ticks
        d = self.driver
        sample = d.step(now)
        plan = d.faults.apply(d.params.faults, sample, TICK_NS)
        if k % p.load_ticks == 0:
            d.update_load()
        if plan.state:
            dq = np.full(7, math.nan) if self.wire.nan_dq else sample.dq.copy()
            self.state_rx, self.state_rx_ns = (sample.q.copy(), dq), now
        if not self.wire.blind_monitor and (plan.state or plan.jacobian):
            self._feed_monitor(sample, plan, now)
        if k % p.heartbeat_ticks == 0:
            self._publish_status()   # the heartbeat (check_silence inside)
        if self.operator_present and k % p.operator_ticks == 0:
            self.operator_rx_ns = now
        if self.goal is not None and k % p.supervise_ticks == 0:
            self._step_goal()

    def _feed_monitor(self, s: ds.RobotSample, plan: ds.PublishPlan, now: int) -> None:
        """The monitor node's sample thread: both streams, then the pairing check."""
        m = self.monitor
        before = m.samples_processed
        changed = False
        if plan.state:
            q, tau, bMe = s.q.copy(), s.tau_J.copy(), s.bMe.copy()
            if not (np.all(np.isfinite(q)) and np.all(np.isfinite(tau))):
                self.ledger.nan_delivered = True
            changed |= self._monitor_call('sample', lambda: m.on_robot_state(
                plan.state_stamp_ns, q, tau, bMe, now))
        if plan.jacobian:
            changed |= self._monitor_call('sample', lambda: m.on_jacobian(
                plan.jacobian_stamp_ns, s.q.copy(), s.J.copy(), now))
        changed |= self._monitor_call('sample', m.check_pairs)
        if m.samples_processed > before and m.state != SafetyState.FAULT:
            led = self.ledger
            led.processed_ns = now
            led.processed_since_reset = True
            if (m.estimator is not None and m.measurement is not None
                    and m.measurement.reactions is not None and math.isfinite(m.margin)
                    and m.state in (SafetyState.OK, SafetyState.WARN) and not m.latched):
                led.judged_ns = now
        if changed:
            self._publish_status()

    # ------------------------------------------------------------------------- the monitor
    def _monitor_call(self, who: str, call: Callable):
        """Call into the monitor core and note a latch it cleared, and who cleared it."""
        m = self.monitor
        was = (m.latched, m.state, m.reason)
        result = call()
        if was[0] and not m.latched:
            self.ledger.latch_clears.append((self.now_ns, who, SafetyState(was[1]).name, was[2],
                                            self.goal))
        if who in ('reset', 'start_recovery'):
            self.ledger.processed_since_reset = False
        return result

    def _publish_status(self) -> None:
        """``SafetyMonitorNode.publish_status``: the silence watchdog first, then the status
        reaches the driver and the executor."""
        m = self.monitor
        self._monitor_call('heartbeat', lambda: m.check_silence(self.now_ns))
        meas = m.measurement
        rx = meas.reactions if meas is not None else None
        status = Status(int(m.state), bool(m.latched), m.reason, int(m.sample_stamp_ns),
                        float(m.margin) if meas is not None else math.nan,
                        None if meas is None or meas.theta is None else np.array(meas.theta),
                        bool(rx is not None and getattr(rx, 'ground_supported', False)),
                        m.recovery_limits is not None, self.now_ns)
        self.ledger.published.append(status)
        if self.wire.monitor_dead:
            return
        self.driver.on_safety_status(status.state, status.reason, self.now_ns)
        self.status, self.status_rx_ns = status, self.now_ns
        goal = self.goal
        if goal is not None and goal.supervisor is not None:
            goal.supervisor.note_margin(status.margin)

    def monitor_service(self, name: str) -> str:
        """An operator's (or the executor's) call of a monitor service: ``stop``, ``reset``,
        ``start_recovery``, ``end_recovery``; the node publishes a status after each."""
        m = self.monitor
        calls = {'stop': m.operator_stop, 'reset': m.reset, 'start_recovery': m.start_recovery,
                 'end_recovery': m.end_recovery}
        result = self._monitor_call(name, calls[name])
        self._publish_status()
        self.log(f'monitor {name}: {result}')
        return str(result)

    # ------------------------------------------------------------------------- the plans
    def publish_plans(self, plan: Optional[LockstepPlan] = None) -> None:
        """The executor publishes the limb plan, then the robot plan (latched topics): the
        monitor adopts both, the driver places the robot at a new plan's start with the arm."""
        plan = plan or self.plan
        spec = plan.spec
        self.monitor.set_limb_plan(spec.plan_id, spec.side, spec.force_model, plan.limb_path,
                                   None, plan.limb_times)
        self._publish_status()
        d = self.driver
        d.set_limb_plan(spec.side, plan.limb_path[0])       # driver node: _on_limb_plan
        self._driver_limb_plan_id = spec.plan_id
        self.monitor.set_robot_plan(spec.plan_id, plan.wMb, plan.eMg)
        self._publish_status()
        first_q = plan.trajectory.positions[0]
        new = spec.plan_id != self._driver_plan_id       # driver node: _on_robot_plan
        placed = d.set_robot_plan(plan.wMb, plan.eMg, first_q if new else None)
        self._driver_plan_id = spec.plan_id
        self.gripper_opened = d.gripper_open
        self.log(f'plans {spec.plan_id!r} published' + (' (robot placed)' if placed else ''))

    def plan_robot_motion(self) -> str:
        """``/executor/plan_robot_motion``: BUSY during a motion, else store and publish."""
        if self.goal is not None:
            self.log('plan_robot_motion: BUSY')
            return 'BUSY'
        self.robot_plan_known = True
        self.publish_plans()
        return 'SUCCESS'

    # ------------------------------------------------------------------------- the driver
    def set_faults(self, **values) -> None:
        """``ros2 param set mock_franka_driver faults.<name> <value>`` (validated)."""
        self._set_driver({f'faults.{k}': v for k, v in values.items()})

    def set_load(self, **values) -> None:
        """``ros2 param set mock_franka_driver load.<name> <value>`` (validated)."""
        self._set_driver({f'load.{k}': v for k, v in values.items()})

    def _set_driver(self, flat: dict) -> None:
        self.driver.set_params(replace_values(self.driver.params, flat))
        self.log('driver params: ' + ', '.join(f'{k}={v}' for k, v in flat.items()))

    def open_gripper(self) -> str:
        """``/mock_franka_driver/open_gripper``."""
        self.gripper_opened = True
        return self.driver.open_gripper()

    def send_trajectory(self, names, times, positions, velocities) -> str:
        """Publish a JointTrajectory to the driver; '' when handed over, else why it was not."""
        cmd = ds.TrajectoryCommand(tuple(names), np.asarray(times, float),
                                   np.asarray(positions, float).reshape(len(times), -1),
                                   None if velocities is None else
                                   np.asarray(velocities, float).reshape(len(times), -1), None)
        try:
            self.driver.command(cmd, self.now_ns)
        except (ds.MotionLockedError, ds.DriverSimError) as exc:   # the driver node logs and ignores
            self.log(f'driver: trajectory ignored: {exc}')
            return str(exc)
        return ''

    # ------------------------------------------------------------------------- the executor
    def observation(self, cancel: bool = False, deadman_since_ns: Optional[int] = None):
        """``ExecutorNode._observe``: the executor's view of its latest messages."""
        from bioplan_executor.execution.core import Observation
        now = self.now_ns
        status, state = self.status, self.state_rx
        operator_age = None
        if deadman_since_ns is not None:
            rx = self.operator_rx_ns
            operator_age = math.inf if rx is None or rx < deadman_since_ns else (now - rx) * 1e-9
        return Observation(
            now=now * 1e-9,
            driver_age=math.inf if state is None else (now - self.state_rx_ns) * 1e-9,
            q=None if state is None else state[0].copy(),
            dq=None if state is None else state[1].copy(),
            monitor_age=math.inf if status is None else (now - self.status_rx_ns) * 1e-9,
            safety_state=None if status is None else status.state,
            safety_reason='' if status is None else status.reason,
            cancel_requested=cancel, operator_age=operator_age)

    def start_goal(self, kind: str, **options) -> str:
        """An ExecutePlan or Recover goal (:mod:`.goal`); returns its code if it ended at once."""
        from .goal import Goal
        if self.goal is not None:
            self.ledger.outcomes.append((self.now_ns, kind, 'BUSY', 'another motion is running', None))
            self.log(f'{kind}: BUSY')
            return 'BUSY'
        self.goal = Goal(self, kind, **options)
        return self._step_goal()

    def cancel(self) -> None:
        """The operator cancels the running goal."""
        if self.goal is not None:
            self.goal.cancel_requested = True

    def _step_goal(self) -> str:
        goal = self.goal
        goal.step()
        if goal.done:
            self.goal = None
            self.ledger.outcomes.append((self.now_ns, goal.kind, goal.code, goal.message, goal))
            self.log(f'{goal.kind}: {goal.code}: {goal.message}')
            return goal.code
        return ''

    def log(self, text: str) -> None:
        self.events.append(f'{(self.now_ns - _T0_NS) / 1e6:9.0f} ms  {text}')
