"""The monitor's identification + predictive check on synthetic measurements (ROS-free).

The measurements are the true arm's quasi-static wrench (min_reaction: what the mock driver
carries by default) along the Fig. 4 lift, with noise; the plan assumes other masses.
"""

import math

import numpy as np
import pytest

from bioplan_safety.biomech import ArmModel, SafetyLimits, evaluate_safety_batch, solve_reactions
from bioplan_safety.monitor.casualty_tracker import CasualtyTracker, TrackerParams

DEG = math.pi / 180.0
NS = 1_000_000_000


def lift(n=2000, elbow_deg=20.0):
    """Fig. 4 lift (flexion 0 -> 90 deg) with the elbow bending to elbow_deg on the way."""
    s = np.linspace(0.0, 1.0, n)
    th = np.zeros((n, 5))
    th[:, 0] = 90 * DEG * s
    th[:, 3] = elbow_deg * DEG * np.sin(np.pi * s)
    return th


def measurements(true_arm, thetas, noise, rng, model='min_reaction'):
    w = np.array([solve_reactions(true_arm, t, model).wrench for t in thetas])
    return w + rng.normal(0.0, noise, w.shape)


def feed(tracker, thetas, wrenches, period_ns=1_000_000):
    for i, (t, w) in enumerate(zip(thetas, wrenches)):
        tracker.add(i * period_ns, t, w)


def test_masses_20_percent_heavier_converge_before_60_percent_of_the_lift():
    plan = ArmModel.default()
    true = ArmModel.default(upper_mass=6.0, fore_mass=3.6)
    th = lift()
    rng = np.random.default_rng(1)
    # 0.05 N*m of torque noise seen through a ~0.5 m lever: ~0.1 N; torques 0.05 N*m
    w = measurements(true, th, 0.0, rng)
    w[:, :3] += rng.normal(0, 0.1, (len(th), 3))
    w[:, 3:] += rng.normal(0, 0.05, (len(th), 3))
    tr = CasualtyTracker(plan, th[::100], None, 'balanced', SafetyLimits())
    n60 = int(0.6 * len(th))
    feed(tr, th[:n60], w[:n60])
    e = tr.estimate
    assert e.observable
    assert abs(e.upper_mass - 6.0) / 6.0 < 0.1 and abs(e.fore_mass - 3.6) / 3.6 < 0.1
    # the standard errors cover the truth (within 4 se) and are honest (not zero)
    assert abs(e.upper_mass - 6.0) < 4 * e.upper_se + 1e-3 and e.upper_se > 0
    assert abs(e.fore_mass - 3.6) < 4 * e.fore_se + 1e-3 and e.fore_se > 0
    # decimation: 1 sample in 10 used
    assert e.samples == pytest.approx(n60 / 10, abs=2)


def test_resting_arm_is_not_observable():
    tr = CasualtyTracker(ArmModel.default(), np.zeros((3, 5)), None, 'balanced', SafetyLimits(),
                         TrackerParams(decimation=1, batch=5))
    th = np.zeros((50, 5))
    feed(tr, th, np.zeros((50, 6)))
    assert not tr.estimate.upper_observable and not tr.estimate.fore_observable
    assert tr.prediction.waypoint == -1 and tr.verdict(0.0)[0] == 0


def test_heavier_casualty_predicts_the_crossing_waypoint_and_stops_before_it():
    """Plan for Table I, the true arm 2x: the balanced prediction crosses a 52 N shoulder
    limit late in the lift; the tracker says where, WARNs with the lead time, then STOPs one
    waypoint ahead, before the measured force (same model) crosses."""
    limits = SafetyLimits(shoulder_force_max=52.0)
    plan = ArmModel.default()
    true = ArmModel.default(upper_mass=10.0, fore_mass=6.0)
    waypoints = lift(41, elbow_deg=0.0)
    waypoints[:, 0] = np.linspace(90, 0, 41) * DEG      # lowering: forces grow towards horizontal
    th = np.concatenate([np.linspace(waypoints[i], waypoints[i + 1], 100, endpoint=False)
                         for i in range(40)])
    times = np.arange(41) * 0.2                          # 0.2 s per waypoint at the plan's timing
    rng = np.random.default_rng(2)
    w = measurements(true, th, 0.02, rng, model='balanced')
    true_margin = evaluate_safety_batch(true, waypoints, 'balanced', limits).margin
    crossing_true = int(np.flatnonzero(true_margin <= 0)[0])
    assert 10 < crossing_true < 40       # crosses, but late in the motion
    tr = CasualtyTracker(plan, waypoints, times, 'balanced', limits,
                         TrackerParams(stop_lead=0.3))
    first_warn = stop = None
    for i, (t, wr) in enumerate(zip(th, w)):
        if tr.add(i * 2_000_000, t, wr):         # 2 ms per sample: the plan runs at 1x
            level, reason = tr.verdict(tr.prediction.current)
            if level == 1 and first_warn is None:
                first_warn = (i, tr.prediction.waypoint, reason)
            if level == 2:
                stop = (i, tr.prediction, reason)
                break
    assert first_warn is not None and stop is not None
    assert 'predicted: shoulder force' in first_warn[2] and ' at waypoint ' in first_warn[2]
    i, pred, reason = stop
    assert reason.startswith('predictive stop, lead time ')
    # STOP before the waypoint where the true measured force crosses, with a lead time
    position = tr.position(th[i])
    assert position < crossing_true
    assert pred.waypoint <= crossing_true
    assert math.isfinite(pred.lead_time) and pred.lead_time > 0
    # the measured (true) force at the stop is still below the limit
    assert evaluate_safety_batch(true, th[i:i + 1], 'balanced', limits).margin[0] > 0


def test_tracker_params_validated():
    from bioplan_safety.errors import BioplanError
    with pytest.raises(BioplanError, match='decimation'):
        TrackerParams(decimation=0)
    with pytest.raises(BioplanError, match='stop_lead'):
        TrackerParams(stop_lead=-1.0)


def test_closed_form_prediction_equals_the_solver():
    """unsafe_points (linear in the masses) = evaluate_safety_batch of the heavier arm."""
    from bioplan_safety.biomech.identify import first_unsafe_index
    plan = ArmModel.default()
    wp = np.zeros((21, 5))
    wp[:, 0] = np.linspace(90, 0, 21) * DEG
    wp[:, 1] = np.linspace(0, 90, 21) * DEG
    wp[:, 3] = np.linspace(0, 40, 21) * DEG
    for model in ('balanced', 'min_reaction', 'shoulder_relief'):
        limits = SafetyLimits(shoulder_force_max=40.0, elbow_force_max=45.0)
        tr = CasualtyTracker(plan, wp, None, model, limits)
        for ma, mb in ((5.0, 3.0), (7.0, 4.2), (8.5, 2.0), (3.0, 6.0)):
            heavy = ArmModel.default(upper_mass=ma, fore_mass=mb)
            expected = ~evaluate_safety_batch(heavy, tr.dense, model, limits).safe
            assert np.array_equal(tr.unsafe_points(ma, mb), expected)
            k = first_unsafe_index(plan, tr.dense, model, limits, upper_mass=ma, fore_mass=mb)
            got = np.flatnonzero(tr.unsafe_points(ma, mb))
            assert (got[0] if len(got) else -1) == k
