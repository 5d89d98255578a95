"""Stateful property-based testing of the safety chain: a Hypothesis machine over the harness.

Each generated sequence starts a fresh :class:`~.lockstep.Lockstep` (optionally with the plan
already published, as after ``operator robot-plan``) and applies rules in a random order:

- operator commands: plan (``plan_robot_motion``), execute, cancel, STOP, Reset,
  ``start_recovery`` / ``end_recovery`` called directly, resume, retreat, release, the operator's
  deadman present or lost;
- the driver's fault injection (``faults.*``: NaN torques, frozen / delayed / out-of-order
  stamps, no Jacobian, a mismatched Jacobian stamp, silence, the user stop) and load changes
  (``load.*``: segment masses, an axial push);
- faults of the wires between the cores: a blind monitor, a dead monitor, NaN joint velocities;
- time: advance N ms (N ticks of the 1 kHz clock).

After every rule the :class:`~.invariants.InvariantChecker` checks the invariants. In ``raise``
mode (the test suite) a violation of an invariant in ``strict`` fails the sequence, which
Hypothesis then shrinks; every violation is counted by invariant in :class:`MachineStats`, and
in ``count`` mode (``safety_fuzz``) nothing fails.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Callable, List, Optional, Tuple

from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, rule

from .invariants import INVARIANTS, InvariantChecker, Violation
from .lockstep import Lockstep

__all__ = ['MachineStats', 'MachineConfig', 'SafetyChainMachine', 'make_machine']

_TICKS = (1, 5, 20, 60, 150, 400)
_DRIVER_FAULTS = {
    'nan_tau': (False, True),
    'freeze_stamp': (False, True),
    'out_of_order': (False, True),
    'drop_jacobian': (False, True),
    'silence': (False, True),
    'user_stop': (False, True),
    'stamp_delay_ms': (0.0, 30.0, 400.0),
    'jacobian_stamp_offset_ms': (0.0, 3.0),
}
_LOADS = {
    'upper_mass': (5.0, 12.0, 30.0),
    'fore_mass': (3.0, 8.0, 20.0),
    'axial_push': (0.0, 300.0, 900.0, -300.0),
}
_WIRES = ('blind_monitor', 'monitor_dead', 'nan_dq')


@dataclass
class MachineStats:
    """What the runs did: sequences, steps, invariant checks, violations by invariant.

    ``first`` keeps, per invariant, the first violation and the steps of its sequence.
    """

    sequences: int = 0
    steps: int = 0
    checks: int = 0
    ticks: int = 0
    violations: Counter = field(default_factory=Counter)
    outcomes: Counter = field(default_factory=Counter)   # 'kind:CODE' of every goal that ended
    first: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {'sequences': self.sequences, 'steps': self.steps, 'invariant_checks': self.checks,
                'ticks': self.ticks, 'violations': sum(self.violations.values()),
                'violations_by_invariant': {k: self.violations.get(k, 0) for k in INVARIANTS},
                'goal_outcomes': dict(sorted(self.outcomes.items()))}


@dataclass
class MachineConfig:
    """How the machine runs.

    Attributes
    ----------
    make_harness : a fresh Lockstep per sequence
    strict : invariants whose violation fails the sequence (``raise`` mode)
    mode : 'raise' or 'count'
    stats : where the counts go
    """

    make_harness: Callable[[], Lockstep]
    strict: Tuple[str, ...] = INVARIANTS
    mode: str = 'raise'
    stats: MachineStats = field(default_factory=MachineStats)


class InvariantViolationError(AssertionError):
    """A strict invariant broke; the message holds the sequence's steps and recent events."""


