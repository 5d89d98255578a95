"""Mock Franka driver, simulator core (ROS-free): the Panda following a streamed trajectory at
1 kHz with a passive human arm hanging from its grasp.

What a real Panda with the franka_ros2 joint_trajectory_controller would do, in numbers:

- follow a joint trajectory with ``joint_trajectory_controller`` semantics (a new command
  replaces the current one; ``time_from_start`` counts from the header stamp, or from receipt
  when the stamp is zero; the current state is prepended when the first point lies in the future;
  cubic Hermite interpolation where velocities are given, linear otherwise; after the last point
  the robot holds; an empty command holds at once);
- report what libfranka reports: q, dq, the measured link-side torques
  ``tau_J = g(q) + J(q)^T w_on_robot + bias + noise``, the filtered external torque, the external
  wrench estimate, the TCP pose, the zero Jacobian and the robot mode (MOVE, IDLE, REFLEX,
  USER_STOPPED);
- carry a simulated passive human arm (:mod:`bioplan_safety.biomech`): its configuration is the
  limb IK of the grasp frame the hand holds, its wrench the chosen "true" force-distribution
  model, plus passive muscle tone, an injected axial push along the humerus, and ground support;
- obey the safety monitor (hold on STOP/FAULT, optional watchdog) and inject the faults the
  monitor must detect (:class:`FaultParams`).

Frames (aMb = pose of frame b in frame a, 4x4):

- ``w`` world (casualty frame, z up, ground z = 0), ``b`` robot base (panda_link0), ``e`` hand TCP
  (panda_hand_tcp: the frame of o_t_ee and of the zero Jacobian), ``g`` grasp frame on the forearm.
- ``wMb`` comes from the RobotPlan (base_pose), ``eMg`` from its hand_to_grasp; the grasp the hand
  holds is ``wMg = wMb @ bMe(q) @ eMg``.
- The limb's wrench (:func:`bioplan_safety.biomech.solve_reactions`) is the robot's wrench ON the
  forearm, world axes, torque about the grasp point G. The robot feels its negative; moved to the
  TCP and expressed in base axes it is ``w_on_robot`` (force, torque about the TCP), the wrench
  that ``tau_J - g(q) = J^T w_on_robot`` refers to, and the one a monitor recovers with
  ``pinv(J^T)``.

Threads: :class:`DriverRuntime` runs the control loop (absolute deadlines, not a ROS timer) and a
slower load worker (limb IK + reactions). The loop only does O(1) work per cycle: the trajectory
sample, Pinocchio's FK/Jacobian/gravity and a few small vector operations; the load worker's
latest wrench (world axes, at G) is re-expressed at the current TCP every cycle.

Why the default "true" model is ``min_reaction``: a position-controlled robot fixes the grasp
pose, so the axial push along the humerus (the statics' null space) is set by the compliance of
the shoulder and elbow tissues; with comparable compliances the arm settles where the elastic
energy, roughly the sum of squared joint reactions, is least, which is the minimum-reaction
distribution. It is also well-posed everywhere, whereas the paper's rules diverge for a
horizontal humerus (hundreds of newtons that no real passive arm produces), and it differs from
the planner's usual prediction model (balanced), so the monitor's measured mode is exercised
against a load that is not its own prediction.
"""

from __future__ import annotations

import array
import collections
import ctypes
import math
import threading
import time
from dataclasses import dataclass, field, fields, replace
from typing import Callable, Optional, Sequence, Tuple

import numpy as np
import pinocchio as pin

from bioplan_safety import biomech
from bioplan_safety.biomech import limb_ik
from bioplan_safety.errors import BioplanError, finite_array
from bioplan_safety.limb_reference import null_space_reference, null_space_weight
from bioplan_safety.panda import ARM_JOINT_NAMES, PandaModel, default_hand_to_grasp

__all__ = [
    'DriverSimError', 'InvalidArgumentError', 'TrajectoryRejected', 'MotionLocked',
    'ROBOT_MODE_OTHER', 'ROBOT_MODE_IDLE', 'ROBOT_MODE_MOVE', 'ROBOT_MODE_REFLEX',
    'ROBOT_MODE_USER_STOPPED', 'ROBOT_MODE_NAMES',
    'LoadParams', 'FaultParams', 'DriverParams', 'TrajectoryCommand', 'JointSpline',
    'LoadState', 'LimbLoadModel', 'RobotSample', 'PublishPlan', 'FaultInjector', 'DriverSim',
    'LoopStats', 'PeriodicLoop', 'DriverRuntime', 'set_realtime_priority', 'wrench_on_robot_at_tcp', 'limb_jacobian',
    'ARM_JOINT_NAMES', 'PandaModel',
]

# franka_msgs / libfranka robot modes (same values as bioplan_msgs/FrankaRobotState).
ROBOT_MODE_OTHER = 0
ROBOT_MODE_IDLE = 1
ROBOT_MODE_MOVE = 2
ROBOT_MODE_REFLEX = 4
ROBOT_MODE_USER_STOPPED = 5
ROBOT_MODE_NAMES = {0: 'OTHER', 1: 'IDLE', 2: 'MOVE', 3: 'GUIDING', 4: 'REFLEX',
                    5: 'USER_STOPPED', 6: 'AUTOMATIC_ERROR_RECOVERY'}

# SafetyStatus states (bioplan_msgs/SafetyStatus), kept as numbers so the core stays ROS-free.
STATUS_OK, STATUS_WARN, STATUS_STOP, STATUS_FAULT = 0, 1, 2, 3

NS = 1_000_000_000
#: elbow flexion above which the grasp fixes the limb's rotation / pronation split [rad]
_OBSERVED_FLEXION = 0.15


# --------------------------------------------------------------------------------------------
# Errors (codes are the names of bioplan_msgs/msg/ErrorCodes constants)
# --------------------------------------------------------------------------------------------
class DriverSimError(BioplanError):
    """Base of the driver simulator's errors; ``code`` names a bioplan_msgs/ErrorCodes constant."""


class InvalidArgumentError(DriverSimError, ValueError):
    """A parameter value or a command is malformed (NaN, wrong length, out of range)."""

    code = 'INVALID_ARGUMENT'


class TrajectoryRejected(InvalidArgumentError):
    """A streamed trajectory cannot be followed (names, timing, limits, start jump)."""


class MotionLocked(DriverSimError):
    """A trajectory arrived while the robot is held by a stop (safety, watchdog, user stop)."""

    code = 'SAFETY_STOP'


# --------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------
def _finite(name: str, value, shape: Optional[Tuple[int, ...]] = None) -> np.ndarray:
    return finite_array(name, value, shape, InvalidArgumentError)


def _in_range(name: str, value: float, lo: float, hi: float) -> None:
    if not (math.isfinite(value) and lo <= value <= hi):
        raise InvalidArgumentError(f'{name} must be in [{lo}, {hi}], got {value}')


