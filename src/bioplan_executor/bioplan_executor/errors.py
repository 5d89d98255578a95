"""Errors of the executor's cores (robot planning, recovery); codes are ErrorCodes names."""

from __future__ import annotations

from bioplan_safety.robot.panda import RobotCoreError

__all__ = ['UnreachableError']


class UnreachableError(RobotCoreError):
    """No base pose / robot IK solution carries the grasp along the whole path."""

    code = 'UNREACHABLE'
