"""The limb IK's null space resolved towards a reference (bioplan_safety.biomech.limb_reference)."""

import math

import numpy as np
import pytest

from bioplan_safety.biomech import ArmModel, limb_ik
from bioplan_safety.biomech.ik import grasp_frame_and_jacobian
from bioplan_safety.biomech.model import grasp_pose
from bioplan_safety.biomech.limb_reference import LimbReference

DEG = math.pi / 180.0


def _noisy(T, rng, sigma=1e-4):
    M = T.copy()
    M[:3, 3] += rng.normal(0.0, sigma, 3)
    return M


@pytest.mark.parametrize('side', ['right', 'left'])
def test_straight_arm_null_space_is_the_rotation_pronation_difference(side):
    # What LimbReference relies on: with the elbow straight the two columns are equal.
    arm = ArmModel.default(side)
    _, J = grasp_frame_and_jacobian(arm, [0.8, 0.2, 0.1, 0.0, -0.3])
    assert np.allclose(J[:, 2], J[:, 4], atol=1e-12)
    _, J = grasp_frame_and_jacobian(arm, [0.8, 0.2, 0.1, 0.5, -0.3])
    assert not np.allclose(J[:, 2], J[:, 4], atol=1e-3)


@pytest.mark.parametrize('side', ['right', 'left'])
def test_held_straight_arm_returns_to_and_stays_at_the_plan(side):
    """A straight arm held still for 60 s of 1 kHz samples with 0.1 mm noise: an estimate that
    starts 20 deg off along the null space comes back to the plan's split and stays there; the
    joints the grasp fixes are not biased."""
    arm = ArmModel.default(side)
    truth = np.array([48.0, 0.0, 0.0, 0.0, 0.0]) * DEG
    plan = np.linspace([0, 0, 0, 0, 0], [90 * DEG, 0, 0, 0, 0], 91)
    T = grasp_pose(arm, truth)
    rng = np.random.default_rng(3)
    ref = LimbReference(arm, plan)
    theta = truth + np.array([0, 0, 20, 0, -20]) * DEG
    assert np.max(np.abs(theta - truth)) > 19 * DEG   # it really starts off
    errors = []
    for _ in range(60_000):
        M = _noisy(T, rng)
        theta, *_ = limb_ik(arm, M, theta, tol=1e-6, theta_ref=ref.reference(M, theta),
                            ref_weight=0.01)
        ref.observe(theta)
        errors.append(np.max(np.abs(theta - truth)))
    errors = np.degrees(errors)
    assert errors[100:].max() < 1.0, errors[100:].max()   # back within 0.1 s, then < 1 deg


def test_without_a_reference_the_offset_stays():
    """The baseline the reference fixes: the damped IK alone keeps any split it is given."""
    arm = ArmModel.default('right')
    truth = np.array([48.0, 0.0, 0.0, 0.0, 0.0]) * DEG
    T = grasp_pose(arm, truth)
    rng = np.random.default_rng(3)
    theta = truth + np.array([0, 0, 20, 0, -20]) * DEG
    for _ in range(2000):
        theta, *_ = limb_ik(arm, _noisy(T, rng), theta, tol=1e-6)
    assert abs(theta[2] - theta[4]) > 30 * DEG


def test_far_fallback_reference_does_not_bias_the_observed_joints():
    """Rule 2: the grasp off the plan, the reference is an estimate 40 deg away in shoulder
    flexion: only its rotation - pronation split is used, so flexion stays where the grasp is."""
    arm = ArmModel.default('right')
    truth = np.array([48.0, 10.0, 5.0, 0.0, -5.0]) * DEG
    T = grasp_pose(arm, truth)
    ref = LimbReference(arm, None)
    ref.observed = np.array([8.0, 0.0, 5.0, 20.0, -5.0]) * DEG
    theta = truth.copy()
    rng = np.random.default_rng(0)
    for _ in range(3000):
        M = _noisy(T, rng)
        theta, *_ = limb_ik(arm, M, theta, tol=1e-6, theta_ref=ref.reference(M, theta),
                            ref_weight=0.01)
    assert np.max(np.abs(theta - truth)) < 0.2 * DEG, np.degrees(theta - truth)


def test_bent_arm_estimates_become_the_fallback():
    arm = ArmModel.default('right')
    ref = LimbReference(arm, None, observed_flexion=0.15)
    assert ref.configuration(np.eye(4)) is None
    ref.observe(np.array([0.5, 0.0, 0.3, 0.1, 0.0]))     # elbow nearly straight: not observed
    assert ref.observed is None
    bent = np.array([0.5, 0.0, 0.3, 0.6, 0.2])
    ref.observe(bent)
    assert np.array_equal(ref.observed, bent)


def test_plan_reference_interpolates_at_the_measured_grasp():
    arm = ArmModel.default('right')
    plan = np.linspace([0, 0, 0, 0, 0], [1.2, 0.3, 0.4, 0.9, -0.2], 25)
    ref = LimbReference(arm, plan)
    mid = 0.5 * (plan[10] + plan[11])
    got = ref.plan_reference(grasp_pose(arm, mid))
    assert np.max(np.abs(got - mid)) < 0.01
    far = grasp_pose(arm, plan[12])
    far[:3, 3] += [0.0, 0.0, 0.2]
    assert ref.plan_reference(far) is None