@dataclass(frozen=True)
class LoadParams:
    """The simulated passive human arm hanging from the grasp.

    Attributes
    ----------
    enabled : attach the arm at all (False: the robot moves in free space)
    model : "true" force distribution, one of biomech.FORCE_MODELS (default min_reaction, see the
        module docstring)
    side : "plan" (the LimbTrajectory's side, right without a plan), "right" or "left"
    upper_mass, fore_mass : segment masses [kg] (Table I: 5, 3) of the true arm
    upper_length, fore_length : segment lengths S->E and E->W [m] (Table I: 0.22, 0.25) of the
        true arm; the grasp stays at the same fraction of the forearm (0.22 of 0.25). An arm whose
        grasp frame at the plan's start differs from the planned one by more than the attach
        tolerances is not picked up (the hand is not where its grasp is)
    rate_hz : rate of the limb IK + reaction update [Hz]
    attach_position_tolerance, attach_orientation_tolerance : the arm is attached (loads the
        robot) only while the limb IK reaches the held grasp frame within these [m, rad]
    muscle_stiffness : passive joint stiffness k (5) [N*m/rad]: the muscles exert
        tau_m = -k * (theta - muscle_rest) on the limb's joints
    muscle_rest : the relaxed configuration (5) [rad]
    axial_push : robot push along the humerus towards the shoulder [N] (negative: pull)
    initial_joints : where the limb lies before any limb plan arrives (5) [rad]
    ground_tolerance : resting-contact tolerance of the ground-support rule [m]
    ik_max_iterations : limb IK iterations per update (warm-started, so a held arm converges over
        successive updates; the cap bounds the worker's time holding the GIL)
    null_space_weight : with the elbow straight the grasp leaves the split between shoulder
        rotation and pronation free; the passive tissues settle it where their elastic energy is
        least, at the split of ``muscle_rest``: the limb IK's pull towards it [m/rad]
        (bioplan_safety.limb_reference; 0: none, the damped IK's creep decides)
    """

    enabled: bool = True
    model: str = 'min_reaction'
    side: str = 'plan'
    upper_mass: float = 5.0
    fore_mass: float = 3.0
    upper_length: float = 0.22
    fore_length: float = 0.25
    rate_hz: float = 100.0
    attach_position_tolerance: float = 0.01
    attach_orientation_tolerance: float = 0.05
    muscle_stiffness: Tuple[float, ...] = (0.0,) * 5
    muscle_rest: Tuple[float, ...] = (0.0,) * 5
    axial_push: float = 0.0
    initial_joints: Tuple[float, ...] = (0.0,) * 5
    ground_tolerance: float = biomech.DEFAULT_GROUND_TOLERANCE
    ik_max_iterations: int = 10
    null_space_weight: float = 0.01

    def validate(self) -> 'LoadParams':
        """Return self if every value is admissible, else raise InvalidArgumentError."""
        try:
            biomech.check_model(self.model)
        except biomech.UnknownModelError as exc:
            raise InvalidArgumentError(f'model: {exc}', code='UNKNOWN_MODEL') from exc
        if self.side not in ('plan', 'right', 'left'):
            raise InvalidArgumentError(f"side must be 'plan', 'right' or 'left', got {self.side!r}",
                                       code='UNKNOWN_SIDE')
        _in_range('upper_mass', self.upper_mass, 0.1, 30.0)
        _in_range('fore_mass', self.fore_mass, 0.1, 30.0)
        _in_range('upper_length', self.upper_length, 0.1, 0.6)
        _in_range('fore_length', self.fore_length, 0.1, 0.6)
        _in_range('load rate_hz', self.rate_hz, 1.0, 1000.0)
        _in_range('attach_position_tolerance', self.attach_position_tolerance, 1e-5, 0.2)
        _in_range('attach_orientation_tolerance', self.attach_orientation_tolerance, 1e-5, 1.0)
        k = _finite('muscle_stiffness', self.muscle_stiffness, (5,))
        if np.any(k < 0.0) or np.any(k > 500.0):
            raise InvalidArgumentError('muscle_stiffness must be in [0, 500] N*m/rad')
        _finite('muscle_rest', self.muscle_rest, (5,))
        _in_range('axial_push', self.axial_push, -2000.0, 2000.0)
        _finite('initial_joints', self.initial_joints, (5,))
        _in_range('ground_tolerance', self.ground_tolerance, 0.0, 0.2)
        if not 1 <= int(self.ik_max_iterations) <= 100:
            raise InvalidArgumentError('ik_max_iterations must be in 1..100')
        _in_range('null_space_weight', self.null_space_weight, 0.0, 1.0)
        return self


@dataclass(frozen=True)
class FaultParams:
    """Faults injected for the safety monitor's and the executor's tests.

    Attributes
    ----------
    nan_tau : tau_J carries NaN (joint ``nan_joint``; -1: every joint)
    nan_joint : which joint gets the NaN, 0..6 or -1
    freeze_stamp : the stamps stop advancing (data keep coming with the stamp of the first
        frozen cycle)
    stamp_delay_ms : stamps lag the sample time by this much (stale data)
    out_of_order : every other sample is stamped two periods in the past (stamps go backwards)
    jacobian_stamp_offset_ms : the Jacobian's stamp differs from its state's (mismatch)
    drop_jacobian : the zero Jacobian is not published
    silence : nothing is published (a hung driver that is still alive)
    user_stop : the user-stop button is pressed: the robot holds, robot_mode USER_STOPPED; after
        release it stays holding (IDLE) until a new trajectory
    """

    nan_tau: bool = False
    nan_joint: int = -1
    freeze_stamp: bool = False
    stamp_delay_ms: float = 0.0
    out_of_order: bool = False
    jacobian_stamp_offset_ms: float = 0.0
    drop_jacobian: bool = False
    silence: bool = False
    user_stop: bool = False

    def validate(self) -> 'FaultParams':
        if not -1 <= int(self.nan_joint) <= 6:
            raise InvalidArgumentError(f'nan_joint must be -1..6, got {self.nan_joint}')
        _in_range('stamp_delay_ms', self.stamp_delay_ms, 0.0, 60_000.0)
        _in_range('jacobian_stamp_offset_ms', self.jacobian_stamp_offset_ms, -60_000.0, 60_000.0)
        return self


