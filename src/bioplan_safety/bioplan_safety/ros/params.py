"""Declare a node's parameters from its parameter dataclass (:mod:`bioplan_safety.params`).

:func:`declare` declares every field of the dataclass as a ROS parameter with its description,
its range (a floating-point or integer range rclpy enforces) or its choices (listed in
``additional_constraints`` and checked here), reads the values given at start and builds the
frozen dataclass, whose own validation runs too. A node that takes live changes passes
``on_change``: every ``ros2 param set`` is then checked the same way (spec, then the whole
dataclass) and refused with the reason, or accepted and handed over as a new dataclass. Without
``on_change`` the parameters are read-only, so a set can never be accepted and then ignored.
"""

from __future__ import annotations

from typing import Any, Callable, Optional, Sequence

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)

from bioplan_safety import params as core
from bioplan_safety.errors import BioplanError

__all__ = ['declare', 'parameter_descriptor']


def parameter_descriptor(description: str, value: Any = None, value_range: tuple | None = None,
                         choices: Sequence | None = None,
                         read_only: bool = False) -> ParameterDescriptor:
    """A ParameterDescriptor with the description and, for ``value``'s type, the range.

    ``value_range`` (lo, hi) becomes a floating-point range for a float ``value`` and an integer
    range (step 1) for an int; rclpy then refuses values outside it at declaration and at every
    set. ``choices`` are listed in ``additional_constraints`` (:func:`declare` checks them).
    """
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    if value_range is not None and not isinstance(value, bool):
        lo, hi = value_range
        if isinstance(value, int):
            descriptor.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
        elif isinstance(value, float):
            descriptor.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                                  to_value=float(hi), step=0.0)]
    if choices:
        descriptor.additional_constraints = 'one of: ' + ', '.join(str(c) for c in choices)
    return descriptor


def _ros_value(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def declare(node, cls, prefix: str = '', on_change: Optional[Callable[[Any], None]] = None):
    """Declare the parameters of dataclass ``cls`` on ``node``; return the dataclass of their values.

    Raises rclpy's InvalidParameterValueException / InvalidParameterTypeException for a value
    outside its descriptor, :class:`bioplan_safety.params.ParameterError` for one outside its
    choices, and the dataclass's own error for a combination it refuses; :func:`run_node`
    reports any of them in one line.
    """
    specs = core.specs(cls, prefix)
    values = {}
    for spec in specs:
        descriptor = parameter_descriptor(spec.description, spec.default, spec.value_range,
                                          spec.choices, read_only=on_change is None or spec.read_only)
        values[spec.name] = node.declare_parameter(spec.name, _ros_value(spec.default),
                                                   descriptor).value
    current = [core.build(cls, values, prefix)]
    if on_change is not None:
        names = {s.name for s in specs}

        def on_set(parameters) -> SetParametersResult:
            mine = {p.name: p.value for p in parameters if p.name in names}
            if not mine:
                return SetParametersResult(successful=True)
            try:
                candidate = core.replace_values(current[0], mine, prefix)
            except (BioplanError, TypeError, ValueError) as exc:
                return SetParametersResult(successful=False, reason=str(exc))
            current[0] = candidate
            on_change(candidate)
            return SetParametersResult(successful=True)

        node.add_on_set_parameters_callback(on_set)
    return current[0]
