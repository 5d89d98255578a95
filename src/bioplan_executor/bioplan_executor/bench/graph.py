"""The whole graph's CPU budget: `ros2 run bioplan_executor graph_bench [--runs N] [--json FILE]`.

Runs the main job (``python -m bioplan_executor.main_job``: the real graph, the default scenario)
``--runs`` times and samples every graph process's CPU time from ``/proc`` once per
``--period``. Two windows of each run are reported side by side: the graph at rest while it
plans (from "graph ready" to "executing": the baseline) and the execution (from "executing" to
the execution's end). Per process, the mean share of one core [%]; for the graph, the mean and
the largest one-period sum. The monitor's own summary (its shutdown log line: callback mean,
sample age mean / p99 / max, samples older than 10 ms) is parsed from the run's log directory.
The budget (README, "Benchmarks"): the whole graph below ~1.5 cores in motion with the monitor's
sample age p99 under 10 ms.

Linux only (``/proc``); the processes are found by their command lines (the workspace's
installed executables and the planner's worker).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Dict, List, Optional, Tuple

_CLK_TCK = os.sysconf('SC_CLK_TCK')
_EXECUTABLE = re.compile(r'/lib/bioplan_\w+/(\w+)')
_MODULE = re.compile(r'-m (bioplan_\w+\.\w+)')
_MONITOR_SUMMARY = re.compile(
    r'callback mean (?P<callback_mean_us>[0-9.]+) us, max (?P<callback_max_us>[0-9.]+) us; '
    r'sample age mean (?P<sample_age_mean_ms>[0-9.]+) ms, p99 (?P<sample_age_p99_ms>[0-9.]+) ms, '
    r'max (?P<sample_age_max_ms>[0-9.]+) ms, (?P<samples_older_than_10ms>[0-9]+) older than 10 ms')


def graph_processes(own_pid: int) -> Dict[int, Tuple[str, float]]:
    """pid -> (graph process name, CPU time [s]) of the graph's processes (not this one's job)."""
    found: Dict[int, Tuple[str, float]] = {}
    for entry in os.listdir('/proc'):
        if not entry.isdigit() or int(entry) == own_pid:
            continue
        try:
            with open(f'/proc/{entry}/cmdline', 'rb') as f:
                cmd = f.read().replace(b'\0', b' ').decode(errors='replace')
            with open(f'/proc/{entry}/stat') as f:
                stat = f.read()
        except OSError:   # the process ended meanwhile
            continue
        m = _EXECUTABLE.search(cmd) if 'install/' in cmd else None
        if m is None:
            m = _MODULE.search(cmd)
            if m is None or not m.group(1).endswith('plan_worker'):
                continue
        fields = stat.rsplit(')', 1)[1].split()
        found[int(entry)] = (m.group(1).rsplit('.', 1)[-1],
                             (int(fields[11]) + int(fields[12])) / _CLK_TCK)
    return found


def window_shares(samples: List[Tuple[float, Dict[int, Tuple[str, float]]]],
                  start: float, end: float) -> Tuple[Dict[str, float], List[float]]:
    """Mean CPU share per process name [cores] and the graph's sum per period, within [start, end]."""
    per_name: Dict[str, float] = {}
    sums: List[float] = []
    for (t0, a), (t1, b) in zip(samples, samples[1:]):
        if t0 < start or t1 > end:
            continue
        total = 0.0
        for pid, (name, cpu) in b.items():
            if pid in a:
                share = (cpu - a[pid][1]) / (t1 - t0)
                per_name[name] = per_name.get(name, 0.0) + share
                total += share
        sums.append(total)
    n = max(1, len(sums))
    return {k: v / n for k, v in sorted(per_name.items())}, sums


