"""Errors of the mock Franka driver; ``code`` names a bioplan_msgs/msg/ErrorCodes constant."""

from __future__ import annotations

from bioplan_safety.errors import BioplanError

__all__ = ['DriverSimError', 'InvalidArgumentError', 'TrajectoryRejectedError', 'MotionLockedError']


class DriverSimError(BioplanError):
    """Base of the driver simulator's errors; ``code`` names a bioplan_msgs/ErrorCodes constant."""


class InvalidArgumentError(DriverSimError, ValueError):
    """A parameter value or a command is malformed (NaN, wrong length, out of range)."""

    code = 'INVALID_ARGUMENT'


class TrajectoryRejectedError(InvalidArgumentError):
    """A streamed trajectory cannot be followed (names, timing, limits, start jump)."""


class MotionLockedError(DriverSimError):
    """A trajectory arrived while the robot is held by a stop (safety, watchdog, user stop)."""

    code = 'SAFETY_STOP'
