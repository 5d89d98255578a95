"""Parameters declared once: the dataclass helper (ROS-free) and its rclpy side on a real node."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest
import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter

from bioplan_safety import params
from bioplan_safety.biomech import FORCE_MODELS, SafetyLimits
from bioplan_safety.errors import BioplanError
from bioplan_safety.monitor.core import MonitorParams
from bioplan_safety.ros.params import declare


@dataclass(frozen=True)
class _Inner:
    gain: float = params.param(2.0, 'a gain [1]', range=(0.0, 10.0))
    count: int = params.param(3, 'a count', range=(1, 9), name='inner_count')


@dataclass(frozen=True)
class _Outer:
    model: str = params.param(FORCE_MODELS[0], 'a force model', choices=FORCE_MODELS)
    lo: float = params.param(1.0, 'lower bound [m]', range=(0.0, 100.0))
    hi: float = params.param(2.0, 'upper bound [m]', range=(0.0, 100.0))
    weights: tuple = params.param((0.5, 0.5), 'two weights')
    inner: _Inner = params.group(_Inner, 'inner.')
    not_a_parameter: float = 7.0

    def __post_init__(self) -> None:
        if not self.lo < self.hi:
            raise BioplanError(f'lo must be below hi, got {self.lo} >= {self.hi}', 'INVALID_ARGUMENT')


def test_specs_flatten_groups_with_their_names_and_skip_plain_fields():
    names = [s.name for s in params.specs(_Outer)]
    assert names == ['model', 'lo', 'hi', 'weights', 'inner.gain', 'inner.inner_count']
    spec = {s.name: s for s in params.specs(_Outer)}
    assert spec['inner.inner_count'].path == ('inner', 'count')
    assert spec['model'].choices == tuple(FORCE_MODELS)


def test_build_is_the_inverse_of_values_of():
    built = params.build(_Outer, {'lo': 3.0, 'hi': 4.0, 'inner.inner_count': 5})
    assert (built.lo, built.hi, built.inner.count, built.inner.gain) == (3.0, 4.0, 5, 2.0)
    assert params.build(_Outer, params.values_of(built)) == built


@pytest.mark.parametrize('values, words', [
    ({'lo': -1.0}, 'outside [0.0, 100.0]'),
    ({'lo': math.nan}, 'outside'),
    ({'model': 'paper'}, 'is not one of'),
    ({'inner.inner_count': 2.5}, 'must be an integer'),
    ({'lo': 'one'}, 'must be a number'),
    ({'lo': 5.0, 'hi': 4.0}, 'lo must be below hi'),          # the dataclass's own rule
    ({'nonsense': 1.0}, 'unknown parameter'),
])
def test_build_refuses_with_the_name_and_the_reason(values, words):
    with pytest.raises(BioplanError) as err:
        params.build(_Outer, values)
    assert words in str(err.value)


def test_replace_values_changes_some_and_checks_like_build():
    base = _Outer()
    changed = params.replace_values(base, {'hi': 9.0, 'inner.inner_count': 4})
    assert (changed.lo, changed.hi, changed.inner.count, changed.inner.gain) == (1.0, 9.0, 4, 2.0)
    with pytest.raises(BioplanError, match='lo must be below hi'):
        params.replace_values(base, {'hi': 0.5})
    with pytest.raises(BioplanError, match='outside'):
        params.replace_values(base, {'inner.gain': 11.0})


@dataclass(frozen=True)
class _Checked:
    gain: float = params.param(1.0, 'a gain', range=(0.0, 2.0))
    mode: str = params.param('a', 'a mode', choices=('a', 'b'))
    weights: tuple = params.param((1.0, 2.0), 'two weights')

    def __post_init__(self) -> None:   # the ranges on the fields hold for a direct instance too
        params.check_fields(self, ValueError, 'x.')


def test_check_fields_holds_a_directly_made_dataclass_to_its_field_specs():
    assert _Checked(gain=2.0, mode='b').gain == 2.0
    with pytest.raises(ValueError, match=r'x\.gain = 3\.0 is outside \[0\.0, 2\.0\]'):
        _Checked(gain=3.0)
    with pytest.raises(ValueError, match=r"x\.mode = 'c' is not one of"):
        _Checked(mode='c')
    with pytest.raises(ValueError, match='x.gain'):
        _Checked(gain=math.nan)
    with pytest.raises(ValueError, match='x.weights'):
        _Checked(weights=1.0)           # a scalar for a vector
    # specs reads the defaults from the fields: no instance (whose __post_init__ lists them)
    assert [s.name for s in params.specs(_Checked, 'x.')] == ['x.gain', 'x.mode', 'x.weights']
    assert params.build(_Checked, {'gain': 0.5}) == _Checked(gain=0.5)


def test_the_monitor_parameters_carry_descriptions_ranges_and_the_registry_choices():
    specs = {s.name: s for s in params.specs(MonitorParams)}
    assert all(s.description for s in specs.values())
    assert specs['default_model'].choices == tuple(FORCE_MODELS)
    assert specs['shoulder_force_max'].default == SafetyLimits().shoulder_force_max
    assert specs['identify_decimation'].path == ('tracker', 'decimation')
    for s in specs.values():
        if s.value_range is not None:   # every default lies inside its own range
            assert s.value_range[0] <= s.default <= s.value_range[1], s.name


@pytest.fixture
def node():
    context = rclpy.Context()
    rclpy.init(context=context)
    n = Node('params_test', context=context)
    yield n
    n.destroy_node()
    rclpy.shutdown(context=context)


def test_declare_makes_ros_parameters_with_descriptors(node):
    value = declare(node, _Outer)
    assert value == _Outer()
    descriptor = node.describe_parameter('lo')
    assert descriptor.description == 'lower bound [m]'
    assert descriptor.floating_point_range[0].to_value == 100.0
    assert descriptor.read_only                 # no on_change: a set can never be ignored
    assert node.get_parameter('inner.inner_count').value == 3
    assert 'one of: ' in node.describe_parameter('model').additional_constraints


def test_a_set_is_checked_like_the_start_and_handed_over(node):
    seen = []
    declare(node, _Outer, on_change=seen.append)
    refused = node.set_parameters([Parameter('hi', value=0.5)])[0]      # below lo: the dataclass
    assert not refused.successful and 'lo must be below hi' in refused.reason
    refused = node.set_parameters([Parameter('model', value='paper')])[0]
    assert not refused.successful and 'not one of' in refused.reason
    refused = node.set_parameters([Parameter('lo', value=-3.0)])[0]     # rclpy's range check
    assert not refused.successful and 'out of range' in refused.reason
    assert seen == []
    accepted = node.set_parameters([Parameter('hi', value=9.0)])[0]
    assert accepted.successful
    assert len(seen) == 1 and seen[0].hi == 9.0 and seen[0].lo == 1.0
