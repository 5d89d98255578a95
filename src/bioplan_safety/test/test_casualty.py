"""CasualtyModel <-> ArmModel: validation naming the field, the three ways, round trips."""

import math

import numpy as np
import pytest

from bioplan_safety.biomech import ArmModel, arm_points
from bioplan_safety.biomech.errors import InvalidArgumentError
from bioplan_safety.biomech.casualty import CasualtySpec, arm_of, resolve, validate


def test_empty_is_the_default_arm_and_resolves_filled():
    arm, spec = resolve(CasualtySpec(), 'left')
    assert arm == ArmModel.default('left')
    assert spec.source == 'default' and spec.upper_mass == 5.0 and spec.fore_length == 0.25
    assert arm_of(spec, 'left') == arm


def test_anthropometry_matches_de_leva_and_round_trips():
    arm, spec = resolve(CasualtySpec(body_mass=75.0, height=1.75, sex='female'))
    ref = ArmModel.from_anthropometry(75.0, 1.75, 'female')
    assert arm == ref
    assert spec.source == 'anthropometry'
    assert spec.upper_mass == pytest.approx(0.0255 * 75.0)
    # the resolved spec rebuilds the same arm from its segment fields alone (what a consumer does)
    again = arm_of(spec)
    assert again == arm


def test_explicit_with_defaults_for_geometry():
    arm, spec = resolve(CasualtySpec(explicit_segments=True, upper_mass=7.5, fore_mass=4.0))
    assert (arm.upper_mass, arm.fore_mass) == (7.5, 4.0)
    assert arm.upper_length == 0.22 and arm.upper_radius == 0.095
    assert spec.source == 'explicit'
    # longer forearm: the grasp stays at Table I's fraction of it, on the forearm
    arm2, _ = resolve(CasualtySpec(explicit_segments=True, upper_mass=3, fore_mass=2, fore_length=0.3))
    assert arm2.grasp_distance == pytest.approx(0.3 * 0.22 / 0.25)
    p = arm_points(arm2, np.zeros(5))
    assert np.linalg.norm(p['wrist'] - p['elbow']) == pytest.approx(0.3)


@pytest.mark.parametrize('kw, field', [
    (dict(body_mass=math.nan, height=1.7, sex='male'), 'body_mass'),
    (dict(body_mass=-70.0, height=1.7, sex='male'), 'body_mass'),
    (dict(body_mass=400.0, height=1.7, sex='male'), 'body_mass'),
    (dict(body_mass=70.0, height=3.0, sex='male'), 'height'),
    (dict(body_mass=70.0, height=0.0, sex='male'), 'height'),
    (dict(body_mass=70.0, height=1.7, sex='other'), 'sex'),
    (dict(body_mass=70.0, height=1.7, sex=''), 'sex'),
    (dict(mass_uncertainty=1.0), 'mass_uncertainty'),
    (dict(length_uncertainty=-0.1), 'length_uncertainty'),
    (dict(length_uncertainty=math.inf), 'length_uncertainty'),
    (dict(explicit_segments=True, upper_mass=0.0, fore_mass=3.0), 'upper_mass'),
    (dict(explicit_segments=True, upper_mass=5.0, fore_mass=-3.0), 'fore_mass'),
    (dict(explicit_segments=True, upper_mass=400.0, fore_mass=3.0), 'upper_mass'),
    (dict(explicit_segments=True, upper_mass=5.0, fore_mass=3.0, upper_length=-0.2), 'upper_length'),
    (dict(explicit_segments=True, upper_mass=5.0, fore_mass=3.0, fore_radius=math.nan), 'fore_radius'),
])
def test_bad_values_name_the_field(kw, field):
    with pytest.raises(InvalidArgumentError, match=f'casualty.{field}') as info:
        validate(CasualtySpec(**kw))
    assert info.value.code == 'INVALID_ARGUMENT'


def test_from_dict_refuses_unknown_and_mistyped_fields():
    spec = CasualtySpec.from_dict({'explicit': True, 'upper_mass': 7.5, 'fore_mass': 4})
    assert spec.explicit_segments and spec.fore_mass == 4.0
    with pytest.raises(InvalidArgumentError, match='unknown field'):
        CasualtySpec.from_dict({'uper_mass': 3.0})
    with pytest.raises(InvalidArgumentError, match='casualty.upper_mass must be a number'):
        CasualtySpec.from_dict({'upper_mass': '3'})
    with pytest.raises(InvalidArgumentError, match='casualty.explicit_segments'):
        CasualtySpec.from_dict({'explicit': 1})
