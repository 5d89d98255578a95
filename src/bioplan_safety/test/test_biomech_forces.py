"""Physics invariants of the reaction-force solver (independent re-derivations, no stored results)."""

import math

import numpy as np
import pytest

from bioplan_safety.biomech import (
    FORCE_MODELS, PAPER_MODELS, ArmModel, SafetyLimits, arm_points, evaluate_safety,
    evaluate_safety_batch, is_ground_supported, is_ground_supported_batch, reference_poses, solve_measured, solve_measured_batch,
    solve_reactions, solve_reactions_batch,
)

D = math.pi / 180.0
RNG_SEED = 1234
MIRROR = np.diag([1.0, -1.0, 1.0])


def _random_thetas(arm, n, seed=RNG_SEED, lifted=True):
    """Random configurations inside the ROM; ``lifted`` keeps the humerus off the ground and away
    from horizontal (|elevation| > 3 deg) so every model is regular."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        th = rng.uniform(arm.lower, arm.upper)
        h = arm_points(arm, th)["humerus_axis"]
        if lifted and abs(h[2]) < math.sin(3 * D):
            continue
        out.append(th)
    return np.array(out)


def _skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _free_body_residuals(arm, th, rx):
    """The note's 12 equations, rebuilt from the world points (not from the solver's formulas)."""
    P = arm_points(arm, th)
    S, E, G, Ca, Cb, u = (P[k] for k in ("shoulder", "elbow", "grasp", "com_upper", "com_fore",
                                         "elbow_torque_axis"))
    g = np.array([0.0, 0.0, -arm.gravity])
    Ga, Gb = arm.upper_mass * g, arm.fore_mass * g
    r1, r2, t2 = rx.shoulder_force, rx.elbow_force, rx.elbow_torque
    f, t = rx.wrench[:3], rx.wrench[3:]
    return (
        r1 - r2 + Ga,
        np.cross(E - S, -r2) - t2 * u + np.cross(Ca - S, Ga),
        r2 + f + Gb,
        np.cross(G - E, f) + t + t2 * u + np.cross(Cb - E, Gb),
    )


def _full_system(arm, th, model):
    """13 x 13 system of the note (unknowns r1, r2, t2, f, t) with the paper rule as row 13."""
    P = arm_points(arm, th)
    S, E, G, Ca, Cb, u, h = (P[k] for k in ("shoulder", "elbow", "grasp", "com_upper",
                                            "com_fore", "elbow_torque_axis", "humerus_axis"))
    g = np.array([0.0, 0.0, -arm.gravity])
    Ga, Gb = arm.upper_mass * g, arm.fore_mass * g
    A = np.zeros((13, 13))
    b = np.zeros(13)
    eye = np.eye(3)
    A[0:3, 0:3], A[0:3, 3:6], b[0:3] = eye, -eye, -Ga
    A[3:6, 3:6], A[3:6, 6], b[3:6] = -_skew(E - S), -u, -np.cross(Ca - S, Ga)
    A[6:9, 3:6], A[6:9, 7:10], b[6:9] = eye, eye, -Gb
    A[9:12, 7:10], A[9:12, 10:13], A[9:12, 6] = _skew(G - E), eye, u
    b[9:12] = -np.cross(Cb - E, Gb)
    if model == "shoulder_relief":
        A[12, 2] = 1.0
    elif model == "elbow_relief":
        A[12, 5] = 1.0
    else:  # balanced: r1z = sin(theta/2) * (-r2z), theta = angle(gravity, humerus)
        theta = math.acos(float(np.dot([0.0, 0.0, -1.0], h)))
        A[12, 2], A[12, 5] = 1.0, math.sin(theta / 2.0)
    return A, b


ARMS = [ArmModel.default("right"), ArmModel.default("left"),
        ArmModel.from_anthropometry(82.0, 1.80, "male", "right"),
        ArmModel.from_anthropometry(60.0, 1.62, "female", "left")]


@pytest.mark.parametrize("arm", ARMS, ids=["right", "left", "male82", "female60"])
@pytest.mark.parametrize("model", FORCE_MODELS)
def test_equilibrium_every_free_body(arm, model):
    for th in _random_thetas(arm, 40):
        rx = solve_reactions(arm, th, model, ground_support=False)
        assert rx.well_posed
        for res in _free_body_residuals(arm, th, rx):
            assert np.abs(res).max() < 1e-9
        # torso + robot carry exactly the arm's weight
        vertical = rx.shoulder_force[2] + rx.wrench[2]
        assert abs(vertical - arm.total_mass * arm.gravity) < 1e-9


@pytest.mark.parametrize("model", PAPER_MODELS)
def test_closed_form_equals_13x13_solve(model):
    arm = ArmModel.default()
    for th in _random_thetas(arm, 30, seed=7):
        A, b = _full_system(arm, th, model)
        x = np.linalg.solve(A, b)
        rx = solve_reactions(arm, th, model, ground_support=False)
        sol = np.concatenate((rx.shoulder_force, rx.elbow_force, [rx.elbow_torque], rx.wrench))
        assert np.allclose(sol, x, rtol=1e-9, atol=1e-8)
        assert rx.rank == 13 and not rx.rank_deficient


def test_distribution_rules_hold():
    arm = ArmModel.default("left")
    for th in _random_thetas(arm, 50, seed=3):
        h = arm_points(arm, th)["humerus_axis"]
        sr = solve_reactions(arm, th, "shoulder_relief", ground_support=False)
        er = solve_reactions(arm, th, "elbow_relief", ground_support=False)
        ba = solve_reactions(arm, th, "balanced", ground_support=False)
        mr = solve_reactions(arm, th, "min_reaction", ground_support=False)
        assert abs(sr.shoulder_force[2]) < 1e-9
        assert abs(er.elbow_force[2]) < 1e-9
        s = math.sin(math.acos(-h[2]) / 2.0)
        assert abs(ba.shoulder_force[2] + s * ba.elbow_force[2]) < 1e-9
        assert abs(h @ (mr.shoulder_force + mr.elbow_force)) < 1e-9


def test_balanced_between_relief_models():
    arm = ArmModel.default()
    for th in _random_thetas(arm, 200, seed=11):
        sr, er, ba = (solve_reactions(arm, th, m, ground_support=False) for m in PAPER_MODELS)
        lo, hi = sorted((sr.shoulder_force[2], er.shoulder_force[2]))
        assert lo - 1e-9 <= ba.shoulder_force[2] <= hi + 1e-9
        for attr in ("shoulder_force_norm", "elbow_force_norm"):
            assert getattr(ba, attr) <= max(getattr(sr, attr), getattr(er, attr)) + 1e-9


def test_balanced_bounded_when_arm_points_up():
    # the rejected reading (r2 taken on the forearm) exceeds 800 N at 45 deg elevation
    arm = ArmModel.default()
    for elev in (30, 45, 60, 89):
        rx = solve_reactions(arm, [elev * D, 0, 0, 0.2, 0], "balanced", ground_support=False)
        assert rx.shoulder_force_norm < arm.total_mass * arm.gravity
        assert rx.elbow_force_norm < arm.total_mass * arm.gravity


def test_horizontal_humerus_is_ill_posed_for_paper_models():
    arm = ArmModel.default()
    limits = SafetyLimits()
    for th in ([0, 0, 0, 0.3, 0], [0, 90 * D, 0.2, 0.5, 0], [180 * D, 0, 0, 0.7, 0],
               [0, 0, 0, 0, 0]):
        for m in PAPER_MODELS:
            rx = solve_reactions(arm, th, m, ground_support=False)
            assert not rx.well_posed and rx.rank_deficient and rx.condition > 1e12
            res = evaluate_safety(arm, th, m, limits, ground_support=False)
            assert not res.safe and res.limiting == "ill_posed" and res.margin == -math.inf
            assert "ill-posed" in res.reason
        mr = solve_reactions(arm, th, "min_reaction", ground_support=False)
        assert mr.well_posed and evaluate_safety(arm, th, "min_reaction", ground_support=False).safe
    # near (not at) the singularity the forces diverge like 1/h_z
    f1 = solve_reactions(arm, [1e-3, 0, 0, 0.3, 0], "shoulder_relief",
                         ground_support=False).shoulder_force_norm
    f2 = solve_reactions(arm, [1e-4, 0, 0, 0.3, 0], "shoulder_relief",
                         ground_support=False).shoulder_force_norm
    assert f2 > 5.0 * f1 > 5.0 * limits.shoulder_force_max


def test_straight_arm_is_removable_rank_deficiency():
    arm = ArmModel.default()
    rng = np.random.default_rng(5)
    for k in range(20):
        th = _random_thetas(arm, 1, seed=100 + k)[0]
        th[3] = 0.0
        for m in FORCE_MODELS:
            rx = solve_reactions(arm, th, m, ground_support=False)
            assert rx.well_posed and rx.rank_deficient and rx.rank == 12
            for res in _free_body_residuals(arm, th, rx):
                assert np.abs(res).max() < 1e-9
            # continuous limit of the bent arm
            bent = th.copy()
            bent[3] = 1e-7
            rb = solve_reactions(arm, bent, m, ground_support=False)
            assert np.allclose(rx.shoulder_force, rb.shoulder_force, atol=1e-6)
            assert np.allclose(rx.elbow_force, rb.elbow_force, atol=1e-6)
            assert evaluate_safety(arm, th, m).margin == pytest.approx(
                evaluate_safety(arm, bent, m).margin, abs=1e-6)


def test_straight_arm_equals_min_norm_in_vertical_plane():
    # the note's check: straight arm in the sagittal plane, humerus 45 deg, balanced 23.6 / 25.5 N
    arm = ArmModel.default()
    for elev in (10, 45, 80, 135):
        th = np.array([elev * D, 0, 0, 0, 0])
        for m in PAPER_MODELS:
            A, b = _full_system(arm, th, m)
            assert np.linalg.matrix_rank(A) == 12
            x = np.linalg.lstsq(A, b, rcond=1e-10)[0]
            rx = solve_reactions(arm, th, m, ground_support=False)
            assert np.allclose(x[0:6], np.concatenate((rx.shoulder_force, rx.elbow_force)),
                               atol=1e-8)


def test_min_reaction_closed_form():
    arm = ArmModel.default()
    half = arm.upper_mass * arm.gravity / 2.0
    for th in _random_thetas(arm, 50, seed=9, lifted=False):
        mr = solve_reactions(arm, th, "min_reaction", ground_support=False)
        assert abs(mr.shoulder_force_norm - half) < 1e-9
        assert abs(mr.elbow_force_norm - half) < 1e-9
    # off-centre CoM: still the minimiser over the axial null direction
    arm2 = ArmModel.default(upper_com_fraction=0.577)
    for th in _random_thetas(arm2, 20, seed=10):
        mr = solve_reactions(arm2, th, "min_reaction", ground_support=False)
        h = arm_points(arm2, th)["humerus_axis"]
        cost = lambda d: (np.sum((mr.shoulder_force + d * h) ** 2)
                          + np.sum((mr.elbow_force + d * h) ** 2))
        for d in (-1.0, -1e-3, 1e-3, 1.0):
            assert cost(d) > cost(0.0)


@pytest.mark.parametrize("model", FORCE_MODELS)
def test_measured_round_trip_and_residual_growth(model):
    arm = ArmModel.default("left")
    rng = np.random.default_rng(21)
    for th in _random_thetas(arm, 20, seed=22):
        # "lifted" keeps the humerus off horizontal, not always off the ground: compare like
        # with like, both without the ground
        rx = solve_reactions(arm, th, model, ground_support=False)
        ms = solve_measured(arm, th, rx.wrench, ground_support=False)
        assert ms.residual < 1e-9
        assert np.allclose(ms.shoulder_force, rx.shoulder_force, atol=1e-9)
        assert np.allclose(ms.elbow_force, rx.elbow_force, atol=1e-9)
        assert abs(ms.elbow_torque - rx.elbow_torque) < 1e-9
        # an axial push is still in equilibrium: zero residual, reactions shifted by d*h
        h = arm_points(arm, th)["humerus_axis"]
        G_E = arm.grasp_distance * arm_points(arm, th)["forearm_axis"]
        push = np.concatenate((-5.0 * h, 5.0 * np.cross(G_E, h)))
        mp = solve_measured(arm, th, rx.wrench + push, ground_support=False)
        assert mp.residual < 1e-9
        assert np.allclose(mp.elbow_force, rx.elbow_force + 5.0 * h, atol=1e-9)
        # off-equilibrium perturbation: residual grows with its size
        delta = rng.normal(size=6)
        r = [solve_measured(arm, th, rx.wrench + eps * delta, ground_support=False).residual for eps in (0.5, 1.0, 2.0)]
        assert 0.0 < r[0] < r[1] < r[2]
        assert r[2] == pytest.approx(4.0 * r[0], rel=1e-6)  # linear in the perturbation


def test_mirror_symmetry():
    right, left = ArmModel.default("right"), ArmModel.default("left")
    rng = np.random.default_rng(4)
    for th in _random_thetas(right, 30, seed=4):
        pr, pl = arm_points(right, th), arm_points(left, th)
        for k in ("shoulder", "elbow", "wrist", "grasp", "com_upper", "com_fore",
                  "elbow_torque_axis"):
            assert np.allclose(pl[k], MIRROR @ pr[k], atol=1e-12)
        for m in FORCE_MODELS:
            a = solve_reactions(right, th, m)
            b = solve_reactions(left, th, m)
            assert np.allclose(b.shoulder_force, MIRROR @ a.shoulder_force, atol=1e-10)
            assert np.allclose(b.elbow_force, MIRROR @ a.elbow_force, atol=1e-10)
            assert np.allclose(b.wrench[:3], MIRROR @ a.wrench[:3], atol=1e-10)
            assert np.allclose(b.wrench[3:], -MIRROR @ a.wrench[3:], atol=1e-10)  # axial
        # measured mode with a general wrench: forces mirror, torques are axial, t2 flips
        w = rng.normal(scale=10.0, size=6)
        wl = np.concatenate((MIRROR @ w[:3], -MIRROR @ w[3:]))
        a, b = solve_measured(right, th, w), solve_measured(left, th, wl)
        assert np.allclose(b.elbow_force, MIRROR @ a.elbow_force, atol=1e-10)
        assert abs(b.elbow_torque + a.elbow_torque) < 1e-10
        assert abs(a.residual - b.residual) < 1e-10


def _assert_same(batch, i, scalar):
    one = batch[i]
    atol = 1e-10
    for k in ("shoulder_force", "elbow_force", "elbow_torque_axis", "wrench", "humerus_axis"):
        assert np.allclose(getattr(one, k), getattr(scalar, k), rtol=1e-12, atol=atol), k
    for k in ("elbow_torque", "residual"):
        assert getattr(one, k) == pytest.approx(getattr(scalar, k), rel=1e-12, abs=atol), k
    for k in ("well_posed", "rank_deficient", "rank", "ground_supported"):
        assert getattr(one, k) == getattr(scalar, k), k
    assert np.allclose(one.ground_force, scalar.ground_force, rtol=1e-12, atol=atol)
    assert np.allclose(one.axial_band, scalar.axial_band, rtol=1e-12, atol=1e-9)
    c1, c2 = one.condition, scalar.condition
    assert (math.isinf(c1) and math.isinf(c2)) or c1 == pytest.approx(c2, rel=1e-9)


@pytest.mark.parametrize("side", ["right", "left"])
def test_batched_equals_scalar(side):
    arm = ArmModel.default(side)
    th = _random_thetas(arm, 60, seed=31, lifted=False)
    extra = np.array(list(reference_poses(side).values())
                     + [[0.3, 0.1, 0.2, 0.0, 0.0], [0.0, 0.0, 0.0, 0.4, 0.0],
                        [0.05, 0.0, 0.0, 1.2, 0.0]])
    th = np.vstack((th, extra))
    for m in FORCE_MODELS:
        for gs in (True, False):
            b = solve_reactions_batch(arm, th, m, ground_support=gs)
            assert len(b) == len(th)
            for i, t in enumerate(th):
                _assert_same(b, i, solve_reactions(arm, t, m, ground_support=gs))
        sb = evaluate_safety_batch(arm, th, m)
        for i, t in enumerate(th):
            s = evaluate_safety(arm, t, m)
            assert sb.safe[i] == s.safe and sb.warn[i] == s.warn
            assert (sb.margin[i] == s.margin) or sb.margin[i] == pytest.approx(s.margin, abs=1e-12)
    rng = np.random.default_rng(3)
    w = rng.normal(scale=20.0, size=(len(th), 6))
    mb = solve_measured_batch(arm, th, w)
    sb = evaluate_safety_batch(arm, th, "measured", wrenches=w)
    gs = is_ground_supported_batch(arm, th)
    for i, t in enumerate(th):
        _assert_same(mb, i, solve_measured(arm, t, w[i]))
        s = evaluate_safety(arm, t, "measured", wrench=w[i])
        assert sb.safe[i] == s.safe and sb.margin[i] == pytest.approx(s.margin, abs=1e-12)
        assert sb[i].reason == s.reason
        assert gs[i] == is_ground_supported(arm, t)


def test_elbow_torque_zero_for_axial_com_and_measured_t2():
    # the paper geometry carries no torque about u; a measured wrench with a twist does
    arm = ArmModel.default()
    th = np.array([0.8, 0.2, 0.3, 0.9, 0.1])
    for m in FORCE_MODELS:
        assert solve_reactions(arm, th, m).elbow_torque == 0.0
    rx = solve_reactions(arm, th, "balanced")
    u = arm_points(arm, th)["elbow_torque_axis"]
    ms = solve_measured(arm, th, rx.wrench + np.concatenate((np.zeros(3), 2.0 * u)))
    # equilibrium of the forearm alone would need t2 = -2; the upper arm cannot take it
    # (its moment equation has no room for t2): least squares splits it, residual > 0
    assert -2.0 < ms.elbow_torque < 0.0 and ms.residual > 0.5


def test_ground_support_rule():
    arm = ArmModel.default()
    poses = reference_poses("right")
    for name in ("rest", "abducted_90", "above_head"):
        for m in FORCE_MODELS:
            rx = solve_reactions(arm, poses[name], m)
            assert rx.ground_supported and rx.well_posed
            assert np.all(rx.shoulder_force == 0) and np.all(rx.wrench == 0)
            assert evaluate_safety(arm, poses[name], m).safe
    # humerus on the ground, forearm raised: the robot carries the forearm alone
    rx = solve_reactions(arm, poses["elbow_bent_90_ground"], "balanced")
    assert rx.ground_supported
    assert rx.wrench[2] == pytest.approx(arm.fore_mass * arm.gravity)
    assert np.allclose(rx.elbow_force, 0.0)
    # lifted off the ground beyond the tolerance: the model applies again
    lifted = np.array([math.asin(0.05 / arm.upper_length), 0, 0, 0, 0])
    assert not solve_reactions(arm, lifted, "balanced").ground_supported


def test_safety_margin_definition_and_band():
    arm = ArmModel.default()
    lim = SafetyLimits(shoulder_force_max=100.0, elbow_force_max=120.0, elbow_torque_max=5.0)
    for th in _random_thetas(arm, 30, seed=41):
        for m in FORCE_MODELS:
            s = evaluate_safety(arm, th, m, lim)
            rx = s.reactions
            vals = (rx.shoulder_force_norm, rx.elbow_force_norm, abs(rx.elbow_torque))
            maxs = (100.0, 120.0, 5.0)
            assert s.margin == pytest.approx(min(1 - v / l for v, l in zip(vals, maxs)), abs=1e-12)
            assert s.safe == (s.margin > 0)
            assert s.warn == (s.margin < 1 - lim.warn_fraction)
            assert (s.reason == "") == (s.safe and not s.warn)
            rb = solve_reactions(arm, th, m, limits=lim, ground_support=False)
            lo, hi = rb.axial_band
            h = rb.humerus_axis
            if lo <= hi:  # pushes inside the band keep both limits; just outside, one breaks
                for d in np.linspace(lo, hi, 5):
                    assert np.linalg.norm(rb.shoulder_force + d * h) <= 100.0 + 1e-9
                    assert np.linalg.norm(rb.elbow_force + d * h) <= 120.0 + 1e-9
                for d in (lo - 1e-3, hi + 1e-3):
                    assert (np.linalg.norm(rb.shoulder_force + d * h) > 100.0
                            or np.linalg.norm(rb.elbow_force + d * h) > 120.0)
            else:
                assert not evaluate_safety(arm, th, m, lim, ground_support=False).safe


def _resting_thetas(arm):
    """Resting humerus: the reference poses that lie on the ground, and the forearm lifted off it
    (elbow bent, pronation varied) with the humerus still down."""
    poses = [th for th in reference_poses(arm.side).values() if is_ground_supported(arm, th)]
    for bend in (20.0, 45.0, 90.0):
        for pron in (-40.0, 0.0, 60.0):
            poses.append(np.array([0.0, 30.0, 0.0, bend, pron]) * D)
    assert all(is_ground_supported(arm, th) for th in poses)
    return poses


@pytest.mark.parametrize("side", ["right", "left"])
def test_measured_on_the_ground_recovers_the_ground_rule(side):
    """A resting humerus: the wrench of the predictions' ground rule, measured, gives back r1 = r2
    = 0 with zero residual, and the ground carries exactly the weight the robot does not."""
    arm = ArmModel.default(side)
    weight = (arm.upper_mass + arm.fore_mass) * arm.gravity
    lifted = 0
    for th in _resting_thetas(arm):
        rx = solve_reactions(arm, th, "min_reaction")
        ms = solve_measured(arm, th, rx.wrench)
        assert ms.ground_supported
        assert ms.residual < 1e-9
        assert np.allclose(ms.shoulder_force, 0.0, atol=1e-9)
        assert np.allclose(ms.elbow_force, 0.0, atol=1e-9)
        assert np.allclose(ms.ground_force[:2], 0.0)
        # total weight supported: ground + robot
        assert ms.ground_force[2] + rx.wrench[2] == pytest.approx(weight, abs=1e-9)
        lifted += rx.wrench[2] > 1.0
        # without the ground's forces the same wrench charges the shoulder and cannot balance
        free = solve_measured(arm, th, rx.wrench, ground_support=False)
        assert free.residual > 5.0 and free.shoulder_force_norm > 20.0
        assert np.allclose(free.ground_force, 0.0)
    assert lifted >= 9, "the forearm-lifted cases were not exercised"


def test_measured_ground_only_pushes_and_is_continuous():
    arm = ArmModel.default()
    weight = (arm.upper_mass + arm.fore_mass) * arm.gravity
    th = np.array([0.0, 30.0, 0.0, 45.0, 0.0]) * D
    rx = solve_reactions(arm, th, "min_reaction")
    # the robot pulls the resting arm up with more than its weight: no ground force can help, the
    # shoulder holds the arm down (r1 points -z) and the residual says the data is off-model
    pull = rx.wrench + np.array([0.0, 0.0, 1.5 * weight, 0.0, 0.0, 0.0])
    mp = solve_measured(arm, th, pull)
    assert mp.ground_force[2] == pytest.approx(0.0, abs=1e-9)
    assert mp.shoulder_force[2] < 0.0
    # small noise on the wrench moves the reactions by the same order, not by the arm's weight
    rng = np.random.default_rng(5)
    for _ in range(50):
        noise = rng.normal(scale=0.5, size=6)
        mn = solve_measured(arm, th, rx.wrench + noise)
        assert mn.ground_force[2] >= 0.0
        assert mn.shoulder_force_norm < 4.0 * np.linalg.norm(noise) + 1e-9
        assert mn.elbow_force_norm < 4.0 * np.linalg.norm(noise) + 1e-9


def test_measured_equals_true_reactions_through_lift_off():
    """Rest on the ground -> raised vertically, as the mock driver's true arm loads the robot:
    measured mode gives the true reactions in both phases and across the lift-off."""
    arm = ArmModel.default()
    poses = reference_poses("right")
    supported = []
    for s in np.linspace(0.0, 1.0, 61):
        th = (1.0 - s) * poses["rest"] + s * poses["raised_vertical"]
        th[3] = 20.0 * D * math.sin(math.pi * s)  # bend the elbow on the way
        rx = solve_reactions(arm, th, "min_reaction")
        ms = solve_measured(arm, th, rx.wrench)
        supported.append(rx.ground_supported)
        assert ms.ground_supported == rx.ground_supported
        assert ms.residual < 1e-9
        assert np.allclose(ms.shoulder_force, rx.shoulder_force, atol=1e-9)
        assert np.allclose(ms.elbow_force, rx.elbow_force, atol=1e-9)
    assert any(supported) and not all(supported)
