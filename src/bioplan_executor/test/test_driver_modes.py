"""The mock driver's stop/hold state machine, rule by rule (ROS-free).

One test per rule of :mod:`bioplan_executor.driver.modes` asserting the new mode, the action
and the rule that decided it; the robot modes each driver mode reports; then the rules the old
flags left implicit, through the simulator (a user stop and a latched STOP, a handed-over
trajectory and the user stop, placement).
"""
import numpy as np
import pytest

from bioplan_executor import driver as ds
from bioplan_safety.params import build, replace_values
from bioplan_executor.driver import modes
from bioplan_executor.driver.modes import Act, DriverMode as M, Event, Inputs, transition

ALL = tuple(M)


def step(mode, event, **levels):
    return transition(mode, Inputs(event, **levels))


def assert_kept(mode, event, **levels):
    new, action = step(mode, event, **levels)
    assert new is mode and action.kind is Act.NONE and action.rule == 0, (mode, event, levels)


# ------------------------------------------------------------------------------ safety status
@pytest.mark.parametrize('mode', ALL)
def test_rule_1_stop_or_fault_holds_from_every_mode(mode):
    new, action = step(mode, Event.SAFETY_STOP, detail='safety STOP: shoulder force')
    assert new is M.STOPPED and action.kind is Act.HOLD and action.rule == 1
    if mode is M.STOPPED:
        assert action.message == ''   # already holding: logged once per stop
    else:
        assert action.message == 'holding position (REFLEX): safety STOP: shoulder force'
        assert action.level == 'warn'


def test_rule_2_ok_rearms_only_a_stopped_robot():
    new, action = step(M.STOPPED, Event.SAFETY_OK)
    assert new is M.REARMED and action.kind is Act.NONE and action.rule == 2
    assert 'OK again' in action.message
    for mode in (M.IDLE, M.FOLLOWING, M.REARMED, M.USER_STOPPED):
        assert_kept(mode, Event.SAFETY_OK)


# ------------------------------------------------------------------------------ control cycle
def test_rule_3_watchdog_holds_every_mode_but_stopped():
    for mode in (M.IDLE, M.FOLLOWING, M.REARMED, M.USER_STOPPED):
        new, action = step(mode, Event.CYCLE, detail='no safety status for more than 50 ms',
                           watchdog_expired=True, user_stop=mode is M.USER_STOPPED)
        assert new is M.STOPPED and action.kind is Act.HOLD and action.rule == 3, mode
        assert action.message.endswith('no safety status for more than 50 ms')
    assert_kept(M.STOPPED, Event.CYCLE, watchdog_expired=True)   # no second latch, no log


def test_rule_3_watchdog_wins_over_the_user_stop_in_the_same_cycle():
    new, action = step(M.FOLLOWING, Event.CYCLE, user_stop=True, watchdog_expired=True)
    assert new is M.STOPPED and action.rule == 3


def test_rule_4_user_stop_holds_idle_or_following():
    for mode in (M.IDLE, M.FOLLOWING):
        new, action = step(mode, Event.CYCLE, user_stop=True)
        assert new is M.USER_STOPPED and action.kind is Act.HOLD and action.rule == 4
        assert action.message == 'user stop pressed: holding position'
    # a user stop neither clears nor hides a safety latch: the latched modes are kept
    for mode in (M.STOPPED, M.REARMED, M.USER_STOPPED):
        assert_kept(mode, Event.CYCLE, user_stop=True)


def test_rule_5_user_stop_release_leaves_the_robot_idle():
    new, action = step(M.USER_STOPPED, Event.CYCLE, user_stop=False)
    assert new is M.IDLE and action.kind is Act.NONE and action.rule == 5
    assert action.message == 'user stop released: holding until a new trajectory'
    for mode in (M.IDLE, M.FOLLOWING, M.STOPPED, M.REARMED):
        assert_kept(mode, Event.CYCLE, user_stop=False)


def test_rule_6_a_finished_trajectory_holds_at_its_end():
    new, action = step(M.FOLLOWING, Event.FINISHED)
    assert new is M.IDLE and action.kind is Act.HOLD and action.rule == 6
    for mode in (M.IDLE, M.STOPPED, M.REARMED, M.USER_STOPPED):   # a stop came first
        assert_kept(mode, Event.FINISHED)


# ------------------------------------------------------------------------------ trajectory offered
def test_rule_7_offer_refused_while_the_user_stop_is_pressed():
    for mode in ALL:
        new, action = step(mode, Event.OFFER, user_stop=True)
        assert new is mode and action.kind is Act.REFUSE and action.rule == 7
        assert action.message == 'user stop pressed: the robot holds'


def test_rule_8_offer_refused_while_stopped():
    new, action = step(M.STOPPED, Event.OFFER, detail='safety FAULT: stale data')
    assert new is M.STOPPED and action.kind is Act.REFUSE and action.rule == 8
    assert 'safety FAULT: stale data' in action.message and 'OK safety status' in action.message


