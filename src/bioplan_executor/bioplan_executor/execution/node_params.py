"""The executor node's parameters: supervision (ExecutorParams), stage 3 (robot.*), recovery.*.

Each group is one parameter dataclass (:mod:`bioplan_safety.params`), declared read-only with
its descriptions and ranges, and validated by the core dataclasses it becomes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bioplan_safety.params import param
from bioplan_safety.ros.params import declare

from bioplan_safety.robot.panda import RobotCoreError

from bioplan_executor.robot.base_sampler import PAPER_SIGMA_DIAG, BaseSamplerParams
from bioplan_executor.execution.core import ExecutionError, ExecutorParams
from bioplan_executor.execution.recovery_core import RecoveryParams
from bioplan_executor.robot.collision import CollisionParams
from bioplan_executor.robot.ik import IKParams
from bioplan_executor.robot.planner import RobotPlannerParams
from bioplan_executor.robot.timing import TimingParams


__all__ = ['RobotNodeParams', 'RecoveryNodeParams', 'RobotSettings', 'declare_executor_parameters', 'declare_robot_parameters',
           'declare_recovery_parameters']


@dataclass(frozen=True)
class RobotNodeParams:
    """Stage 3's parameters (``robot.*``), turned into the core's by :meth:`settings`."""

    max_samples: int = param(BaseSamplerParams.max_samples,
                             'base-pose samples tried at most (request 0)', range=(1, 1_000_000))
    time_budget: float = param(BaseSamplerParams.time_budget, 'stage-3 time budget [s] (request 0)',
                               range=(0.0, 1e9))
    sigma: tuple = param(PAPER_SIGMA_DIAG, 'variances of the base pose over (x, y, z, roll, pitch, '
                         'yaw) [m^2, rad^2] (paper)')
    standoff: float = param(BaseSamplerParams.standoff, 'horizontal distance from the path centre '
                            'to the base mean [m]', range=(0.0, 1e9))
    base_height: float = param(BaseSamplerParams.base_height, 'z of panda_link0 in the world [m]',
                               range=(-10.0, 10.0))
    yaw_offset: float = param(BaseSamplerParams.yaw_offset, 'added to the facing yaw of the base '
                              'mean [rad]', range=(-math.pi, math.pi))
    max_grasp_speed: float = param(TimingParams.max_grasp_speed, 'grasp speed limit (quasi-static) '
                                   '[m/s]', range=(0.0, 1e9))
    max_grasp_angular_speed: float = param(TimingParams.max_grasp_angular_speed, 'grasp angular '
                                           'speed limit [rad/s]', range=(0.0, 1e9))
    joint_speed_fraction: float = param(TimingParams.joint_speed_fraction, 'joint speeds: fraction '
                                        'of the Panda limits', range=(0.0, 1e9))
    check_collisions: bool = param(True, 'check the robot against the casualty and the ground')
    max_limb_step: float = param(RobotPlannerParams.max_limb_step, 'densify the limb path to this '
                                 'joint step [rad]', range=(1e-6, 1.0))
    lateral_tilt: float = param(RobotPlannerParams.lateral_tilt, 'eMg: roll of the hand about the '
                                'forearm axis away from the body [rad]', range=(-math.pi, math.pi))
    grasp_offset: tuple = param((0.0, 0.0, 0.0), 'eMg: grasp point in the hand TCP frame [m]')
    other_arm_at_rest: bool = param(RobotPlannerParams.other_arm_at_rest, 'keep clear of the other '
                                    'arm lying at rest')
    grasp_consistency_tolerance: float = param(2e-3, "largest distance [m] between the plan's "
                                               "grasp poses and this node's arm model",
                                               range=(1e-9, 1.0))

    def __post_init__(self) -> None:
        offset = np.asarray(self.grasp_offset, dtype=float)
        if offset.shape != (3,) or not np.all(np.isfinite(offset)):
            raise RobotCoreError('robot.grasp_offset must be 3 finite values [m]', 'INVALID_ARGUMENT')

    def settings(self) -> 'RobotSettings':
        """The core's parameters (their own validation runs: RobotCoreError)."""
        sampler = BaseSamplerParams(sigma=tuple(float(x) for x in self.sigma),
                                    max_samples=self.max_samples, time_budget=self.time_budget,
                                    standoff=self.standoff, base_height=self.base_height,
                                    yaw_offset=self.yaw_offset)
        timing = TimingParams(max_grasp_speed=self.max_grasp_speed,
                              max_grasp_angular_speed=self.max_grasp_angular_speed,
                              joint_speed_fraction=self.joint_speed_fraction)
        sampler.validate()
        timing.validate()
        planner = RobotPlannerParams(ik=IKParams(), sampler=sampler, collision=CollisionParams(),
                                     timing=timing, check_collisions=self.check_collisions,
                                     max_limb_step=self.max_limb_step,
                                     other_arm_at_rest=self.other_arm_at_rest,
                                     lateral_tilt=self.lateral_tilt,
                                     grasp_offset=tuple(float(x) for x in self.grasp_offset))
        return RobotSettings(planner, self.grasp_consistency_tolerance)