class SafetyChainMachine(RuleBasedStateMachine):
    """Rules over one lockstep harness (module docstring)."""

    def __init__(self, config: MachineConfig) -> None:
        super().__init__()
        self.config = config
        self.h: Optional[Lockstep] = None
        self.checker = InvariantChecker()
        self.trace: List[str] = []
        self.seen: set = set()
        config.stats.sequences += 1

    # ---------------------------------------------------------------------- bookkeeping
    def _do(self, text: str, action: Callable[[], object]) -> None:
        self.trace.append(text)
        self.config.stats.steps += 1
        before = self.h.ticks
        action()
        self.config.stats.ticks += self.h.ticks - before

    def teardown(self) -> None:
        if self.h is not None:
            for _, kind, code, _message, _goal in self.h.ledger.outcomes:
                self.config.stats.outcomes[f'{kind}:{code}'] += 1
        self.h = None

    @initialize(planned=st.booleans(), seed=st.integers(0, 3))
    def start(self, planned: bool, seed: int) -> None:
        self.h = self.config.make_harness(seed)
        self.trace.append(f'harness(seed={seed})')
        if planned:
            self._do('plan_robot_motion(); advance(20)',
                     lambda: (self.h.plan_robot_motion(), self.h.advance(20)))

    @invariant()
    def invariants_hold(self) -> None:
        if self.h is None:
            return
        cfg = self.config
        before = self.checker.checks
        found: List[Violation] = self.checker.check(self.h)
        cfg.stats.checks += self.checker.checks - before
        for v in found:
            cfg.stats.violations[v.invariant] += 1
            if v.invariant not in cfg.stats.first:
                cfg.stats.first[v.invariant] = {'violation': str(v), 'steps': list(self.trace)}
        strict = [v for v in found if v.invariant in cfg.strict]
        if strict and cfg.mode == 'raise':
            events = '\n    '.join(list(self.h.events)[-15:])
            raise InvariantViolationError('; '.join(map(str, strict)) + '\n  steps:\n    '
                                    + '\n    '.join(self.trace) + '\n  events:\n    ' + events)

    # ---------------------------------------------------------------------- operator
    @rule()
    def plan(self) -> None:
        self._do('plan_robot_motion()', self.h.plan_robot_motion)

    @rule(deadman=st.booleans(), scale=st.sampled_from((0.0, 0.5)))
    def execute(self, deadman: bool, scale: float) -> None:
        self._do(f'execute(deadman={deadman}, speed_scale={scale})',
                 lambda: self.h.start_goal('execute', deadman=deadman, speed_scale=scale))

    @rule(kind=st.sampled_from(('retreat', 'resume', 'release')), deadman=st.booleans())
    def recovery(self, kind: str, deadman: bool) -> None:
        self._do(f'{kind}(deadman={deadman})',
                 lambda: self.h.start_goal(kind, deadman=deadman))

    @rule()
    def cancel(self) -> None:
        self._do('cancel()', self.h.cancel)

    @rule(service=st.sampled_from(('stop', 'reset', 'reset', 'start_recovery', 'end_recovery')))
    def monitor_service(self, service: str) -> None:
        self._do(f'monitor.{service}()', lambda: self.h.monitor_service(service))

    @rule(present=st.booleans())
    def operator(self, present: bool) -> None:
        def act():
            self.h.operator_present = present
        self._do(f'operator_present = {present}', act)

    # ---------------------------------------------------------------------- faults and loads
    @rule(data=st.data())
    def driver_fault(self, data) -> None:
        name = data.draw(st.sampled_from(sorted(_DRIVER_FAULTS)), label='fault')
        value = data.draw(st.sampled_from(_DRIVER_FAULTS[name]), label='value')
        self._do(f'set_faults({name}={value!r})', lambda: self.h.set_faults(**{name: value}))

    @rule(data=st.data())
    def load(self, data) -> None:
        name = data.draw(st.sampled_from(sorted(_LOADS)), label='load')
        value = data.draw(st.sampled_from(_LOADS[name]), label='value')
        self._do(f'set_load({name}={value!r})', lambda: self.h.set_load(**{name: value}))

    @rule(wire=st.sampled_from(_WIRES), on=st.booleans())
    def wire_fault(self, wire: str, on: bool) -> None:
        self._do(f'wire.{wire} = {on}', lambda: setattr(self.h.wire, wire, on))

    # ---------------------------------------------------------------------- time
    @rule(ms=st.sampled_from(_TICKS))
    def advance(self, ms: int) -> None:
        self._do(f'advance({ms})', lambda: self.h.advance(ms))


def make_machine(config: MachineConfig) -> Callable[[], SafetyChainMachine]:
    """A factory for ``hypothesis.stateful.run_state_machine_as_test``."""
    return lambda: SafetyChainMachine(config)
