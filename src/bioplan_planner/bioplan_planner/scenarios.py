"""Named arm poses and planning scenarios from a YAML file, validated on load (ROS-free).

File format (see ``config/scenarios.yaml``)::

    units: deg                 # or rad; applies to every `positions`
    joint_names: [...]         # must equal ArmModel.joint_names (order checked)
    poses:
      NAME: {description: str, positions: [5 numbers]}
    scenarios:
      - {name: str, description: str, start: POSE, goal: POSE,
         default: bool (one at most), paper_trajectory: int (optional)}

Validation (each failure raises a :class:`ScenarioError` subclass whose ``code`` names a
bioplan_msgs/ErrorCodes constant and whose message says where): unreadable YAML or wrong
structure, unknown keys, wrong vector length, NaN/inf (INVALID_ARGUMENT); a pose outside the
range of motion or in collision with the body/head/ground, checked for both arm sides
(:class:`InvalidPoseError`, INVALID_ARGUMENT); a scenario naming an unknown pose (UNKNOWN_POSE);
duplicate names or several defaults (INVALID_ARGUMENT).  Force safety depends on the model chosen
per request and is checked when planning.

Positions are stored in radians, in ``joint_names`` order; the same values hold for both sides
(the left arm mirrors the right).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Iterable, Optional

import numpy as np
import yaml

from bioplan_safety.biomech import SIDES, ArmModel, CollisionModel

from .errors import ScenarioError, UnknownPoseError

__all__ = ['NamedPose', 'Scenario', 'ScenarioSet', 'InvalidPoseError', 'load_scenarios',
           'default_scenario_file', 'UnknownScenarioError']


class InvalidPoseError(ScenarioError):
    """A named pose is outside the range of motion or in collision."""

    code = 'INVALID_ARGUMENT'


class UnknownScenarioError(UnknownPoseError):
    """A scenario name that the loaded file does not define (reported as UNKNOWN_POSE)."""


@dataclass(frozen=True)
class NamedPose:
    """A named arm configuration (radians, ``joint_names`` order)."""

    name: str
    description: str
    positions: tuple

    @property
    def theta(self) -> np.ndarray:
        return np.array(self.positions, float)


@dataclass(frozen=True)
class Scenario:
    """Move the arm from one named pose to another."""

    name: str
    description: str
    start: str
    goal: str
    default: bool = False
    paper_trajectory: Optional[int] = None


@dataclass
class ScenarioSet:
    """The poses and scenarios of one file."""

    joint_names: tuple
    poses: dict = field(default_factory=dict)          # name -> NamedPose (file order)
    scenarios: dict = field(default_factory=dict)      # name -> Scenario (file order)
    default_scenario: str = ''
    source: str = ''

    def pose(self, name: str) -> NamedPose:
        """The pose called ``name``; :class:`UnknownPoseError` otherwise."""
        try:
            return self.poses[name]
        except KeyError:
            raise UnknownPoseError(f'unknown pose {name!r}; known: {", ".join(self.poses)}') from None

    def scenario(self, name: str) -> Scenario:
        """The scenario called ``name`` ('' = the default); :class:`UnknownScenarioError` otherwise."""
        name = name or self.default_scenario
        try:
            return self.scenarios[name]
        except KeyError:
            raise UnknownScenarioError(f'unknown scenario {name!r}; known: '
                                  f'{", ".join(self.scenarios)}') from None


def default_scenario_file() -> str:
    """Path of the packaged ``config/scenarios.yaml`` (installed share/ or the source tree)."""
    try:
        from ament_index_python.packages import get_package_share_directory
        path = os.path.join(get_package_share_directory('bioplan_planner'), 'config',
                            'scenarios.yaml')
        if os.path.isfile(path):
            return path
    except Exception:  # ament index absent (plain PYTHONPATH use) or package not installed
        pass
    # realpath: under a symlink install the module lives in build/ but links to the source tree
    here = os.path.dirname(os.path.realpath(__file__))
    return os.path.join(os.path.dirname(here), 'config', 'scenarios.yaml')


def _require(cond: bool, msg: str, where: str) -> None:
    if not cond:
        raise ScenarioError(f'{where}: {msg}')


def _check_keys(d: dict, allowed: Iterable[str], required: Iterable[str], where: str) -> None:
    _require(isinstance(d, dict), f'expected a mapping, got {type(d).__name__}', where)
    unknown = sorted(set(d) - set(allowed))
    _require(not unknown, f'unknown keys {unknown} (allowed: {sorted(allowed)})', where)
    missing = [k for k in required if k not in d]
    _require(not missing, f'missing keys {missing}', where)


def _pose_reason(arms: list, collisions: list, theta: np.ndarray) -> Optional[str]:
    for arm, cm in zip(arms, collisions):
        for i, name in enumerate(arm.joint_names):
            if not (arm.lower[i] - 1e-12 <= theta[i] <= arm.upper[i] + 1e-12):
                return (f'{name} = {math.degrees(theta[i]):.1f} deg is outside the range of '
                        f'motion [{math.degrees(arm.lower[i]):.0f}, '
                        f'{math.degrees(arm.upper[i]):.0f}] deg')
        if not cm.is_collision_free(theta):
            (part, other), sd = min(cm.distances(theta).items(), key=lambda kv: kv[1])
            return (f'in collision on the {arm.side} side: {part} penetrates {other} by '
                    f'{-100 * sd:.1f} cm')
    return None


def load_scenarios(path: Optional[str] = None, arms: Optional[list] = None,
                   check_poses: bool = True) -> ScenarioSet:
    """Read and validate a scenario file.

    Parameters
    ----------
    path : str, optional
        YAML file; default :func:`default_scenario_file`.
    arms : list of ArmModel, optional
        Arms the poses must be valid for (default: ``ArmModel.default`` on both sides).
    check_poses : bool
        Check range of motion and collision of every pose.

    Returns
    -------
    ScenarioSet

    Raises
    ------
    ScenarioError
        See the module docstring for the cases and their codes.
    """
    path = path or default_scenario_file()
    try:
        with open(path, 'r', encoding='utf-8') as fh:
            data = yaml.safe_load(fh)
    except OSError as exc:
        raise ScenarioError(f'{path}: cannot read: {exc.strerror or exc}') from None
    except yaml.YAMLError as exc:
        raise ScenarioError(f'{path}: not valid YAML: {exc}') from None
    arms = arms or [ArmModel.default(side) for side in SIDES]
    _check_keys(data, ('units', 'joint_names', 'poses', 'scenarios'), ('poses',), path)
    units = data.get('units', 'rad')
    _require(units in ('deg', 'rad'), f"units must be 'deg' or 'rad', got {units!r}", path)
    scale = math.pi / 180.0 if units == 'deg' else 1.0
    joint_names = tuple(arms[0].joint_names)
    if 'joint_names' in data:
        _require(tuple(data['joint_names'] or ()) == joint_names,
                 f'joint_names {data["joint_names"]} differ from the arm model\'s '
                 f'{list(joint_names)} (same names, same order)', path)
    n = len(joint_names)
    collisions = [CollisionModel(a) for a in arms] if check_poses else []

    out = ScenarioSet(joint_names=joint_names, source=os.path.abspath(path))
    poses = data.get('poses')
    _require(isinstance(poses, dict) and poses, 'poses must be a non-empty mapping', path)
    for name, spec in poses.items():
        where = f'{path}: pose {name!r}'
        _require(isinstance(name, str) and name.strip() == name and name,
                 'pose names must be non-empty strings without surrounding blanks', where)
        _check_keys(spec, ('description', 'positions'), ('positions',), where)
        vals = spec['positions']
        _require(isinstance(vals, (list, tuple)) and len(vals) == n,
                 f'positions must be a list of {n} numbers, got {vals!r}', where)
        try:
            theta = np.array([float(v) for v in vals]) * scale
        except (TypeError, ValueError):
            raise ScenarioError(f'{where}: positions must be numbers, got {vals!r}') from None
        _require(bool(np.all(np.isfinite(theta))), f'positions must be finite, got {vals!r}',
                 where)
        if check_poses:
            why = _pose_reason(arms, collisions, theta)
            if why is not None:
                raise InvalidPoseError(f'{where}: {why}')
        out.poses[name] = NamedPose(name, str(spec.get('description', '')),
                                    tuple(float(v) for v in theta))

    scen = data.get('scenarios') or []
    _require(isinstance(scen, list), 'scenarios must be a list', path)
    for k, spec in enumerate(scen):
        where = f'{path}: scenario #{k + 1}'
        _check_keys(spec, ('name', 'description', 'start', 'goal', 'default',
                           'paper_trajectory'), ('name', 'start', 'goal'), where)
        name = spec['name']
        _require(isinstance(name, str) and name, 'name must be a non-empty string', where)
        where = f'{path}: scenario {name!r}'
        _require(name not in out.scenarios, 'duplicate scenario name', where)
        for key in ('start', 'goal'):
            if spec[key] not in out.poses:
                raise UnknownPoseError(f'{where}: {key} pose {spec[key]!r} is not defined; poses: '
                                  f'{", ".join(out.poses)}')
        default = spec.get('default', False)
        _require(isinstance(default, bool), 'default must be true or false', where)
        if default:
            _require(not out.default_scenario,
                     f'a second default (first: {out.default_scenario!r})', where)
            out.default_scenario = name
        pt = spec.get('paper_trajectory')
        _require(pt is None or (isinstance(pt, int) and not isinstance(pt, bool)),
                 'paper_trajectory must be an integer', where)
        out.scenarios[name] = Scenario(name, str(spec.get('description', '')), spec['start'],
                                       spec['goal'], default, pt)
    if not out.default_scenario and out.scenarios:
        out.default_scenario = next(iter(out.scenarios))
    return out
