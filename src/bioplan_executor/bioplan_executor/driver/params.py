"""Parameters of the mock Franka driver: one frozen dataclass per group, validated when made.

Every field is a ROS parameter of the node (:mod:`bioplan_safety.params`: its description, range
or choices are on the field): the top-level fields by their own name (``rate_hz``), the groups
with a prefix (``load.upper_mass``, ``faults.silence``). ``bioplan_safety.params.build`` makes a
:class:`DriverParams` from those flat names, ``replace_values`` changes some of them as a
``ros2 param set`` does, ``values_of`` lists them. Each dataclass checks its fields' ranges and
choices and what a range cannot express (vector lengths, the filter below Nyquist) when it is
made, so a directly built instance is checked as well as one built from ROS parameters.

Why the default "true" model is ``min_reaction`` (``biomech.DEFAULT_TRUE_FORCE_MODEL``): a
position-controlled robot fixes the grasp pose, so the axial push along the humerus (the
statics' null space) is set by the compliance of the shoulder and elbow tissues; with comparable
compliances the arm settles where the elastic energy, roughly the sum of squared joint
reactions, is least, which is the minimum-reaction distribution. It is also well-posed
everywhere, whereas the paper's rules diverge for a horizontal humerus (hundreds of newtons that
no real passive arm produces), and it differs from the planner's usual prediction model
(balanced), so the monitor's measured mode is exercised against a load that is not its own
prediction.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from bioplan_safety import biomech
from bioplan_safety.errors import finite_array
from bioplan_safety.params import check_fields, group, param

from .errors import InvalidArgumentError

__all__ = ['LoadParams', 'FaultParams', 'DriverParams', 'SIDES', 'INTERPOLATIONS']

LOAD_PREFIX = 'load.'
FAULTS_PREFIX = 'faults.'
SIDES = ('plan', 'right', 'left')
INTERPOLATIONS = ('cubic', 'linear')


def _finite(name: str, value, shape: Optional[Tuple[int, ...]] = None) -> np.ndarray:
    return finite_array(name, value, shape, InvalidArgumentError)


@dataclass(frozen=True)
class LoadParams:
    """The simulated passive human arm hanging from the grasp (ROS names ``load.*``).

    The true arm (masses, lengths) is the driver's own, not the plan's, so a test can carry
    another arm than the plan assumed. An arm whose grasp frame at the plan's start differs from
    the planned one by more than the attach tolerances is not picked up (the hand is not where
    its grasp is).
    """

    enabled: bool = param(True, 'simulate the casualty arm hanging from the grasp (false: the '
                          'robot moves in free space)')
    # The default: see the module docstring.
    model: str = param(biomech.DEFAULT_TRUE_FORCE_MODEL, 'true force distribution of the '
                       'simulated arm', choices=biomech.FORCE_MODELS)
    side: str = param('plan', "arm side: 'plan' (from /bioplan/limb_plan; right without a plan), "
                      "'right' or 'left'", choices=SIDES)
    upper_mass: float = param(5.0, 'upper-arm mass of the true arm [kg] (Table I: 5)',
                              range=(0.1, 30.0))
    fore_mass: float = param(3.0, 'forearm + hand mass of the true arm [kg] (Table I: 3)',
                             range=(0.1, 30.0))
    upper_length: float = param(0.22, 'upper-arm length (shoulder to elbow) of the true arm [m] '
                                '(Table I: 0.22)', range=(0.1, 0.6))
    fore_length: float = param(0.25, 'forearm length (elbow to wrist) of the true arm [m] '
                               '(Table I: 0.25); the grasp stays at 0.88 of it', range=(0.1, 0.6))
    rate_hz: float = param(100.0, 'rate of the limb IK + reaction update [Hz]', range=(1.0, 1000.0))
    attach_position_tolerance: float = param(0.01, 'the arm loads the hand only while the limb IK '
                                             'reaches the held grasp within this distance [m]',
                                             range=(1e-5, 0.2))
    attach_orientation_tolerance: float = param(0.05, '... and within this rotation [rad]',
                                                range=(1e-5, 1.0))
    muscle_stiffness: Tuple[float, ...] = param((0.0,) * 5, 'passive joint stiffness k, 5 values '
                                                '[N*m/rad], each in [0, 500]: the muscles exert '
                                                'tau_m = -k (theta - muscle_rest)')
    muscle_rest: Tuple[float, ...] = param((0.0,) * 5, 'relaxed limb configuration of the muscle '
                                           'tone, 5 values [rad]')
    axial_push: float = param(0.0, 'robot push along the humerus towards the shoulder [N]; < 0: '
                              'pull', range=(-2000.0, 2000.0))
    initial_joints: Tuple[float, ...] = param((0.0,) * 5, 'where the arm lies before a limb plan '
                                              'arrives, 5 values [rad]')
    ground_tolerance: float = param(biomech.DEFAULT_GROUND_TOLERANCE, 'resting-contact tolerance '
                                    'of the ground-support rule [m]', range=(0.0, 0.2))
    # Warm-started, so a held arm converges over successive updates; the cap bounds the load
    # worker's time holding the GIL.
    ik_max_iterations: int = param(10, 'limb IK iterations per load update (warm-started)',
                                   range=(1, 100))
    # With the elbow straight the grasp leaves the split between shoulder rotation and pronation
    # free; the passive tissues settle it where their elastic energy is least, at the split of
    # muscle_rest (bioplan_safety.biomech.limb_reference); 0: none, the damped IK's creep decides.
    null_space_weight: float = param(0.01, "straight arm: the limb IK's pull towards muscle_rest's "
                                     'rotation/pronation split (passive tissues) [m/rad]; 0: none',
                                     range=(0.0, 1.0))

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> 'LoadParams':
        """Return self if every value is admissible, else raise InvalidArgumentError."""
        try:
            biomech.check_model(self.model)
        except biomech.UnknownModelError as exc:
            raise InvalidArgumentError(f'model: {exc}', code='UNKNOWN_MODEL') from exc
        if self.side not in SIDES:
            raise InvalidArgumentError(f"side must be 'plan', 'right' or 'left', got {self.side!r}",
                                       code='UNKNOWN_SIDE')
        check_fields(self, InvalidArgumentError, LOAD_PREFIX)
        k = _finite('muscle_stiffness', self.muscle_stiffness, (5,))
        if np.any(k < 0.0) or np.any(k > 500.0):
            raise InvalidArgumentError('muscle_stiffness must be in [0, 500] N*m/rad')
        _finite('muscle_rest', self.muscle_rest, (5,))
        _finite('initial_joints', self.initial_joints, (5,))
        return self


@dataclass(frozen=True)
class FaultParams:
    """Faults injected for the safety monitor's and the executor's tests (ROS names ``faults.*``)."""

    nan_tau: bool = param(False, 'inject NaN into tau_J (joint nan_joint)')
    nan_joint: int = param(-1, 'joint that gets the NaN, 0..6; -1: every joint', range=(-1, 6))
    freeze_stamp: bool = param(False, 'the stamps stop advancing (data keep coming with the stamp '
                               'of the first frozen cycle)')
    stamp_delay_ms: float = param(0.0, 'stamps lag the sample time by this much [ms] (stale data)',
                                  range=(0.0, 60000.0))
    out_of_order: bool = param(False, 'every other sample stamped two periods in the past')
    jacobian_stamp_offset_ms: float = param(0.0, "the Jacobian's stamp minus its state's [ms] "
                                            '(mismatch)', range=(-60000.0, 60000.0))
    drop_jacobian: bool = param(False, 'stop publishing the zero Jacobian')
    silence: bool = param(False, 'publish nothing (a hung driver that is still alive)')
    user_stop: bool = param(False, 'user stop pressed: hold, robot_mode USER_STOPPED; after the '
                            'release the robot holds (IDLE) until a new trajectory')

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> 'FaultParams':
        """Return self if every value is admissible, else raise InvalidArgumentError."""
        check_fields(self, InvalidArgumentError, FAULTS_PREFIX)
        return self


@dataclass(frozen=True)
class DriverParams:
    """Everything the driver simulator is configured by (each field is a ROS parameter)."""

    rate_hz: float = param(1000.0, 'control and publishing rate [Hz] (the Panda: 1000)',
                           range=(10.0, 5000.0))
    interpolation: str = param('cubic', "'cubic' (Hermite where the trajectory has velocities, "
                               "linear where it has not) or 'linear' (always)",
                               choices=INTERPOLATIONS)
    tracking_time_constant: float = param(0.0, 'first-order lag of the measured joints behind the '
                                          'desired ones [s]; 0: ideal tracking', range=(0.0, 1.0))
    start_tolerance: float = param(0.01, 'largest jump from the current position to a first point '
                                   'at t = 0 [rad]', range=(0.0, 0.5))
    tau_noise_std: float = param(0.05, 'Gaussian noise on tau_J, std per joint [N*m]',
                                 range=(0.0, 10.0))
    tau_bias: Tuple[float, ...] = param((0.0,) * 7, 'constant bias on tau_J, 7 values [N*m], each '
                                        'within +-50')
    # The range's upper end is Nyquist at the highest rate; validate() checks the actual rate's.
    tau_ext_filter_hz: float = param(20.0, 'cut-off of the tau_ext_hat_filtered low-pass [Hz], '
                                     'below rate_hz / 2', range=(0.1, 2500.0))
    seed: int = param(-1, 'noise seed; -1: from the OS', range=(-1, 2**31 - 1))
    monitor_timeout_ms: float = param(0.0, 'hold (REFLEX) when no safety status arrived for this '
                                      'long [ms]; 0: off', range=(0.0, 60000.0))
    # As in the paper's runs: the casualty's arm is already grasped when the robot plan arrives.
    start_at_plan: bool = param(True, "place the idle robot at a new robot plan's first "
                                'configuration')
    load: LoadParams = group(LoadParams, LOAD_PREFIX)
    faults: FaultParams = group(FaultParams, FAULTS_PREFIX)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> 'DriverParams':
        """Return self if every value is admissible, else raise InvalidArgumentError.

        The groups checked themselves when they were made.
        """
        check_fields(self, InvalidArgumentError)
        bias = _finite('tau_bias', self.tau_bias, (7,))
        if np.any(np.abs(bias) > 50.0):
            raise InvalidArgumentError('tau_bias must be within +-50 N*m')
        if not self.tau_ext_filter_hz <= 0.5 * self.rate_hz:
            raise InvalidArgumentError(f'tau_ext_filter_hz must be at most rate_hz / 2 = '
                                       f'{0.5 * self.rate_hz}, got {self.tau_ext_filter_hz}')
        return self