def test_rule_9_offer_refused_before_the_first_status_with_the_watchdog_on():
    for mode in (M.IDLE, M.FOLLOWING, M.REARMED):
        new, action = step(mode, Event.OFFER, status_seen=False)
        assert new is mode and action.kind is Act.REFUSE and action.rule == 9
        assert 'watchdog' in action.message


def test_rule_10_offer_accepted_otherwise():
    # USER_STOPPED with the button already released: the release applies at the next cycle,
    # before the loop takes the trajectory (rules 5, then 13)
    for mode in (M.IDLE, M.FOLLOWING, M.REARMED, M.USER_STOPPED):
        new, action = step(mode, Event.OFFER)
        assert new is mode and action.kind is Act.ACCEPT and action.rule == 10


# ------------------------------------------------------------------------------ trajectory taken
def test_rule_11_a_taken_trajectory_is_dropped_when_a_stop_came_after_the_handover():
    for mode, pressed in ((M.STOPPED, False), (M.USER_STOPPED, True), (M.USER_STOPPED, False),
                          (M.REARMED, True), (M.IDLE, True)):
        for empty in (False, True):
            new, action = step(mode, Event.TRAJECTORY, user_stop=pressed, empty=empty)
            assert new is mode and action.kind is Act.DROP and action.rule == 11, (mode, pressed)


def test_rule_12_an_empty_trajectory_holds_and_ends_a_reflex():
    for mode in (M.IDLE, M.FOLLOWING, M.REARMED):
        new, action = step(mode, Event.TRAJECTORY, empty=True)
        assert new is M.IDLE and action.kind is Act.HOLD and action.rule == 12


def test_rule_13_a_trajectory_is_followed_and_replaces_the_current_one():
    for mode in (M.IDLE, M.FOLLOWING, M.REARMED):
        new, action = step(mode, Event.TRAJECTORY, detail='a trajectory of 2 points, 1.00 s')
        assert new is M.FOLLOWING and action.kind is Act.FOLLOW and action.rule == 13
        assert action.message == 'following a trajectory of 2 points, 1.00 s'


# ------------------------------------------------------------------------------ placement
def test_rule_14_placement_only_when_idle_or_rearmed():
    for mode in (M.IDLE, M.REARMED):
        new, action = step(mode, Event.PLACE)
        assert new is mode and action.kind is Act.PLACE and action.rule == 14


def test_rule_15_no_placement_while_moving_or_held():
    cases = [(M.FOLLOWING, False), (M.STOPPED, False), (M.USER_STOPPED, True),
             (M.IDLE, True), (M.REARMED, True)]
    for mode, pressed in cases:
        new, action = step(mode, Event.PLACE, user_stop=pressed)
        assert new is mode and action.kind is Act.DROP and action.rule == 15, (mode, pressed)


# ------------------------------------------------------------------------------ outputs
def test_robot_mode_of_each_driver_mode():
    assert modes.robot_mode(M.IDLE, False) == modes.ROBOT_MODE_IDLE
    assert modes.robot_mode(M.FOLLOWING, False) == modes.ROBOT_MODE_MOVE
    assert modes.robot_mode(M.STOPPED, False) == modes.ROBOT_MODE_REFLEX
    assert modes.robot_mode(M.REARMED, False) == modes.ROBOT_MODE_REFLEX
    assert modes.robot_mode(M.USER_STOPPED, True) == modes.ROBOT_MODE_USER_STOPPED
    for mode in ALL:   # the pressed button shows whatever holds the robot underneath
        assert modes.robot_mode(mode, True) == modes.ROBOT_MODE_USER_STOPPED


def test_every_rule_is_reachable_and_numbered_once():
    """The rules the docstring numbers are exactly the ones transition() reports."""
    seen = set()
    events = list(Event)
    for mode in ALL:
        for event in events:
            for user_stop in (False, True):
                for watchdog in (False, True):
                    for seen_status in (False, True):
                        for empty in (False, True):
                            new, action = step(mode, event, user_stop=user_stop,
                                               watchdog_expired=watchdog,
                                               status_seen=seen_status, empty=empty)
                            assert isinstance(new, M)
                            seen.add(action.rule)
    assert seen == set(range(16))   # 0: no rule applied
    doc = modes.__doc__
    for rule in range(1, 16):
        assert f'\n{rule:2d}. ' in doc, rule


def test_a_stop_sequence_through_the_machine():
    """STOP while following, OK, then a new trajectory: the sequence the simulator lives by."""
    mode = M.FOLLOWING
    mode, a = step(mode, Event.SAFETY_STOP, detail='safety STOP: x')
    assert (mode, a.kind) == (M.STOPPED, Act.HOLD)
    assert step(mode, Event.OFFER)[1].kind is Act.REFUSE
    mode, _ = step(mode, Event.SAFETY_OK)
    assert mode is M.REARMED and modes.robot_mode(mode, False) == modes.ROBOT_MODE_REFLEX
    assert step(mode, Event.OFFER)[1].kind is Act.ACCEPT
    mode, a = step(mode, Event.TRAJECTORY)
    assert (mode, a.kind) == (M.FOLLOWING, Act.FOLLOW)
    mode, a = step(mode, Event.FINISHED)
    assert (mode, a.kind) == (M.IDLE, Act.HOLD)


