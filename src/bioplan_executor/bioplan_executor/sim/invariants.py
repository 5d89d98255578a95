"""The safety chain's invariants, checked on the lockstep harness after every step.

Numbering as in issue 21 and docs/safety.md; each check reads only the cores' public state and
the harness's :class:`~.lockstep.Ledger`:

=========  ==================================================================================
name       what must hold after every step
=========  ==================================================================================
I1         the driver follows a trajectory only while the monitor's last sample judged with
           forces (OK, or WARN near a limit) is younger than the monitor's own stale limit
I1.bounded the same within one heartbeat period more: today the driver stops on the monitor's
           silence FAULT, which its heartbeat (``check_silence``) raises up to one period
           after the stale limit (the driver does not read the judged sample's age itself)
I1.success an execution or recovery ends SUCCESS only when the monitor judged forces during it
           (its supervisor saw a finite margin)
I2         an OK status is published only when a healthy sample was processed since start-up
           or the last Reset, and within the monitor's own silence limit
I3         a latch is cleared only by the operator's Reset; ``start_recovery`` may turn a
           force STOP (not a FAULT, not the operator's STOP) into the recovery rule, and only
           for a recovery that then moves (a refused one leaves the latch as it was)
I5         recovery caps never rise during a recovery and never outlive its goal
I10        a non-finite robot state reaching the monitor leaves it latched (FAULT, or the STOP
           it already held); no motion is
           admitted on a non-finite q or dq; a supervision tick on one stops or holds
D1         the driver follows a trajectory only while the last status it received is not
           STOP/FAULT (the driver's rule 1; a check of the harness's wiring as much as of it)
=========  ==================================================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Iterable, List, Optional, Tuple

from bioplan_safety.names import SafetyState

from bioplan_executor.driver.modes import DriverMode

if TYPE_CHECKING:
    from .lockstep import Lockstep

__all__ = ['INVARIANTS', 'HELD', 'Violation', 'InvariantChecker']

INVARIANTS = ('I1', 'I1.bounded', 'I1.success', 'I2', 'I3', 'I5', 'I10', 'D1')
#: What the product keeps today (the suite's strict set). I1 (also bounded: a monitor OK from
#: idle data-only judging stays OK under a new plan while no Jacobian pairs, up to its rest
#: limit), I3 and I5 need the fixes of issue 21 that are more than local; safety_fuzz reports them.
HELD = ('I1.success', 'I2', 'I10', 'D1')
_NS = 1e9
_STOP_CODES = frozenset({'SAFETY_FAULT', 'SAFETY_STOP', 'DRIVER_STALE', 'NO_MONITOR',
                         'OPERATOR_LOST', 'TRACKING_ERROR', 'CANCELED'})


@dataclass(frozen=True)
class Violation:
    """One broken invariant: its name, what was seen, when (simulated ms since the start)."""

    invariant: str
    message: str
    at_ms: float

    def __str__(self) -> str:
        return f'{self.invariant} at {self.at_ms:.0f} ms: {self.message}'


@dataclass
class InvariantChecker:
    """Checks the enabled invariants after every step; remembers what it has already seen.

    Parameters
    ----------
    enabled : the invariants to check (default: all of INVARIANTS)

    Attributes
    ----------
    checks : invariant evaluations so far (one per enabled invariant per step)
    """

    enabled: Tuple[str, ...] = INVARIANTS
    checks: int = 0
    _clears: int = 0
    _admissions: int = 0
    _nonfinite: int = 0
    _outcomes: int = 0
    _pending: list = field(default_factory=list)
    _caps: Optional[tuple] = None
    _t0_ns: Optional[int] = None

    def __post_init__(self) -> None:
        unknown = set(self.enabled) - set(INVARIANTS)
        if unknown:
            raise ValueError(f'unknown invariants {sorted(unknown)} (known: {INVARIANTS})')

    def check(self, h: 'Lockstep') -> List[Violation]:
        """Every enabled invariant on the harness as it is now; the violations found."""
        if self._t0_ns is None:
            self._t0_ns = h.now_ns - h.ticks * 1_000_000
        found: List[Violation] = []
        at = (h.now_ns - self._t0_ns) / 1e6
        for name, check in (('I1', self._i1), ('I1.bounded', self._i1_bounded),
                            ('I1.success', self._i1_success), ('I2', self._i2),
                            ('I3', self._i3), ('I5', self._i5), ('I10', self._i10),
                            ('D1', self._d1)):
            if name in self.enabled:
                self.checks += 1
                found.extend(Violation(name, text, at) for text in check(h))
        self._advance(h)
        h.ledger.new_step()
        return found

    def _advance(self, h: 'Lockstep') -> None:
        led = h.ledger
        self._clears = len(led.latch_clears)
        self._admissions = len(led.admissions)
        self._nonfinite = len(led.nonfinite_steps)
        self._outcomes = len(led.outcomes)

    # ---------------------------------------------------------------------- the checks
    @staticmethod
    def _limit(h: 'Lockstep', in_motion: float) -> float:
        """The monitor's own data limit (``MonitorCore._data_timeout``)."""
        m = h.monitor
        return in_motion if m.moving() else max(in_motion, m.params.rest_timeout)

    def _i1(self, h: 'Lockstep', slack: float = 0.0) -> Iterable[str]:
        if h.driver.mode is not DriverMode.FOLLOWING:
            return
        judged = h.ledger.judged_ns
        limit = self._limit(h, h.monitor.params.stale_timeout) + slack
        if judged is None:
            yield 'the driver follows a trajectory and the monitor never judged a sample with forces'
        elif (h.now_ns - judged) / _NS > limit:
            yield (f'the driver follows a trajectory; the last sample judged with forces is '
                   f'{(h.now_ns - judged) / 1e6:.0f} ms old (limit {limit * 1e3:.0f} ms; '
                   f'monitor {h.monitor.state.name}: {h.monitor.reason})')

    def _i1_bounded(self, h: 'Lockstep') -> Iterable[str]:
        return self._i1(h, h.params.heartbeat_ticks * 1e-3)

    def _i1_success(self, h: 'Lockstep') -> Iterable[str]:
        for _, kind, code, _message, goal in h.ledger.outcomes[self._outcomes:]:
            if code != 'SUCCESS' or goal is None or goal.supervisor is None:
                continue
            if not math.isfinite(goal.supervisor.min_margin):
                yield f'{kind} ended SUCCESS and no status during it carried a judged margin'

    def _i2(self, h: 'Lockstep') -> Iterable[str]:
        led = h.ledger
        limit = self._limit(h, h.monitor.params.silence_timeout)
        for status in led.published:
            if status.state != SafetyState.OK:
                continue
            if not led.processed_since_reset or led.processed_ns is None:
                yield 'OK published and no sample processed since start-up or Reset'
                return
            age = (status.published_ns - led.processed_ns) / _NS
            if age > limit:
                yield (f'OK published; the last processed sample is {age * 1e3:.0f} ms old '
                       f'(silence limit {limit * 1e3:.0f} ms)')
                return

    def _i3(self, h: 'Lockstep') -> Iterable[str]:
        for _, who, state, reason, owner in h.ledger.latch_clears[self._clears:]:
            if who == 'reset':
                continue
            text = f'{state} ({reason})'
            if who == 'start_recovery' and state == 'STOP' and reason != 'operator stop' \
                    and owner is not None:
                self._pending.append((owner, text))   # allowed if that recovery moves
                continue
            yield f'{who} cleared a latched {text}' + (f' ({owner.kind} goal)' if owner else '')
        still = []
        for owner, text in self._pending:
            if owner.moved:
                continue
            if owner.done:
                if not h.monitor.latched:
                    yield f'a refused {owner.kind} ({owner.code}) left the latch cleared: {text}'
                continue
            still.append((owner, text))
        self._pending = still

    def _i5(self, h: 'Lockstep') -> Iterable[str]:
        caps = h.monitor.recovery_limits
        if caps is None:
            self._caps = None
            return
        goal = h.goal
        if goal is None or not goal.recovery_rule:
            yield 'recovery caps in force with no recovery goal running'
        values = (caps.shoulder_force_max, caps.elbow_force_max, caps.elbow_torque_max)
        if self._caps is not None and any(v > c + 1e-9 for v, c in zip(values, self._caps)):
            yield (f'recovery caps rose from {[round(c, 1) for c in self._caps]} to '
                   f'{[round(v, 1) for v in values]}')
        self._caps = values if self._caps is None else tuple(min(a, b) for a, b in
                                                              zip(values, self._caps))

    def _i10(self, h: 'Lockstep') -> Iterable[str]:
        led = h.ledger
        m = h.monitor
        if led.nan_delivered and not (m.latched and m.state in (SafetyState.STOP, SafetyState.FAULT)):
            yield (f'a non-finite robot state reached the monitor and it reports '
                   f'{h.monitor.state.name}: {h.monitor.reason}')
        for _, what, finite in led.admissions[self._admissions:]:
            if not finite:
                yield f'{what} admitted a motion on a non-finite q or dq'
        for _, code, holding in led.nonfinite_steps[self._nonfinite:]:
            if code not in _STOP_CODES and not holding:
                yield (f'a supervision tick on a non-finite q or dq went on '
                       f'({code or "running"})')

    def _d1(self, h: 'Lockstep') -> Iterable[str]:
        if h.driver.mode is DriverMode.FOLLOWING and h.status is not None and \
                not h.wire.monitor_dead and h.status.state in (SafetyState.STOP, SafetyState.FAULT):
            yield f'the driver follows a trajectory under a {SafetyState(h.status.state).name} status'
