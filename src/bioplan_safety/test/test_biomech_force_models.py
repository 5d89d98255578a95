"""The force-model registry: every registered model, scalar and batched, obeys the physics.

Parametrised over ``REGISTRY`` itself, so a model added as one record is checked here without
editing this file: the scalar and batched solvers agree, the 12 free-body equations and the total
weight hold, and the record's axial formula solves its own closing equation.
"""

import math

import numpy as np
import pytest

from bioplan_safety.biomech import (
    DEFAULT_FORCE_MODEL, DEFAULT_TRUE_FORCE_MODEL, FORCE_MODELS, MEASURED, PAPER_MODELS, ArmModel,
    UnknownModelError, arm_points_batch, check_model, force_model, solve_reactions,
    solve_reactions_batch,
)
from bioplan_safety.biomech.force_models import REGISTRY

ARMS = {"right": ArmModel.default("right"), "left": ArmModel.default("left"),
        "male82": ArmModel.from_anthropometry(82.0, 1.80, "male", "right")}
FIELDS = ("shoulder_force", "elbow_force", "elbow_torque", "elbow_torque_axis", "wrench",
          "humerus_axis", "axial_band", "residual", "ground_force")
FLAGS = ("well_posed", "rank_deficient", "rank", "ground_supported")


def _random_valid(arm, n, seed):
    """Random configurations inside the ROM, with some straight arms (removable singularity)."""
    rng = np.random.default_rng(seed)
    th = rng.uniform(arm.lower, arm.upper, size=(n, 5))
    th[: n // 10, 3] = 0.0
    return th


def test_registry_is_the_source_of_the_names():
    assert FORCE_MODELS == tuple(m.name for m in REGISTRY)
    assert PAPER_MODELS == tuple(m.name for m in REGISTRY if m.paper)
    assert len(set(FORCE_MODELS)) == len(FORCE_MODELS) and MEASURED not in FORCE_MODELS
    for name in FORCE_MODELS:
        assert force_model(name).name == name and check_model(name) == name
    assert DEFAULT_FORCE_MODEL in FORCE_MODELS and DEFAULT_TRUE_FORCE_MODEL in FORCE_MODELS
    for bad in ("nope", MEASURED, "", None):
        with pytest.raises(UnknownModelError) as ei:
            force_model(bad)
        assert ei.value.code == "UNKNOWN_MODEL"
    with pytest.raises(Exception):
        REGISTRY[0].name = "other"  # frozen records


@pytest.mark.parametrize("side", sorted(ARMS))
@pytest.mark.parametrize("model", FORCE_MODELS)
def test_scalar_and_batch_paths_agree(side, model):
    arm = ARMS[side]
    th = _random_valid(arm, 300, seed=len(side) * 101 + FORCE_MODELS.index(model))
    for gs in (True, False):
        batch = solve_reactions_batch(arm, th, model, ground_support=gs)
        cond = batch.condition
        for i, t in enumerate(th):
            one = solve_reactions(arm, t, model, ground_support=gs)
            for k in FIELDS:
                np.testing.assert_allclose(getattr(batch, k)[i], getattr(one, k),
                                           rtol=1e-12, atol=1e-12, err_msg=k)
            for k in FLAGS:
                assert getattr(batch, k)[i] == getattr(one, k), k
            assert cond[i] == pytest.approx(one.condition, rel=1e-9) or (
                math.isinf(cond[i]) and math.isinf(one.condition))


@pytest.mark.parametrize("side", sorted(ARMS))
@pytest.mark.parametrize("model", FORCE_MODELS)
def test_equilibrium_weight_and_closing_equation(side, model):
    """The 12 free-body equations (rebuilt from the world points), the total weight, and the
    record's own closing equation, on the batched path (equal to the scalar one, above)."""
    arm = ARMS[side]
    fm = force_model(model)
    th = _random_valid(arm, 400, seed=7 + FORCE_MODELS.index(model))
    rx = solve_reactions_batch(arm, th, model, ground_support=False)
    ok = rx.well_posed
    # the paper rules are divergent only for a horizontal humerus, which random states avoid
    assert ok.all() if not fm.horizontal_singular else ok.mean() > 0.99
    P = arm_points_batch(arm, th[ok])
    S, E, G, Ca, Cb, u = (P[k] for k in ("shoulder", "elbow", "grasp", "com_upper", "com_fore",
                                         "elbow_torque_axis"))
    g = np.array([0.0, 0.0, -arm.gravity])
    Ga, Gb = arm.upper_mass * g, arm.fore_mass * g
    r1, r2, t2 = rx.shoulder_force[ok], rx.elbow_force[ok], rx.elbow_torque[ok][:, None]
    f, t = rx.wrench[ok, :3], rx.wrench[ok, 3:]
    for res in (r1 - r2 + Ga,
                np.cross(E - S, -r2) - t2 * u + np.cross(Ca - S, Ga),
                r2 + f + Gb,
                np.cross(G - E, f) + t + t2 * u + np.cross(Cb - E, Gb)):
        assert np.abs(res).max() < 1e-9
    # torso and robot carry exactly the arm's weight
    assert np.abs(r1[:, 2] + f[:, 2] - arm.total_mass * arm.gravity).max() < 1e-9
    # the axial formula solves the record's closing equation
    assert np.abs(fm.residual(r1, r2, rx.humerus_axis[ok])).max() < 1e-9


@pytest.mark.parametrize("model", FORCE_MODELS)
def test_masses_scale_linearly(model):
    """Reactions are linear in the segment masses (same geometry, every mass doubled)."""
    one = ArmModel.default()
    two = ArmModel.default(upper_mass=2.0 * one.upper_mass, fore_mass=2.0 * one.fore_mass)
    th = _random_valid(one, 100, seed=3)
    a = solve_reactions_batch(one, th, model, ground_support=False)
    b = solve_reactions_batch(two, th, model, ground_support=False)
    for k in ("shoulder_force", "elbow_force", "wrench"):
        np.testing.assert_allclose(getattr(b, k), 2.0 * getattr(a, k), rtol=1e-9, atol=1e-9)


def test_horizontal_humerus_follows_the_record():
    """Only the records flagged horizontal_singular are divergent at h_z = 0."""
    arm = ArmModel.default()
    th = np.array([0.0, 0.3, 0.0, 0.7, 0.0])  # humerus horizontal (no flexion from rest)
    assert abs(arm_points_batch(arm, th[None])["humerus_axis"][0, 2]) < 1e-12
    for fm in REGISTRY:
        one = solve_reactions(arm, th, fm.name, ground_support=False)
        many = solve_reactions_batch(arm, np.vstack((th, th + [0.3, 0, 0, 0, 0])), fm.name,
                                     ground_support=False)
        assert one.well_posed is (not fm.horizontal_singular)
        assert bool(many.well_posed[0]) is (not fm.horizontal_singular) and many.well_posed[1]
        assert one.rank == (12 if fm.horizontal_singular else 13)
