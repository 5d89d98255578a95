"""The driver's real-time loop: absolute deadlines, loop statistics, SCHED_FIFO (ROS-free).

:class:`DriverRuntime` runs the simulator's two threads: the control loop at ``rate_hz``
(absolute deadlines, not a ROS timer; :meth:`DriverSim.step` + fault injection + publish) and a
slower load worker (limb IK + reactions, :meth:`DriverSim.update_load`). The control loop only
does O(1) work per cycle; the load worker's latest wrench is re-expressed at the current TCP
every cycle.
"""

from __future__ import annotations

import ctypes
import math
import threading
import time
from typing import Callable, Optional

import numpy as np

from .faults import PublishPlan
from .limb_load import LoadState
from .sensor import RobotSample
from .sim import DriverSim

__all__ = ['LoopStats', 'PeriodicLoop', 'DriverRuntime', 'set_realtime_priority']


class LoopStats:
    """Histogram statistics of a periodic loop (cheap to record, exact to 10 us).

    Recorded per cycle: the period (time between consecutive cycle starts), the wake-up latency
    (cycle start minus its deadline) and the work time of the cycle. ``jitter`` is
    |period - nominal period|.
    """

    BIN_NS = 10_000
    N_BINS = 5_000   # 50 ms; longer values land in the last bin (and in ``max``)

    def __init__(self, nominal_period_ns: int):
        self.reset(nominal_period_ns)

    def reset(self, nominal_period_ns: Optional[int] = None) -> None:
        if nominal_period_ns is not None:
            self.nominal_ns = int(nominal_period_ns)
        self._h = {k: np.zeros(self.N_BINS, dtype=np.int64) for k in ('jitter', 'latency', 'work')}
        self._max = {k: 0 for k in self._h}
        self._sum = {k: 0 for k in self._h}
        self.cycles = 0
        self.missed = 0      # deadlines skipped because a cycle overran by more than a period
        self._last_start: Optional[int] = None
        self.started_ns = time.monotonic_ns()

    def _add(self, key: str, value_ns: int) -> None:
        value_ns = max(0, int(value_ns))
        self._h[key][min(value_ns // self.BIN_NS, self.N_BINS - 1)] += 1
        self._sum[key] += value_ns
        if value_ns > self._max[key]:
            self._max[key] = value_ns

    def record(self, start_ns: int, deadline_ns: int, end_ns: int) -> None:
        if self._last_start is not None:
            self._add('jitter', abs((start_ns - self._last_start) - self.nominal_ns))
        self._last_start = start_ns
        self._add('latency', start_ns - deadline_ns)
        self._add('work', end_ns - start_ns)
        self.cycles += 1

    def percentile_ms(self, key: str, q: float) -> float:
        h = self._h[key]
        n = int(h.sum())
        if n == 0:
            return 0.0
        i = int(np.searchsorted(np.cumsum(h), math.ceil(q / 100.0 * n)))
        return min((i + 1) * self.BIN_NS, self._max[key]) * 1e-6   # upper edge of the bin

    def summary(self) -> dict:
        """Dict of the rates and the p50/p99/max of jitter, latency and work [ms]."""
        elapsed = (time.monotonic_ns() - self.started_ns) * 1e-9
        out = {'cycles': self.cycles, 'missed_deadlines': self.missed,
               'elapsed_s': elapsed, 'rate_hz': self.cycles / elapsed if elapsed > 0 else 0.0,
               'nominal_rate_hz': 1e9 / self.nominal_ns}
        for key in self._h:
            n = max(1, int(self._h[key].sum()))
            out[key] = {'p50_ms': self.percentile_ms(key, 50), 'p99_ms': self.percentile_ms(key, 99),
                        'p999_ms': self.percentile_ms(key, 99.9), 'max_ms': self._max[key] * 1e-6,
                        'mean_ms': self._sum[key] / n * 1e-6}
        return out


def _reduce_timer_slack() -> None:
    """Ask Linux for 1 us timer slack on this thread (default 50 us) so sleeps end on time."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(29, 1000, 0, 0, 0)   # PR_SET_TIMERSLACK, in ns
    except (OSError, AttributeError):
        pass


def set_realtime_priority(priority: int) -> bool:
    """Put the calling thread under SCHED_FIFO at ``priority`` (1..99); False if not permitted.

    Threads started afterwards by this thread inherit the policy. 0 leaves the thread alone.
    """
    if priority <= 0:
        return False
    import os
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(min(99, int(priority))))
        return True
    except (OSError, AttributeError):
        return False


class PeriodicLoop:
    """Run ``step(now_monotonic_ns)`` every period on absolute deadlines in its own thread.

    Deadlines are start + k * period (no drift); a cycle that overruns by more than a whole
    period skips the missed deadlines (counted in ``stats.missed``) instead of bursting to
    catch up. The period is read every cycle, so a rate change applies at once.
    """

    def __init__(self, name: str, period_ns: Callable[[], int], step: Callable[[int], None],
                 stats: Optional[LoopStats] = None, on_error: Optional[Callable] = None,
                 realtime_priority: int = 0):
        self.name = name
        self._period_ns = period_ns
        self._step = step
        self.stats = stats
        self._on_error = on_error
        self._priority = realtime_priority
        self._stop = threading.Event()
        self.realtime = False   # SCHED_FIFO obtained (set once the thread runs)
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> 'PeriodicLoop':
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        _reduce_timer_slack()
        self.realtime = set_realtime_priority(self._priority)
        monotonic_ns, sleep = time.monotonic_ns, time.sleep
        period = self._period_ns()
        deadline = monotonic_ns()
        while not self._stop.is_set():
            now = monotonic_ns()
            if deadline > now:
                sleep((deadline - now) * 1e-9)
            start = monotonic_ns()
            try:
                self._step(start)
            except Exception as exc:  # a bug in a step must not kill the loop silently
                if self._on_error is not None:
                    self._on_error(exc)
                else:
                    raise
            end = monotonic_ns()
            if self.stats is not None:
                self.stats.record(start, deadline, end)
            new_period = self._period_ns()
            if new_period != period:
                period = new_period
                deadline = end
                if self.stats is not None:
                    self.stats.reset(period)
            deadline += period
            if end - deadline > period:
                skipped = (end - deadline) // period
                deadline += skipped * period
                if self.stats is not None:
                    self.stats.missed += int(skipped)


class DriverRuntime:
    """The simulator's two threads: the control loop (``rate_hz``) and the load worker.

    Parameters
    ----------
    sim : DriverSim
    publish : called from the control loop with (sample, PublishPlan) after every cycle
    clock_ns : the clock the stamps come from (the node's ROS clock); default time.time_ns
    on_error : called with an exception raised inside a cycle (the loop keeps running)
    realtime_priority : SCHED_FIFO priority of the control thread (0: normal scheduling)
    on_load : called from the load worker with every new LoadState (ground-truth publishing)
    """

    def __init__(self, sim: DriverSim, publish: Callable[[RobotSample, PublishPlan], None],
                 clock_ns: Callable[[], int] = time.time_ns, on_error: Optional[Callable] = None,
                 realtime_priority: int = 0,
                 on_load: Optional[Callable[[LoadState], None]] = None):
        self.sim = sim
        self._publish = publish
        self._clock_ns = clock_ns
        self._on_load = on_load
        period = lambda: int(round(1e9 / sim.params.rate_hz))  # noqa: E731
        self.stats = LoopStats(period())
        self.load_stats = LoopStats(int(1e9 / sim.params.load.rate_hz))
        self.control = PeriodicLoop('driver_control', period, self._control_step, self.stats,
                                    on_error, realtime_priority)
        # The load worker (and the node's executor thread, see the node) run one step below the
        # control loop: all holders of the GIL must be protected from other processes, or a
        # preempted low-priority holder would stall the control loop (priority inversion).
        self.worker = PeriodicLoop('driver_load', lambda: int(round(1e9 / sim.params.load.rate_hz)),
                                   self._load_step, self.load_stats, on_error,
                                   max(0, realtime_priority - 1) if realtime_priority > 1 else 0)

    def _load_step(self, _monotonic_ns: int) -> None:
        state = self.sim.update_load()
        if self._on_load is not None:
            self._on_load(state)

    def _control_step(self, _monotonic_ns: int) -> None:
        sim = self.sim
        sample = sim.step(self._clock_ns())
        period_ns = int(round(1e9 / sim.params.rate_hz))
        plan = sim.faults.apply(sim.params.faults, sample, period_ns)
        self._publish(sample, plan)

    def start(self) -> 'DriverRuntime':
        self.sim.update_load()
        self.worker.start()
        self.control.start()
        return self

    def stop(self) -> None:
        self.control.stop()
        self.worker.stop()
