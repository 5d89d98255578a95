"""graph_bench's arithmetic and parsing: CPU shares from /proc samples, the monitor's summary line
as the real monitor process writes it, and the graph's processes found by their command lines."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from bioplan_executor.bench.graph import graph_processes, monitor_summary, window_shares


def test_window_shares_are_cpu_seconds_per_wall_second_within_the_window():
    # driver: 0.6 s of CPU per 1 s; monitor: 0.3 s per 2 s; a worker that appears mid-window is
    # counted only from its second sample (no CPU it used before it was first seen)
    samples = []
    for k in range(7):
        procs = {10: ('mock_franka_driver', 0.6 * k), 11: ('safety_monitor', 0.15 * k)}
        if k >= 3:
            procs[12] = ('plan_worker', 5.0 + 0.1 * (k - 3))
        samples.append((100.0 + 2.0 * k, procs))
    shares, sums = window_shares(samples, 102.0, 110.0)   # periods 102-104 .. 108-110
    assert len(sums) == 4
    assert shares['mock_franka_driver'] == pytest.approx(0.3)
    assert shares['safety_monitor'] == pytest.approx(0.075)
    # the worker, first seen at 106 s, is in 2 of the 4 periods at 0.05 cores: 0.025 on average
    assert shares['plan_worker'] == pytest.approx(0.05 * 2 / 4)
    assert sums[0] == pytest.approx(0.375) and sums[-1] == pytest.approx(0.425)
    assert window_shares(samples, 200.0, 300.0) == ({}, [])


def test_graph_processes_finds_installed_executables_by_command_line(tmp_path):
    # a stand-in with the command line of an installed graph executable: found, named, its CPU
    # time read; this process (the bench's own job) is excluded by pid
    fake = tmp_path / 'install' / 'bioplan_safety' / 'lib' / 'bioplan_safety' / 'safety_monitor'
    fake.parent.mkdir(parents=True)
    fake.write_text('import time\nt = time.process_time()\nwhile time.process_time() - t < 0.3: pass\n'
                    'time.sleep(30)\n')
    proc = subprocess.Popen([sys.executable, str(fake)])
    try:
        deadline = time.monotonic() + 10.0
        found = {}
        while time.monotonic() < deadline:
            found = graph_processes(os.getpid())
            if proc.pid in found and found[proc.pid][1] >= 0.25:
                break
            time.sleep(0.1)
        assert found[proc.pid][0] == 'safety_monitor'
        assert found[proc.pid][1] >= 0.25
        assert os.getpid() not in graph_processes(os.getpid())
    finally:
        proc.kill()
        proc.wait()


def test_monitor_summary_parses_the_real_monitors_shutdown_line(node_process, tmp_path):
    monitor = node_process('bioplan_safety', 'safety_monitor')
    deadline = time.monotonic() + 30.0
    while 'safety monitor ready' not in monitor.log_text() and time.monotonic() < deadline:
        assert monitor.alive(), monitor.log_text()[-2000:]
        time.sleep(0.2)
    assert 'safety monitor ready' in monitor.log_text(), monitor.log_text()[-2000:]
    monitor.stop(timeout=10.0)
    summary = monitor_summary(tmp_path / 'safety_monitor.log')
    assert summary is not None, monitor.log_text()[-2000:]
    assert set(summary) == {'callback_mean_us', 'callback_max_us', 'sample_age_mean_ms',
                            'sample_age_p99_ms', 'sample_age_max_ms', 'samples_older_than_10ms'}
    assert summary['samples_older_than_10ms'] == 0.0   # no driver: no samples
    assert monitor_summary(tmp_path / 'missing.log') is None
