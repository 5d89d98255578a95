"""The executor node's parameters: supervision (ExecutorParams), stage 3 (robot.*), recovery.*.

Each group is the core's own parameter dataclass (:mod:`bioplan_safety.params`: ``param`` fields
with description and range, composed by ``group``), declared read-only and validated by the
dataclass itself; the node adds only the fields that are its own.
"""
from __future__ import annotations

from dataclasses import dataclass

from bioplan_safety.params import group, param
from bioplan_safety.robot.panda import RobotCoreError
from bioplan_safety.ros.params import declare

from bioplan_executor.execution.core import ExecutionError, ExecutorParams
from bioplan_executor.execution.recovery_core import RecoveryParams
from bioplan_executor.robot.planner import RobotPlannerParams

__all__ = ['RobotNodeParams', 'RecoveryNodeParams', 'declare_executor_parameters',
           'declare_robot_parameters', 'declare_recovery_parameters']


@dataclass(frozen=True)
class RobotNodeParams:
    """Stage 3's parameters (``robot.*``): the core's :class:`RobotPlannerParams` (its sampler's,
    timing's and own fields, under their names) and the node's own check."""

    planner: RobotPlannerParams = group(RobotPlannerParams)
    grasp_consistency_tolerance: float = param(2e-3, "largest distance [m] between the plan's "
                                               "grasp poses and this node's arm model",
                                               range=(1e-9, 1.0))


@dataclass(frozen=True)
class RecoveryNodeParams:
    """The recovery actions' parameters (``recovery.*``): the core's and the node's waits."""

    core: RecoveryParams = group(RecoveryParams)
    gripper_timeout: float = param(2.0, 'release: wait this long for the driver to report the arm '
                                   'detached [s]', range=(0.0, 1e9))
    plan_timeout: float = param(30.0, 'recover: timeout of the limb planning call [s]',
                                range=(0.0, 1e9))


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
        return p.core, p.gripper_timeout, p.plan_timeout
    except ExecutionError as exc:
        raise ValueError(f'invalid recovery parameter: {exc}') from exc


def declare_robot_parameters(node) -> RobotNodeParams:
    """Stage 3's settings from ``robot.*``."""
    try:
        return declare(node, RobotNodeParams, prefix='robot.')
    except RobotCoreError as exc:
        raise ValueError(f'invalid stage-3 parameter (robot.*): {exc}') from exc