@dataclass(frozen=True)
class DriverParams:
    """Everything the driver simulator is configured by (each field is a ROS parameter).

    Attributes
    ----------
    rate_hz : control and publishing rate [Hz] (the Panda's 1 kHz)
    interpolation : "cubic" (Hermite where the trajectory has velocities, linear where it has not)
        or "linear" (always)
    tracking_time_constant : first-order lag of the measured joints behind the desired ones [s]
        (0: ideal tracking)
    start_tolerance : largest jump [rad] from the current position to a first point at t = 0
    tau_noise_std : Gaussian noise on tau_J [N*m] (std, each joint)
    tau_bias : constant offset on tau_J (7) [N*m]
    tau_ext_filter_hz : cut-off of the first-order filter of tau_ext_hat_filtered [Hz]
    seed : noise seed (-1: from the OS)
    monitor_timeout_ms : hold (REFLEX) when no safety status arrived for this long; 0: off
    start_at_plan : when a new robot plan arrives while the robot is idle, place it at the
        plan's first configuration (the casualty's arm already grasped, as in the paper's runs)
    load, faults : see :class:`LoadParams`, :class:`FaultParams`
    """

    rate_hz: float = 1000.0
    interpolation: str = 'cubic'
    tracking_time_constant: float = 0.0
    start_tolerance: float = 0.01
    tau_noise_std: float = 0.05
    tau_bias: Tuple[float, ...] = (0.0,) * 7
    tau_ext_filter_hz: float = 20.0
    seed: int = -1
    monitor_timeout_ms: float = 0.0
    start_at_plan: bool = True
    load: LoadParams = field(default_factory=LoadParams)
    faults: FaultParams = field(default_factory=FaultParams)

    def validate(self) -> 'DriverParams':
        _in_range('rate_hz', self.rate_hz, 10.0, 5000.0)
        if self.interpolation not in ('cubic', 'linear'):
            raise InvalidArgumentError(f"interpolation must be 'cubic' or 'linear', got "
                                       f'{self.interpolation!r}')
        _in_range('tracking_time_constant', self.tracking_time_constant, 0.0, 1.0)
        _in_range('start_tolerance', self.start_tolerance, 0.0, 0.5)
        _in_range('tau_noise_std', self.tau_noise_std, 0.0, 10.0)
        bias = _finite('tau_bias', self.tau_bias, (7,))
        if np.any(np.abs(bias) > 50.0):
            raise InvalidArgumentError('tau_bias must be within +-50 N*m')
        _in_range('tau_ext_filter_hz', self.tau_ext_filter_hz, 0.1, 0.5 * self.rate_hz)
        _in_range('monitor_timeout_ms', self.monitor_timeout_ms, 0.0, 60_000.0)
        self.load.validate()
        self.faults.validate()
        return self

    def with_flat(self, values: dict) -> 'DriverParams':
        """A copy with fields replaced by ``{'rate_hz': ..., 'load.model': ..., 'faults.silence': ...}``.

        Tuples are converted from any sequence; unknown names raise InvalidArgumentError. The copy is
        not validated (call :meth:`validate`).
        """
        top, load, faults = {}, {}, {}
        for name, value in values.items():
            group, _, key = name.rpartition('.')
            target = {'': top, 'load': load, 'faults': faults}.get(group)
            owner = {'': DriverParams, 'load': LoadParams, 'faults': FaultParams}.get(group)
            if target is None or key not in {f.name for f in fields(owner)} or key in ('load', 'faults'):
                raise InvalidArgumentError(f'unknown driver parameter {name!r}')
            if isinstance(value, (list, tuple, np.ndarray, array.array)):
                value = tuple(float(v) for v in value)
            target[key] = value
        out = replace(self, **top)
        if load:
            out = replace(out, load=replace(out.load, **load))
        if faults:
            out = replace(out, faults=replace(out.faults, **faults))
        return out

    @staticmethod
    def flat_defaults() -> dict:
        """``{'rate_hz': 1000.0, ..., 'load.model': 'min_reaction', ...}`` of the defaults."""
        d = DriverParams()
        out = {f.name: getattr(d, f.name) for f in fields(d) if f.name not in ('load', 'faults')}
        out.update({f'load.{f.name}': getattr(d.load, f.name) for f in fields(d.load)})
        out.update({f'faults.{f.name}': getattr(d.faults, f.name) for f in fields(d.faults)})
        return out


# --------------------------------------------------------------------------------------------
# Trajectory following (joint_trajectory_controller semantics)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrajectoryCommand:
    """A streamed joint trajectory, decoded from trajectory_msgs/JointTrajectory.

    Attributes
    ----------
    joint_names : names of the columns of positions/velocities (any order)
    times : (N,) time_from_start of each point [s]
    positions : (N, n) [rad]
    velocities : (N, n) [rad/s] or None when the message has none
    start_ns : header stamp [ns], None when zero (start on receipt)
    """

    joint_names: Tuple[str, ...]
    times: np.ndarray
    positions: np.ndarray
    velocities: Optional[np.ndarray] = None
    start_ns: Optional[int] = None


class JointSpline:
    """Piecewise cubic (Hermite) or linear joint trajectory; holds its last point afterwards.

    Parameters
    ----------
    times : (N,) strictly increasing, times[0] = 0 [s]
    positions, velocities : (N, 7); velocities None -> linear segments
    """

    def __init__(self, times: np.ndarray, positions: np.ndarray,
                 velocities: Optional[np.ndarray] = None):
        self.times = np.asarray(times, dtype=float)
        self.positions = np.asarray(positions, dtype=float)
        self.duration = float(self.times[-1])
        n_seg = len(self.times) - 1
        self._coef = np.zeros((max(n_seg, 1), 4, self.positions.shape[1]))
        for i in range(n_seg):
            h = self.times[i + 1] - self.times[i]
            p0, p1 = self.positions[i], self.positions[i + 1]
            if velocities is None:
                self._coef[i, 0], self._coef[i, 1] = p0, (p1 - p0) / h
            else:
                v0, v1 = velocities[i], velocities[i + 1]
                # Hermite: p(s) = p0 + v0 s + c2 s^2 + c3 s^3 matching p1, v1 at s = h.
                self._coef[i, 0], self._coef[i, 1] = p0, v0
                self._coef[i, 2] = (3.0 * (p1 - p0) / h - 2.0 * v0 - v1) / h
                self._coef[i, 3] = (2.0 * (p0 - p1) / h + v0 + v1) / (h * h)
        self._segment = 0
        self._zero = np.zeros(self.positions.shape[1])

    def sample(self, t: float) -> Tuple[np.ndarray, np.ndarray, bool]:
        """(q, dq, finished) at time t [s] from the start (t < 0: the first point, at rest)."""
        if t >= self.duration:
            return self.positions[-1], self._zero, True
        if t <= 0.0:
            return self.positions[0], self._coef[0, 1] if t == 0.0 else self._zero, False
        times = self.times
        i = self._segment
        # Time only moves forward in the loop, so the segment cursor advances (O(1) per cycle).
        if not times[i] <= t < times[i + 1]:
            i = int(np.searchsorted(times, t, side='right')) - 1
            self._segment = i
        s = t - times[i]
        c = self._coef[i]
        q = ((c[3] * s + c[2]) * s + c[1]) * s + c[0]
        dq = (3.0 * c[3] * s + 2.0 * c[2]) * s + c[1]
        return q, dq, False


