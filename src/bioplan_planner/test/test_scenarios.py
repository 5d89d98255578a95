"""Scenario file: the packaged defaults, and every kind of bad file refused with its code."""

import math
import textwrap

import numpy as np
import pytest

from bioplan_safety.biomech import reference_poses

from bioplan_planner.errors import ScenarioError, UnknownPoseError
from bioplan_planner.scenarios import InvalidPoseError, load_scenarios

HEADER = """\
units: deg
joint_names: [shoulder_flexion, shoulder_abduction, shoulder_rotation, elbow_flexion,
              forearm_pronation]
"""


def _write(tmp_path, body, header=HEADER):
    p = tmp_path / 'scen.yaml'
    p.write_text(header + textwrap.dedent(body))
    return str(p)


def test_default_file():
    ss = load_scenarios()
    assert len(ss.scenarios) == 5
    assert ss.default_scenario == 'rest_to_raised_vertical'
    fig4 = ss.scenario('')
    assert (fig4.start, fig4.goal) == ('rest', 'raised_vertical')
    assert sorted(s.paper_trajectory for s in ss.scenarios.values()) == [1, 2, 3, 4, 5]
    # the reference poses of the biomech core, value for value
    for name, theta in reference_poses('right').items():
        np.testing.assert_allclose(ss.pose(name).theta, theta, atol=1e-12)


def test_user_file_in_radians(tmp_path):
    path = _write(tmp_path, """\
        poses:
          a: {positions: [0, 0, 0, 0, 0]}
          b: {description: up, positions: [1.5707963, 0, 0, 0, 0]}
        scenarios:
          - {name: up, start: a, goal: b}
        """, header='units: rad\n')
    ss = load_scenarios(path)
    assert ss.default_scenario == 'up'
    assert ss.pose('b').theta[0] == pytest.approx(math.pi / 2, abs=1e-6)


@pytest.mark.parametrize('body, exc, code, words', [
    ("poses:\n  a: {positions: [0, 0, 0, 0]}\n", ScenarioError, 'INVALID_ARGUMENT', '5 numbers'),
    ("poses:\n  a: {positions: [0, .nan, 0, 0, 0]}\n", ScenarioError, 'INVALID_ARGUMENT', 'finite'),
    ("poses:\n  a: {positions: [0, x, 0, 0, 0]}\n", ScenarioError, 'INVALID_ARGUMENT', 'numbers'),
    ("poses:\n  a: {positions: [0, 0, 0, 170, 0]}\n", InvalidPoseError, 'INVALID_ARGUMENT',
     'elbow_flexion'),
    ("poses:\n  a: {positions: [0, -30, 0, 0, 0]}\n", InvalidPoseError, 'INVALID_ARGUMENT',
     'collision'),
    ("poses:\n  a: {positions: [0, 0, 0, 0, 0]}\nscenarios:\n  - {name: s, start: a, goal: zz}\n",
     UnknownPoseError, 'UNKNOWN_POSE', "'zz'"),
    ("poses:\n  a: {positions: [0, 0, 0, 0, 0], colour: red}\n", ScenarioError,
     'INVALID_ARGUMENT', 'unknown keys'),
    ("poses:\n  a: {positions: [0, 0, 0, 0, 0]}\nscenarios:\n"
     "  - {name: s, start: a, goal: a, default: true}\n"
     "  - {name: t, start: a, goal: a, default: true}\n", ScenarioError, 'INVALID_ARGUMENT',
     'second default'),
    ("poses: [1, 2\n", ScenarioError, 'INVALID_ARGUMENT', 'YAML'),
])
def test_bad_files_are_refused_with_a_reason(tmp_path, body, exc, code, words):
    with pytest.raises(exc) as ei:
        load_scenarios(_write(tmp_path, body))
    assert ei.value.code == code
    assert words in str(ei.value)


def test_wrong_joint_order_and_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match='joint_names'):
        load_scenarios(_write(tmp_path, "poses:\n  a: {positions: [0, 0, 0, 0, 0]}\n",
                              header='joint_names: [a, b, c, d, e]\n'))
    with pytest.raises(ScenarioError, match='cannot read'):
        load_scenarios(str(tmp_path / 'nope.yaml'))


def test_unknown_names_are_typed():
    ss = load_scenarios()
    with pytest.raises(UnknownPoseError) as ei:
        ss.pose('handstand')
    assert ei.value.code == 'UNKNOWN_POSE'
    with pytest.raises(UnknownPoseError):
        ss.scenario('nope')
