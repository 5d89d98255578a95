"""Node parameters declared once: dataclass fields that carry their description and range (ROS-free).

A core's parameter dataclass marks each field with :func:`param` (default, description, range
or choices); a field whose type is itself such a dataclass (:func:`group`) adds its fields under
a prefix. :func:`specs` lists the ROS parameters a dataclass stands for and :func:`build` makes
the frozen dataclass from their values, so the dataclass's own validation (``__post_init__``)
judges every value, at start and at every later ``ros2 param set``
(:func:`bioplan_safety.ros.params.declare`). This module imports nothing from ROS: the science
modules define their parameter dataclasses with it.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import Any, Mapping, Optional, Sequence

from bioplan_safety.errors import BioplanError

__all__ = ['ParamSpec', 'ParameterError', 'param', 'group', 'specs', 'build', 'values_of',
           'replace_values', 'check_fields']

_KEY = 'bioplan_param'
_GROUP = 'bioplan_group'


class ParameterError(BioplanError):
    """A parameter value outside its range or choices, or refused by the dataclass."""

    code = 'INVALID_ARGUMENT'


@dataclass(frozen=True)
class ParamSpec:
    """One ROS parameter: its name, default and constraints.

    ``path`` is the attribute path in the dataclass (``('tracker', 'decimation')``).
    """

    name: str
    path: tuple
    default: Any
    description: str
    value_range: Optional[tuple] = None
    choices: Optional[tuple] = None
    read_only: bool = False

    def check(self, value: Any) -> Any:
        """``value`` converted to the default's type; ParameterError if outside range or choices."""
        if isinstance(self.default, bool):
            if not isinstance(value, bool):
                raise ParameterError(f'{self.name} must be true or false, got {value!r}')
        elif isinstance(self.default, float):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParameterError(f'{self.name} must be a number, got {value!r}')
            value = float(value)
        elif isinstance(self.default, int):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ParameterError(f'{self.name} must be an integer, got {value!r}')
        elif isinstance(self.default, str):
            if not isinstance(value, str):
                raise ParameterError(f'{self.name} must be a string, got {value!r}')
        elif isinstance(self.default, tuple):
            value = tuple(value)
        if self.value_range is not None and not isinstance(value, (tuple, str)):
            lo, hi = self.value_range
            if not lo <= value <= hi:  # also refuses NaN
                raise ParameterError(f'{self.name} = {value} is outside [{lo}, {hi}]')
        if self.choices is not None and value not in self.choices:
            raise ParameterError(f'{self.name} = {value!r} is not one of: '
                                 + ', '.join(map(str, self.choices)))
        return value


def param(default: Any, description: str, *, range: Optional[tuple] = None,
          choices: Optional[Sequence] = None, read_only: bool = False,
          name: Optional[str] = None):
    """A dataclass field that is a ROS parameter.

    Parameters
    ----------
    default : bool, int, float, str or a sequence of floats (stored as a tuple)
    description : what it is, with its unit
    range : (lo, hi), inclusive, for a number
    choices : the allowed values (e.g. ``biomech.FORCE_MODELS``)
    read_only : it cannot change after start even in a node that takes live changes
    name : the ROS name when it is not the field's name (it is still prefixed by its group)
    """
    meta = {_KEY: dict(description=description, value_range=range,
                       choices=None if choices is None else tuple(choices),
                       read_only=read_only, name=name)}
    if isinstance(default, (list, tuple)):
        value = tuple(default)
        return dataclasses.field(default_factory=lambda: value, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def group(cls, prefix: str = ''):
    """A dataclass field holding another parameter dataclass, its ROS names under ``prefix``."""
    return dataclasses.field(default_factory=cls, metadata={_GROUP: prefix})


def _default(f: dataclasses.Field) -> Any:
    """A field's default, read from the field (not from ``cls()``, whose ``__post_init__`` may
    itself list the specs: :func:`check_fields`)."""
    if f.default is not dataclasses.MISSING:
        return f.default
    return f.default_factory()


def specs(cls, prefix: str = '', path: tuple = ()) -> list[ParamSpec]:
    """Every ROS parameter of the parameter dataclass ``cls`` (groups flattened, in field order)."""
    out = []
    for f in dataclasses.fields(cls):
        if _GROUP in f.metadata:
            out += specs(f.default_factory, prefix + f.metadata[_GROUP], path + (f.name,))
        elif _KEY in f.metadata:
            m = f.metadata[_KEY]
            out.append(ParamSpec(name=prefix + (m['name'] or f.name), path=path + (f.name,),
                                 default=_default(f), description=m['description'],
                                 value_range=m['value_range'], choices=m['choices'],
                                 read_only=m['read_only']))
    return out


def build(cls, values: Mapping[str, Any], prefix: str = ''):
    """The dataclass ``cls`` from ROS parameter values (missing ones keep their defaults).

    Each value is checked against its spec, then the dataclass validates the whole (its errors
    propagate). Raises ParameterError for a name that is not a parameter of ``cls``.
    """
    known = {s.name: s for s in specs(cls, prefix)}
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ParameterError('unknown parameter(s): ' + ', '.join(unknown))
    tree: dict = {}
    for name, value in values.items():
        spec = known[name]
        node = tree
        for key in spec.path[:-1]:
            node = node.setdefault(key, {})
        node[spec.path[-1]] = spec.check(value)
    return _construct(cls, tree)


def _construct(cls, tree: dict):
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in tree:
            continue
        if _GROUP in f.metadata:
            kwargs[f.name] = _construct(f.default_factory, tree[f.name])
        else:
            kwargs[f.name] = tree[f.name]
    return cls(**kwargs)


def values_of(instance, prefix: str = '') -> dict[str, Any]:
    """The ROS parameter values of a parameter dataclass instance (the inverse of :func:`build`)."""
    out = {}
    for spec in specs(type(instance), prefix):
        value = instance
        for key in spec.path:
            value = getattr(value, key)
        out[spec.name] = value
    return out


def replace_values(instance, values: Mapping[str, Any], prefix: str = ''):
    """A copy of ``instance`` with the ROS parameters ``values`` changed, checked as by :func:`build`.

    ``replace_values(p, {'load.axial_push': 50.0})``: what a ``ros2 param set`` does to a node's
    parameters, for ROS-free code and tests.
    """
    return build(type(instance), {**values_of(instance, prefix), **values}, prefix)


@functools.lru_cache(maxsize=None)
def _own_specs(cls, prefix: str) -> tuple:
    """The specs of ``cls``'s own parameter fields (not its groups'), cached per class."""
    return tuple(spec for spec in specs(cls, prefix) if len(spec.path) == 1)


def check_fields(instance, error: type = ParameterError, prefix: str = '') -> None:
    """Check the parameter fields of ``instance`` against their specs (type, range, choices).

    For a dataclass's own validation (``__post_init__``): the range written on a field then also
    holds for an instance made directly, not only for one made by :func:`build`, without writing
    the range twice. Groups are not entered (each checks itself when it is made). Raises
    ``error`` with the parameter's name (under ``prefix``) and the reason.
    """
    for spec in _own_specs(type(instance), prefix):
        try:
            spec.check(getattr(instance, spec.path[0]))
        except (ParameterError, TypeError) as exc:   # TypeError: a scalar for a vector
            raise error(f'{spec.name}: {exc}' if isinstance(exc, TypeError) else str(exc)) \
                from None