def build_spline(cmd: TrajectoryCommand, q_now: np.ndarray, dq_now: np.ndarray,
                 panda: PandaModel, interpolation: str = 'cubic',
                 start_tolerance: float = 0.01) -> Optional[JointSpline]:
    """Validate a command and turn it into a spline that starts at the current state.

    Returns None for an empty command (hold). Raises TrajectoryRejected with the reason.

    joint_trajectory_controller semantics: the columns are matched by name (all seven Panda
    joints, any order); when the first point lies in the future, the current state is prepended
    at t = 0; a first point at t = 0 replaces the current position only if it is within
    ``start_tolerance`` (a larger jump would be a Franka discontinuity reflex).
    """
    n_pts = len(cmd.times)
    if n_pts == 0:
        return None
    names = tuple(cmd.joint_names)
    if sorted(names) != sorted(ARM_JOINT_NAMES) or len(set(names)) != 7:
        raise TrajectoryRejected(f'joint_names must be the 7 Panda joints {list(ARM_JOINT_NAMES)},'
                                 f' got {list(names)}')
    order = [names.index(n) for n in ARM_JOINT_NAMES]
    times = np.asarray(cmd.times, dtype=float)
    pos = np.asarray(cmd.positions, dtype=float)
    if pos.shape != (n_pts, 7):
        raise TrajectoryRejected(f'positions: expected {n_pts} x 7 values, got shape {pos.shape}')
    pos = pos[:, order]
    vel = None
    if cmd.velocities is not None and interpolation == 'cubic':
        vel = np.asarray(cmd.velocities, dtype=float)
        if vel.shape != (n_pts, 7):
            raise TrajectoryRejected(f'velocities: expected {n_pts} x 7 values, got {vel.shape}')
        vel = vel[:, order]
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(pos))
            and (vel is None or np.all(np.isfinite(vel)))):
        raise TrajectoryRejected('trajectory contains NaN or inf')
    if times[0] < 0.0 or np.any(np.diff(times) <= 0.0):
        raise TrajectoryRejected('time_from_start must be >= 0 and strictly increasing')
    tol = 1e-6
    if np.any(pos < panda.q_min - tol) or np.any(pos > panda.q_max + tol):
        j = int(np.argmax(np.any((pos < panda.q_min - tol) | (pos > panda.q_max + tol), axis=0)))
        raise TrajectoryRejected(f'positions outside the joint limits ({ARM_JOINT_NAMES[j]})')
    if vel is not None and np.any(np.abs(vel) > panda.dq_max * (1.0 + 1e-6)):
        raise TrajectoryRejected('velocities exceed the Panda joint velocity limits')
    if times[0] > 0.0:
        times = np.concatenate([[0.0], times])
        pos = np.vstack([q_now, pos])
        if vel is not None:
            vel = np.vstack([dq_now, vel])
    else:
        jump = float(np.max(np.abs(pos[0] - q_now)))
        if jump > start_tolerance:
            raise TrajectoryRejected(f'first point at t = 0 is {jump:.4f} rad from the current '
                                     f'position (tolerance {start_tolerance} rad)')
        pos = pos.copy()
        pos[0] = q_now
    if len(times) >= 2:
        speed = np.abs(np.diff(pos, axis=0)) / np.diff(times)[:, None]
        if np.any(speed > panda.dq_max * (1.0 + 1e-6)):
            raise TrajectoryRejected('a segment needs joint speeds above the Panda limits')
    else:  # a single point at t = 0 (at the current position): hold there
        return None
    return JointSpline(times, pos, vel)


# --------------------------------------------------------------------------------------------
# The passive human arm (load)
# --------------------------------------------------------------------------------------------
def limb_jacobian(arm: 'biomech.ArmModel', theta: np.ndarray) -> np.ndarray:
    """6x5 Jacobian of the grasp frame (world axes, linear rows at the grasp point) w.r.t. theta.

    Columns are the joint twists: angular part the world joint axis a_i, linear part
    a_i x (G - o_i) for a point o_i on the axis.
    """
    axes, origins = biomech.joint_axes_world(arm, theta)
    G = biomech.arm_points(arm, theta)['grasp']
    J = np.empty((6, 5))
    J[3:] = axes.T
    J[:3] = np.cross(axes, G - origins).T
    return J


@dataclass(frozen=True)
class LoadState:
    """Result of one load update (immutable: the control loop reads it without a lock).

    Attributes
    ----------
    stamp_ns : sample time of the q it was computed from
    attached : the hand holds the arm (IK residual within the attach tolerances)
    theta : limb configuration (5) [rad] (where the arm lies when not attached)
    position_error, orientation_error : limb IK residual [m, rad]
    wrench_world : robot ON the forearm (6), world axes, torque about the grasp point [N, N*m]
        (zero when not attached)
    reactions : biomech.Reactions of the true model (None when not attached); shoulder/elbow
        forces include the axial push and the muscle relief (force balance)
    ground_supported, well_posed : of the true model at theta
    muscle_torques : tau_m (5) the muscles exert on the limb [N*m]
    """

    stamp_ns: int = 0
    attached: bool = False
    theta: np.ndarray = field(default_factory=lambda: np.zeros(5))
    position_error: float = math.inf
    orientation_error: float = math.inf
    wrench_world: np.ndarray = field(default_factory=lambda: np.zeros(6))
    reactions: Optional[object] = None
    ground_supported: bool = False
    well_posed: bool = True
    muscle_torques: np.ndarray = field(default_factory=lambda: np.zeros(5))


def _ik_result(result) -> Tuple[np.ndarray, float, float]:
    """(theta, position error, orientation error) of a biomech.limb_ik result."""
    if isinstance(result, tuple):
        theta, perr, aerr = result[0], result[1], result[2]
        return np.asarray(theta, dtype=float), float(perr), float(aerr)
    return (np.asarray(result.theta, dtype=float), float(result.position_error),
            float(result.orientation_error))


def true_arm(params: LoadParams, side: str = 'right') -> 'biomech.ArmModel':
    """The simulated casualty's arm: Table I with the load's masses and lengths (the grasp at
    the same fraction of the forearm's length as Table I's, radii and CoM fractions kept)."""
    ref = biomech.ArmModel
    return biomech.ArmModel.default(
        side=side, upper_mass=params.upper_mass, fore_mass=params.fore_mass,
        upper_length=params.upper_length, fore_length=params.fore_length,
        grasp_distance=params.fore_length * ref.grasp_distance / ref.fore_length)


