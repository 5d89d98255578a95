"""``safety_fuzz``: many generated command/fault/load sequences on the lockstep harness.

`ros2 run bioplan_executor safety_fuzz --examples N --json F [--profile fast|product] [--seed S]`

Runs ``N`` sequences of :class:`~.machine.SafetyChainMachine` with every invariant of
:mod:`.invariants` counted (none fails the run), prints sequences, steps, invariant checks,
ticks, sequences/s and the violations by invariant; then, for each violated invariant, runs the
machine again with that invariant strict so that Hypothesis shrinks a failing sequence, and
prints it. The JSON report has ``violations`` (the total), ``violations_by_invariant``, the
figures, and per violated invariant its first violation, the first sequence that showed it and
the shrunk sequence (``shrunk``).

Deterministic: generation is derandomized unless ``--seed`` is given (then that seed), and the
harness is seeded. Exit status 0 when the run completed (violations are findings, not errors),
1 with ``--fail-on-violation`` and a violation, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Optional, Sequence

from hypothesis import HealthCheck, Phase, settings
from hypothesis.stateful import run_state_machine_as_test

from .invariants import INVARIANTS
from .lockstep import Lockstep, LockstepParams
from .machine import InvariantViolationError, MachineConfig, MachineStats, make_machine

__all__ = ['run', 'shrink', 'main']


def harness_factory(profile: str = 'fast'):
    """A ``make_harness(seed)`` for the profile: ``fast`` (durations / 5) or ``product``."""
    if profile not in ('fast', 'product'):
        raise ValueError(f"profile must be 'fast' or 'product', got {profile!r}")

    def make(seed: int) -> Lockstep:
        params = LockstepParams.fast(seed + 1) if profile == 'fast' else LockstepParams()
        if profile == 'product':
            from dataclasses import replace
            from bioplan_executor import driver as ds
            params = replace(params, driver=ds.DriverParams(seed=seed + 1))
        return Lockstep(params)
    return make


def _settings(examples: int, steps: int, seed: Optional[int], shrink: bool) -> settings:
    phases = (Phase.generate, Phase.shrink) if shrink else (Phase.generate,)
    return settings(max_examples=examples, stateful_step_count=steps, deadline=None,
                    derandomize=seed is None, database=None, phases=phases,
                    suppress_health_check=list(HealthCheck), report_multiple_bugs=False,
                    print_blob=False)


def _run(config: MachineConfig, examples: int, steps: int, seed: Optional[int],
         shrink: bool) -> Optional[str]:
    import hypothesis.core as core
    previous = getattr(core, 'global_force_seed', None)
    if seed is not None:
        core.global_force_seed = seed   # what pytest's --hypothesis-seed sets
    try:
        run_state_machine_as_test(make_machine(config), settings=_settings(examples, steps, seed,
                                                                           shrink))
    except InvariantViolationError as exc:
        return str(exc)
    finally:
        core.global_force_seed = previous
    return None


def run(examples: int, steps: int = 25, profile: str = 'fast',
        seed: Optional[int] = None) -> tuple[MachineStats, float]:
    """Count every invariant over ``examples`` sequences; (stats, wall time [s])."""
    stats = MachineStats()
    config = MachineConfig(harness_factory(profile), strict=(), mode='count', stats=stats)
    t0 = time.perf_counter()
    _run(config, examples, steps, seed, shrink=False)
    return stats, time.perf_counter() - t0


def shrink(invariant: str, examples: int, steps: int = 25, profile: str = 'fast',
           seed: Optional[int] = None) -> Optional[str]:
    """A shrunk sequence that violates ``invariant`` (None when none was found)."""
    config = MachineConfig(harness_factory(profile), strict=(invariant,), mode='raise')
    return _run(config, examples, steps, seed, shrink=True)


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog='safety_fuzz', description=__doc__.split('\n\n')[0])
    parser.add_argument('--examples', type=int, default=2000, help='sequences to run (2000)')
    parser.add_argument('--steps', type=int, default=25, help='rules per sequence at most (25)')
    parser.add_argument('--profile', choices=('fast', 'product'), default='fast',
                        help="'fast': every duration / 5 (the suite's); 'product': the defaults")
    parser.add_argument('--seed', type=int, default=None,
                        help='generation seed (default: derandomized, the same every run)')
    parser.add_argument('--json', default='', help='write the report to this file')
    parser.add_argument('--no-shrink', action='store_true', help='skip the shrinking runs')
    parser.add_argument('--fail-on-violation', action='store_true',
                        help='exit 1 when any invariant was violated')
    args = parser.parse_args(argv)
    if args.examples < 1 or args.steps < 1:
        parser.error('--examples and --steps must be >= 1')
    stats, wall = run(args.examples, args.steps, args.profile, args.seed)
    report = stats.as_dict()
    report.update({'profile': args.profile, 'seed': args.seed, 'max_steps': args.steps,
                   'wall_s': round(wall, 2),
                   'sequences_per_s': round(stats.sequences / wall, 1) if wall > 0 else None,
                   'simulated_s': round(stats.ticks / 1000.0, 1),
                   'realtime_factor': round(stats.ticks / 1000.0 / wall, 1) if wall > 0 else None,
                   'found': {}})
    print(f'safety_fuzz: {stats.sequences} sequences, {stats.steps} steps, {stats.checks} '
          f'invariant checks, {stats.ticks} ticks ({report["simulated_s"]} s simulated) in '
          f'{wall:.1f} s: {report["sequences_per_s"]} sequences/s, '
          f'{report["realtime_factor"]}x real time')
    for name in INVARIANTS:
        print(f'  {name:11s} {stats.violations.get(name, 0):8d} violations')
    for name in INVARIANTS:
        if not stats.violations.get(name):
            continue
        entry = dict(stats.first[name])
        if not args.no_shrink:
            entry['shrunk'] = shrink(name, args.examples, args.steps, args.profile, args.seed)
            print(f'\n{name}: shrunk sequence\n{entry["shrunk"]}')
        report['found'][name] = entry
    print(f'\nviolations: {report["violations"]}')
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as f:
            json.dump(report, f, indent=2)
            f.write('\n')
    return 1 if args.fail_on_violation and report['violations'] else 0


if __name__ == '__main__':
    sys.exit(main())
