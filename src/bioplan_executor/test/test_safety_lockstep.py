"""The safety chain in lockstep (issue 21): the driver simulator, the monitor core and the
executor cores on one simulated 1 kHz clock, driven by Hypothesis.

The stateful test generates 2,000 sequences of operator commands, driver faults, wire faults,
load changes and time (:mod:`bioplan_executor.sim.machine`), derandomized, and checks after every
step the invariants the product keeps today (``invariants.HELD``: I1 for successes, I2, I10,
D1). I1, I3 and I5 are violated by the product as it is (issue 21); ``safety_fuzz`` reports
them, and the scenario tests below pin the known gaps so that their fixes show up here.
"""

from __future__ import annotations

import json
import math
import time

import pytest
from hypothesis import HealthCheck, settings
from hypothesis.stateful import run_state_machine_as_test

from bioplan_safety.names import SafetyState

from bioplan_executor.driver.modes import DriverMode
from bioplan_executor.sim import fuzz
from bioplan_executor.sim.invariants import HELD, INVARIANTS, InvariantChecker
from bioplan_executor.sim.lockstep import Lockstep
from bioplan_executor.sim.machine import MachineConfig, MachineStats, make_machine

SEQUENCES = 2000


@pytest.fixture
def lockstep():
    """``make(seed) -> Lockstep``: a fresh harness on the suite's profile (durations / 5)."""
    return fuzz.harness_factory('fast')


def _run(h: Lockstep, checker: InvariantChecker, ms: int) -> list:
    found = []
    for _ in range(ms):
        h.tick()
        found += checker.check(h)
    return found


def _executed(h: Lockstep, checker: InvariantChecker, **options) -> list:
    h.plan_robot_motion()
    found = _run(h, checker, 30)
    h.start_goal('execute', **options)
    found += checker.check(h)
    return found


# ------------------------------------------------------------------------------ scenarios
def test_a_plain_execution_succeeds_judged_every_tick_and_deterministic(lockstep):
    runs = []
    for _ in range(2):
        h = lockstep(0)
        checker = InvariantChecker()
        found = _executed(h, checker)
        found += _run(h, checker, 600)
        assert not found, [str(v) for v in found]
        (_, kind, code, message, goal), = h.ledger.outcomes
        assert (kind, code) == ('execute', 'SUCCESS'), message
        assert math.isfinite(goal.supervisor.min_margin) and goal.supervisor.min_margin > 0.2
        assert h.monitor.state == SafetyState.OK and h.driver.mode is DriverMode.IDLE
        assert h.ticks == 630 and checker.checks == len(INVARIANTS) * 631
        runs.append((h.driver.sample.q.tolist(), h.monitor.margin, list(h.events)))
    assert runs[0] == runs[1], 'the harness is not deterministic'


def test_a_blind_monitor_lets_nothing_move(lockstep):
    """Issue 21: the monitor's inputs remapped. It was OK forever and a run ended SUCCESS; now
    it is not ready (an unlatched FAULT): the driver holds and the executor refuses."""
    h = lockstep(0)
    h.wire.blind_monitor = True
    checker = InvariantChecker()
    found = _executed(h, checker)
    found += _run(h, checker, 300)
    assert not found, [str(v) for v in found]
    (_, _, code, message, _), = h.ledger.outcomes
    assert code == 'SAFETY_FAULT' and 'not ready' in message
    assert h.monitor.state == SafetyState.FAULT and not h.monitor.latched
    assert h.driver.mode is DriverMode.STOPPED
    # The inputs come back: the first judged sample readies the monitor without a Reset.
    h.wire.blind_monitor = False
    assert not _run(h, checker, 5) and h.monitor.state == SafetyState.OK


def test_a_nan_joint_velocity_is_refused_and_stops_a_run(lockstep):
    """I10 through the chain: a NaN speed read by the executor is a SAFETY_FAULT."""
    h = lockstep(0)
    h.wire.nan_dq = True
    checker = InvariantChecker()
    found = _executed(h, checker) + _run(h, checker, 100)
    assert h.ledger.outcomes[-1][2] == 'SAFETY_FAULT' and 'velocities' in h.ledger.outcomes[-1][3]
    h.wire.nan_dq = False
    found += _run(h, checker, 5)        # a clean robot state reaches the executor
    h.start_goal('execute')
    found += _run(h, checker, 150)
    assert h.goal is not None and h.goal.phase.name == 'RUNNING'
    h.wire.nan_dq = True
    found += _run(h, checker, 60)
    assert h.ledger.outcomes[-1][2] == 'SAFETY_FAULT', h.ledger.outcomes[-1]
    assert not [v for v in found if v.invariant in HELD], [str(v) for v in found]