class LimbLoadModel:
    """The casualty's passive arm attached at the grasp: configuration and wrench on the robot.

    Parameters
    ----------
    params : LoadParams
    side : the arm's side (from the limb plan or the parameter)
    theta_rest : where the arm lies when it is not held (IK warm start)
    """

    def __init__(self, params: LoadParams, side: str = 'right',
                 theta_rest: Optional[Sequence[float]] = None):
        self.params = params.validate()
        self.side = side
        self.arm = true_arm(params, side)
        self.theta = np.asarray(params.initial_joints if theta_rest is None else theta_rest,
                                dtype=float).copy()
        self.attached = False

    def place(self, theta: Sequence[float]) -> None:
        """Put the (unheld) arm at ``theta`` (e.g. the limb plan's first configuration)."""
        self.theta = biomech.as_theta(theta).copy()
        self.attached = False

    def update(self, wMg: np.ndarray, stamp_ns: int = 0) -> LoadState:
        """Limb state and wrench for the grasp frame the hand holds (world pose wMg).

        An arm that is not held lies still: the hand picks it up only when its grasp frame is
        within the attach tolerances of the arm's own grasp frame (the hand really is at the
        grasp). A held arm follows the hand through the limb IK (warm-started); when the hand
        leaves the arm's reach (IK residual over the tolerances) the arm is released and stays
        where it was (the gripper itself is not modelled).
        """
        p = self.params
        if not p.enabled:
            self.attached = False
            return LoadState(stamp_ns=stamp_ns, theta=self.theta.copy())
        if not self.attached:
            perr, aerr = _pose_errors(biomech.grasp_pose(self.arm, self.theta), wMg)
            if perr > p.attach_position_tolerance or aerr > p.attach_orientation_tolerance:
                return LoadState(stamp_ns=stamp_ns, theta=self.theta.copy(), position_error=perr,
                                 orientation_error=aerr)
        weight = null_space_weight(self.theta, p.null_space_weight, _OBSERVED_FLEXION)
        ref = null_space_reference(self.theta, p.muscle_rest) if weight > 0.0 else None
        theta, perr, aerr = _ik_result(limb_ik(self.arm, wMg, self.theta,
                                               max_iter=int(p.ik_max_iterations),
                                               theta_ref=ref, ref_weight=weight))
        attached = (perr <= p.attach_position_tolerance and aerr <= p.attach_orientation_tolerance
                    and bool(np.all(np.isfinite(theta))))
        self.attached = attached
        if not attached:
            return LoadState(stamp_ns=stamp_ns, theta=self.theta.copy(), position_error=perr,
                             orientation_error=aerr)
        self.theta = theta
        return self.loaded_state(theta, stamp_ns, perr, aerr)

    def loaded_state(self, theta: np.ndarray, stamp_ns: int = 0, perr: float = 0.0,
                     aerr: float = 0.0) -> LoadState:
        """LoadState of the arm held at configuration ``theta`` (no IK)."""
        p = self.params
        rx = biomech.solve_reactions(self.arm, theta, p.model, ground_tolerance=p.ground_tolerance)
        w = np.array(rx.wrench, dtype=float)
        tau_m = np.zeros(5)
        if not rx.ground_supported:
            k = np.asarray(p.muscle_stiffness)
            shift = np.zeros(3)
            if np.any(k > 0.0):
                tau_m = -k * (theta - np.asarray(p.muscle_rest))
                # Equilibrium in joint space: J_l^T w + Q_gravity + tau_m = 0. The model's wrench
                # balances gravity alone, so the muscles change it by dw with J_l^T dw = -tau_m;
                # the minimum-norm dw leaves the axial (null-space) push unchanged.
                J_l = limb_jacobian(self.arm, theta)
                dw = np.linalg.lstsq(J_l.T, -tau_m, rcond=None)[0]
                w += dw
                shift -= dw[:3]  # forearm force balance: r2 = -f - m_b g
            if p.axial_push != 0.0:
                pts = biomech.arm_points(self.arm, theta)
                h = pts['humerus_axis']
                d = p.axial_push
                # The statics' null space: r1, r2 += d h, f -= d h, t += d (G - E) x h.
                w[:3] -= d * h
                w[3:] += d * np.cross(pts['grasp'] - pts['elbow'], h)
                shift += d * h
            if np.any(shift != 0.0):
                rx = _shifted_reactions(rx, shift, w)
        return LoadState(stamp_ns=stamp_ns, attached=True, theta=np.array(theta, dtype=float),
                         position_error=perr, orientation_error=aerr, wrench_world=w,
                         reactions=rx, ground_supported=bool(rx.ground_supported),
                         well_posed=bool(rx.well_posed), muscle_torques=tau_m)


def _pose_errors(A: np.ndarray, B: np.ndarray) -> Tuple[float, float]:
    """(position distance [m], rotation angle [rad]) between two poses."""
    R = A[:3, :3].T @ B[:3, :3]
    cos = max(-1.0, min(1.0, 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)))
    return float(np.linalg.norm(A[:3, 3] - B[:3, 3])), math.acos(cos)


def _shifted_reactions(rx, shift: np.ndarray, wrench: np.ndarray):
    """A copy of biomech Reactions with r1, r2 += shift and the wrench replaced."""
    return biomech.Reactions(rx.model, rx.shoulder_force + shift, rx.elbow_force + shift,
                             rx.elbow_torque, rx.elbow_torque_axis, wrench, rx.well_posed,
                             rx.rank_deficient, rx.rank, rx.ground_supported, rx.axial_band,
                             rx.residual, rx.humerus_axis)


def _pose7(M: 'pin.SE3', out: np.ndarray) -> None:
    """(x, y, z, qx, qy, qz, qw) of an SE3 into ``out``, with qw >= 0 (geometry_msgs order)."""
    out[:3] = M.translation
    out[3:] = pin.Quaternion(M.rotation).coeffs()
    if out[6] < 0.0:
        out[3:] *= -1.0


def wrench_on_robot_at_tcp(wrench_on_forearm_world: np.ndarray, bRw: np.ndarray,
                           r_tcp_to_grasp_base: np.ndarray) -> np.ndarray:
    """The wrench the forearm exerts on the robot, base axes, torque about the TCP.

    Parameters
    ----------
    wrench_on_forearm_world : (6,) robot ON the forearm, world axes, torque about the grasp point
    bRw : (3, 3) rotation of world axes into base axes
    r_tcp_to_grasp_base : (3,) grasp point minus TCP, base axes
    """
    f = -(bRw @ wrench_on_forearm_world[:3])
    t = -(bRw @ wrench_on_forearm_world[3:])
    r = r_tcp_to_grasp_base
    out = np.empty(6)
    out[:3] = f
    # t + r x f written out: np.cross cost ~40 us, almost half of a cycle's simulation (95 us)
    out[3] = t[0] + r[1] * f[2] - r[2] * f[1]
    out[4] = t[1] + r[2] * f[0] - r[0] * f[2]
    out[5] = t[2] + r[0] * f[1] - r[1] * f[0]
    return out


# --------------------------------------------------------------------------------------------
# Robot simulation (one control cycle at a time)
# --------------------------------------------------------------------------------------------
@dataclass
class RobotSample:
    """One control cycle's robot state (the arrays are reused from cycle to cycle).

    Attributes
    ----------
    stamp_ns : sample time (ROS clock) [ns]; time_s : robot time since start [s]
    q, dq : measured joints; q_d, dq_d : desired joints
    tau_J : measured torques; tau_J_d : noise- and bias-free torques at q; gravity : g(q)
    tau_ext : filtered external torque estimate tau_J - g(q)
    o_f_ext : external wrench estimate on the robot at the TCP, base axes (from tau_ext)
    wrench_true : the simulated wrench on the robot at the TCP, base axes (ground truth)
    J : zero Jacobian (6x7); bMe, bMe_d : measured and desired TCP pose
    ee_pose, ee_pose_d : the same as (x, y, z, qx, qy, qz, qw), qw >= 0
    robot_mode : franka robot mode; load : LoadState used this cycle
    """

    stamp_ns: int = 0
    time_s: float = 0.0
    q: np.ndarray = field(default_factory=lambda: np.zeros(7))
    dq: np.ndarray = field(default_factory=lambda: np.zeros(7))
    q_d: np.ndarray = field(default_factory=lambda: np.zeros(7))
    dq_d: np.ndarray = field(default_factory=lambda: np.zeros(7))
    tau_J: np.ndarray = field(default_factory=lambda: np.zeros(7))
    tau_J_d: np.ndarray = field(default_factory=lambda: np.zeros(7))
    gravity: np.ndarray = field(default_factory=lambda: np.zeros(7))
    tau_ext: np.ndarray = field(default_factory=lambda: np.zeros(7))
    o_f_ext: np.ndarray = field(default_factory=lambda: np.zeros(6))
    wrench_true: np.ndarray = field(default_factory=lambda: np.zeros(6))
    J: np.ndarray = field(default_factory=lambda: np.zeros((6, 7)))
    bMe: np.ndarray = field(default_factory=lambda: np.eye(4))
    bMe_d: np.ndarray = field(default_factory=lambda: np.eye(4))
    ee_pose: np.ndarray = field(default_factory=lambda: np.array([0, 0, 0, 0, 0, 0, 1.0]))
    ee_pose_d: np.ndarray = field(default_factory=lambda: np.array([0, 0, 0, 0, 0, 0, 1.0]))
    robot_mode: int = ROBOT_MODE_IDLE
    load: LoadState = field(default_factory=LoadState)


