"""Safety monitor core (ROS-free): wrench recovery, forces vs the biomech core, state machine."""

import math

import numpy as np
import pytest

from bioplan_safety.biomech import FORCE_MODELS, SafetyLimits, solve_measured, solve_reactions
from bioplan_safety.bench.monitor import SyntheticScene
from bioplan_safety.monitor.core import FAULT, OK, STOP, WARN, MonitorCore, MonitorParams
from bioplan_safety.names import NOT_READY
from bioplan_safety.monitor.wrench import MonitorError, WrenchEstimator

MS = 1_000_000
T0 = 1_700_000_000 * 1_000_000_000


@pytest.fixture(scope='module')
def scene():
    # 0.2 s of a +-5 deg motion on a 1 kHz grid: 200 exact samples.
    return SyntheticScene(model='balanced', period=0.2, amplitude_deg=5.0)


def make_core(scene, plans=True, **params):
    core = MonitorCore(MonitorParams(**params), scene.panda)
    if plans:
        core.set_robot_plan('p1', scene.wMb, scene.eMg)
        # waypoints: every 10th sample of the first quarter period (a monotone path)
        core.set_limb_plan('p1', 'right', 'balanced',
                           np.array([s.theta for s in scene.samples[:51:10]]))
    return core


def feed(core, sample, k, tau=None, now_offset_ms=0.0, state_first=True):
    """Feed sample k (stamp T0 + k ms, received at once) as a state + Jacobian pair."""
    stamp = T0 + k * MS
    now = stamp + int(now_offset_ms * MS)
    tau = sample.tau_J if tau is None else tau
    calls = [lambda: core.on_robot_state(stamp, sample.q, tau, sample.bMe, now),
             lambda: core.on_jacobian(stamp, sample.q, sample.J, now)]
    changed = False
    for call in (calls if state_first else calls[::-1]):
        changed |= call()
    return changed | core.check_pairs()


def test_forces_equal_the_core_on_the_same_inputs(scene):
    core = make_core(scene)
    waypoints = core.limb_plan.waypoints
    previous = 0
    for k, sample in enumerate(scene.samples[:51]):
        feed(core, sample, k, state_first=bool(k % 2))
        dist = np.linalg.norm(waypoints - sample.theta, axis=1)
        assert dist[core.waypoint] <= dist.min() + 1e-3 and core.waypoint >= previous
        previous = core.waypoint
        m = core.measurement
        # The reconstructed limb and the recovered wrench are the scene's exact ones.
        assert np.allclose(m.theta, sample.theta, atol=1e-7)
        assert np.allclose(m.wrench, sample.wrench, atol=1e-8)
        expected = solve_measured(core.estimator.arm, sample.theta, sample.wrench)
        assert np.allclose(m.reactions.shoulder_force, expected.shoulder_force, atol=1e-6)
        assert np.allclose(m.reactions.elbow_force, expected.elbow_force, atol=1e-6)
        # A wrench that comes from the balanced model is the balanced model's reactions.
        truth = solve_reactions(core.estimator.arm, sample.theta, 'balanced')
        assert np.allclose(m.reactions.elbow_force, truth.elbow_force, atol=1e-6)
        # The equilibrium's residual at the IK's solution: the monitor's IK stops once its joint
        # step is below ik_step_tolerance (1e-4 rad), ~1e-7 rad from the exact configuration here.
        assert m.reactions.residual < 1e-5
        rx, margin = core.predicted()
        assert np.allclose(rx.shoulder_force, truth.shoulder_force, atol=1e-6)
        assert margin == pytest.approx(core.margin, abs=1e-6)
    assert core.state == OK and core.samples_processed == 51 and core.waypoint == 5