def run_once(period: float, extra: List[str]) -> dict:
    """One main job with CPU sampling; the figures of its two windows."""
    job = subprocess.Popen([sys.executable, '-m', 'bioplan_executor.main_job', *extra],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: List[Tuple[float, str]] = []

    def read() -> None:
        for line in job.stdout:
            lines.append((time.monotonic(), line.rstrip()))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    samples = []
    while job.poll() is None:
        samples.append((time.monotonic(), graph_processes(job.pid)))
        time.sleep(period)
    reader.join(timeout=5.0)

    def first(text: str) -> Optional[float]:
        return next((t for t, line in lines if text in line), None)

    ready, executing = first('graph ready'), first('; executing')
    ended = first('execution succeeded') or first('execution FAILED')
    log_dir = next((line.split('logs in ', 1)[1].strip() for _, line in lines
                    if 'logs in ' in line), '')
    out = {'exit_code': job.returncode, 'safe': any('complete and safe' in line for _, line in lines),
           'log_dir': log_dir}
    for key, (a, b) in (('at_rest_planning', (ready, executing)), ('moving', (executing, ended))):
        if a is None or b is None:
            out[key] = None
            continue
        shares, sums = window_shares(samples, a, b)
        out[key] = {'seconds': round(b - a, 1),
                    'per_process_pct': {k: round(100 * v, 1) for k, v in shares.items()},
                    'graph_mean_pct': round(100 * sum(sums) / max(1, len(sums)), 1),
                    'graph_max_pct': round(100 * max(sums, default=0.0), 1)}
    out['monitor'] = monitor_summary(Path(log_dir) / 'safety_monitor.log') if log_dir else None
    if job.returncode != 0:
        out['tail'] = [line for _, line in lines[-20:]]
    return out


def monitor_summary(log: Path) -> Optional[dict]:
    """The monitor's shutdown summary (callback time, sample age) from its log, or None."""
    try:
        text = log.read_text(errors='replace')
    except OSError:
        return None
    found = list(_MONITOR_SUMMARY.finditer(text))
    if not found:
        return None
    return {k: float(v) for k, v in found[-1].groupdict().items()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog='graph_bench', description=__doc__.split('\n\n')[0])
    parser.add_argument('--runs', type=int, default=1, help='main jobs in a row (default 1)')
    parser.add_argument('--period', type=float, default=1.0, help='CPU sampling period [s]')
    parser.add_argument('--json', default='', help='write the figures to this file')
    parser.add_argument('main_job_args', nargs='*',
                        help='passed to the main job (after --), e.g. -- --scenario NAME')
    args = parser.parse_args(argv)
    if args.runs < 1 or not args.period > 0:
        parser.error('--runs must be >= 1 and --period > 0')
    if not os.path.isdir('/proc'):
        print('graph_bench: needs /proc (Linux)', file=sys.stderr)
        return 2
    runs = []
    for k in range(args.runs):
        r = run_once(args.period, args.main_job_args)
        runs.append(r)
        print(f'run {k + 1}: exit {r["exit_code"]}, {"safe" if r["safe"] else "NOT safe"}')
        for key in ('at_rest_planning', 'moving'):
            w = r[key]
            if w is None:
                print(f'  {key}: window not found')
                continue
            procs = ', '.join(f'{n} {v:.1f}' for n, v in w['per_process_pct'].items())
            print(f'  {key:17s} {w["seconds"]:5.1f} s: graph mean {w["graph_mean_pct"]:.1f} % '
                  f'(max {w["graph_max_pct"]:.1f} %) of a core; {procs}')
        m = r['monitor']
        if m:
            print(f'  monitor: callback mean {m["callback_mean_us"]:.0f} us; sample age mean '
                  f'{m["sample_age_mean_ms"]:.1f} ms, p99 {m["sample_age_p99_ms"]:.1f} ms, max '
                  f'{m["sample_age_max_ms"]:.1f} ms, {m["samples_older_than_10ms"]:.0f} older '
                  f'than 10 ms')
        for line in r.get('tail', []):
            print('  | ' + line)
    if args.json:
        Path(args.json).write_text(json.dumps({'runs': runs, 'load_average': os.getloadavg()},
                                              indent=2))
    return 0 if all(r['exit_code'] == 0 for r in runs) else 1


if __name__ == '__main__':
    sys.exit(main())
