"""Typed errors of the limb planner core (ROS-free).

Each error carries ``code``: the *name* of a constant of ``bioplan_msgs/msg/ErrorCodes`` (e.g.
``'UNKNOWN_POSE'``), so the node answers ``error_code = getattr(ErrorCodes, err.code)`` without
the core importing ROS.
"""

from __future__ import annotations

from bioplan_safety.errors import BioplanError

__all__ = [
    'PlannerError', 'InvalidArgumentError', 'UnknownPoseError', 'UnknownModelError',
    'UnknownPlannerError', 'UnknownPlanError', 'UnknownSideError', 'StartInvalidError',
    'GoalInvalidError', 'NoSolutionError', 'PlannerCrashedError', 'ScenarioError',
]


class PlannerError(BioplanError):
    """Base class: ``code`` names a bioplan_msgs/ErrorCodes constant."""

    #: a robust plan's failure: whether the nominal casualty alone was plannable (None: not
    #: a robust plan, or not known)
    nominal_plannable = None

    def __str__(self) -> str:
        return f'{self.code}: {self.message}'


class InvalidArgumentError(PlannerError, ValueError):
    """Malformed request: NaN/inf, wrong vector length, value out of its allowed range."""

    code = 'INVALID_ARGUMENT'


class UnknownPoseError(PlannerError, KeyError):
    """Named pose not in the loaded scenario file."""

    code = 'UNKNOWN_POSE'


class UnknownModelError(PlannerError, KeyError):
    """Force model name not known."""

    code = 'UNKNOWN_MODEL'


class UnknownPlannerError(PlannerError, KeyError):
    """Planner name not known or not available in this OMPL build."""

    code = 'UNKNOWN_PLANNER'


class UnknownPlanError(PlannerError, KeyError):
    """Plan id not stored."""

    code = 'UNKNOWN_PLAN'


class UnknownSideError(PlannerError, KeyError):
    """Arm side other than 'right'/'left'."""

    code = 'UNKNOWN_SIDE'


class StartInvalidError(PlannerError):
    """Start outside range of motion, in collision, or force-unsafe."""

    code = 'START_INVALID'


class GoalInvalidError(PlannerError):
    """Goal outside range of motion, in collision, or force-unsafe."""

    code = 'GOAL_INVALID'


class NoSolutionError(PlannerError):
    """No safe limb path within the time budget."""

    code = 'NO_SOLUTION'


class PlannerCrashedError(PlannerError):
    """The planning worker crashed or overran its budget and no fallback could answer."""

    code = 'PLANNER_CRASHED'


class ScenarioError(PlannerError):
    """A scenario file is unreadable or malformed (the message says where)."""

    code = 'INVALID_ARGUMENT'

    def __init__(self, message: str, code: str | None = None):
        super().__init__(message)
        if code is not None:
            self.code = code