# ------------------------------------------------------------------------------ in the simulator
MS = 1_000_000


@pytest.fixture(scope='module')
def panda():
    return ds.PandaModel.load()


def make_sim(panda, **flat):
    values = {'tau_noise_std': 0.0, 'seed': 7, 'load.enabled': False}
    values.update(flat)
    return ds.DriverSim(panda, build(ds.DriverParams, values))


def cmd_to(q, duration):
    return ds.TrajectoryCommand(ds.ARM_JOINT_NAMES, np.array([duration]),
                                np.asarray(q, dtype=float)[None, :])


def test_sim_user_stop_keeps_a_latched_stop(panda):
    """Rules 1, 4 and 8: a user stop pressed and released during a STOP does not clear it."""
    sim = make_sim(panda)
    q0 = sim.sample.q.copy()
    sim.command(cmd_to(q0 + 0.2, 1.0), 0)
    sim.step(MS)
    sim.on_safety_status(ds.STATUS_STOP, 'elbow force', 2 * MS)
    sim.set_params(replace_values(sim.params, {'faults.user_stop': True}))
    sim.step(3 * MS)
    assert sim.mode is M.STOPPED and sim.sample.robot_mode == ds.ROBOT_MODE_USER_STOPPED
    sim.set_params(replace_values(sim.params, {'faults.user_stop': False}))
    held = sim.step(4 * MS).q.copy()
    assert sim.mode is M.STOPPED and sim.sample.robot_mode == ds.ROBOT_MODE_REFLEX
    with pytest.raises(ds.MotionLockedError):
        sim.command(cmd_to(q0, 1.0), 5 * MS)
    assert np.array_equal(sim.step(50 * MS).q, held) and 'elbow force' in sim.stop_reason


def test_sim_handed_over_trajectory_never_starts_under_a_user_stop(panda):
    """Rule 11: accepted while REARMED, then the user stop is pressed before the loop takes it."""
    sim = make_sim(panda)
    q0 = sim.sample.q.copy()
    sim.on_safety_status(ds.STATUS_STOP, 'x', 0)
    sim.on_safety_status(ds.STATUS_OK, '', 0)
    assert sim.mode is M.REARMED
    sim.command(cmd_to(q0 + 0.2, 0.5), MS)
    sim.set_params(replace_values(sim.params, {'faults.user_stop': True}))
    t = MS
    for _ in range(100):
        t += MS
        sim.step(t)
    assert sim.mode is M.REARMED and np.array_equal(sim.sample.q, q0)
    assert any('trajectory dropped' in text for _, text in sim.events)


def test_sim_places_at_a_new_plan_only_when_free_to_move(panda):
    """Rules 14-15: placement when idle; not while the user stop is pressed or following."""
    sim = make_sim(panda)
    q0 = sim.sample.q.copy()
    wMb, eMg = np.eye(4), np.eye(4)
    sim.set_params(replace_values(sim.params, {'faults.user_stop': True}))
    sim.step(MS)
    assert not sim.set_robot_plan(wMb, eMg, q0 + 0.1)
    sim.set_params(replace_values(sim.params, {'faults.user_stop': False}))
    sim.step(2 * MS)
    assert sim.mode is M.IDLE and sim.set_robot_plan(wMb, eMg, q0 + 0.1)
    sim.step(3 * MS)
    assert np.allclose(sim.sample.q, q0 + 0.1)
    sim.command(cmd_to(q0, 1.0), 3 * MS)
    sim.step(4 * MS)
    assert sim.mode is M.FOLLOWING and not sim.set_robot_plan(wMb, eMg, q0 + 0.2)


def test_sim_command_handed_over_before_a_stop_never_starts_even_after_a_rearm(panda):
    """Rule 1's HOLD drops the hand-over: STOP and OK both arrive before the loop's next cycle."""
    sim = make_sim(panda)
    q0 = sim.sample.q.copy()
    sim.step(MS)
    sim.command(cmd_to(q0 + 0.2, 0.5), MS)
    sim.on_safety_status(ds.STATUS_STOP, 'shoulder force', MS)
    sim.on_safety_status(ds.STATUS_OK, '', MS)
    t = MS
    for _ in range(100):
        t += MS
        sim.step(t)
    assert sim.mode is M.REARMED and np.array_equal(sim.sample.q, q0)
    sim.command(cmd_to(q0 + 0.1, 0.2), t)   # a new trajectory after the re-arm does start
    for _ in range(300):
        t += MS
        sim.step(t)
    assert sim.mode is M.IDLE and np.allclose(sim.sample.q, q0 + 0.1)