def test_silence_in_motion_shows_the_known_i1_gap_of_one_heartbeat(lockstep):
    """The driver stops on the monitor's silence FAULT, raised by its heartbeat up to one period
    after the stale limit: I1 strict breaks for less than a heartbeat, I1.bounded holds. When
    the driver reads the judged sample's age itself (issue 21), this test's first assertion
    fails: move I1 into invariants.HELD then."""
    h = lockstep(0)
    checker = InvariantChecker()
    found = _executed(h, checker) + _run(h, checker, 140)
    assert h.driver.mode is DriverMode.FOLLOWING and not found
    h.set_faults(silence=True)
    found = _run(h, checker, 200)
    strict = [v for v in found if v.invariant == 'I1']
    assert strict and len(strict) < h.params.heartbeat_ticks, [str(v) for v in found]
    assert not [v for v in found if v.invariant in HELD], [str(v) for v in found]
    assert h.ledger.outcomes[-1][2] == 'DRIVER_STALE'


def test_an_idle_ok_carried_under_a_new_plan_shows_the_known_i1_gap(lockstep):
    """Found by the generated sequences: the monitor is OK from data-only judging before any
    plan; the plan arrives, the Jacobians stop, and the executor starts on that OK while no
    sample was ever judged with forces (the monitor faults only after its rest limit). When
    the monitor is not ready under a new plan until a sample is judged (issue 21), the first
    assertion fails: move I1 into invariants.HELD then."""
    h = lockstep(0)
    checker = InvariantChecker()
    found = _run(h, checker, 1)
    h.plan_robot_motion()
    h.set_faults(drop_jacobian=True)
    h.start_goal('execute')
    found += checker.check(h) + _run(h, checker, 300)
    assert 'I1' in {v.invariant for v in found}, [str(v) for v in found]
    assert not [v for v in found if v.invariant in HELD], [str(v) for v in found]
    assert h.monitor.latched and 'zero Jacobian' in h.monitor.reason


def test_the_checker_sees_a_latch_cleared_without_reset(lockstep):
    """I3 is checked (and broken today): the recovery rule clears the operator's STOP."""
    h = lockstep(0)
    checker = InvariantChecker()
    found = _executed(h, checker) + _run(h, checker, 100)
    h.monitor_service('stop')
    found += checker.check(h) + _run(h, checker, 50)
    h.monitor_service('start_recovery')
    found += checker.check(h)
    assert [v.invariant for v in found] .count('I3') == 1, [str(v) for v in found]
    h.monitor_service('stop')
    h.monitor_service('reset')
    assert 'I3' not in [v.invariant for v in checker.check(h)]


# ------------------------------------------------------------------------------ generated
def test_generated_sequences_keep_the_held_invariants(lockstep):
    stats = MachineStats()
    config = MachineConfig(lockstep, strict=HELD, mode='raise', stats=stats)
    t0 = time.perf_counter()
    run_state_machine_as_test(make_machine(config), settings=settings(
        max_examples=SEQUENCES, stateful_step_count=25, derandomize=True, deadline=None,
        database=None, suppress_health_check=list(HealthCheck), print_blob=False))
    wall = time.perf_counter() - t0
    print(f'\n{stats.sequences} sequences, {stats.steps} steps, {stats.checks} checks, '
          f'{stats.ticks} ticks in {wall:.1f} s ({stats.sequences / wall:.1f} sequences/s); '
          f'not held today: {dict(stats.violations)}; outcomes {dict(stats.outcomes)}')
    assert stats.sequences >= SEQUENCES
    assert stats.checks >= stats.steps * len(INVARIANTS)
    assert not any(stats.violations[name] for name in HELD)
    # The sequences reach what the invariants are about: runs that succeed, and runs stopped
    # by the monitor, by a stale driver and by a fault.
    codes = {key.split(':')[1] for key in stats.outcomes}
    assert {'SUCCESS', 'SAFETY_STOP', 'SAFETY_FAULT', 'DRIVER_STALE'} <= codes, stats.outcomes


def test_safety_fuzz_reports_violations_by_invariant(lockstep, tmp_path, capsys):
    report = tmp_path / 'fuzz.json'
    assert fuzz.main(['--examples', '40', '--steps', '12', '--json', str(report)]) == 0
    data = json.loads(report.read_text())
    assert data['sequences'] >= 40 and data['steps'] > 0 and data['invariant_checks'] > 0
    assert set(data['violations_by_invariant']) == set(INVARIANTS)
    assert data['violations'] == sum(data['violations_by_invariant'].values())
    for name, entry in data['found'].items():
        assert data['violations_by_invariant'][name] > 0
        assert entry['steps'] and entry['shrunk'] and name in entry['shrunk']
    out = capsys.readouterr().out
    assert 'sequences/s' in out and 'violations:' in out
