"""Mock Franka driver, simulator core (ROS-free): the Panda following a streamed trajectory at
1 kHz with a passive human arm hanging from its grasp.

What a real Panda with the franka_ros2 joint_trajectory_controller would do, in numbers:

- follow a joint trajectory with ``joint_trajectory_controller`` semantics (:mod:`.trajectory`);
- report what libfranka reports (:mod:`.sensor`): q, dq, the measured link-side torques
  ``tau_J = g(q) + J(q)^T w_on_robot + bias + noise``, the filtered external torque, the external
  wrench estimate, the TCP pose, the zero Jacobian and the robot mode (MOVE, IDLE, REFLEX,
  USER_STOPPED);
- carry the casualty's passive arm (:mod:`.limb_load`);
- obey the safety monitor (hold on STOP/FAULT, optional watchdog) and the user stop through one
  explicit state machine (:mod:`.modes`).

Frames (aMb = pose of frame b in frame a, 4x4): ``w`` world (casualty frame, z up), ``b`` robot
base (panda_link0), ``e`` hand TCP (panda_hand_tcp: the frame of o_t_ee and of the zero
Jacobian), ``g`` grasp frame on the forearm. ``wMb`` comes from the RobotPlan (base_pose),
``eMg`` from its hand_to_grasp; the grasp the hand holds is ``wMg = wMb @ bMe(q) @ eMg``.
"""

from __future__ import annotations

import collections
import math
import threading
from typing import Optional, Sequence, Tuple

import numpy as np
import pinocchio as pin

from bioplan_safety import biomech
from bioplan_safety.robot.panda import ARM_JOINT_NAMES, PandaModel, default_hand_to_grasp

from .errors import InvalidArgumentError, MotionLockedError, TrajectoryRejectedError
from .faults import FaultInjector
from .limb_load import LimbLoadModel, LoadState, wrench_on_robot_at_tcp
from .modes import (STATUS_FAULT, STATUS_STOP, Act, Action, DriverMode, Event, Inputs, robot_mode,
                    transition)
from .params import DriverParams, _finite
from .sensor import RobotSample, TorqueSensor, fill_kinematics
from .trajectory import JointSpline, TrajectoryCommand, build_spline

__all__ = ['DriverSim']

_CYCLE = Inputs(Event.CYCLE)
_CYCLE_USER_STOP = Inputs(Event.CYCLE, user_stop=True)
_SAFETY_OK = Inputs(Event.SAFETY_OK)


