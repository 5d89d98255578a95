"""Typed exceptions of the biomechanical core.

Every exception carries ``code``: the *name* of a constant of ``bioplan_msgs/msg/ErrorCodes``
(e.g. ``"UNKNOWN_MODEL"``), so a node can answer ``success=false`` with
``getattr(ErrorCodes, exc.code)`` and ``str(exc)`` without knowing the exception type.
"""

from __future__ import annotations

from ..errors import BioplanError


class BiomechError(BioplanError):
    """Base class of all errors raised by :mod:`bioplan_safety.biomech`."""


class InvalidArgumentError(BiomechError, ValueError):
    """Wrong shape, NaN/inf, or a value outside its allowed range."""

    code = "INVALID_ARGUMENT"


class UnknownModelError(BiomechError, KeyError):
    """A force-distribution model name that the solver does not know."""

    code = "UNKNOWN_MODEL"

    def __str__(self) -> str:  # KeyError would repr() the message
        return self.args[0] if self.args else ""


class UnknownSideError(BiomechError, ValueError):
    """An arm side other than ``"right"`` / ``"left"``."""

    code = "UNKNOWN_SIDE"
