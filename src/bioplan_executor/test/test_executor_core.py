"""Unit tests of the executor's ROS-free supervisor (simulated clock, no processes)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bioplan_safety.names import SafetyState

from bioplan_executor.execution.core import (ExecutionError, ExecutionSupervisor, ExecutorParams,
                                             Observation, build_execution_trajectory,
                                             effective_speed_scale, hold_target, preflight,
                                             reorder_joints)
from bioplan_executor.robot.timing import (TimedTrajectory, _hermite, hermite_peak_speed,
                                           time_parameterize)

NAMES = tuple(f'panda_joint{i}' for i in range(1, 8))
DQ_MAX = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])


def make_plan(n=12, seed=3) -> TimedTrajectory:
    rng = np.random.default_rng(seed)
    q0 = np.array([0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8])
    path = q0 + np.cumsum(rng.uniform(-0.04, 0.04, size=(n, 7)), axis=0)
    path[0] = q0
    return time_parameterize(path, DQ_MAX, joint_names=NAMES)


def test_speed_scale_rules():
    assert effective_speed_scale(0.0) == 1.0
    assert effective_speed_scale(0.25) == 0.25
    assert effective_speed_scale(1.0) == 1.0
    for bad in (-0.1, 1.0001, 2.0, math.nan, math.inf):
        with pytest.raises(ExecutionError) as err:
            effective_speed_scale(bad)
        assert err.value.code == 'INVALID_ARGUMENT'


def test_params_validation_names_the_bad_value():
    ExecutorParams().validate()
    for name, value in (('monitor_timeout', 0.0), ('driver_timeout', -1.0), ('supervise_rate', math.nan),
                        ('record_tail', -0.1), ('approach_speed_fraction', 1.5), ('max_stored_plans', 0)):
        with pytest.raises(ExecutionError) as err:
            ExecutorParams(**{name: value}).validate()
        assert err.value.code == 'INVALID_ARGUMENT' and name in err.value.message


def test_reorder_joints():
    values = reorder_joints(['b', 'a', 'c'], [2.0, 1.0, 3.0], ['a', 'b', 'c'])
    assert values.tolist() == [1.0, 2.0, 3.0]
    assert reorder_joints([], [1.0, 2.0], ['x', 'y']).tolist() == [1.0, 2.0]
    with pytest.raises(ExecutionError):
        reorder_joints(['a'], [1.0], ['a', 'b'])


@pytest.mark.parametrize('scale', [1.0, 0.5, 0.2])
def test_execution_trajectory_scales_plan_and_limits_the_approach(scale):
    plan = make_plan()
    params = ExecutorParams()
    q_now = plan.positions[0] + np.array([0.3, -0.2, 0.1, 0.0, 0.05, -0.3, 0.2])
    ex = build_execution_trajectory(q_now, plan, scale, DQ_MAX, params)
    c = ex.commanded
    np.testing.assert_allclose(c.positions[0], q_now)
    np.testing.assert_allclose(c.velocities[0], 0.0)
    np.testing.assert_allclose(c.positions[1:], plan.positions)
    # Plan times stretched by 1/scale, velocities shrunk by scale: the same path, slower.
    np.testing.assert_allclose((c.times[1:] - ex.approach_duration) * scale, plan.times, atol=1e-12)
    np.testing.assert_allclose(c.velocities[2:], plan.velocities[1:] * scale, atol=1e-12)
    np.testing.assert_allclose(ex.duration, ex.approach_duration + plan.duration / scale)
    assert np.all(np.diff(c.times) > 0)
    # The approach's exact Hermite peak speed respects the approach limit on every joint.
    peak = hermite_peak_speed(c.positions[:1], c.positions[1:2], c.velocities[:1], c.velocities[1:2],
                              np.array([c.times[1] - c.times[0]]))[0]
    assert np.all(peak <= params.approach_speed_fraction * DQ_MAX * (1 + 1e-9))
    assert ex.approach_duration >= params.min_approach_duration
    # The commanded path passes through the plan's waypoints at their scaled times.
    q, _ = ex.sample(c.times[5])
    np.testing.assert_allclose(q, plan.positions[4], atol=1e-12)


def test_progress_and_waypoints_follow_time():
    plan = make_plan()
    ex = build_execution_trajectory(plan.positions[0], plan, 0.5, DQ_MAX, ExecutorParams())
    ts = np.linspace(0.0, ex.duration * 1.1, 300)
    progress = [ex.progress(t) for t in ts]
    waypoints = [ex.waypoint_at(t) for t in ts]
    assert progress[0] == 0.0 and progress[-1] == 1.0
    assert np.all(np.diff(progress) >= 0) and np.all(np.diff(waypoints) >= 0)
    assert ex.waypoint_at(0.5 * ex.approach_duration) == 0
    assert waypoints[-1] == len(plan.times) - 1
    k = 6
    assert ex.waypoint_at(ex.commanded.times[1 + k] + 1e-9) == k
    assert ex.waypoint_at(ex.commanded.times[1 + k] - 1e-6) == k - 1


def test_far_start_is_refused_with_not_ready():
    plan = make_plan()
    params = ExecutorParams(max_approach_distance=0.5)
    q_far = plan.positions[0].copy()
    q_far[3] += 0.6
    with pytest.raises(ExecutionError) as err:
        build_execution_trajectory(q_far, plan, 1.0, DQ_MAX, params)
    assert err.value.code == 'NOT_READY' and 'panda_joint4' in err.value.message


def test_malformed_plans_are_invalid_arguments():
    plan = make_plan()
    bad = TimedTrajectory(plan.times.copy(), plan.positions.copy(), plan.velocities.copy(), NAMES)
    bad.positions[3, 2] = math.nan
    with pytest.raises(ExecutionError) as err:
        build_execution_trajectory(plan.positions[0], bad, 1.0, DQ_MAX, ExecutorParams())
    assert err.value.code == 'INVALID_ARGUMENT'
    bad = TimedTrajectory(plan.times[::-1].copy(), plan.positions, plan.velocities, NAMES)
    with pytest.raises(ExecutionError):
        build_execution_trajectory(plan.positions[0], bad, 1.0, DQ_MAX, ExecutorParams())


# --- simulated executions ------------------------------------------------------------------------
class Sim:
    """A simulated graph: a driver that follows the command (or not) and a monitor heartbeat."""

    def __init__(self, params=None, scale=1.0, q_offset=None):
        self.params = params or ExecutorParams(min_approach_duration=0.2, goal_time_tolerance=0.5)
        self.plan = make_plan()
        q_now = self.plan.positions[0] + (0.0 if q_offset is None else q_offset)
        self.traj = build_execution_trajectory(q_now, self.plan, scale, DQ_MAX, self.params)
        self.sup = ExecutionSupervisor(self.traj, self.params)
        self.t0 = 100.0
        self.sup.start(self.t0)
        self.driver_dead_at = math.inf
        self.monitor_dead_at = math.inf
        self.state_at = []           # (time, safety state)
        self.freeze_at = math.inf    # driver stops following (holds) from then on
        self.q_bias = np.zeros(7)
        self.cancel_at = math.inf
        self.holds = []

    def safety(self, t):
        state = SafetyState.OK
        for since, s in self.state_at:
            if t >= since:
                state = s
        return state

    def observe(self, t):
        last_driver = min(t, self.driver_dead_at)
        last_monitor = min(t, self.monitor_dead_at)
        follow = min(last_driver, self.freeze_at) - self.t0
        q, dq = self.traj.sample(follow)
        if t > self.freeze_at:
            dq = np.zeros(7)
        return Observation(now=t, driver_age=t - last_driver, q=q + self.q_bias, dq=dq,
                           monitor_age=t - last_monitor, safety_state=self.safety(last_monitor),
                           safety_reason='test', cancel_requested=t >= self.cancel_at)

    def run(self, until=None):
        period = self.params.supervise_period
        t = self.t0
        end = self.t0 + (until if until is not None else self.traj.duration + 5.0)
        while t <= end:
            d = self.sup.step(self.observe(t))
            if d.send_hold:
                self.holds.append(t)
            if d.done:
                return t, d
            t += period
        return t, None


def test_perfect_following_succeeds_at_the_end():
    sim = Sim(scale=0.5)
    t, d = sim.run()
    assert d is not None and d.success and d.code == 'SUCCESS'
    assert t - sim.t0 >= sim.traj.duration
    assert t - sim.t0 <= sim.traj.duration + 2 * sim.params.supervise_period
    assert sim.holds == []


def run_until_cause(sim, cause_time):
    t, d = sim.run()
    assert d is not None and d.done
    return t - (sim.t0 + cause_time), d


def test_monitor_death_aborts_with_no_monitor_within_timeout_plus_a_tick():
    sim = Sim()
    sim.monitor_dead_at = sim.t0 + 0.4 * sim.traj.duration
    delay, d = run_until_cause(sim, 0.4 * sim.traj.duration)
    assert d.code == 'NO_MONITOR' and d.send_hold
    # seen stale at one tick, confirmed at the next
    assert sim.params.monitor_timeout <= delay <= sim.params.monitor_timeout + 2 * sim.params.supervise_period + 1e-9
    assert len(sim.holds) == 1


def test_driver_death_aborts_with_driver_stale():
    sim = Sim()
    sim.driver_dead_at = sim.t0 + 0.5 * sim.traj.duration
    delay, d = run_until_cause(sim, 0.5 * sim.traj.duration)
    assert d.code == 'DRIVER_STALE'
    assert delay <= sim.params.driver_timeout + 2 * sim.params.supervise_period + 1e-9


def test_driver_death_seen_first_as_monitor_fault_is_reported_as_driver_stale():
    # The monitor faults on stale data 30 ms after the driver died, before the executor's own
    # 100 ms timeout: the hold goes out at once, the code names the dead driver.
    sim = Sim()
    t_dead = 0.5 * sim.traj.duration
    sim.driver_dead_at = sim.t0 + t_dead
    sim.state_at = [(sim.t0 + t_dead + 0.03, SafetyState.FAULT)]
    delay, d = run_until_cause(sim, t_dead)
    assert d.code == 'DRIVER_STALE' and 'FAULT' in d.message
    assert sim.holds[0] - (sim.t0 + t_dead) <= 0.03 + sim.params.supervise_period + 1e-9
    assert len(sim.holds) == 1 and not d.send_hold
    assert delay <= sim.params.driver_timeout + 2 * sim.params.supervise_period + 1e-9


def test_monitor_fault_with_live_driver_is_safety_fault_after_hold():
    sim = Sim()
    t_fault = 0.3 * sim.traj.duration
    sim.state_at = [(sim.t0 + t_fault, SafetyState.FAULT)]
    delay, d = run_until_cause(sim, t_fault)
    assert d.code == 'SAFETY_FAULT'
    assert sim.holds[0] - (sim.t0 + t_fault) <= sim.params.supervise_period + 1e-9
    # one tick to see the FAULT, the driver grace, one more tick to decide
    assert delay <= sim.params.driver_timeout + 2 * sim.params.supervise_period + 1e-9


@pytest.mark.parametrize('state,code', [(SafetyState.STOP, 'SAFETY_STOP')])
def test_safety_stop_aborts_on_the_next_tick(state, code):
    sim = Sim()
    sim.state_at = [(sim.t0 + 0.5, SafetyState.WARN), (sim.t0 + 1.0, state)]
    delay, d = run_until_cause(sim, 1.0)
    assert d.code == code and d.send_hold
    assert 0.0 <= delay <= sim.params.supervise_period + 1e-9


def test_warn_does_not_stop():
    sim = Sim()
    sim.state_at = [(sim.t0 + 0.1, SafetyState.WARN)]
    _, d = sim.run()
    assert d.success


def test_cancel_holds_and_ends_canceled():
    sim = Sim()
    sim.cancel_at = sim.t0 + 0.5
    delay, d = run_until_cause(sim, 0.5)
    assert d.code == 'CANCELED' and d.send_hold and delay <= sim.params.supervise_period + 1e-9


def test_a_robot_that_stops_following_is_a_tracking_error():
    sim = Sim()
    sim.freeze_at = sim.t0 + sim.traj.approach_duration + 0.1
    _, d = sim.run()
    assert d.code == 'TRACKING_ERROR' and d.send_hold
    assert 'off the commanded trajectory' in d.message or 'goal not reached' in d.message


def test_goal_missed_by_more_than_the_tolerance_is_a_tracking_error():
    sim = Sim()
    sim.q_bias = np.full(7, 0.05)   # within the path tolerance, outside the goal tolerance
    t, d = sim.run()
    assert d.code == 'TRACKING_ERROR' and 'goal not reached' in d.message
    assert t - sim.t0 > sim.traj.duration + sim.params.goal_time_tolerance


def test_non_finite_joints_fault():
    sim = Sim()
    sim.q_bias = np.full(7, math.nan)
    _, d = sim.run()
    assert d.code == 'SAFETY_FAULT'


def test_a_non_finite_joint_velocity_is_a_fault_not_a_pass():
    """Issue 21, I10: a NaN speed compares False both ways; it must stop the run at once as a
    SAFETY_FAULT, not run on until the goal check fails or, worse, pass a rest check."""
    sim = Sim()
    observe = sim.observe

    def nan_velocity(t):
        obs = observe(t)
        if t - sim.t0 >= 0.5:
            obs.dq = obs.dq.copy()
            obs.dq[3] = math.nan
        return obs
    sim.observe = nan_velocity
    t, d = sim.run()
    assert d is not None and d.code == 'SAFETY_FAULT' and 'velocities' in d.message
    assert t - sim.t0 <= 0.5 + sim.params.supervise_period + 1e-9 and d.send_hold


def test_decision_is_final_and_min_margin_is_the_lowest_seen():
    sim = Sim()
    for m in (0.8, 0.35, math.nan, 0.6):
        sim.sup.note_margin(m)
    assert sim.sup.min_margin == 0.35
    sim.monitor_dead_at = sim.t0
    _, d = sim.run()
    again = sim.sup.step(sim.observe(sim.t0 + 50))
    assert again.done and again.code == d.code and not again.send_hold


def test_preflight_refusals():
    params = ExecutorParams()
    q = np.zeros(7)
    ok = Observation(now=0.0, driver_age=0.001, q=q, dq=q, monitor_age=0.05, safety_state=SafetyState.OK)
    preflight(ok, params)
    cases = [
        (dict(safety_state=None, monitor_age=math.inf), 'NO_MONITOR'),
        (dict(monitor_age=params.monitor_timeout * 1.5), 'NO_MONITOR'),
        (dict(safety_state=SafetyState.STOP), 'SAFETY_STOP'),
        (dict(safety_state=SafetyState.FAULT), 'SAFETY_FAULT'),
        (dict(driver_age=params.driver_timeout * 2), 'DRIVER_STALE'),
        (dict(q=None, driver_age=math.inf), 'DRIVER_STALE'),
        (dict(q=np.full(7, math.nan)), 'SAFETY_FAULT'),
        (dict(dq=np.array([0.0] * 6 + [math.nan])), 'SAFETY_FAULT'),   # issue 21, I10
        (dict(dq=np.full(7, math.inf)), 'SAFETY_FAULT'),
    ]
    for change, code in cases:
        obs = Observation(**{**ok.__dict__, **change})
        with pytest.raises(ExecutionError) as err:
            preflight(obs, params)
        assert err.value.code == code, (change, err.value)


def test_a_single_stale_look_is_not_enough():
    """One tick that sees old data (the executor itself was descheduled) does not abort."""
    sim = Sim()
    t_blip = sim.t0 + 1.0
    observe = sim.observe

    def blip(t):
        obs = observe(t)
        if abs(t - t_blip) < 0.5 * sim.params.supervise_period:
            obs.driver_age = obs.monitor_age = 1.0
        return obs
    sim.observe = blip
    _, d = sim.run()
    assert d.success, d.message


def test_hold_is_a_constant_deceleration_without_reversal():
    q = np.array([0.1, -0.5, 0.3, -2.0, 0.0, 1.5, 0.7])
    v = np.array([0.4, -0.2, 0.0, 0.1, -0.5, 0.05, 0.3])
    age, T = 0.015, 0.1
    target = hold_target(q, v, age, T)
    # The driver blends from where the robot is now, moving at v, to the target at rest.
    start = q + v * age
    ts = np.linspace(0.0, T, 51)
    pos, vel = zip(*[_hermite(start, target, v, np.zeros(7), T, t / T) for t in ts])
    pos, vel = np.array(pos), np.array(vel)
    np.testing.assert_allclose(vel[-1], 0.0, atol=1e-12)
    np.testing.assert_allclose(pos[-1], target)
    acc = np.diff(vel, axis=0) / np.diff(ts)[:, None]
    np.testing.assert_allclose(acc, np.broadcast_to(-v / T, acc.shape), atol=1e-9)   # constant v/T
    assert np.all(np.diff(pos, axis=0) * np.sign(v) >= -1e-15)    # never turns back
    lo, hi = q - 0.01, q + 0.01
    assert np.all(hold_target(q, v, age, T, lo, hi) <= hi) and np.all(hold_target(q, v, age, T, lo, hi) >= lo)
    np.testing.assert_allclose(hold_target(q, None, age, T), q)
    np.testing.assert_allclose(hold_target(q, v, 5.0, T), q + v * 1.5 * T)   # stale: capped


# --- rule 5: the operator deadman -------------------------------------------------------------------
class DeadmanSim(Sim):
    """A Sim whose goal has an operator deadman; the operator's heartbeats stop at ``lost_at``."""

    def __init__(self, deadman_timeout=1.0, **kwargs):
        super().__init__(**kwargs)
        self.sup = ExecutionSupervisor(self.traj, self.params, deadman_timeout)
        self.sup.start(self.t0)
        self.lost_at = math.inf
        self.beat_period = 0.1

    def observe(self, t):
        obs = super().observe(t)
        last = min(t, self.lost_at)
        last -= (last - self.t0) % self.beat_period      # beats arrive every beat_period
        obs.operator_age = t - last
        return obs