class DriverSim:
    """The simulated Panda: commands in, one :class:`RobotSample` per control cycle out.

    Thread use: :meth:`step` from the control loop; :meth:`update_load` from the load worker
    (and from :meth:`step` once at a placement, serialised by a lock);
    :meth:`command`, :meth:`on_safety_status`, :meth:`set_robot_plan`, :meth:`set_limb_plan`,
    :meth:`set_params` from ROS callbacks. Every event goes through
    :func:`~bioplan_executor.driver.modes.transition` under the hand-over lock, whichever thread
    reports it; the trajectory itself belongs to the control loop, which runs it only in FOLLOWING.
    Commands are handed over through single-reference swaps, never by sharing half-written arrays.

    Parameters
    ----------
    panda : PandaModel
    params : DriverParams
    q0 : initial joint positions (default Franka's ready pose)
    """

    def __init__(self, panda: PandaModel, params: Optional[DriverParams] = None,
                 q0: Optional[Sequence[float]] = None):
        self.panda = panda
        self.params = (params or DriverParams()).validate()
        self._lock = threading.Lock()      # the limb model (rebuilt by callbacks, used by the worker)
        self._load_update = threading.Lock()  # update_load: the worker, or the loop at a placement
        self._handoff = threading.Lock()   # the mode and the commands handed to the control loop
        self._data = panda.create_data()          # control loop's Pinocchio workspace
        self._load_data = panda.create_data()     # load worker's
        self._desired_data = panda.create_data()  # desired TCP pose (tracking lag only)
        self.sample = RobotSample()
        q0 = panda.q_neutral if q0 is None else _finite('q0', q0, (7,))
        if not panda.within_limits(q0):
            raise InvalidArgumentError('initial positions outside the joint limits')
        self.sample.q[:] = q0
        self.sample.q_d[:] = q0
        self._hold_q = np.array(q0, dtype=float)
        self._spline: Optional[JointSpline] = None
        self._spline_start_ns = 0
        self._pending: Optional[Tuple[TrajectoryCommand, int]] = None
        self._pending_place: Optional[np.ndarray] = None
        # The stop/hold state machine (modes.py) and the reason of the stop that holds the robot.
        self.mode = DriverMode.IDLE
        self._stop_reason: Optional[str] = None
        self._last_status_ns: Optional[int] = None
        # Frames of the load.
        self._wMb: Optional[np.ndarray] = None
        self.eMg = default_hand_to_grasp()
        self._side_from_plan: Optional[str] = None
        self._limb_start: Optional[np.ndarray] = None
        self.limb: Optional[LimbLoadModel] = None
        self.load_state = LoadState()
        self.gripper_open = False   # the mock gripper: open, the hand holds nothing
        self._q_shared = np.array(q0, dtype=float)
        self._stamp_shared = 0
        self._rebuild_limb()
        self.sensor = TorqueSensor(self.params.seed)
        self.faults = FaultInjector()
        self.start_ns: Optional[int] = None
        # (level, text) for the node to log; deque append/popleft are thread-safe.
        self.events: collections.deque = collections.deque(maxlen=1000)

    # ---------------------------------------------------------------- configuration
    def set_params(self, params: DriverParams) -> None:
        """Apply new (validated) parameters at run time."""
        params = params.validate()
        old = self.params
        self.params = params
        if params.seed != old.seed:
            self.sensor.reseed(params.seed)
        elif params.tau_noise_std != old.tau_noise_std:
            self.sensor.drop_noise()
        arm_fields = lambda lp: (lp.side, lp.upper_mass, lp.fore_mass, lp.upper_length,  # noqa: E731
                                 lp.fore_length)
        if arm_fields(params.load) != arm_fields(old.load):
            self._rebuild_limb(keep_theta=True)
        elif self.limb is not None:
            self.limb.params = params.load   # model, tone, push, tolerances: read at each update

    def _limb_side(self) -> str:
        side = self.params.load.side
        if side == 'plan':
            return self._side_from_plan or 'right'
        return side

    def _rebuild_limb(self, keep_theta: bool = False) -> None:
        theta = None
        if keep_theta and self.limb is not None:
            theta = self.limb.theta
        elif self._limb_start is not None:
            theta = self._limb_start
        with self._lock:
            self.limb = LimbLoadModel(self.params.load, self._limb_side(), theta)

    def set_robot_plan(self, wMb: np.ndarray, eMg: np.ndarray,
                       first_q: Optional[Sequence[float]] = None) -> bool:
        """Take wMb and eMg from a RobotPlan; place the robot at ``first_q`` if configured.

        Returns True when the robot was placed at the plan's first configuration.
        """
        self._wMb = _finite('base_pose', wMb, (4, 4)).copy()
        self.eMg = _finite('hand_to_grasp', eMg, (4, 4)).copy()
        if first_q is None or not self.params.start_at_plan:
            return False
        with self._handoff:   # rules 14-15; the loop asks again when it applies the placement
            _, action = transition(self.mode, Inputs(Event.PLACE,
                                                     user_stop=self.params.faults.user_stop))
            if action.kind is not Act.PLACE:
                return False
            q = _finite('first configuration', first_q, (7,))
            if not self.panda.within_limits(q, 1e-6):
                return False
            self._pending_place = np.clip(q, self.panda.q_min, self.panda.q_max)
        return True

    def set_limb_plan(self, side: str, theta_start: Optional[Sequence[float]]) -> None:
        """Take the arm's side and its start configuration from a LimbTrajectory."""
        if side not in ('right', 'left'):
            raise InvalidArgumentError(f'unknown arm side {side!r}', code='UNKNOWN_SIDE')
        self._side_from_plan = side
        self._limb_start = None if theta_start is None else biomech.as_theta(theta_start).copy()
        self.gripper_open = False   # a new limb plan starts with the arm grasped (the paper's runs)
        self._rebuild_limb()

    def open_gripper(self) -> str:
        """Open the mock gripper: the arm is let go where it is and loads the hand no more
        (until the next limb plan closes the gripper on it)."""
        was = self.gripper_open
        self.gripper_open = True
        return 'gripper already open' if was else 'gripper opened: the arm is let go'

    # ---------------------------------------------------------------- the state machine
    def _decide(self, inputs: Inputs) -> Action:
        """Apply one event to the mode (the caller holds ``_handoff``); log the rule's message."""
        mode, action = transition(self.mode, inputs)
        if action.rule in (1, 3):      # a stop: its reason is shown until motion resumes
            self._stop_reason = inputs.detail
        elif mode in (DriverMode.IDLE, DriverMode.FOLLOWING):
            self._stop_reason = None
        self.mode = mode
        if action.kind is Act.HOLD and mode in (DriverMode.STOPPED, DriverMode.USER_STOPPED):
            self._pending = None       # a command handed over before a stop never starts
        if action.message and action.kind is not Act.REFUSE:
            self.events.append((action.level, action.message))
        return action

    @property
    def stop_reason(self) -> Optional[str]:
        """Why the robot holds in REFLEX (STOPPED or REARMED); None otherwise."""
        return self._stop_reason

    def command(self, cmd: TrajectoryCommand, now_ns: int) -> None:
        """Hand a new trajectory to the control loop (it replaces the current one).

        Raises MotionLockedError while a stop holds the robot (rules 7-9; the trajectory is ignored),
        and TrajectoryRejectedError (at the next cycle it is only logged) for a malformed command that
        fails the checks which do not need the current state.
        """
        p = self.params
        seen = not (p.monitor_timeout_ms > 0.0 and self._last_status_ns is None)
        with self._handoff:
            action = self._decide(Inputs(Event.OFFER, self._stop_reason or '',
                                         p.faults.user_stop, status_seen=seen))
            if action.kind is Act.REFUSE:
                raise MotionLockedError(action.message)
            if len(cmd.times) and sorted(cmd.joint_names) != sorted(ARM_JOINT_NAMES):
                raise TrajectoryRejectedError(f'joint_names must be the 7 Panda joints, got '
                                         f'{list(cmd.joint_names)}')
            self._pending = (cmd, now_ns)

    def on_safety_status(self, state: int, reason: str, now_ns: int) -> None:
        """A SafetyStatus arrived: STOP/FAULT hold the robot (rule 1); OK/WARN re-arm it (2)."""
        self._last_status_ns = now_ns
        if state in (STATUS_STOP, STATUS_FAULT):
            name = 'STOP' if state == STATUS_STOP else 'FAULT'
            inputs = Inputs(Event.SAFETY_STOP, f'safety {name}: {reason}' if reason
                            else f'safety {name}')
        else:
            inputs = _SAFETY_OK
        with self._handoff:
            self._decide(inputs)

    def _hold_here(self) -> None:
        self._spline = None
        self._hold_q = self.sample.q_d.copy()

    def _follow_only_when_following(self) -> None:
        """The trajectory runs only in FOLLOWING: a HOLD (also one decided in a callback since the
        last cycle) drops it here, and the robot holds at the desired position it had reached."""
        if self._spline is not None and self.mode is not DriverMode.FOLLOWING:
            self._hold_here()

    # ---------------------------------------------------------------- the control cycle
    def _start_cycle(self, now_ns: int, user_stop: bool) -> None:
        """Rules 3-5, then what the callbacks handed over: a placement (14-15), a trajectory."""
        p = self.params
        if (p.monitor_timeout_ms > 0.0 and self._last_status_ns is not None
                and now_ns - self._last_status_ns > p.monitor_timeout_ms * 1e6):
            cycle = Inputs(Event.CYCLE, f'no safety status for more than '
                           f'{p.monitor_timeout_ms:.0f} ms', user_stop, watchdog_expired=True)
        else:
            cycle = _CYCLE_USER_STOP if user_stop else _CYCLE
        with self._handoff:   # callbacks hand over commands and stops; take them atomically
            self._decide(cycle)
            pending, self._pending = self._pending, None
            place, self._pending_place = self._pending_place, None
            if place is not None and self._decide(
                    Inputs(Event.PLACE, user_stop=user_stop)).kind is not Act.PLACE:
                place = None
        self._follow_only_when_following()
        if place is not None:
            s = self.sample
            s.q[:] = place
            s.q_d[:] = place
            self._hold_q = place.copy()
            # The arm's load at the new configuration now, not at the worker's next update:
            # a sample at the grasp without the arm's weight is a transient no real robot shows
            # (the monitor would judge the arm's whole weight on the shoulder).
            self._q_shared = place.copy()
            self._stamp_shared = now_ns
            self.update_load()
        if pending is not None:
            self._take(pending, user_stop)

    def _take(self, pending: Tuple[TrajectoryCommand, int], user_stop: bool) -> None:
        """Validate a handed-over command against the current state; rules 11-13 decide."""
        cmd, received_ns = pending
        s = self.sample
        try:
            spline = build_spline(cmd, s.q_d, s.dq_d, self.panda, self.params.interpolation,
                                  self.params.start_tolerance)
        except TrajectoryRejectedError as exc:
            self.events.append(('error', f'trajectory rejected: {exc}'))
            return
        detail = '' if spline is None else (f'a trajectory of {len(spline.times)} points, '
                                            f'{spline.duration:.2f} s')
        with self._handoff:
            action = self._decide(Inputs(Event.TRAJECTORY, detail, user_stop,
                                         empty=spline is None))
            if action.kind is Act.FOLLOW:
                self._spline = spline
                self._spline_start_ns = cmd.start_ns if cmd.start_ns else received_ns
        if action.kind is Act.HOLD:
            self._hold_here()

    def step(self, now_ns: int) -> RobotSample:
        """Advance the simulation to ``now_ns`` (ROS clock) and fill :attr:`sample`."""
        p = self.params
        s = self.sample
        if self.start_ns is None:
            self.start_ns = now_ns
        dt = 1.0 / p.rate_hz
        s.stamp_ns = now_ns
        s.time_s = (now_ns - self.start_ns) * 1e-9
        user_stop = p.faults.user_stop
        # Stops first: nothing below may move the robot while one holds it.
        self._start_cycle(now_ns, user_stop)
        # Desired state.
        if self._spline is not None:
            q_d, dq_d, finished = self._spline.sample((now_ns - self._spline_start_ns) * 1e-9)
            s.q_d[:] = q_d
            s.dq_d[:] = dq_d
            if finished:
                with self._handoff:
                    self._decide(Inputs(Event.FINISHED, user_stop=user_stop))   # rule 6
                self._follow_only_when_following()
        else:
            s.q_d[:] = self._hold_q
            s.dq_d[:] = 0.0
        # Measured state: ideal tracking, or a first-order lag.
        tau_c = p.tracking_time_constant
        if tau_c > 0.0:
            a = 1.0 - math.exp(-dt / tau_c)
            q_prev = s.q.copy()
            s.q += a * (s.q_d - s.q)
            s.dq[:] = (s.q - q_prev) / dt
        else:
            s.q[:] = s.q_d
            s.dq[:] = s.dq_d
        s.robot_mode = robot_mode(self.mode, user_stop)
        fill_kinematics(self.panda, self._data, self._desired_data if tau_c > 0.0 else None, s)
        self._q_shared = s.q.copy()   # one reference swap: the load worker never sees a torn q
        self._stamp_shared = now_ns
        # The load: the worker's wrench (world, at G) re-expressed at the current TCP.
        load = self.load_state
        s.load = load
        if load.attached and self._wMb is not None:
            bRw = self._wMb[:3, :3].T
            r = s.bMe[:3, :3] @ self.eMg[:3, 3]
            s.wrench_true[:] = wrench_on_robot_at_tcp(load.wrench_world, bRw, r)
        else:
            s.wrench_true[:] = 0.0
        np.dot(s.J.T, s.wrench_true, out=s.tau_J_d)
        s.tau_J_d += s.gravity
        self.sensor.measure(s, p.tau_bias, p.tau_noise_std, p.tau_ext_filter_hz, dt)
        return s

    # ---------------------------------------------------------------- the load worker
    def update_load(self) -> LoadState:
        """Recompute the arm's configuration and wrench from the latest measured q."""
        with self._load_update:
            return self._update_load()

    def _update_load(self) -> LoadState:
        q = self._q_shared
        stamp = self._stamp_shared
        with self._lock:
            limb = self.limb
        if self._wMb is None or limb is None:
            self.load_state = LoadState(stamp_ns=stamp,
                                        theta=limb.theta.copy() if limb else np.zeros(5))
            return self.load_state
        pin.framesForwardKinematics(self.panda.model, self._load_data, q)
        bMe = self._load_data.oMf[self.panda.tcp_fid].homogeneous
        wMg = self._wMb @ bMe @ self.eMg
        was = limb.attached
        if self.gripper_open:
            limb.attached = False
            state = LoadState(stamp_ns=stamp, theta=limb.theta.copy())
            if was:
                self.events.append(('info', 'arm released: the gripper is open'))
            self.load_state = state
            return state
        try:
            state = limb.update(wMg, stamp)
        except biomech.BiomechError as exc:
            self.events.append(('error', f'limb model failed: {exc}'))
            state = LoadState(stamp_ns=stamp, theta=limb.theta.copy())
        if state.attached != was:
            self.events.append(('info', 'arm attached: the hand holds the grasp' if state.attached
                                else 'arm released: no load on the hand'))
        self.load_state = state
        return state
