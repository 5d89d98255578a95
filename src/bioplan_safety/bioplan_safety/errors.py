"""The one base of every typed error in bioplan's ROS-free cores.

``code`` is the *name* of a constant of ``bioplan_msgs/msg/ErrorCodes`` (e.g. ``'UNKNOWN_POSE'``),
so a core never imports ROS and a node answers any core error the same way:
``success=False, error_code=getattr(ErrorCodes, exc.code), message=exc.message``
(:func:`bioplan_safety.ros.services.error_code_value` does exactly that). Each package subclasses it
(BiomechError, PlannerError, RobotCoreError, DriverSimError, MonitorError, RecorderError, ...)
and sets a class-level default ``code``; an instance may override it.
"""

from __future__ import annotations

from typing import Optional, Tuple, Type

import numpy as np

__all__ = ['BioplanError', 'finite_array']


class BioplanError(Exception):
    """An error with a bioplan_msgs/ErrorCodes name in ``code`` and a human-readable message."""

    code: str = 'INTERNAL_ERROR'

    def __init__(self, message: str, code: Optional[str] = None) -> None:
        super().__init__(message)
        if code is not None:
            self.code = code

    @property
    def message(self) -> str:
        return str(self.args[0]) if self.args else ''


def finite_array(name: str, value, shape: Optional[Tuple[int, ...]] = None,
                 error: Type[Exception] = ValueError) -> np.ndarray:
    """``value`` as a float array, checked: of ``shape`` (if given) and every element finite.

    Raises ``error`` (the caller's typed InvalidArgumentError) naming ``name`` otherwise: the one
    input check of the cores' public functions and parameter dataclasses.
    """
    a = np.asarray(value, dtype=float)
    if shape is not None and a.shape != shape:
        raise error(f'{name}: expected shape {shape}, got {a.shape}')
    if not np.all(np.isfinite(a)):
        raise error(f'{name}: values must be finite')
    return a
