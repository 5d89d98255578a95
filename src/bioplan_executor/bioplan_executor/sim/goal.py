"""The executor's goal in lockstep: ExecutePlan and Recover as one explicit state machine.

The executor node runs a goal as blocking code in a worker thread (``ExecutorNode._run_goal``,
``RecoveryActions._run_recovery``): it waits for its peers, for the robot at the plan start,
for a status after the recovery rule, for the arm detached, then supervises and waits for rest.
Here each wait is a :class:`GoalPhase`, and :meth:`Goal.step` (called at every supervision tick
of the harness, and once when the goal arrives) is the one transition function: it does what
the node does between two waits and returns at the next one. Every check is the product's own
(``preflight``, ``build_execution_trajectory``, ``ExecutionSupervisor.step``, ``admit``,
``RecoveryPlanner``); only the waiting is replaced by phases, timed by the simulated clock.

Kinds: ``execute`` (the harness's plan), ``resume``, ``retreat``, ``release`` (the held plan;
``recover`` needs the limb planner and is not part of the harness).
"""

from __future__ import annotations

import enum
import math
from typing import TYPE_CHECKING, Optional

import numpy as np

from bioplan_safety.errors import BioplanError

from bioplan_executor.execution.core import (STALENESS_CODES, ExecutionError, ExecutionSupervisor,
                                             build_execution_trajectory, hold_target, preflight)
from bioplan_executor.execution.recovery_core import RecoveryObservation, admit

if TYPE_CHECKING:
    from .lockstep import Lockstep

__all__ = ['KINDS', 'GoalPhase', 'Goal']

KINDS = ('execute', 'resume', 'retreat', 'release')
_SETTLE_CODES = ('CANCELED', 'SAFETY_STOP', 'SAFETY_FAULT', 'NO_MONITOR', 'TRACKING_ERROR',
                 'OPERATOR_LOST')
_STATUS_CLEAR_TIMEOUT = 1.0   # RecoveryActions._wait_status_clear
_GRIPPER_TIMEOUT = 2.0        # RecoveryNodeParams.gripper_timeout


class GoalPhase(enum.Enum):
    """Where a goal waits (module docstring)."""

    WAIT_PEERS = 'wait_peers'        # a first status and robot state (startup_wait)
    WAIT_START = 'wait_start'        # execute: the robot at the plan start (start_wait)
    ADMIT = 'admit'                  # recovery: admission on a recovery observation
    WAIT_CLEAR = 'wait_clear'        # retreat: a status that is not STOP/FAULT after start_recovery
    WAIT_DETACHED = 'wait_detached'  # release: the driver reports the arm let go
    ARMING = 'arming'                # the last preflight, then the trajectory is sent
    RUNNING = 'running'              # ExecutionSupervisor.step every tick
    SETTLING = 'settling'            # after a stop: wait for rest (stop_settle_timeout)
    DONE = 'done'


class _Wait(Exception):
    """The phase waits for the next supervision tick."""


