"""The study file: validated, normalised, expanded into tasks (ROS-free).

Format (see ``config/study_example.yaml``)::

    name: str                                  # optional, shown in the report
    population:
      sexes: [male, female]
      body_mass: {percentiles: [5, 50, 95]}    # or {values: [kg, ...]}
      height: {percentiles: [5, 50, 95]}       # or {values: [m, ...]}
      side: right                              # optional (right | left)
      reference:                               # optional: the distributions of the percentiles
        male: {height_mean: 1.756, height_sd: 0.069, mass_mean: 85.5, mass_sd: 14.2}
        female: {...}
    scenarios: [rest_to_raised_vertical, ...]  # names of the scenario file
    scenario_file: PATH                        # optional (default: the packaged scenarios.yaml)
    force_models: [balanced, min_reaction]
    limits:                                    # named variants (SafetyLimits fields)
      paper: {}
      strict: {shoulder_force_max: 100}
    seeds: 2                                   # a count (seeds 0..n-1) or a list of seeds >= 0
    planner: {mp_time_budget: 1.5, ...}        # PlannerConfig fields (optional)
    robot: {enabled: false, max_samples: 200, time_budget: 5.0}   # stage 3 (optional)
    engine: {max_retries: 3}                   # Ray task retries on worker failure

Percentiles map to values through the reference distributions: height normal, body mass
log-normal with the given mean and standard deviation (body mass is right-skewed).  Mass and
height percentiles are taken independently (a grid, not a joint distribution), so a 95th
percentile mass at a 5th percentile height is a heavy short person, which is the point of a grid.
The default reference values are approximate adult figures of the order of the US Army's ANSUR II
survey (2012); they are for illustration, not a certified reference: give your own in
``population.reference`` for a real study.

Every error is a :class:`StudyError` with one line saying what and where; the command line
answers it with exit code 2 before any task starts.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from statistics import NormalDist
from typing import Any, Optional

import yaml

from bioplan_safety.biomech import DEFAULT_FORCE_MODEL, FORCE_MODELS, SIDES, ArmModel, SafetyLimits

from bioplan_planner.errors import PlannerError
from bioplan_planner.limb_planner import PlannerConfig

__all__ = ['StudyError', 'StudyConfig', 'Person', 'load_study', 'parse_study',
           'DEFAULT_REFERENCE', 'percentile_value']

_DEG = math.pi / 180.0

#: Approximate adult reference distributions (see the module docstring): height [m] normal,
#: body mass [kg] log-normal with this mean and standard deviation.
DEFAULT_REFERENCE = {
    'male': {'height_mean': 1.756, 'height_sd': 0.069, 'mass_mean': 85.5, 'mass_sd': 14.2},
    'female': {'height_mean': 1.629, 'height_sd': 0.064, 'mass_mean': 67.8, 'mass_sd': 11.7},
}

_TOP = {'name', 'population', 'scenarios', 'scenario_file', 'force_models', 'limits', 'seeds',
        'planner', 'robot', 'engine'}
_POPULATION = {'sexes', 'body_mass', 'height', 'side', 'reference'}
_AXIS = {'percentiles', 'values'}
_REFERENCE = {'height_mean', 'height_sd', 'mass_mean', 'mass_sd'}
_LIMITS = {'shoulder_force_max', 'elbow_force_max', 'elbow_torque_max'}
_ROBOT = {'enabled', 'max_samples', 'time_budget'}
_ENGINE = {'max_retries'}
#: PlannerConfig fields a study may set (limits and force_model come from their own sections).
_PLANNER = {'planner', 'min_force_margin', 'c_p', 'c_o', 'mp_time_budget', 'to_time_budget',
            'stall_batches', 'stall_rel_tol', 'samples_per_batch', 'resolution_deg',
            'to_enabled', 'to_waypoints', 'to_max_iter', 'to_clearance_buffer',
            'to_margin_buffer', 'to_refine_rounds', 'contact_tolerance', 'ground_tolerance'}
#: Plausible adult bounds; outside them the de Leva fractions are not meant to hold.
_MASS_RANGE = (20.0, 300.0)
_HEIGHT_RANGE = (1.0, 2.3)


class StudyError(Exception):
    """The study file or command line is invalid: one line, exit code 2."""


@dataclass(frozen=True)
class Person:
    """One member of the population grid."""

    sex: str
    body_mass: float                 # [kg]
    height: float                    # [m]
    mass_percentile: Optional[float]
    height_percentile: Optional[float]


@dataclass
class StudyConfig:
    """A validated study: the axes of the product and the settings every task shares."""

    name: str
    side: str
    people: list
    scenarios: dict                  # name -> (start joints, goal joints) [rad]
    force_models: list
    limits: dict                     # variant name -> SafetyLimits field dict
    seeds: list
    planner: dict                    # PlannerConfig overrides (resolution in rad)
    robot: dict
    max_retries: int
    source: str = ''
    axes: dict = field(default_factory=dict)   # mass/height axis kind per population

    @property
    def n_tasks(self) -> int:
        return (len(self.people) * len(self.scenarios) * len(self.force_models)
                * len(self.limits) * len(self.seeds))

    def tasks(self) -> list:
        """Every task, in a fixed order (task_id = index); each a plain dict (Ray-friendly)."""
        out = []
        for person in self.people:
            for scen, (start, goal) in self.scenarios.items():
                for model in self.force_models:
                    for lname, lim in self.limits.items():
                        for seed in self.seeds:
                            tid = len(out)
                            out.append({
                                'task_id': tid,
                                'key': (f'{person.sex}|{person.body_mass:.3f}|'
                                        f'{person.height:.4f}|{scen}|{model}|{lname}|{seed}'),
                                'sex': person.sex, 'body_mass_kg': person.body_mass,
                                'height_m': person.height,
                                'mass_percentile': person.mass_percentile,
                                'height_percentile': person.height_percentile,
                                'side': self.side, 'scenario': scen,
                                'start': list(start), 'goal': list(goal),
                                'force_model': model, 'limits': lname, **lim,
                                'seed': int(seed)})
        return out

    def settings(self) -> dict:
        """What every task shares: the planner overrides and the robot side."""
        return {'planner': dict(self.planner), 'robot': dict(self.robot)}

    def fingerprint(self) -> str:
        """Hash of everything that defines the tasks and their results (resume must match)."""
        blob = json.dumps({'tasks': [t['key'] for t in self.tasks()],
                           'scenarios': {k: [list(v[0]), list(v[1])]
                                         for k, v in self.scenarios.items()},
                           'settings': self.settings(), 'side': self.side},
                          sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def percentile_value(sex: str, quantity: str, percentile: float, reference: dict) -> float:
    """Value of a body-mass [kg] or height [m] percentile (0 < p < 100) for a sex."""
    ref = reference[sex]
    z = NormalDist().inv_cdf(percentile / 100.0)
    if quantity == 'height':
        return ref['height_mean'] + z * ref['height_sd']
    mean, sd = ref['mass_mean'], ref['mass_sd']
    s2 = math.log(1.0 + (sd / mean) ** 2)          # log-normal with this mean and sd
    return math.exp(math.log(mean) - 0.5 * s2 + z * math.sqrt(s2))


def _check_keys(section: Any, allowed: set, where: str) -> dict:
    if section is None:
        return {}
    if not isinstance(section, dict):
        raise StudyError(f'{where} must be a mapping, got {type(section).__name__}')
    bad = sorted(set(map(str, section)) - allowed)
    if bad:
        raise StudyError(f'unknown field {where + "." if where else ""}{bad[0]} '
                         f'(known: {", ".join(sorted(allowed))})')
    return section


def _number(v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise StudyError(f'{where} must be a finite number, got {v!r}')
    return float(v)


def _list(v: Any, where: str) -> list:
    if v is None:
        return []
    if not isinstance(v, (list, tuple)):
        raise StudyError(f'{where} must be a list, got {v!r}')
    return list(v)


def _axis(spec: Any, quantity: str, where: str):
    spec = _check_keys(spec, _AXIS, where)
    if not spec:
        raise StudyError(f'empty population: {where} is missing (give percentiles or values)')
    if len(spec) != 1:
        raise StudyError(f'{where}: give either percentiles or values, not both')
    kind, vals = next(iter(spec.items()))
    vals = [_number(v, f'{where}.{kind}[{i}]') for i, v in enumerate(_list(vals, f'{where}.{kind}'))]
    if not vals:
        raise StudyError(f'empty population: {where}.{kind} has no values')
    if len(set(vals)) != len(vals):
        raise StudyError(f'{where}.{kind} has duplicate values')
    if kind == 'percentiles':
        for v in vals:
            if not 0.0 < v < 100.0:
                raise StudyError(f'{where}.percentiles: {v:g} is not in (0, 100)')
    else:
        lo, hi = _MASS_RANGE if quantity == 'mass' else _HEIGHT_RANGE
        unit = 'kg' if quantity == 'mass' else 'm'
        for v in vals:
            if not lo <= v <= hi:
                raise StudyError(f'{where}.values: {v:g} {unit} is outside [{lo:g}, {hi:g}] {unit}')
    return kind, vals


def _population(spec: Any) -> tuple[list, str, dict]:
    spec = _check_keys(spec, _POPULATION, 'population')
    if not spec:
        raise StudyError('empty population: the study has no population section')
    sexes = _list(spec.get('sexes', ['male', 'female']), 'population.sexes')
    if not sexes:
        raise StudyError('empty population: population.sexes is empty')
    for s in sexes:
        if s not in ('male', 'female'):
            raise StudyError(f"population.sexes: unknown sex {s!r} (male | female)")
    if len(set(sexes)) != len(sexes):
        raise StudyError('population.sexes has duplicates')
    side = spec.get('side', 'right')
    if side not in SIDES:
        raise StudyError(f'population.side must be right or left, got {side!r}')
    reference = {k: dict(v) for k, v in DEFAULT_REFERENCE.items()}
    ref_spec = _check_keys(spec.get('reference'), {'male', 'female'}, 'population.reference')
    for sex, vals in ref_spec.items():
        vals = _check_keys(vals, _REFERENCE, f'population.reference.{sex}')
        for k, v in vals.items():
            x = _number(v, f'population.reference.{sex}.{k}')
            if x <= 0:
                raise StudyError(f'population.reference.{sex}.{k} must be > 0, got {x:g}')
            reference[sex][k] = x
    mkind, masses = _axis(spec.get('body_mass'), 'mass', 'population.body_mass')
    hkind, heights = _axis(spec.get('height'), 'height', 'population.height')
    people = []
    for sex in sexes:
        for m in masses:
            mv = percentile_value(sex, 'mass', m, reference) if mkind == 'percentiles' else m
            for h in heights:
                hv = percentile_value(sex, 'height', h, reference) if hkind == 'percentiles' else h
                for what, v, (lo, hi) in (('body mass', mv, _MASS_RANGE),
                                          ('height', hv, _HEIGHT_RANGE)):
                    if not lo <= v <= hi:
                        raise StudyError(f'population: the {what} of {sex} percentile gives '
                                         f'{v:.3g}, outside [{lo:g}, {hi:g}]')
                try:
                    ArmModel.from_anthropometry(mv, hv, sex, side)
                except Exception as exc:
                    raise StudyError(f'population: no arm for {sex} {mv:.1f} kg '
                                     f'{hv:.3f} m: {exc}') from None
                people.append(Person(sex, round(mv, 3), round(hv, 4),
                                     m if mkind == 'percentiles' else None,
                                     h if hkind == 'percentiles' else None))
    return people, side, {'body_mass': mkind, 'height': hkind}


def _scenarios(names: Any, scenario_file: Optional[str]) -> dict:
    from bioplan_planner.scenarios import load_scenarios
    names = _list(names, 'scenarios')
    if not names:
        raise StudyError('the study has no scenarios')
    try:
        ss = load_scenarios(scenario_file)
    except PlannerError as exc:
        raise StudyError(f'scenario_file: {exc.message}') from None
    out = {}
    for n in names:
        if n not in ss.scenarios:
            raise StudyError(f'unknown scenario {n!r}; known: {", ".join(ss.scenarios)}')
        if n in out:
            raise StudyError(f'scenario {n!r} is listed twice')
        sc = ss.scenarios[n]
        out[n] = (tuple(float(v) for v in ss.pose(sc.start).theta),
                  tuple(float(v) for v in ss.pose(sc.goal).theta))
    return out


def _seeds(v: Any) -> list:
    if isinstance(v, bool):
        raise StudyError(f'seeds must be a count >= 1 or a list of seeds >= 0, got {v!r}')
    if isinstance(v, int):
        if v < 1:
            raise StudyError(f'seeds must be a count >= 1, got {v}')
        return list(range(v))
    seeds = _list(v, 'seeds')
    if not seeds:
        raise StudyError('seeds is empty')
    for s in seeds:
        if isinstance(s, bool) or not isinstance(s, int) or s < 0:
            raise StudyError(f'seeds: every seed must be an integer >= 0, got {s!r}')
    if len(set(seeds)) != len(seeds):
        raise StudyError('seeds has duplicates')
    return seeds


def _limits(spec: Any) -> dict:
    if spec is None:
        spec = {'paper': {}}
    if not isinstance(spec, dict) or not spec:
        raise StudyError('limits must be a non-empty mapping of named variants')
    out = {}
    default = SafetyLimits()
    for name, vals in spec.items():
        vals = _check_keys(vals, _LIMITS, f'limits.{name}')
        lim = {k: getattr(default, k) for k in sorted(_LIMITS)}
        for k, v in vals.items():
            lim[k] = _number(v, f'limits.{name}.{k}')
        try:
            SafetyLimits(**lim)
        except Exception as exc:
            raise StudyError(f'limits.{name}: {exc}') from None
        out[str(name)] = lim
    return out


def _planner(spec: Any) -> dict:
    spec = dict(_check_keys(spec, _PLANNER, 'planner'))
    if 'resolution_deg' in spec:
        spec['resolution'] = _number(spec.pop('resolution_deg'), 'planner.resolution_deg') * _DEG
    try:
        PlannerConfig().with_overrides(**spec)
    except PlannerError as exc:
        raise StudyError(f'planner: {exc.message}') from None
    except (TypeError, ValueError) as exc:
        raise StudyError(f'planner: {exc}') from None
    return spec


def _robot(spec: Any) -> dict:
    spec = _check_keys(spec, _ROBOT, 'robot')
    out = {'enabled': bool(spec.get('enabled', False)), 'max_samples': 200, 'time_budget': 5.0}
    if 'max_samples' in spec:
        v = spec['max_samples']
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise StudyError(f'robot.max_samples must be an integer >= 1, got {v!r}')
        out['max_samples'] = v
    if 'time_budget' in spec:
        v = _number(spec['time_budget'], 'robot.time_budget')
        if v <= 0:
            raise StudyError(f'robot.time_budget must be > 0, got {v:g}')
        out['time_budget'] = v
    return out


def parse_study(doc: Any, source: str = '<dict>') -> StudyConfig:
    """Validate a study document (the parsed YAML) into a :class:`StudyConfig`.

    Raises
    ------
    StudyError
        With one line naming the field (unknown field, scenario, model; empty population;
        negative seed count; out-of-range value).
    """
    doc = _check_keys(doc, _TOP, '')
    if not doc:
        raise StudyError(f'{source}: the study is empty')
    people, side, axes = _population(doc.get('population'))
    scenario_file = doc.get('scenario_file')
    if scenario_file is not None:
        if not isinstance(scenario_file, str):
            raise StudyError('scenario_file must be a path')
        if not os.path.isabs(scenario_file) and source not in ('<dict>', ''):
            scenario_file = os.path.join(os.path.dirname(os.path.abspath(source)), scenario_file)
    scenarios = _scenarios(doc.get('scenarios'), scenario_file)
    models = _list(doc.get('force_models', [DEFAULT_FORCE_MODEL]), 'force_models')
    if not models:
        raise StudyError('force_models is empty')
    for m in models:
        if m not in FORCE_MODELS:
            raise StudyError(f'unknown force model {m!r}; known: {", ".join(FORCE_MODELS)}')
    if len(set(models)) != len(models):
        raise StudyError('force_models has duplicates')
    if 'seeds' not in doc:
        raise StudyError('seeds is missing (a count >= 1 or a list)')
    engine = _check_keys(doc.get('engine'), _ENGINE, 'engine')
    retries = engine.get('max_retries', 3)
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise StudyError(f'engine.max_retries must be an integer >= 0, got {retries!r}')
    return StudyConfig(name=str(doc.get('name', 'study')), side=side, people=people,
                       scenarios=scenarios, force_models=list(models),
                       limits=_limits(doc.get('limits')), seeds=_seeds(doc['seeds']),
                       planner=_planner(doc.get('planner')), robot=_robot(doc.get('robot')),
                       max_retries=retries, source=source, axes=axes)


def load_study(path: str) -> StudyConfig:
    """Read and validate a study YAML file (see the module docstring)."""
    try:
        with open(path, 'r', encoding='utf-8') as fh:
            doc = yaml.safe_load(fh)
    except OSError as exc:
        raise StudyError(f'cannot read the study file {path}: {exc.strerror}') from None
    except yaml.YAMLError as exc:
        raise StudyError(f'{path} is not valid YAML: {str(exc).splitlines()[0]}') from None
    return parse_study(doc, source=path)