@dataclass
class PublishPlan:
    """What the node publishes this cycle (faults decide)."""

    state: bool = True
    jacobian: bool = True
    state_stamp_ns: int = 0
    jacobian_stamp_ns: int = 0


class FaultInjector:
    """Turns a clean sample into what a faulty driver would publish (stamps, NaN, drops)."""

    def __init__(self):
        self._frozen_ns: Optional[int] = None
        self._cycle = 0

    def apply(self, faults: FaultParams, sample: RobotSample, period_ns: int) -> PublishPlan:
        """Mutates ``sample.tau_J``/``tau_ext`` for NaN faults; returns the stamps and drops."""
        self._cycle += 1
        plan = PublishPlan()
        if faults.silence:
            plan.state = plan.jacobian = False
        stamp = sample.stamp_ns
        if faults.freeze_stamp:
            if self._frozen_ns is None:
                self._frozen_ns = stamp
            stamp = self._frozen_ns
        else:
            self._frozen_ns = None
        stamp -= int(faults.stamp_delay_ms * 1e6)
        if faults.out_of_order and self._cycle % 2 == 0:
            stamp -= 2 * period_ns
        plan.state_stamp_ns = stamp
        plan.jacobian_stamp_ns = stamp + int(faults.jacobian_stamp_offset_ms * 1e6)
        if faults.drop_jacobian:
            plan.jacobian = False
        if faults.nan_tau:
            if faults.nan_joint < 0:
                sample.tau_J[:] = np.nan
                sample.tau_ext[:] = np.nan
            else:
                sample.tau_J[faults.nan_joint] = np.nan
                sample.tau_ext[faults.nan_joint] = np.nan
        return plan


