"""Benchmark of the operator station (``ros2 run bioplan_executor gui_bench --json FILE``).

Starts the graph (the launcher's five nodes), one ``operator_gui`` process and a headless
Chromium (Debian's ``chromium`` through Playwright), opens the page, plans the default scenario
and executes it from the page (with its confirmation and deadman), and measures in the browser:

- the page's update rate: new safety-status stamps painted per second, and 3D scene updates
  (websocket frames carrying scene calls) per second, while the run is live;
- the latency from a safety status's header stamp (the monitor's clock) to the frame that shows
  it (``performance.timeOrigin + performance.now()`` at the next animation frame after the
  stamp's text changed): both clocks are this machine's, so the figure includes the monitor ->
  GUI DDS hop, the GUI's tick phase, the websocket and the paint;
- the GUI process's CPU (psutil, 1 s samples) in three phases, side by side: no page open
  (baseline), page open with the graph idle, and during the live run.

Aim of issue 13: >= 10 Hz, p95 latency <= 200 ms, <= 15 % of a core. Prints a table and writes
JSON; no pass/fail (benchmarks are not tests).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import re
import socket
import statistics
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

CHROMIUM_ARGS = ['--no-sandbox', '--enable-unsafe-swiftshader', '--disable-dev-shm-usage',
                 '--disable-background-networking', '--disable-component-update', '--no-first-run']

# Runs in the page: every change of the status-stamp label is timed at the next painted frame.
_PROBE_JS = """
() => {
  window.__bp = {paints: [], frames: 0};
  const target = () => document.querySelector('.status-stamp');
  const watch = (el) => new MutationObserver(() => {
    const m = /status stamp ([0-9.]+)/.exec(el.textContent);
    if (!m) return;
    requestAnimationFrame(() => window.__bp.paints.push(
        [performance.timeOrigin + performance.now(), parseFloat(m[1]) * 1000.0]));
  }).observe(el, {childList: true, characterData: true, subtree: true});
  const wait = () => { const el = target(); if (el) watch(el); else setTimeout(wait, 100); };
  wait();
}
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def _wait_http(url: str, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            urllib.request.urlopen(url, timeout=2.0).close()
            return
        except OSError:
            time.sleep(0.2)
    raise RuntimeError(f'no answer from {url}')


def _cpu_samples(process, seconds: float) -> list[float]:
    """CPU of ``process`` [% of one core] in 1 s samples over ``seconds``."""
    out = []
    process.cpu_percent(None)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        time.sleep(1.0)
        out.append(process.cpu_percent(None))
    return out


def _percentile(values, q: float) -> float:
    if not values:
        return float('nan')
    values = sorted(values)
    return values[min(len(values) - 1, int(round(q / 100.0 * (len(values) - 1))))]


def _summary(values) -> dict:
    return {'n': len(values), 'mean': statistics.fmean(values) if values else float('nan'),
            'p50': _percentile(values, 50), 'p95': _percentile(values, 95),
            'max': max(values) if values else float('nan')}


def run(chromium: str, idle_seconds: float, screenshot: str | None) -> dict:
    import psutil
    from playwright.sync_api import expect, sync_playwright

    from bioplan_executor.launcher import Graph
    from bioplan_safety.ros.processes import NodeProcess

    root = Path(tempfile.mkdtemp(prefix='gui_bench_'))
    os.environ['BIOPLAN_ROOT'] = str(root)
    graph = Graph(log_dir=root / 'logs')
    graph.start()
    gui = None
    try:
        missing = graph.wait_ready(timeout=120.0, progress=lambda *_: None)
        if missing:
            raise RuntimeError(f'graph not ready: {missing}')
        port = _free_port()
        gui = NodeProcess('bioplan_executor', 'operator_gui', args=['--port', str(port), '--no-analysis'],
                          log_path=root / 'operator_gui.log').start()
        url = f'http://127.0.0.1:{port}/'
        _wait_http(url)
        proc = psutil.Process(gui.pid)
        cpu_no_page = _cpu_samples(proc, idle_seconds)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={'width': 1400, 'height': 1150})
            scene_frames = []
            page.on('websocket', lambda ws: ws.on(
                'framereceived', lambda f: scene_frames.append(time.monotonic())
                if isinstance(f, str) and 'run_methods' in f else None))
            page.goto(url)
            expect(page.locator('.safety-state')).to_have_text('OK', timeout=30_000)
            cpu_page_idle = _cpu_samples(proc, idle_seconds)
            expect(page.locator('.start-select')).not_to_have_text(re.compile(r'^start pose$'),
                                                                   timeout=20_000)
            message = page.locator('.op-message')
            page.get_by_role('button', name='Plan', exact=True).click()
            expect(message).to_have_text(re.compile(r'^plan \S+: \d+ waypoints'), timeout=90_000)
            page.get_by_role('button', name='Robot plan', exact=True).click()
            expect(message).to_have_text(re.compile(r'^robot plan for'), timeout=90_000)
            page.evaluate(_PROBE_JS)
            page.get_by_role('button', name='Execute', exact=True).click()
            page.get_by_role('button', name='Move the robot', exact=True).click()
            expect(page.locator('.progress-text')).to_have_text(re.compile(r'^\d+ %'), timeout=30_000)
            t_live = time.monotonic()
            page.evaluate('() => { window.__bp.paints = []; }')
            scene_frames.clear()
            cpu_live = []
            proc.cpu_percent(None)
            shot_taken = False
            while re.match(r'^\d+ %', page.locator('.progress-text').inner_text()):
                time.sleep(1.0)
                cpu_live.append(proc.cpu_percent(None))
                if screenshot and not shot_taken and time.monotonic() - t_live > 5.0:
                    page.screenshot(path=screenshot, full_page=True)
                    shot_taken = True
                if time.monotonic() - t_live > 300:
                    break
            live = time.monotonic() - t_live
            paints = page.evaluate('() => window.__bp.paints')
            outcome = page.locator('.progress-text').inner_text()
            browser.close()
        frames = [t for t in scene_frames if t >= t_live]
        latencies = [paint - stamp for paint, stamp in paints]
        stamps = sorted({stamp for _, stamp in paints})
        return {
            'live_seconds': live, 'outcome': outcome,
            'status_updates_hz': len(stamps) / live if live > 0 else float('nan'),
            'scene_updates_hz': len(frames) / live if live > 0 else float('nan'),
            'latency_ms': _summary(latencies),
            'cpu_percent': {'no_page': _summary(cpu_no_page), 'page_idle': _summary(cpu_page_idle),
                            'live_run': _summary(cpu_live[1:] or cpu_live)},
        }
    finally:
        if gui is not None:
            gui.stop(timeout=10.0)
        graph.stop()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='gui_bench', description=__doc__.split('\n\n')[0])
    ap.add_argument('--json', help='write the figures to this file')
    ap.add_argument('--chromium', default=os.environ.get('BIOPLAN_CHROMIUM', '/usr/bin/chromium'))
    ap.add_argument('--idle', type=float, default=5.0, help='seconds of each baseline phase')
    ap.add_argument('--screenshot', help='save a full-page screenshot taken during the run')
    args = ap.parse_args(argv)
    if not Path(args.chromium).exists():
        print(f'gui_bench: {args.chromium} is missing (apt-get install -y chromium)', file=sys.stderr)
        return 2
    result = run(args.chromium, args.idle, args.screenshot)
    result['host'] = {'machine': platform.machine(), 'cpus': os.cpu_count(), 'python': platform.python_version()}
    lat, cpu = result['latency_ms'], result['cpu_percent']
    print(f'operator station, live run {result["live_seconds"]:.1f} s ({result["outcome"]})')
    print(f'  status painted      {result["status_updates_hz"]:6.1f} Hz   (aim >= 10)')
    print(f'  3D scene updates    {result["scene_updates_hz"]:6.1f} Hz')
    print(f'  stamp -> pixels     p50 {lat["p50"]:.0f} ms  p95 {lat["p95"]:.0f} ms  max {lat["max"]:.0f} ms '
          f'(n {lat["n"]}, aim p95 <= 200)')
    for phase in ('no_page', 'page_idle', 'live_run'):
        c = cpu[phase]
        print(f'  GUI CPU {phase:<10}  mean {c["mean"]:5.1f} %  p95 {c["p95"]:5.1f} %  (aim live <= 15 %)')
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
