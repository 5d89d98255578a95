"""Benchmark of the operator station (``ros2 run bioplan_executor gui_bench --json FILE``).

For each variant of the station (default: ``--scene-fps 15``, the default page, against
``--scene-fps 5``; ``--variant NAME='ARGS'`` picks others) it starts the graph (the launcher's
five nodes), one ``operator_gui`` process and a headless Chromium (Debian's ``chromium``
through Playwright), opens the page, plans the default scenario and executes it from the page
(with its confirmation and deadman), and measures while the run is live:

- the page's update rate: new safety-status stamps painted per second, and 3D scene updates
  (websocket frames carrying scene calls) per second;
- the latency from a safety status's header stamp (the monitor's clock) to the frame that shows
  it (``performance.timeOrigin + performance.now()`` at the next animation frame after the
  stamp's text changed): both clocks are this machine's, so the figure includes the monitor ->
  GUI DDS hop, the GUI's tick phase, the websocket and the paint;
- the GUI process's CPU (psutil, 1 s samples): no page open, page open with the graph idle,
  during the live run; and the browser's: its renderer main thread busy (CDP
  ``Performance.getMetrics`` TaskDuration) and all Chromium processes' CPU;
- the frames' round trips as the station saw them (its log), and the run's outcome (a run held
  by the deadman shows as OPERATOR_LOST).

Aim of issue 13: >= 10 Hz, p95 latency <= 200 ms, <= 15 % of a core. Prints a table and writes
JSON; no pass/fail (benchmarks are not tests).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shlex
import socket
import statistics
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

CHROMIUM_ARGS = ['--no-sandbox', '--enable-unsafe-swiftshader', '--disable-dev-shm-usage',
                 '--disable-background-networking', '--disable-component-update', '--no-first-run']
DEFAULT_VARIANTS = (('scene-fps 15 (default)', ''), ('scene-fps 5', '--scene-fps 5'))

# Runs in the page: every change of the status-stamp label is timed at the next painted frame.
_PROBE_JS = """
() => {
  window.__bp = {paints: [], lag: [], long: [], all_long: []};
  new PerformanceObserver((list) => list.getEntries().forEach((e) => {
      window.__bp.long.push(e.duration);
      window.__bp.all_long.push([performance.timeOrigin + e.startTime, e.duration]); })).observe({type: 'longtask'});
  let last = performance.now();
  setInterval(() => { const now = performance.now(); window.__bp.lag.push(now - last - 50); last = now; }, 50);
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
_ROUND_TRIP = re.compile(r'round trips: n (\d+) mean (\d+) ms max (\d+) ms')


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


def _chromium_processes(psutil) -> list:
    return [c for c in psutil.Process().children(recursive=True)
            if 'chrom' in (c.name() or '').lower()]


def _cpu_seconds(processes) -> float:
    total = 0.0
    for p in processes:
        try:
            t = p.cpu_times()
            total += t.user + t.system
        except Exception:  # noqa: BLE001 - a helper process that ended
            pass
    return total


def run_variant(chromium: str, gui_args: list[str], idle_seconds: float,
                screenshot: str | None, driver_rate_hz: float = 0.0) -> dict:
    """One graph, one station started with ``gui_args``, one browser: the figures of a live run.

    ``driver_rate_hz`` > 0 runs the mock driver at that rate instead of graph.yaml's.
    """
    import psutil
    from playwright.sync_api import expect, sync_playwright

    from bioplan_executor.launcher import Graph, write_params
    from bioplan_safety.ros.processes import NodeProcess

    root = Path(tempfile.mkdtemp(prefix='gui_bench_'))
    os.environ['BIOPLAN_ROOT'] = str(root)
    params = None
    if driver_rate_hz > 0:
        params = write_params(root / 'graph.yaml', {'mock_franka_driver': {'rate_hz': driver_rate_hz}})
    graph = Graph(params_file=params, log_dir=root / 'logs')
    graph.start()
    gui = None
    try:
        missing = graph.wait_ready(timeout=120.0, progress=lambda *_: None)
        if missing:
            raise RuntimeError(f'graph not ready: {missing}')
        port = _free_port()
        gui = NodeProcess('bioplan_executor', 'operator_gui',
                          args=['--port', str(port), '--no-analysis', *gui_args],
                          log_path=root / 'operator_gui.log').start()
        url = f'http://127.0.0.1:{port}/'
        _wait_http(url)
        proc = psutil.Process(gui.pid)
        cpu_no_page = _cpu_samples(proc, idle_seconds)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={'width': 1400, 'height': 1150})
            cdp = page.context.new_cdp_session(page)
            cdp.send('Performance.enable')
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
            t_click = time.time()
            page.get_by_role('button', name='Move the robot', exact=True).click()
            # progress, or already an outcome (a run held at its start)
            expect(page.locator('.progress-text')).to_have_text(re.compile(r'^(\d+ %|[A-Z_]+$)'),
                                                                timeout=30_000)
            t_live = time.monotonic()
            page.evaluate('() => { window.__bp.paints = []; window.__bp.lag = []; window.__bp.long = []; }')
            scene_frames.clear()
            browsers = _chromium_processes(psutil)
            browser_cpu0 = _cpu_seconds(browsers)
            task0 = _task_duration(cdp)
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
            main_busy = (_task_duration(cdp) - task0) / live
            browser_cpu = (_cpu_seconds(browsers) - browser_cpu0) / live
            paints = page.evaluate('() => window.__bp.paints')
            lag = page.evaluate('() => window.__bp.lag')
            long_tasks = page.evaluate('() => window.__bp.long')
            start_tasks = [(round(t / 1e3 - t_click, 2), round(d)) for t, d in
                           page.evaluate('() => window.__bp.all_long') if d > 150]
            outcome = page.locator('.progress-text').inner_text()
            browser.close()
        time.sleep(1.0)                    # the station logs the page's round trips on disconnect
        frames = [t for t in scene_frames if t >= t_live]
        latencies = [paint - stamp for paint, stamp in paints]
        stamps = sorted({stamp for _, stamp in paints})
        slow = [int(m) for m in re.findall(r'took (\d+) ms to apply a frame', gui.log_text())]
        return {
            'gui_args': gui_args, 'driver_rate_hz': driver_rate_hz or None,
            'live_seconds': live, 'outcome': outcome,
            'status_updates_hz': len(stamps) / live if live > 0 else float('nan'),
            'scene_updates_hz': len(frames) / live if live > 0 else float('nan'),
            'latency_ms': _summary(latencies),
            'cpu_percent': {'no_page': _summary(cpu_no_page), 'page_idle': _summary(cpu_page_idle),
                            'live_run': _summary(cpu_live[1:] or cpu_live)},
            'browser_main_thread_busy_percent': 100.0 * main_busy,
            'browser_cpu_percent': 100.0 * browser_cpu,
            'browser_event_loop_lag_ms': _summary(lag),
            'browser_long_tasks_ms': _summary(long_tasks),
            'browser_long_tasks_from_execute': start_tasks,
            'station_round_trips': [line for line in gui.log_text().splitlines() if 'disconnected' in line],
            'slow_frames_ms': slow,
        }
    finally:
        if gui is not None:
            gui.stop(timeout=10.0)
        graph.stop()