def test_the_default_ik_step_tolerance_moves_no_force_that_matters():
    """The monitor's limb IK stops at a 1e-4 rad step (one iteration per 1 kHz sample at
    quasi-static speed); over a lift at that speed its configuration and reactions stay at the
    exact ones, as with the core's 1e-10 rad."""
    slow = SyntheticScene(model='balanced', period=4.0, amplitude_deg=5.0)   # ~4 cm/s at the grasp
    assert MonitorParams().ik_step_tolerance == 1e-4
    cores = {tol: make_core(slow, ik_step_tolerance=tol) for tol in (1e-4, 1e-10)}
    worst = {tol: [0.0, 0.0] for tol in cores}
    for k, sample in enumerate(slow.samples[:1000]):
        exact = solve_measured(cores[1e-4].estimator.arm, sample.theta, sample.wrench)
        for tol, core in cores.items():
            feed(core, sample, k)
            m = core.measurement
            worst[tol][0] = max(worst[tol][0], float(np.abs(m.theta - sample.theta).max()))
            worst[tol][1] = max(worst[tol][1], float(np.abs(
                np.concatenate([m.reactions.shoulder_force - exact.shoulder_force,
                                m.reactions.elbow_force - exact.elbow_force])).max()))
    for tol, (theta_err, force_err) in worst.items():
        assert theta_err < 1e-5 and force_err < 1e-4, (tol, theta_err, force_err)
    assert all(core.state == OK for core in cores.values())


def test_other_true_models_are_recovered(scene):
    arm = make_core(scene).estimator.arm
    for model in FORCE_MODELS:
        truth = solve_reactions(arm, scene.samples[7].theta, model)
        est = WrenchEstimator(scene.panda, scene.wMb, scene.eMg, arm)
        sample = scene.samples[7]
        tau = sample.tau_J + sample.J.T @ (scene.wrench_on_robot(truth.wrench, sample.bMe)
                                           - scene.wrench_on_robot(sample.wrench, sample.bMe))
        m = est.measure(sample.q, tau, sample.J, sample.bMe)
        assert np.allclose(m.reactions.shoulder_force, truth.shoulder_force, atol=1e-6), model
        assert np.allclose(m.reactions.elbow_force, truth.elbow_force, atol=1e-6), model


def test_torque_sign_flips_the_recovered_wrench(scene):
    sample = scene.samples[3]
    plus = WrenchEstimator(scene.panda, scene.wMb, scene.eMg, torque_sign=1.0)
    minus = WrenchEstimator(scene.panda, scene.wMb, scene.eMg, torque_sign=-1.0)
    g = plus.gravity(sample.q)
    w_plus, _, _ = plus.wrench_on_human(sample.q, sample.tau_J, sample.J, sample.bMe)
    w_minus, _, _ = minus.wrench_on_human(sample.q, 2 * g - sample.tau_J, sample.J, sample.bMe)
    assert np.allclose(w_plus, w_minus, atol=1e-9)
    assert np.allclose(w_plus, sample.wrench, atol=1e-9)


@pytest.mark.parametrize('stop_samples', [1, 3])
def test_overload_stops_on_the_offending_sample(scene, stop_samples):
    core = make_core(scene, stop_samples=stop_samples)
    for k in range(10):
        feed(core, scene.samples[k], k)
    assert core.state == OK
    bad = 10
    for k in range(bad, bad + stop_samples):
        tau, _ = scene.overloaded_tau(scene.samples[k], 600.0)
        changed = feed(core, scene.samples[k], k, tau=tau)
        assert changed
        if k < bad + stop_samples - 1:
            assert core.state == WARN and not core.latched
    assert core.state == STOP and core.latched
    assert core.sample_stamp_ns == T0 + (bad + stop_samples - 1) * MS
    assert 'reaches the limit' in core.reason and core.margin <= 0.0
    # Latched: good samples do not clear it, the forces keep being reported.
    feed(core, scene.samples[20], 20)
    assert core.state == STOP and core.margin > 0.0
    assert 'reaches the limit' in core.reset()
    feed(core, scene.samples[21], 21)
    assert core.state == OK and not core.latched


def test_a_single_spike_below_n_does_not_stop(scene):
    core = make_core(scene, stop_samples=3)
    tau, _ = scene.overloaded_tau(scene.samples[0], 600.0)
    feed(core, scene.samples[0], 0, tau=tau)
    assert core.state == WARN
    feed(core, scene.samples[1], 1)
    assert core.state == OK and not core.latched