def test_lost_operator_holds_within_the_deadman_timeout_plus_two_ticks():
    sim = DeadmanSim(deadman_timeout=1.0)
    t_lost = 0.3 * sim.traj.duration
    sim.lost_at = sim.t0 + t_lost
    delay, d = run_until_cause(sim, t_lost)
    assert d.code == 'OPERATOR_LOST' and d.send_hold and 'operator presence lost' in d.message
    assert 1.0 <= delay <= 1.0 + 2 * sim.params.supervise_period + 1e-9
    assert len(sim.holds) == 1


def test_live_operator_heartbeats_do_not_stop_the_run():
    sim = DeadmanSim(deadman_timeout=0.25)
    _, d = sim.run()
    assert d.success, d.message


def test_without_a_deadman_an_old_operator_age_is_ignored():
    """The CLI's goals: no deadman timeout, so no operator rule, whatever the age says."""
    sim = Sim()
    observe = sim.observe

    def no_operator(t):
        obs = observe(t)
        obs.operator_age = math.inf
        return obs
    sim.observe = no_operator
    _, d = sim.run()
    assert d.success


def test_monitor_stop_wins_over_a_lost_operator_at_the_same_tick():
    """Rule 2 (STOP) comes before rule 5: the code names the monitor's STOP."""
    sim = DeadmanSim(deadman_timeout=0.2)
    sim.lost_at = sim.t0
    sim.state_at = [(sim.t0 + 0.3, SafetyState.STOP)]
    first = sim.sup.step(sim.observe(sim.t0 + 0.28))      # operator stale, not yet confirmed
    assert not first.done
    assert sim.sup.step(sim.observe(sim.t0 + 0.3)).code == 'SAFETY_STOP'


def test_deadman_preflight_and_timeout_resolution():
    params = ExecutorParams()
    q = np.zeros(7)
    ok = Observation(now=0.0, driver_age=0.001, q=q, dq=q, monitor_age=0.05, safety_state=SafetyState.OK,
                     operator_age=0.05)
    preflight(ok, params, deadman_timeout=1.0)
    for age in (math.inf, 1.5):
        with pytest.raises(ExecutionError) as err:
            preflight(Observation(**{**ok.__dict__, 'operator_age': age}), params, deadman_timeout=1.0)
        assert err.value.code == 'OPERATOR_LOST'
    preflight(Observation(**{**ok.__dict__, 'operator_age': math.inf}), params)  # no deadman: fine
    assert params.resolve_deadman_timeout(0.0) == params.deadman_timeout == 1.0
    assert params.resolve_deadman_timeout(0.5) == 0.5
    for bad in (-0.1, math.nan, math.inf, params.max_deadman_timeout + 1):
        with pytest.raises(ExecutionError) as err:
            params.resolve_deadman_timeout(bad)
        assert err.value.code == 'INVALID_ARGUMENT'
    with pytest.raises(ExecutionError):
        ExecutorParams(deadman_timeout=20.0).validate()
