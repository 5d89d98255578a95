"""The vectorised body clearance equals the core's scalar closed forms."""

import numpy as np
import pytest

from bioplan_safety.biomech import ArmModel, CollisionModel

from bioplan_planner.fast_clearance import body_clearance_batch


@pytest.mark.parametrize('side', ['right', 'left'])
def test_equals_collision_model_clearance(side):
    arm = ArmModel.default(side)
    cm = CollisionModel(arm)
    rng = np.random.default_rng(5)
    X = rng.uniform(arm.lower, arm.upper, size=(1500, 5))
    exact = np.array([cm.clearance(x) for x in X])
    fast = body_clearance_batch(cm, X)
    assert np.mean(exact < 0) > 0.3 and np.mean(exact > 0) > 0.2   # both regimes covered
    np.testing.assert_allclose(fast, exact, atol=1e-9, rtol=0)
    # the sign is the collision verdict of the core
    free = np.array([cm.is_collision_free(x) for x in X])
    assert np.array_equal(fast >= 0, free)


def test_refuses_models_with_obstacles():
    fcl = pytest.importorskip('fcl')
    cm = CollisionModel(ArmModel.default())
    cm.add_obstacle('box', fcl.Box(0.1, 0.1, 0.1), np.eye(4))
    with pytest.raises(ValueError):
        body_clearance_batch(cm, np.zeros((1, 5)))