def test_warn_between_warn_fraction_and_limit(scene):
    core = make_core(scene)
    limits = SafetyLimits()
    sample = scene.samples[0]
    r1 = solve_reactions(core.estimator.arm, sample.theta, 'balanced').shoulder_force
    # An axial push that puts |r1| at 90 % of its limit (null space: equilibrium kept).
    push = _push_for(scene, core, sample, 0.9 * limits.shoulder_force_max)
    tau, _ = scene.overloaded_tau(sample, push)
    feed(core, sample, 0, tau=tau)
    assert core.state == WARN and not core.latched and 'shoulder force' in core.reason
    assert core.measurement.reactions.shoulder_force_norm == pytest.approx(135.0, abs=1e-6)
    assert np.linalg.norm(r1) < 0.8 * limits.shoulder_force_max
    feed(core, scene.samples[1], 1)
    assert core.state == OK


def _push_for(scene, core, sample, target):
    """Axial push d with |r1 + d h| = target (the larger root)."""
    from bioplan_safety.biomech import arm_points
    r1 = solve_reactions(core.estimator.arm, sample.theta, 'balanced').shoulder_force
    h = arm_points(core.estimator.arm, sample.theta)['humerus_axis']
    b = r1 @ h
    return -b + math.sqrt(b * b - (r1 @ r1 - target * target))


@pytest.mark.parametrize('fault', ['nan_tau', 'nan_jacobian', 'inf_pose', 'stale', 'future',
                                   'out_of_order', 'repeated', 'mismatched_stamp', 'mismatched_q',
                                   'wrong_length'])
