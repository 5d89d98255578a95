"""Parameters of the mock Franka driver: one frozen dataclass per group, validated.

Every field is a ROS parameter of the node under its flat name: the top-level fields by their
own name (``rate_hz``), the groups with a prefix (``load.upper_mass``, ``faults.silence``);
:meth:`DriverParams.with_flat` and :meth:`DriverParams.flat_defaults` convert between the two.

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
import math
from dataclasses import dataclass, field, fields, replace
from typing import Optional, Tuple

import numpy as np

from bioplan_safety import biomech
from bioplan_safety.errors import finite_array

from .errors import InvalidArgumentError

__all__ = ['LoadParams', 'FaultParams', 'DriverParams']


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
        (bioplan_safety.biomech.limb_reference; 0: none, the damped IK's creep decides)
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