class DriverSim:
    """The simulated Panda: commands in, one :class:`RobotSample` per control cycle out.

    Thread use: :meth:`step` from the control loop; :meth:`update_load` from the load worker
    (and from :meth:`step` once at a placement, serialised by a lock);
    :meth:`command`, :meth:`on_safety_status`, :meth:`set_robot_plan`, :meth:`set_limb_plan`,
    :meth:`set_params` from ROS callbacks. Commands and events are handed over through
    single-reference swaps and a short lock, never by sharing half-written arrays.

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
        self._handoff = threading.Lock()   # commands and stops from callbacks to the control loop
        self._load_update = threading.Lock()  # update_load: the worker, or the loop at a placement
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
        self._moved = False
        # Stop logic.
        self._stop_reason: Optional[str] = None   # REFLEX while set
        self._stop_cleared = True                 # an OK status arrived since the stop
        self._stop_request: Optional[str] = None  # a stop from a callback, for the next cycle
        self._last_status_ns: Optional[int] = None
        self._user_stop_seen = False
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
        # Sensor model.
        self._rng = np.random.default_rng(None if self.params.seed < 0 else self.params.seed)
        self._noise = np.zeros((0, 7))
        self._noise_i = 0
        self._filter_init = False
        self._tau_ext_state = np.zeros(7)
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
            self._rng = np.random.default_rng(None if params.seed < 0 else params.seed)
            self._noise = np.zeros((0, 7))
        if params.tau_noise_std != old.tau_noise_std:
            self._noise = np.zeros((0, 7))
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
        # A stop that the monitor has already cleared no longer holds the robot: placing it at
        # the next plan's start is then as allowed as it is before any stop.
        held = self._stop_reason is not None and not self._stop_cleared
        if (first_q is not None and self.params.start_at_plan and self._spline is None
                and not held):
            q = _finite('first configuration', first_q, (7,))
            if self.panda.within_limits(q, 1e-6):
                self._pending_place = np.clip(q, self.panda.q_min, self.panda.q_max)
                return True
        return False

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

    # ---------------------------------------------------------------- commands and events
    def command(self, cmd: TrajectoryCommand, now_ns: int) -> None:
        """Hand a new trajectory to the control loop (it replaces the current one).

        Raises MotionLocked while a stop holds the robot (the trajectory is ignored), and
        TrajectoryRejected (at the next cycle it is only logged) for a malformed command that
        fails the checks which do not need the current state.
        """
        p = self.params
        if p.faults.user_stop:
            raise MotionLocked('user stop pressed: the robot holds')
        if self._stop_request is not None or (self._stop_reason is not None
                                              and not self._stop_cleared):
            raise MotionLocked(f'robot held by a stop ({self.stop_reason}); waiting for an OK '
                               'safety status before accepting a trajectory')
        if p.monitor_timeout_ms > 0.0 and self._last_status_ns is None:
            raise MotionLocked('no safety status received yet (watchdog enabled)')
        if len(cmd.times) and sorted(cmd.joint_names) != sorted(ARM_JOINT_NAMES):
            raise TrajectoryRejected(f'joint_names must be the 7 Panda joints, got '
                                     f'{list(cmd.joint_names)}')
        with self._handoff:
            self._pending = (cmd, now_ns)

    def on_safety_status(self, state: int, reason: str, now_ns: int) -> None:
        """A SafetyStatus arrived: STOP/FAULT hold the robot; OK/WARN re-arm it."""
        self._last_status_ns = now_ns
        if state in (STATUS_STOP, STATUS_FAULT):
            name = 'STOP' if state == STATUS_STOP else 'FAULT'
            # Applied by the control loop at its next cycle (it owns the trajectory state); a
            # trajectory handed over meanwhile is dropped there, before it could start.
            with self._handoff:
                self._pending = None
                self._stop_request = f'safety {name}: {reason}' if reason else f'safety {name}'
        elif self._stop_request is None and self._stop_reason is not None and not self._stop_cleared:
            self._stop_cleared = True
            self.events.append(('info', 'safety status OK again: a new trajectory resumes motion'))

    def _trigger_stop(self, reason: str) -> None:
        if self._stop_reason is None or self._stop_cleared:
            self.events.append(('warn', f'holding position (REFLEX): {reason}'))
        self._stop_reason = reason
        self._stop_cleared = False
        with self._handoff:
            self._pending = None
        self._hold_here()

    def _hold_here(self) -> None:
        self._spline = None
        self._hold_q = self.sample.q_d.copy()

    @property
    def stop_reason(self) -> Optional[str]:
        return self._stop_reason or self._stop_request

    # ---------------------------------------------------------------- the control cycle
    def _take_pending(self, pending: Tuple[TrajectoryCommand, int]) -> None:
        cmd, received_ns = pending
        s = self.sample
        try:
            spline = build_spline(cmd, s.q_d, s.dq_d, self.panda, self.params.interpolation,
                                  self.params.start_tolerance)
        except TrajectoryRejected as exc:
            self.events.append(('error', f'trajectory rejected: {exc}'))
            return
        self._stop_reason = None
        self._stop_cleared = True
        if spline is None:
            self.events.append(('info', 'empty trajectory: holding position'))
            self._hold_here()
            return
        self._spline = spline
        self._spline_start_ns = cmd.start_ns if cmd.start_ns else received_ns
        self._moved = True
        self.events.append(('info', f'following a trajectory of {len(spline.times)} points, '
                                    f'{spline.duration:.2f} s'))

    def step(self, now_ns: int) -> RobotSample:
        """Advance the simulation to ``now_ns`` (ROS clock) and fill :attr:`sample`."""
        p = self.params
        s = self.sample
        if self.start_ns is None:
            self.start_ns = now_ns
        dt = 1.0 / p.rate_hz
        s.stamp_ns = now_ns
        s.time_s = (now_ns - self.start_ns) * 1e-9
        # Stops first: nothing below may move the robot while one holds it.
        with self._handoff:   # callbacks hand over commands and stops; take them atomically
            request, self._stop_request = self._stop_request, None
            pending, self._pending = self._pending, None
            if request is not None:
                pending = None
        if request is not None:
            self._trigger_stop(request)
        if p.faults.user_stop:
            pending = None
            if not self._user_stop_seen:
                self._user_stop_seen = True
                self._hold_here()
                self.events.append(('warn', 'user stop pressed: holding position'))
        elif self._user_stop_seen:
            self._user_stop_seen = False
            self.events.append(('info', 'user stop released: holding until a new trajectory'))
        if (p.monitor_timeout_ms > 0.0 and self._last_status_ns is not None
                and now_ns - self._last_status_ns > p.monitor_timeout_ms * 1e6
                and (self._stop_reason is None or self._stop_cleared)):
            self._trigger_stop(f'no safety status for more than {p.monitor_timeout_ms:.0f} ms')
            pending = None
        if self._pending_place is not None and self._spline is None:
            q = self._pending_place
            self._pending_place = None
            s.q[:] = q
            s.q_d[:] = q
            self._hold_q = q.copy()
            # The arm's load at the new configuration now, not at the worker's next update:
            # a sample at the grasp without the arm's weight is a transient no real robot shows
            # (the monitor would judge the arm's whole weight on the shoulder).
            self._q_shared = q.copy()
            self._stamp_shared = now_ns
            self.update_load()
            self.events.append(('info', "placed at the robot plan's first configuration"))
        if pending is not None:
            self._take_pending(pending)
        # Desired state.
        finished = True
        if self._spline is not None:
            q_d, dq_d, finished = self._spline.sample((now_ns - self._spline_start_ns) * 1e-9)
            s.q_d[:] = q_d
            s.dq_d[:] = dq_d
            if finished:
                self._hold_q = self._spline.positions[-1].copy()
                self._spline = None
                self.events.append(('info', 'trajectory finished: holding'))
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
        if p.faults.user_stop:
            s.robot_mode = ROBOT_MODE_USER_STOPPED
        elif self._stop_reason is not None:
            s.robot_mode = ROBOT_MODE_REFLEX
        elif self._spline is not None:
            s.robot_mode = ROBOT_MODE_MOVE
        else:
            s.robot_mode = ROBOT_MODE_IDLE
        # Kinematics and gravity (Pinocchio, one pass).
        model, data = self.panda.model, self._data
        q = s.q
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        s.J[:] = pin.getFrameJacobian(model, data, self.panda.tcp_fid, pin.LOCAL_WORLD_ALIGNED)
        tcp = data.oMf[self.panda.tcp_fid]
        s.bMe[:] = tcp.homogeneous
        _pose7(tcp, s.ee_pose)
        s.gravity[:] = pin.computeGeneralizedGravity(model, data, q)
        if tau_c > 0.0:
            pin.framesForwardKinematics(model, self._desired_data, s.q_d)
            tcp_d = self._desired_data.oMf[self.panda.tcp_fid]
            s.bMe_d[:] = tcp_d.homogeneous
            _pose7(tcp_d, s.ee_pose_d)
        else:
            s.bMe_d[:] = s.bMe
            s.ee_pose_d[:] = s.ee_pose
        self._q_shared = q.copy()   # one reference swap: the load worker never sees a torn q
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
        # Sensor: bias + noise (pre-drawn in blocks: one generator call per 1000 cycles).
        s.tau_J[:] = s.tau_J_d
        s.tau_J += p.tau_bias
        if p.tau_noise_std > 0.0:
            if self._noise_i >= len(self._noise):
                self._noise = self._rng.standard_normal((1000, 7)) * p.tau_noise_std
                self._noise_i = 0
            s.tau_J += self._noise[self._noise_i]
            self._noise_i += 1
        # libfranka's external torque estimate: filtered tau_J - g(q); its wrench through pinv(J^T).
        # The filter state lives apart from the sample, which fault injection may overwrite.
        raw = s.tau_J - s.gravity
        if not self._filter_init:
            self._tau_ext_state[:] = raw
            self._filter_init = True
        else:
            alpha = 1.0 - math.exp(-2.0 * math.pi * p.tau_ext_filter_hz * dt)
            self._tau_ext_state += alpha * (raw - self._tau_ext_state)
        s.tau_ext[:] = self._tau_ext_state
        J = s.J
        try:
            s.o_f_ext[:] = np.linalg.solve(J @ J.T, J @ s.tau_ext)
        except np.linalg.LinAlgError:
            s.o_f_ext[:] = np.linalg.lstsq(J.T, s.tau_ext, rcond=None)[0]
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


# --------------------------------------------------------------------------------------------
# Timing: loop statistics and the absolute-deadline loop
# --------------------------------------------------------------------------------------------
class LoopStats:
    """Histogram statistics of a periodic loop (cheap to record, exact to 10 us).

    Recorded per cycle: the period (time between consecutive cycle starts), the wake-up latency
    (cycle start minus its deadline) and the work time of the cycle. ``jitter`` is
    |period - nominal period|.
    """

    BIN_NS = 10_000
    N_BINS = 5_000   # 50 ms; longer values land in the last bin (and in ``max``)

    def __init__(self, nominal_period_ns: int):
        self.reset(nominal_period_ns)

    def reset(self, nominal_period_ns: Optional[int] = None) -> None:
        if nominal_period_ns is not None:
            self.nominal_ns = int(nominal_period_ns)
        self._h = {k: np.zeros(self.N_BINS, dtype=np.int64) for k in ('jitter', 'latency', 'work')}
        self._max = {k: 0 for k in self._h}
        self._sum = {k: 0 for k in self._h}
        self.cycles = 0
        self.missed = 0      # deadlines skipped because a cycle overran by more than a period
        self._last_start: Optional[int] = None
        self.started_ns = time.monotonic_ns()

    def _add(self, key: str, value_ns: int) -> None:
        value_ns = max(0, int(value_ns))
        self._h[key][min(value_ns // self.BIN_NS, self.N_BINS - 1)] += 1
        self._sum[key] += value_ns
        if value_ns > self._max[key]:
            self._max[key] = value_ns

    def record(self, start_ns: int, deadline_ns: int, end_ns: int) -> None:
        if self._last_start is not None:
            self._add('jitter', abs((start_ns - self._last_start) - self.nominal_ns))
        self._last_start = start_ns
        self._add('latency', start_ns - deadline_ns)
        self._add('work', end_ns - start_ns)
        self.cycles += 1

    def percentile_ms(self, key: str, q: float) -> float:
        h = self._h[key]
        n = int(h.sum())
        if n == 0:
            return 0.0
        i = int(np.searchsorted(np.cumsum(h), math.ceil(q / 100.0 * n)))
        return min((i + 1) * self.BIN_NS, self._max[key]) * 1e-6   # upper edge of the bin

    def summary(self) -> dict:
        """Dict of the rates and the p50/p99/max of jitter, latency and work [ms]."""
        elapsed = (time.monotonic_ns() - self.started_ns) * 1e-9
        out = {'cycles': self.cycles, 'missed_deadlines': self.missed,
               'elapsed_s': elapsed, 'rate_hz': self.cycles / elapsed if elapsed > 0 else 0.0,
               'nominal_rate_hz': 1e9 / self.nominal_ns}
        for key in self._h:
            n = max(1, int(self._h[key].sum()))
            out[key] = {'p50_ms': self.percentile_ms(key, 50), 'p99_ms': self.percentile_ms(key, 99),
                        'p999_ms': self.percentile_ms(key, 99.9), 'max_ms': self._max[key] * 1e-6,
                        'mean_ms': self._sum[key] / n * 1e-6}
        return out


def _reduce_timer_slack() -> None:
    """Ask Linux for 1 us timer slack on this thread (default 50 us) so sleeps end on time."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(29, 1000, 0, 0, 0)   # PR_SET_TIMERSLACK, in ns
    except (OSError, AttributeError):
        pass


