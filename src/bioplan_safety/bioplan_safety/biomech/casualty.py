"""The casualty a plan is made for: bioplan_msgs/CasualtyModel <-> ArmModel (ROS-free).

A :class:`CasualtySpec` holds the fields of ``bioplan_msgs/msg/CasualtyModel`` (same names) and
says who the casualty is in one of three ways:

- empty (``explicit_segments`` false, ``body_mass`` and ``height`` 0): the caller's default arm, Table I
  of the paper (:meth:`ArmModel.default`). Table I's 5 kg upper arm is what de Leva's fractions
  give a ~185 kg man (a 75 kg man: ~2 kg): a conservative default, not a typical casualty;
- ``body_mass`` [kg], ``height`` [m], ``sex``: de Leva's segment fractions
  (:meth:`ArmModel.from_anthropometry`);
- ``explicit_segments`` (the issue's ``explicit``, a C++ keyword and so no ROS field name; JSON
  accepts both): the segment parameters as given; the two masses are required, a geometry field
  left 0 takes Table I's value.

plus the relative uncertainty of the estimate (``mass_uncertainty``, ``length_uncertainty`` in
[0, 1)): the box of casualties a robust plan must be safe for
(:func:`bioplan_safety.biomech.identify.box_arms`).

:func:`validate` refuses bad values with :class:`InvalidArgumentError` (code INVALID_ARGUMENT)
naming the field; :func:`resolve` turns a spec into the ArmModel and the *resolved* spec: every
segment field filled with the derived value and ``source`` set, which is what a LimbTrajectory
carries, so every consumer (executor, monitor, analysis) rebuilds exactly the planned arm with
:func:`arm_of` and never falls back to a default of its own.

``spec_from_msg`` / ``fill_msg`` convert duck-typed (any object with the fields: the rclpy
message, a dict via :meth:`CasualtySpec.from_dict`), so this module imports no ROS.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Mapping, Tuple

from bioplan_safety.biomech import ArmModel, SIDES
from bioplan_safety.biomech.errors import InvalidArgumentError

__all__ = ['CasualtySpec', 'validate', 'resolve', 'arm_of', 'spec_from_msg', 'fill_msg',
           'SEXES', 'BODY_MASS_MAX', 'HEIGHT_RANGE', 'SEGMENT_MASS_MAX']

SEXES = ('male', 'female')
#: Largest body mass accepted [kg] (the heaviest people recorded are ~600 kg; a casualty a
#: rescue robot can lift an arm of is far below; 400 kg is refused as a typo).
BODY_MASS_MAX = 300.0
#: Stature range [m] (exclusive lower end): a small child to beyond the tallest adults.
HEIGHT_RANGE = (0.5, 2.5)
#: Largest explicit segment mass [kg]: far beyond any real arm (a 300 kg body: ~8 kg), so an
#: absurd but well-formed casualty reaches the planner and is refused there with NO_SOLUTION.
SEGMENT_MASS_MAX = 100.0
_LENGTH_MAX = 1.0
_RADIUS_MAX = 0.3


@dataclass(frozen=True)
class CasualtySpec:
    """The fields of bioplan_msgs/CasualtyModel (module docstring); defaults = empty."""

    body_mass: float = 0.0
    height: float = 0.0
    sex: str = ''
    explicit_segments: bool = False
    upper_mass: float = 0.0
    fore_mass: float = 0.0
    upper_length: float = 0.0
    fore_length: float = 0.0
    upper_radius: float = 0.0
    fore_radius: float = 0.0
    mass_uncertainty: float = 0.0
    length_uncertainty: float = 0.0
    upper_com_fraction: float = 0.0
    fore_com_fraction: float = 0.0
    grasp_distance: float = 0.0
    source: str = ''

    @property
    def empty(self) -> bool:
        """No casualty given: the default arm."""
        return not self.explicit_segments and self.body_mass == 0.0 and self.height == 0.0

    @property
    def robust(self) -> bool:
        """A non-zero uncertainty: plans must be safe over the whole box."""
        return self.mass_uncertainty > 0.0 or self.length_uncertainty > 0.0

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> 'CasualtySpec':
        """From a JSON object of CasualtyModel fields; an unknown key is INVALID_ARGUMENT."""
        if not isinstance(values, Mapping):
            raise InvalidArgumentError('casualty: expected an object of CasualtyModel fields')
        values = dict(values)
        if 'explicit' in values:
            if 'explicit_segments' in values:
                raise InvalidArgumentError('casualty: give explicit or explicit_segments, not both')
            values['explicit_segments'] = values.pop('explicit')
        names = {f.name: f for f in fields(cls)}
        unknown = sorted(set(values) - set(names))
        if unknown:
            raise InvalidArgumentError(f'casualty: unknown field(s) {unknown}; known: '
                                       f'{", ".join(names)}')
        kw = {}
        for key, value in values.items():
            kind = type(names[key].default)
            if kind is bool:
                if not isinstance(value, bool):
                    raise InvalidArgumentError(f'casualty.{key} must be true or false, got {value!r}')
            elif kind is str:
                if not isinstance(value, str):
                    raise InvalidArgumentError(f'casualty.{key} must be a string, got {value!r}')
            else:
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise InvalidArgumentError(f'casualty.{key} must be a number, got {value!r}')
                value = float(value)
            kw[key] = value
        return cls(**kw)

    def as_dict(self) -> dict:
        return asdict(self)

    def describe(self) -> str:
        """One line for logs and answers."""
        if self.source == 'anthropometry' or (not self.explicit_segments and not self.empty):
            who = f'{self.sex} {self.body_mass:g} kg {self.height:g} m (de Leva)'
        elif self.explicit_segments and self.source != 'default':
            who = 'explicit segments'
        else:
            who = 'default arm (Table I)'
        if self.upper_mass > 0:
            who += (f': upper arm {self.upper_mass:.2f} kg {self.upper_length:.3f} m, forearm+hand '
                    f'{self.fore_mass:.2f} kg {self.fore_length:.3f} m')
        if self.robust:
            who += (f', box mass +-{100 * self.mass_uncertainty:g} % length '
                    f'+-{100 * self.length_uncertainty:g} %')
        return who


def _number(spec: CasualtySpec, name: str) -> float:
    value = getattr(spec, name)
    if not (isinstance(value, (int, float)) and math.isfinite(value)):
        raise InvalidArgumentError(f'casualty.{name} must be finite, got {value!r}')
    return float(value)


def _in(spec: CasualtySpec, name: str, lo: float, hi: float, zero_ok: bool, unit: str) -> None:
    v = _number(spec, name)
    if zero_ok and v == 0.0:
        return
    if not (lo < v <= hi):
        raise InvalidArgumentError(
            f'casualty.{name} = {v:g} {unit} is out of range: must be in ({lo:g}, {hi:g}] {unit}'
            + (' (0 = the default)' if zero_ok else ''))


def validate(spec: CasualtySpec) -> CasualtySpec:
    """Check every field that will be used; returns ``spec``.

    Raises
    ------
    InvalidArgumentError
        Naming the field: non-finite, <= 0 where a value is required, out of its range (body
        mass (0, 300] kg, height (0.5, 2.5] m, segment masses (0, 100] kg, lengths (0, 1] m,
        radii (0, 0.3] m, uncertainties [0, 1)), a sex other than "male"/"female".
    """
    for name in ('body_mass', 'height', 'upper_mass', 'fore_mass', 'upper_length', 'fore_length',
                 'upper_radius', 'fore_radius', 'mass_uncertainty', 'length_uncertainty',
                 'upper_com_fraction', 'fore_com_fraction', 'grasp_distance'):
        _number(spec, name)
    for name in ('mass_uncertainty', 'length_uncertainty'):
        v = getattr(spec, name)
        if not 0.0 <= v < 1.0:
            raise InvalidArgumentError(f'casualty.{name} = {v:g} must be in [0, 1) '
                                       '(relative: 0.2 = +-20 %)')
    if spec.explicit_segments:
        for name in ('upper_mass', 'fore_mass'):
            _in(spec, name, 0.0, SEGMENT_MASS_MAX, False, 'kg')
        for name in ('upper_length', 'fore_length'):
            _in(spec, name, 0.0, _LENGTH_MAX, True, 'm')
        for name in ('upper_radius', 'fore_radius'):
            _in(spec, name, 0.0, _RADIUS_MAX, True, 'm')
        _in(spec, 'upper_com_fraction', 0.0, 0.999, True, '')
        _in(spec, 'fore_com_fraction', 0.0, 1.0, True, '')
        if spec.grasp_distance < 0.0:
            raise InvalidArgumentError(f'casualty.grasp_distance must be >= 0, got '
                                       f'{spec.grasp_distance:g} m')
    elif not spec.empty:
        _in(spec, 'body_mass', 0.0, BODY_MASS_MAX, False, 'kg')
        _in(spec, 'height', HEIGHT_RANGE[0], HEIGHT_RANGE[1], False, 'm')
        if spec.sex not in SEXES:
            raise InvalidArgumentError(f'casualty.sex must be "male" or "female" with body_mass '
                                       f'and height, got {spec.sex!r}')
    return spec


def resolve(spec: CasualtySpec, side: str = 'right',
            default: ArmModel | None = None) -> Tuple[ArmModel, CasualtySpec]:
    """The arm of ``spec`` on ``side`` and the resolved spec (segment fields filled, ``source``).

    Parameters
    ----------
    spec : CasualtySpec (validated here)
    side : arm side
    default : the caller's default arm for an empty spec (Table I when None); a side other than
        ``side`` is mirrored

    Raises
    ------
    InvalidArgumentError
        A bad field (see :func:`validate`), or a combination ArmModel refuses (e.g. a grasp
        beyond the forearm's end).
    """
    validate(spec)
    if side not in SIDES:
        raise InvalidArgumentError(f'unknown arm side {side!r}')
    if spec.explicit_segments:
        ref = ArmModel.default(side)
        kw = {name: getattr(spec, name) or getattr(ref, name)
              for name in ('upper_mass', 'fore_mass', 'upper_length', 'fore_length',
                           'upper_radius', 'fore_radius', 'upper_com_fraction',
                           'fore_com_fraction')}
        # the grasp stays near the wrist: Table I's fraction of the forearm unless given
        kw['grasp_distance'] = spec.grasp_distance or (
            kw['fore_length'] * ref.grasp_distance / ref.fore_length)
        arm = ArmModel.default(side, **kw)
        source = 'explicit'
    elif not spec.empty:
        arm = ArmModel.from_anthropometry(spec.body_mass, spec.height, spec.sex, side=side)
        source = 'anthropometry'
    else:
        arm = default if default is not None else ArmModel.default(side)
        if arm.side != side:
            arm = arm.mirrored()
        source = 'default'
    resolved = replace(spec, explicit_segments=spec.explicit_segments, upper_mass=arm.upper_mass,
                       fore_mass=arm.fore_mass, upper_length=arm.upper_length,
                       fore_length=arm.fore_length, upper_radius=arm.upper_radius,
                       fore_radius=arm.fore_radius, upper_com_fraction=arm.upper_com_fraction,
                       fore_com_fraction=arm.fore_com_fraction,
                       grasp_distance=arm.grasp_distance, source=source)
    return arm, resolved


def arm_of(spec: CasualtySpec, side: str = 'right') -> ArmModel:
    """The arm a plan was made for, from its resolved spec (LimbTrajectory.casualty).

    A resolved spec (``source`` set, segment fields filled) is rebuilt from its segment fields
    verbatim, whatever its source; an unresolved one (a plan from before casualties were
    recorded, an empty model) is resolved as a request would be (Table I when empty).
    """
    if spec.source and spec.upper_mass > 0 and spec.fore_mass > 0:
        return resolve(replace(spec, explicit_segments=True), side)[0]
    return resolve(spec, side)[0]


def spec_from_msg(msg: Any) -> CasualtySpec:
    """A CasualtySpec from a bioplan_msgs/CasualtyModel (or any object with its fields)."""
    kw = {}
    for f in fields(CasualtySpec):
        value = getattr(msg, f.name, f.default)
        kind = type(f.default)
        kw[f.name] = kind(value) if kind is not float else float(value)
    return CasualtySpec(**kw)


def fill_msg(msg: Any, spec: CasualtySpec) -> Any:
    """Write ``spec`` into a bioplan_msgs/CasualtyModel instance; returns it."""
    for f in fields(CasualtySpec):
        setattr(msg, f.name, getattr(spec, f.name))
    return msg
