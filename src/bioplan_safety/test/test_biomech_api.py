"""Smoke test of the public biomech API and the force-model note's verified numbers."""

import math

import numpy as np
import pytest

from bioplan_safety.biomech import (
    FORCE_MODELS, ArmModel, JOINT_NAMES, UnknownModelError, evaluate_safety, reference_poses,
    solve_reactions,
)

D = math.pi / 180.0


def _norms(arm, theta, model):
    r = solve_reactions(arm, theta, model, ground_support=False)
    return r.shoulder_force_norm, r.elbow_force_norm


@pytest.mark.parametrize("elev, bend, model, r1, r2, tol", [
    (10, 10, "shoulder_relief", 139.0, 148.0, 1.0),
    (10, 10, "balanced", 28.0, 33.0, 0.6),
    (2, 10, "shoulder_relief", 700.0, 700.0, 6.0),
    (2, 10, "balanced", 117.0, 118.0, 1.0),
    (45, 0.1, "balanced", 23.6, 25.5, 0.05),
    (45, 0.0, "balanced", 23.6, 25.5, 0.05),
    (3, 0.0, "shoulder_relief", 468.0, 468.0, 3.0),
    (3, 0.0, "balanced", 77.0, 77.0, 3.0),
    (0.5, 0.0, "shoulder_relief", 2810.0, 2810.0, 2.0),
    (0.5, 0.0, "balanced", 477.0, 477.0, 1.0),
    (45, 0.0, "min_reaction", 24.525, 24.525, 1e-9),
    (10, 10, "min_reaction", 24.525, 24.525, 1e-9),
])
def test_note_numbers(elev, bend, model, r1, r2, tol):
    # humerus elevation elev in the sagittal plane: flexion elev from the rest pose
    arm = ArmModel.default()
    n1, n2 = _norms(arm, [elev * D, 0, 0, bend * D, 0], model)
    assert abs(n1 - r1) <= tol and abs(n2 - r2) <= tol, (n1, n2)


def test_api_surface():
    arm = ArmModel.default("left")
    assert arm.joint_names == JOINT_NAMES and len(arm.lower) == 5 and len(arm.upper) == 5
    assert set(FORCE_MODELS) == {"shoulder_relief", "elbow_relief", "balanced", "min_reaction"}
    with pytest.raises(UnknownModelError) as ei:
        solve_reactions(arm, np.zeros(5), "nope")
    assert ei.value.code == "UNKNOWN_MODEL"
    assert evaluate_safety(arm, reference_poses("left")["rest"]).safe
