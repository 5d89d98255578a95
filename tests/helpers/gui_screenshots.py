"""The README's screenshots of the operator station: idle, mid-run, STOP latched.

``python tests/helpers/gui_screenshots.py OUT_DIR`` (after `. ros2_ws/env.sh`, with no test
suite or benchmark running beside it): starts the graph and one station, drives the page in
headless Chromium (plan the default scenario, robot plan, execute, STOP at ~40 %) and writes
station_idle.png, station_running.png and station_stopped.png (viewport screenshots). The
station runs with a 10 s deadman (the executor's maximum) so that the screenshots themselves
(slow in a software-rendering browser) cannot hold the run; a documentation tool, not a test.
"""
from __future__ import annotations

import os
import re
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from gui_helpers import free_port, launch_browser, wait_http  # noqa: E402


def main(out: Path) -> None:
    from playwright.sync_api import expect, sync_playwright

    from bioplan_executor.launcher import Graph
    from bioplan_safety.processes import NodeProcess
    out.mkdir(parents=True, exist_ok=True)
    root = Path(tempfile.mkdtemp(prefix='gui_shots_'))
    os.environ['BIOPLAN_ROOT'] = str(root)
    graph = Graph(log_dir=root / 'logs')
    graph.start()
    gui = None
    try:
        assert not graph.wait_ready(timeout=120.0, progress=lambda *_: None), 'graph not ready'
        port = free_port()
        gui = NodeProcess('bioplan_executor', 'operator_gui',
                          args=['--port', str(port), '--deadman-timeout', '10', '--no-analysis',
                                '--scene-fps', '5'], log_path=root / 'operator_gui.log').start()
        url = f'http://127.0.0.1:{port}/'
        wait_http(url, gui)
        with sync_playwright() as p:
            browser = launch_browser(p)
            page = browser.new_page(viewport={'width': 1280, 'height': 900})
            page.goto(url)
            expect(page.locator('.safety-state')).to_have_text('OK', timeout=60_000)
            expect(page.locator('.start-select')).not_to_have_text(re.compile(r'^start pose$'), timeout=60_000)
            page.screenshot(path=str(out / 'station_idle.png'))
            message = page.locator('.op-message')
            page.get_by_role('button', name='Plan', exact=True).click()
            expect(message).to_have_text(re.compile(r'^plan \S+: \d+ waypoints'), timeout=120_000)
            page.get_by_role('button', name='Robot plan', exact=True).click()
            expect(message).to_have_text(re.compile(r'^robot plan for'), timeout=120_000)
            page.get_by_role('button', name='Execute', exact=True).click()
            page.get_by_role('button', name='Move the robot', exact=True).click()
            expect(page.locator('.progress-text')).to_have_text(re.compile(r'^(3\d|4\d) %'), timeout=120_000)
            page.screenshot(path=str(out / 'station_running.png'))
            page.get_by_role('button', name='STOP', exact=True).click()
            expect(page.locator('.safety-reason')).to_contain_text('latched', timeout=30_000)
            expect(page.locator('.progress-text')).to_have_text('SAFETY_STOP', timeout=60_000)
            time.sleep(1.0)
            page.screenshot(path=str(out / 'station_stopped.png'))
            browser.close()
    finally:
        if gui is not None:
            gui.stop(timeout=10.0)
        graph.stop()


if __name__ == '__main__':
    main(Path(sys.argv[1]))