def _task_duration(cdp) -> float:
    metrics = {m['name']: m['value'] for m in cdp.send('Performance.getMetrics')['metrics']}
    return float(metrics.get('TaskDuration', float('nan')))


def _variant(text: str) -> tuple[str, str]:
    name, sep, args = text.partition('=')
    if not sep:
        raise argparse.ArgumentTypeError(f'--variant NAME=ARGS, got {text!r}')
    return name, args


def _print(name: str, r: dict) -> None:
    lat, cpu = r['latency_ms'], r['cpu_percent']
    rate = f', mock driver at {r["driver_rate_hz"]:g} Hz' if r.get('driver_rate_hz') else ''
    print(f'{name}: operator_gui {" ".join(r["gui_args"]) or "(defaults)"}{rate}, live run '
          f'{r["live_seconds"]:.1f} s ({r["outcome"]})')
    print(f'  status painted      {r["status_updates_hz"]:6.1f} Hz   (aim >= 10)')
    print(f'  3D scene updates    {r["scene_updates_hz"]:6.1f} Hz')
    print(f'  stamp -> pixels     p50 {lat["p50"]:.0f} ms  p95 {lat["p95"]:.0f} ms  max {lat["max"]:.0f} ms '
          f'(n {lat["n"]}, aim p95 <= 200)')
    for phase in ('no_page', 'page_idle', 'live_run'):
        c = cpu[phase]
        print(f'  GUI CPU {phase:<10}  mean {c["mean"]:5.1f} %  p95 {c["p95"]:5.1f} %  (aim live <= 15 %)')
    print(f'  browser             main thread busy {r["browser_main_thread_busy_percent"]:5.1f} %, '
          f'all processes {r["browser_cpu_percent"]:5.1f} % of a core')
    lag = r['browser_event_loop_lag_ms']
    print(f'  browser event loop lag p50 {lag["p50"]:.0f} ms  p95 {lag["p95"]:.0f} ms  max {lag["max"]:.0f} ms')
    lt = r['browser_long_tasks_ms']
    print(f'  browser long tasks (> 50 ms) n {lt["n"]}  p50 {lt["p50"]:.0f} ms  max {lt["max"]:.0f} ms')
    print(f'  browser tasks > 150 ms since the Execute click [(s, ms)]: {r["browser_long_tasks_from_execute"][:12]}')
    for line in r['station_round_trips']:
        print(f'  {line}')
    print(f'  frames slower than half the stale limit: {len(r["slow_frames_ms"])}'
          + (f' (max {max(r["slow_frames_ms"])} ms)' if r['slow_frames_ms'] else ''))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='gui_bench', description=__doc__.split('\n\n')[0])
    ap.add_argument('--json', help='write the figures to this file')
    ap.add_argument('--chromium', default=os.environ.get('BIOPLAN_CHROMIUM', '/usr/bin/chromium'))
    ap.add_argument('--idle', type=float, default=5.0, help='seconds of each baseline phase')
    ap.add_argument('--variant', action='append', type=_variant, default=None,
                    metavar="NAME='ARGS'",
                    help='a station variant (its operator_gui arguments); repeat for a side-by-side '
                         'comparison (default: --scene-fps 15 and --scene-fps 5)')
    ap.add_argument('--screenshot', help='save a full-page screenshot of the first variant\'s run')
    ap.add_argument('--driver-rates', default='', metavar='HZ[,HZ...]',
                    help='run every variant with the mock driver at each of these rates (default: '
                         "graph.yaml's, 1 kHz), e.g. 1000,250: how much of the page's figures is "
                         'the CPU the real-time graph leaves the browser')
    args = ap.parse_args(argv)
    try:
        rates = [float(x) for x in args.driver_rates.split(',') if x.strip()] or [0.0]
    except ValueError:
        ap.error(f'--driver-rates: comma-separated numbers, got {args.driver_rates!r}')
    if any(not 10.0 <= r <= 5000.0 for r in rates if r):
        ap.error('--driver-rates: each rate in [10, 5000] Hz (the driver\'s rate_hz range)')
    if not Path(args.chromium).exists():
        print(f'gui_bench: {args.chromium} is missing (apt-get install -y chromium)', file=sys.stderr)
        return 2
    result = {'host': {'machine': platform.machine(), 'cpus': os.cpu_count(),
                       'python': platform.python_version(), 'loadavg_start': os.getloadavg()},
              'variants': {}}
    runs = [(f'{name} @ {rate:g} Hz' if rate else name, gui_args, rate)
            for rate in rates for name, gui_args in (args.variant or DEFAULT_VARIANTS)]
    for i, (name, gui_args, rate) in enumerate(runs):
        r = run_variant(args.chromium, shlex.split(gui_args), args.idle,
                        args.screenshot if i == 0 else None, rate)
        result['variants'][name] = r
        _print(name, r)
    result['host']['loadavg_end'] = os.getloadavg()
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