def set_realtime_priority(priority: int) -> bool:
    """Put the calling thread under SCHED_FIFO at ``priority`` (1..99); False if not permitted.

    Threads started afterwards by this thread inherit the policy. 0 leaves the thread alone.
    """
    if priority <= 0:
        return False
    import os
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(min(99, int(priority))))
        return True
    except (OSError, AttributeError):
        return False


class PeriodicLoop:
    """Run ``step(now_monotonic_ns)`` every period on absolute deadlines in its own thread.

    Deadlines are start + k * period (no drift); a cycle that overruns by more than a whole
    period skips the missed deadlines (counted in ``stats.missed``) instead of bursting to
    catch up. The period is read every cycle, so a rate change applies at once.
    """

    def __init__(self, name: str, period_ns: Callable[[], int], step: Callable[[int], None],
                 stats: Optional[LoopStats] = None, on_error: Optional[Callable] = None,
                 realtime_priority: int = 0):
        self.name = name
        self._period_ns = period_ns
        self._step = step
        self.stats = stats
        self._on_error = on_error
        self._priority = realtime_priority
        self._stop = threading.Event()
        self.realtime = False   # SCHED_FIFO obtained (set once the thread runs)
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> 'PeriodicLoop':
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        _reduce_timer_slack()
        self.realtime = set_realtime_priority(self._priority)
        monotonic_ns, sleep = time.monotonic_ns, time.sleep
        period = self._period_ns()
        deadline = monotonic_ns()
        while not self._stop.is_set():
            now = monotonic_ns()
            if deadline > now:
                sleep((deadline - now) * 1e-9)
            start = monotonic_ns()
            try:
                self._step(start)
            except Exception as exc:  # a bug in a step must not kill the loop silently
                if self._on_error is not None:
                    self._on_error(exc)
                else:
                    raise
            end = monotonic_ns()
            if self.stats is not None:
                self.stats.record(start, deadline, end)
            new_period = self._period_ns()
            if new_period != period:
                period = new_period
                deadline = end
                if self.stats is not None:
                    self.stats.reset(period)
            deadline += period
            if end - deadline > period:
                skipped = (end - deadline) // period
                deadline += skipped * period
                if self.stats is not None:
                    self.stats.missed += int(skipped)


class DriverRuntime:
    """The simulator's two threads: the control loop (``rate_hz``) and the load worker.

    Parameters
    ----------
    sim : DriverSim
    publish : called from the control loop with (sample, PublishPlan) after every cycle
    clock_ns : the clock the stamps come from (the node's ROS clock); default time.time_ns
    on_error : called with an exception raised inside a cycle (the loop keeps running)
    realtime_priority : SCHED_FIFO priority of the control thread (0: normal scheduling)
    on_load : called from the load worker with every new LoadState (ground-truth publishing)
    """

    def __init__(self, sim: DriverSim, publish: Callable[[RobotSample, PublishPlan], None],
                 clock_ns: Callable[[], int] = time.time_ns, on_error: Optional[Callable] = None,
                 realtime_priority: int = 0,
                 on_load: Optional[Callable[[LoadState], None]] = None):
        self.sim = sim
        self._publish = publish
        self._clock_ns = clock_ns
        self._on_load = on_load
        period = lambda: int(round(1e9 / sim.params.rate_hz))  # noqa: E731
        self.stats = LoopStats(period())
        self.load_stats = LoopStats(int(1e9 / sim.params.load.rate_hz))
        self.control = PeriodicLoop('driver_control', period, self._control_step, self.stats,
                                    on_error, realtime_priority)
        # The load worker (and the node's executor thread, see the node) run one step below the
        # control loop: all holders of the GIL must be protected from other processes, or a
        # preempted low-priority holder would stall the control loop (priority inversion).
        self.worker = PeriodicLoop('driver_load', lambda: int(round(1e9 / sim.params.load.rate_hz)),
                                   self._load_step, self.load_stats, on_error,
                                   max(0, realtime_priority - 1) if realtime_priority > 1 else 0)

    def _load_step(self, _monotonic_ns: int) -> None:
        state = self.sim.update_load()
        if self._on_load is not None:
            self._on_load(state)

    def _control_step(self, _monotonic_ns: int) -> None:
        sim = self.sim
        sample = sim.step(self._clock_ns())
        period_ns = int(round(1e9 / sim.params.rate_hz))
        plan = sim.faults.apply(sim.params.faults, sample, period_ns)
        self._publish(sample, plan)

    def start(self) -> 'DriverRuntime':
        self.sim.update_load()
        self.worker.start()
        self.control.start()
        return self

    def stop(self) -> None:
        self.control.stop()
        self.worker.stop()