@dataclass(frozen=True)
class RecoveryNodeParams:
    """The recovery actions' parameters (``recovery.*``): the core's and the node's waits."""

    path_tolerance: float = param(RecoveryParams.path_tolerance, 'resume/retreat: robot joints to '
                                  'the plan path, largest joint [rad]', range=(0.0, 1e9))
    limb_tolerance: float = param(RecoveryParams.limb_tolerance, "resume/retreat: monitor's limb "
                                  'joints to the limb path [rad]', range=(0.0, 1e9))
    base_tolerance: float = param(RecoveryParams.base_tolerance, 'same base pose within this '
                                  '[m, rad]', range=(0.0, 1e9))
    release_retreat: float = param(RecoveryParams.release_retreat, 'release: back the hand away '
                                   'along its approach axis by this [m]', range=(0.0, 1e9))
    release_lift: float = param(RecoveryParams.release_lift, 'release: then raise it by this [m]',
                                range=(0.0, 1e9))
    gripper_timeout: float = param(2.0, 'release: wait this long for the driver to report the arm '
                                   'detached [s]', range=(0.0, 1e9))
    plan_timeout: float = param(30.0, 'recover: timeout of the limb planning call [s]',
                                range=(0.0, 1e9))

    def core(self) -> RecoveryParams:
        """recovery_core's parameters (validated: ExecutionError)."""
        return RecoveryParams(path_tolerance=self.path_tolerance,
                              limb_tolerance=self.limb_tolerance,
                              base_tolerance=self.base_tolerance,
                              release_retreat=self.release_retreat,
                              release_lift=self.release_lift).validate()


@dataclass
class RobotSettings:
    """Stage-3 parameters of the node: the core's params plus the node's own checks."""

    planner: RobotPlannerParams
    grasp_consistency_tolerance: float


def declare_executor_parameters(node) -> ExecutorParams:
    """The supervision parameters (ExecutorParams, under their own names)."""
    try:
        return declare(node, ExecutorParams)
    except ExecutionError as exc:
        raise ValueError(f'invalid executor parameter: {exc}') from exc


def declare_recovery_parameters(node) -> tuple[RecoveryParams, float, float]:
    """(recovery_core params, gripper timeout [s], plan timeout [s]) from ``recovery.*``."""
    try:
        p = declare(node, RecoveryNodeParams, prefix='recovery.')
        return p.core(), p.gripper_timeout, p.plan_timeout
    except ExecutionError as exc:
        raise ValueError(f'invalid recovery parameter: {exc}') from exc


def declare_robot_parameters(node) -> RobotSettings:
    """Stage 3's settings from ``robot.*``."""
    try:
        return declare(node, RobotNodeParams, prefix='robot.').settings()
    except RobotCoreError as exc:
        raise ValueError(f'invalid stage-3 parameter (robot.*): {exc}') from exc