class Goal:
    """One ExecutePlan or Recover goal (module docstring).

    Parameters
    ----------
    harness : Lockstep
    kind : one of KINDS
    speed_scale : the goal's speed_scale (0: 1)
    deadman : the goal has an operator deadman (the station's); its timeout is the executor's
        ``deadman_timeout``

    Attributes
    ----------
    phase : GoalPhase; done, code, message : the outcome once DONE
    supervisor : the ExecutionSupervisor once the trajectory was sent
    moved : a trajectory was sent; cancel_requested : the operator asked to cancel
    """

    def __init__(self, harness: 'Lockstep', kind: str, speed_scale: float = 0.0,
                 deadman: bool = False) -> None:
        if kind not in KINDS:
            raise ValueError(f'unknown goal kind {kind!r} (one of {KINDS})')
        self.h = harness
        self.kind = kind
        self.speed_scale = speed_scale
        p = harness.params.executor
        self.deadman_timeout: Optional[float] = p.resolve_deadman_timeout(0.0) if deadman else None
        self.deadman_since_ns: Optional[int] = harness.now_ns if deadman else None
        self.phase = GoalPhase.WAIT_PEERS if kind == 'execute' else GoalPhase.ADMIT
        self.since_ns = harness.now_ns
        self.rechecked = False
        self.done = False
        self.code = ''
        self.message = ''
        self.supervisor: Optional[ExecutionSupervisor] = None
        self.moved = False
        self.hold_sent = False
        self.cancel_requested = False
        self.recovery_rule = False
        self.names = tuple(harness.plan.trajectory.joint_names)
        self.ctx = None
        self.motion = None
        self.q_now: Optional[np.ndarray] = None
        self.last_good = None
        self.still_since: Optional[float] = None
        if kind == 'execute' and not harness.robot_plan_known:
            self._finish('NO_ROBOT_PLAN', 'plan has no robot motion yet: call plan_robot_motion first')

    # ---------------------------------------------------------------------- helpers
    def _obs(self):
        return self.h.observation(self.cancel_requested, self.deadman_since_ns)

    def _elapsed(self) -> float:
        return (self.h.now_ns - self.since_ns) * 1e-9

    def _enter(self, phase: GoalPhase) -> None:
        self.phase, self.since_ns, self.rechecked = phase, self.h.now_ns, False

    def _preflight(self):
        """``ExecutorNode._preflight``: a stale peer is looked at again one tick later."""
        obs = self._obs()
        try:
            preflight(obs, self.h.params.executor, self.deadman_timeout)
        except ExecutionError as exc:
            if exc.code not in STALENESS_CODES or self.rechecked:
                raise
            self.rechecked = True
            raise _Wait() from exc
        self.rechecked = False
        self._admitted('preflight', obs.q, obs.dq)
        return obs

    def _admitted(self, what: str, q, dq) -> None:
        finite = bool(q is not None and np.all(np.isfinite(q))
                      and (dq is None or np.all(np.isfinite(dq))))
        self.h.ledger.admissions.append((self.h.now_ns, f'{self.kind}:{what}', finite))

    def _finish(self, code: str, message: str) -> None:
        """The node's ``finally``: end the recovery rule, hold if it moved and did not succeed."""
        if self.recovery_rule:
            self.recovery_rule = False
            self.h.monitor_service('end_recovery')
        if self.moved and not self.hold_sent and code != 'SUCCESS':
            self._send_hold()
        self.phase, self.done, self.code, self.message = GoalPhase.DONE, True, code, message

    def _send_hold(self, obs=None) -> None:
        """``ExecutorNode._send_hold``."""
        h, p = self.h, self.h.params.executor
        if obs is None or obs.q is None or not np.all(np.isfinite(obs.q)):
            obs = self._obs()
        if obs.q is None or not np.all(np.isfinite(obs.q)):
            h.send_trajectory(self.names, [], np.zeros((0, 7)), None)
        else:
            target = hold_target(obs.q, obs.dq, obs.driver_age, p.hold_duration,
                                 h.panda.q_min, h.panda.q_max)
            h.send_trajectory(self.names, [p.hold_duration], target[None, :], np.zeros((1, 7)))
        self.hold_sent = True

    # ---------------------------------------------------------------------- the transition
    def step(self) -> None:
        """Advance the goal as far as it goes without waiting (module docstring)."""
        while not self.done:
            phase = self.phase
            try:
                self._act()
            except _Wait:
                return
            except BioplanError as exc:   # ExecutionError, UnreachableError: the goal's code
                self._finish(exc.code, str(exc))
                return
            if self.phase is phase:   # the phase waits for a later tick
                return

    def _act(self) -> None:
        P, h, p = GoalPhase, self.h, self.h.params.executor
        phase = self.phase
        if phase is P.WAIT_PEERS:
            obs = self._obs()
            never = obs.safety_state is None or obs.q is None or obs.operator_age == math.inf
            if never and self._elapsed() < p.startup_wait:
                return
            self._preflight()
            self._enter(P.WAIT_START)
        elif phase is P.WAIT_START:
            obs = self._obs()
            q0 = h.plan.trajectory.positions[0]
            at_start = obs.q is not None and np.all(np.isfinite(obs.q)) and \
                float(np.max(np.abs(obs.q - q0))) <= p.goal_tolerance
            if not at_start and self._elapsed() < p.start_wait:
                return
            obs = self._preflight()
            build_execution_trajectory(obs.q, h.plan.trajectory, self.speed_scale,
                                       h.panda.dq_max, p)
            if self.cancel_requested:
                raise ExecutionError('CANCELED', 'canceled before the motion started')
            h.publish_plans()
            self.motion, self.ctx = h.plan.trajectory, h.plan.held_context()
            self._enter(P.ARMING)
        elif phase is P.ADMIT:
            self._admit()
        elif phase is P.WAIT_CLEAR:
            obs = self._obs()
            if obs.safety_state is not None and obs.safety_state < 2 and obs.monitor_age < 0.1:
                self._enter(P.ARMING)
            elif self._elapsed() >= _STATUS_CLEAR_TIMEOUT:
                code = 'SAFETY_STOP' if obs.safety_state == 2 else 'SAFETY_FAULT'
                raise ExecutionError(code, 'the monitor latched again at once under the recovery '
                                     f'rule: {obs.safety_reason}')
        elif phase is P.WAIT_DETACHED:
            if not h.driver.load_state.attached:
                h.held = None
                self._enter(P.ARMING)
            elif self._elapsed() >= _GRIPPER_TIMEOUT:
                raise ExecutionError('NOT_READY', 'the driver did not report the arm detached')
        elif phase is P.ARMING:
            self._arm()
        elif phase is P.RUNNING:
            self._supervise()
        elif phase is P.SETTLING:
            self._settle()

    def _admit(self) -> None:
        """``RecoveryActions._run_recovery`` up to the recovery rule or the gripper."""
        h, p = self.h, self.h.params.executor
        obs = self._obs()
        live = obs.safety_state is not None and obs.monitor_age <= p.monitor_timeout
        driver_live = obs.q is not None and obs.driver_age <= p.driver_timeout
        if not (live and driver_live) and not self.rechecked:
            self.rechecked = True      # staleness is confirmed over two ticks
            raise _Wait()
        status = h.status
        limb = status.limb_joints if live and status is not None and \
            status.limb_joints is not None and len(status.limb_joints) == 5 else None
        robs = RecoveryObservation(live, driver_live, obs.q, obs.dq, obs.safety_state,
                                   obs.safety_reason, limb,
                                   bool(live and status is not None and status.ground_supported))
        held = h.held
        where = admit(self.kind, held, robs, h.params.recovery)
        self._admitted('admit', obs.q, obs.dq)
        self.q_now = np.asarray(obs.q, dtype=float)
        self.ctx = held
        if self.kind in ('resume', 'retreat'):
            self.motion = h.recovery.along_plan(self.kind, held, self.q_now, where[0]).trajectory
        else:
            theta = limb if limb is not None else held.limb_path[0]
            self.motion = h.recovery.release(held, self.q_now, held.arm, theta).trajectory
        build_execution_trajectory(self.q_now, self.motion, self.speed_scale, h.panda.dq_max, p)
        if self.cancel_requested:
            raise ExecutionError('CANCELED', 'canceled before the motion started')
        if self.kind == 'retreat':
            self.recovery_rule = True       # the cleanup ends it, whatever happens next
            h.monitor_service('start_recovery')
            self._enter(GoalPhase.WAIT_CLEAR)
        elif self.kind == 'release':
            h.open_gripper()
            self._enter(GoalPhase.WAIT_DETACHED)
        else:
            self._enter(GoalPhase.ARMING)

    def _arm(self) -> None:
        """The last preflight; then the trajectory goes to the driver and supervision starts."""
        h, p = self.h, self.h.params.executor
        obs = self._preflight()
        if self.q_now is not None and \
                float(np.max(np.abs(obs.q - self.q_now))) > h.params.recovery.path_tolerance:
            raise ExecutionError('LIMB_MISMATCH', 'the robot moved while the recovery was planned')
        trajectory = build_execution_trajectory(obs.q, self.motion, self.speed_scale,
                                                h.panda.dq_max, p)
        if self.kind != 'release':
            h.held = self.ctx
        self.supervisor = ExecutionSupervisor(trajectory, p, self.deadman_timeout)
        c = trajectory.commanded
        h.send_trajectory(trajectory.joint_names, c.times, c.positions, c.velocities)
        self.supervisor.start(h.now_ns * 1e-9)
        self.moved = True
        self._enter(GoalPhase.RUNNING)

    def _supervise(self) -> None:
        """One tick of ``ExecutorNode._supervise``."""
        obs = self._obs()
        finite = obs.q is not None and np.all(np.isfinite(obs.q)) and \
            (obs.dq is None or np.all(np.isfinite(obs.dq)))
        if obs.q is not None and np.all(np.isfinite(obs.q)):
            self.last_good = obs
        sup = self.supervisor
        decision = sup.step(obs)
        if not finite:
            self.h.ledger.nonfinite_steps.append((self.h.now_ns, decision.code,
                                                  sup.fault_since is not None))
        if decision.send_hold:
            self._send_hold(self.last_good)
        if decision.done:
            self.code, self.message = decision.code, decision.message
            if decision.code in _SETTLE_CODES:
                self._enter(GoalPhase.SETTLING)
                self.still_since = None
            else:
                self._finish(decision.code, decision.message)

    def _settle(self) -> None:
        """One tick of ``ExecutorNode._wait_for_rest``."""
        p = self.h.params.executor
        obs = self._obs()
        still = (obs.dq is not None and obs.driver_age <= p.driver_timeout
                 and float(np.max(np.abs(obs.dq))) <= p.rest_velocity)
        self.still_since = (self.still_since or obs.now) if still else None
        t = self._elapsed()
        if self.still_since is not None and t >= p.hold_duration and \
                obs.now - self.still_since >= 5 * p.supervise_period:
            self._finish(self.code, self.message + '; robot at rest')
        elif t >= p.hold_duration + p.stop_settle_timeout:
            self._finish(self.code, self.message + '; robot NOT confirmed at rest')