def test_bad_data_faults_and_latches(scene, fault):
    core = make_core(scene)
    for k in range(5):
        feed(core, scene.samples[k], k)
    assert core.state == OK
    s = scene.samples[5]
    stamp = T0 + 5 * MS
    if fault == 'nan_tau':
        tau = s.tau_J.copy()
        tau[2] = math.nan
        feed(core, s, 5, tau=tau)
    elif fault == 'nan_jacobian':
        J = s.J.copy()
        J[1, 1] = math.inf
        core.on_jacobian(stamp, s.q, J, stamp)
    elif fault == 'inf_pose':
        pose = s.bMe.copy()
        pose[0, 3] = math.inf
        core.on_robot_state(stamp, s.q, s.tau_J, pose, stamp)
    elif fault == 'stale':
        feed(core, s, 5, now_offset_ms=1e3 * MonitorParams().stale_timeout + 50.0)
    elif fault == 'future':
        feed(core, s, 5, now_offset_ms=-80.0)
    elif fault == 'out_of_order':
        feed(core, s, 3)
    elif fault == 'repeated':
        feed(core, s, 4)
    elif fault == 'mismatched_stamp':
        # Jacobians stamped 3 ms off their states: nothing pairs.
        for k in range(5, 5 + 2 * int(1e3 * MonitorParams().pair_timeout)):
            sk = scene.samples[k % len(scene.samples)]
            core.on_robot_state(T0 + k * MS, sk.q, sk.tau_J, sk.bMe, T0 + k * MS)
            core.on_jacobian(T0 + k * MS + 3 * MS // 10, sk.q, sk.J, T0 + k * MS)
            core.check_pairs()
    elif fault == 'mismatched_q':
        core.on_robot_state(stamp, s.q, s.tau_J, s.bMe, stamp)
        core.on_jacobian(stamp, s.q + 1e-3, s.J, stamp)
    elif fault == 'wrong_length':
        core.on_robot_state(stamp, s.q[:6], s.tau_J, s.bMe, stamp)
    assert core.state == FAULT and core.latched, core.reason
    expected = {'nan_tau': 'non-finite', 'nan_jacobian': 'non-finite', 'inf_pose': 'non-finite',
                'stale': 'stale', 'future': 'future', 'out_of_order': 'out of order',
                'repeated': 'repeated', 'mismatched_stamp': 'mismatched',
                'mismatched_q': 'another q', 'wrong_length': 'expected 7'}[fault]
    assert expected in core.reason
    reason = core.reason
    for k in range(100, 105):  # good data later does not clear a latched FAULT
        feed(core, scene.samples[k], k)
    assert core.state == FAULT and core.reason == reason
    core.reset()
    feed(core, scene.samples[110], 110)
    assert core.state == OK


def test_pairing_in_either_order_and_batches(scene):
    core = make_core(scene)
    samples = scene.samples[:40]
    # A backlog: 40 states, then 40 Jacobians, then one pairing check.
    for k, s in enumerate(samples):
        core.on_robot_state(T0 + k * MS, s.q, s.tau_J, s.bMe, T0 + k * MS)
    for k, s in enumerate(samples):
        core.on_jacobian(T0 + k * MS, s.q, s.J, T0 + k * MS)
    assert not core.check_pairs()
    assert core.state == OK and core.samples_processed == 40


def test_silence_faults_only_once_data_flowed(scene):
    core = make_core(scene)
    assert not core.check_silence(T0)
    for k in range(5):  # the scene moves: the tight in-motion limit applies
        feed(core, scene.samples[k], k)
    assert core.moving()
    timeout_ms = 1e3 * MonitorParams().silence_timeout
    assert not core.check_silence(T0 + int(4 + 0.5 * timeout_ms) * MS)
    assert core.check_silence(T0 + int(4 + timeout_ms + 50) * MS)
    assert core.state == FAULT and 'no robot data' in core.reason


def test_at_rest_a_data_gap_waits_for_the_rest_timeout(scene):
    params = MonitorParams()
    core = make_core(scene)
    still = scene.samples[0]
    for k in range(5):  # the robot holds still
        feed(core, still, k)
    assert not core.moving()
    gap_ms = int(1e3 * params.silence_timeout) + 100
    assert not core.check_silence(T0 + (4 + gap_ms) * MS), 'a host stall at rest latched FAULT'
    # a late sample at rest is not stale either, until rest_timeout
    late_ms = 1e3 * params.stale_timeout + 50
    assert not feed(core, still, 5, now_offset_ms=late_ms)
    assert core.state == OK
    assert core.check_silence(T0 + int(5 + late_ms + 1e3 * params.rest_timeout + 50) * MS)
    assert core.state == FAULT


def test_ill_conditioned_jacobian_faults(scene):
    core = make_core(scene)
    s = scene.samples[0]
    J = s.J.copy()
    J[:, 6] = J[:, 5]  # rank 5: no unique wrench
    J[5] = 1e-9 * J[5]
    core.on_robot_state(T0, s.q, s.tau_J, s.bMe, T0)
    core.on_jacobian(T0, s.q, J, T0)
    assert core.state == FAULT and 'ill-conditioned' in core.reason


def test_idle_before_a_plan_checks_data_only(scene):
    core = make_core(scene, plans=False)
    feed(core, scene.samples[0], 0)
    assert core.state == OK and core.measurement is None and core.plan_id == ''
    assert core.waypoint == -1 and core.predicted() is None
    tau = scene.samples[1].tau_J.copy()
    tau[0] = math.nan
    feed(core, scene.samples[1], 1, tau=tau)
    assert core.state == FAULT


def test_grasp_off_the_limb_warns_without_judging(scene):
    core = make_core(scene)
    s = scene.samples[0]
    moved = s.bMe.copy()
    moved[:3, 3] += [0.0, 0.0, 1.0]  # the hand 1 m away: out of the arm's reach
    core.on_robot_state(T0, s.q, s.tau_J, moved, T0)
    core.on_jacobian(T0, s.q, s.J, T0)
    assert core.state == WARN and 'off the limb model' in core.reason and not core.latched
    # no waypoint from a reconstruction that is not the limb's (it named the plan's last one)
    assert core.waypoint == -1


def test_waypoint_is_unknown_while_the_grasp_is_off_the_limb_and_found_again_on_it(scene):
    core = make_core(scene)
    feed(core, scene.samples[5], 0)
    on_limb = core.waypoint
    assert core.state == OK and on_limb >= 0
    s = scene.samples[6]
    moved = s.bMe.copy()
    moved[:3, 3] += [0.0, 0.0, 0.25]   # 25 cm off: the IK fits some configuration, not the arm's
    t = T0 + 6 * 1_000_000
    core.on_robot_state(t, s.q, s.tau_J, moved, t)
    core.on_jacobian(t, s.q, s.J, t)
    assert 'off the limb model' in core.reason and core.waypoint == -1
    feed(core, scene.samples[6], 7)
    assert core.state == OK and core.waypoint >= on_limb


def test_operator_stop_latches_and_reset_reports(scene):
    core = make_core(scene)
    assert core.operator_stop()
    assert core.state == STOP and core.latched and core.reason == 'operator stop'
    assert not core.operator_stop()  # already latched
    assert core.reset() == 'STOP: operator stop'
    assert core.reset() == ''


def test_unknown_plan_model_falls_back_with_a_note(scene):
    core = make_core(scene)
    note = core.set_limb_plan('p2', 'right', 'no_such_model', np.zeros((1, 5)))
    assert 'unknown' in note and core.model == 'balanced'


@pytest.mark.parametrize('bad', [dict(stop_samples=0), dict(stale_timeout=-1.0),
                                 dict(default_model='nope'), dict(torque_sign=2.0),
                                 dict(pair_timeout=math.nan)])
def test_invalid_parameters_are_rejected(bad):
    with pytest.raises(MonitorError):
        MonitorParams(**bad)


def test_states_older_than_the_first_jacobian_are_startup_not_mismatch(scene):
    # The Jacobian subscription matched 30 ms after the state subscription: the first 30 states'
    # partners were never delivered. That is discovery, not a mismatch; pairing then works.
    core = make_core(scene)
    for k in range(30):
        s = scene.samples[k]
        core.on_robot_state(T0 + k * MS, s.q, s.tau_J, s.bMe, T0 + k * MS)
        core.check_pairs()
    for k in range(30, 120):
        feed(core, scene.samples[k], k)
    assert core.state == OK, core.reason
    assert core.samples_processed == 90


def test_a_jacobian_stream_that_never_starts_faults_after_the_grace(scene):
    from bioplan_safety.monitor.core import STARTUP_GRACE_S
    core = make_core(scene)
    n = int(STARTUP_GRACE_S * 1000) + 60
    for k in range(n):
        s = scene.samples[k % len(scene.samples)]
        core.on_robot_state(T0 + k * MS, s.q, s.tau_J, s.bMe, T0 + k * MS)
        core.check_pairs()
        if k == int(STARTUP_GRACE_S * 1000) - 50:
            # Not latched before the grace ran out, and not OK either: nothing was judged (I2).
            assert not core.latched, 'faulted before the startup grace ran out'
            assert core.state == FAULT and core.reason.startswith(NOT_READY)
    assert core.state == FAULT and core.latched and 'no zero Jacobian at all' in core.reason


def test_a_lost_partner_under_load_is_dropped_not_faulted(scene):
    # Every 7th Jacobian is lost (a reader queue overflowing); pairing goes on, nothing latches.
    core = make_core(scene)
    for k in range(150):
        s = scene.samples[k]
        core.on_robot_state(T0 + k * MS, s.q, s.tau_J, s.bMe, T0 + k * MS)
        if k % 7 != 3:
            core.on_jacobian(T0 + k * MS, s.q, s.J, T0 + k * MS)
        core.check_pairs()
    assert core.state == OK, core.reason
    assert core.unpaired_dropped == len([k for k in range(149) if k % 7 == 3])


def test_one_late_stream_is_judged_by_staleness_not_as_a_mismatch(scene):
    # The robot-state reader falls 150 ms behind the Jacobian reader (more than pair_timeout,
    # less than stale_timeout): late, not mismatched. Then the states catch up and pair.
    params = MonitorParams()
    assert params.pair_timeout < 0.15 < params.stale_timeout
    core = make_core(scene)
    for k in range(10):
        feed(core, scene.samples[k], k)
    for k in range(10, 160):
        s = scene.samples[k]
        core.on_jacobian(T0 + k * MS, s.q, s.J, T0 + k * MS)
        core.check_pairs()
    assert core.state == OK, core.reason
    for k in range(10, 160):
        s = scene.samples[k]
        core.on_robot_state(T0 + k * MS, s.q, s.tau_J, s.bMe, T0 + 160 * MS)
    assert not core.check_pairs() and core.state == OK
    assert core.samples_processed == 160
    # A state stream that stays away longer than the staleness limit is a FAULT.
    for k in range(160, 160 + int(1e3 * params.stale_timeout) + 20):
        s = scene.samples[k % len(scene.samples)]
        core.on_jacobian(T0 + k * MS, s.q, s.J, T0 + k * MS)
        core.check_pairs()
    assert core.state == FAULT and 'stale robot state' in core.reason


def test_lost_states_with_a_straggler_are_loss_not_a_mismatch(scene):
    # A CI run's case (docs/decisions.md), robot at rest: the state reader loses ~180 ms of
    # samples while the Jacobians keep coming, and one late state arrives whose Jacobian was
    # lost. One unpaired state against ~180 unpaired Jacobians is loss (judged by the staleness
    # limit, at rest rest_timeout), not two clocks. Then pairing resumes.
    params = MonitorParams()
    core = make_core(scene)
    s0 = scene.samples[0]
    for k in range(20):  # at rest: the same configuration
        core.on_robot_state(T0 + k * MS, s0.q, s0.tau_J, s0.bMe, T0 + k * MS)
        core.on_jacobian(T0 + k * MS, s0.q, s0.J, T0 + k * MS)
        core.check_pairs()
    assert not core.moving()
    gap = int(1e3 * params.pair_timeout) + 80
    straggler = 20 + gap // 4
    for k in range(20, 20 + gap):
        if k == straggler:  # a state arrives, its Jacobian is the one that was lost
            core.on_robot_state(T0 + k * MS, s0.q, s0.tau_J, s0.bMe, T0 + k * MS)
        else:
            core.on_jacobian(T0 + k * MS, s0.q, s0.J, T0 + k * MS)
        core.check_pairs()
    assert core.state == OK, core.reason
    for k in range(20 + gap, 60 + gap):
        core.on_robot_state(T0 + k * MS, s0.q, s0.tau_J, s0.bMe, T0 + k * MS)
        core.on_jacobian(T0 + k * MS, s0.q, s0.J, T0 + k * MS)
        core.check_pairs()
    assert core.state == OK, core.reason


def test_two_flowing_streams_that_never_pair_are_a_mismatch(scene):
    # Both readers deliver at 1 kHz but the stamps are 0.5 ms apart (two clocks): FAULT once
    # pair_timeout of stamp time has passed without a pair.
    params = MonitorParams()
    core = make_core(scene)
    for k in range(10):
        feed(core, scene.samples[k], k)
    for k in range(10, 10 + int(1e3 * params.pair_timeout) + 30):
        s = scene.samples[k]
        core.on_robot_state(T0 + k * MS, s.q, s.tau_J, s.bMe, T0 + k * MS)
        core.on_jacobian(T0 + k * MS + MS // 2, s.q, s.J, T0 + k * MS)
        core.check_pairs()
    assert core.state == FAULT and 'same stamp' in core.reason, core.reason


def test_the_plans_casualty_is_used_and_the_carried_arm_identified(scene):
    """A plan made for a lighter casualty: predictions use its arm; the identification finds the
    arm the robot carries (the scene's Table I arm, 5 + 3 kg) and the status core exposes it."""
    from bioplan_safety.biomech.casualty import CasualtySpec, resolve
    from bioplan_safety.monitor.casualty_tracker import TrackerParams
    _, light = resolve(CasualtySpec(explicit_segments=True, upper_mass=2.5, fore_mass=1.5))
    core = MonitorCore(MonitorParams(tracker=TrackerParams(decimation=1, batch=20)), scene.panda)
    core.set_robot_plan('p1', scene.wMb, scene.eMg)
    core.set_limb_plan('p1', 'right', 'balanced',
                       np.array([s.theta for s in scene.samples[:51:10]]), light)
    assert (core.arm().upper_mass, core.arm().fore_mass) == (2.5, 1.5)
    for k, sample in enumerate(scene.samples):
        feed(core, sample, k)
    rx, _ = core.predicted()
    expected = solve_reactions(core.arm(), core.measurement.theta, 'balanced')
    assert np.allclose(rx.shoulder_force, expected.shoulder_force, atol=1e-9)
    e = core.tracker.estimate
    assert e.observable and e.samples == 200
    assert e.upper_mass == pytest.approx(5.0, rel=1e-3) and e.fore_mass == pytest.approx(3.0, rel=1e-3)
    # the rest of this gentle plan stays safe even for the carried (heavier) arm: no prediction
    assert core.tracker.prediction.waypoint == -1 and core.state == OK


def test_recovery_rule_allows_no_worse_than_the_start_and_ends(scene):
    """Recovery rule: after an overload STOP, start_recovery clears the latch and caps each
    quantity at max(limit, start + tolerance * limit); the same load passes, a larger one STOPs;
    a quantity within its limit keeps its limit; end_recovery returns to the plain limits."""
    core = make_core(scene, recovery_tolerance=0.05)
    sample = scene.samples[0]
    over, _ = scene.overloaded_tau(sample, 400.0)
    feed(core, sample, 0, tau=over)
    assert core.state == STOP and core.latched
    r1 = core.measurement.reactions.shoulder_force_norm
    assert r1 > 150.0
    text = core.start_recovery()
    assert 'recovery rule' in text and not core.latched
    caps = core.recovery_limits
    assert caps.shoulder_force_max == pytest.approx(r1 + 0.05 * 150.0, rel=1e-9)
    r2 = float(np.linalg.norm(core.measurement.reactions.elbow_force))
    assert caps.elbow_force_max == pytest.approx(max(400.0, r2 + 20.0), rel=1e-9)
    assert caps.elbow_torque_max == pytest.approx(10.0)           # within its limit: unchanged
    for k in range(1, 20):                                        # the same overload: allowed
        feed(core, scene.samples[k], k, tau=scene.overloaded_tau(scene.samples[k], 400.0)[0])
        assert core.state != STOP, core.reason
    worse, _ = scene.overloaded_tau(scene.samples[20], 400.0 + 40.0)
    feed(core, scene.samples[20], 20, tau=worse)                  # worse than at the start
    assert core.state == STOP and 'recovery rule' in core.reason
    core.start_recovery()
    feed(core, scene.samples[21], 21, tau=scene.overloaded_tau(scene.samples[21], 300.0)[0])
    assert core.state != STOP
    assert 'ended' in core.end_recovery() and core.recovery_limits is None
    feed(core, scene.samples[22], 22, tau=scene.overloaded_tau(scene.samples[22], 300.0)[0])
    assert core.state == STOP                                     # plain limits again
    core.start_recovery()
    core.reset()
    assert core.recovery_limits is None


def test_not_ready_until_a_sample_is_judged_after_start_up_and_after_every_reset(scene):
    """Issue 21, I2: OK only for data the monitor has seen. Before the first paired sample, and
    after a Reset until the next one, the state is an unlatched FAULT (not ready): a monitor
    that receives nothing holds the robot instead of showing a green OK forever."""
    core = make_core(scene)
    assert core.state == FAULT and not core.latched and core.reason.startswith(NOT_READY)
    assert not core.check_silence(T0) and not core.check_silence(T0 + 10 * 1_000 * MS)
    assert core.state == FAULT and not core.latched, 'nothing arrived: still not ready, unlatched'
    assert feed(core, scene.samples[0], 0)
    assert core.state == OK and not core.latched
    # Reset while nothing flows: not ready again, however long the silence lasts.
    core.operator_stop()
    core.reset()
    assert core.state == FAULT and not core.latched and 'since the reset' in core.reason
    assert not core.check_silence(T0 + 5_000 * MS) and core.state == FAULT
    # States without their Jacobians are not judged: still not ready, never OK.
    for k in range(1, 50):
        core.on_robot_state(T0 + k * MS, scene.samples[k].q, scene.samples[k].tau_J,
                            scene.samples[k].bMe, T0 + k * MS)
        core.check_pairs()
        assert core.state == FAULT, 'OK after a reset without a judged sample'
    feed(core, scene.samples[50], 50)
    assert core.state == OK and core.samples_processed == 2
    # The recovery rule resets too: not ready until its next sample.
    core.start_recovery()
    assert core.state == FAULT and not core.latched and core.recovery_limits is not None
