"""Drive the operator station from a headless Chromium: the 'other machine's' browser.

``python gui_browser_check.py URL TOKEN`` (run inside a network namespace by
test_operator_gui_netns.py) prints one JSON object: the status without the token, the state
the page showed, the plan and robot-plan messages and the run's outcome.
"""
from __future__ import annotations

import json
import re
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from gui_helpers import http_status, launch_browser  # noqa: E402


def main(url: str, token: str) -> None:
    from playwright.sync_api import expect, sync_playwright
    deadline = time.monotonic() + 90.0             # the station may still be starting
    while True:
        try:
            out = {'without_token': http_status(url)}
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)
    with sync_playwright() as p:
        browser = launch_browser(p)
        page = browser.new_page(viewport={'width': 1400, 'height': 1150})
        page.goto(f'{url}?token={token}')
        state = page.locator('.safety-state')
        expect(state).to_have_text('OK', timeout=60_000)
        out['state'] = state.inner_text()
        expect(page.locator('.start-select')).not_to_have_text(re.compile(r'^start pose$'), timeout=30_000)
        message = page.locator('.op-message')
        page.get_by_role('button', name='Plan', exact=True).click()
        expect(message).to_have_text(re.compile(r'^plan \S+: \d+ waypoints'), timeout=120_000)
        out['plan'] = message.inner_text()
        page.get_by_role('button', name='Robot plan', exact=True).click()
        expect(message).to_have_text(re.compile(r'^robot plan for'), timeout=120_000)
        out['robot_plan'] = message.inner_text()
        page.get_by_role('button', name='Execute', exact=True).click()
        page.get_by_role('button', name='Move the robot', exact=True).click()
        expect(page.locator('.progress-text')).to_have_text(re.compile(r'^[A-Z_]+$'), timeout=180_000)
        out['outcome'] = page.locator('.progress-text').inner_text()
        out['message'] = message.inner_text()
        browser.close()
    print(json.dumps(out))


if __name__ == '__main__':
    main(sys.argv[1], sys.argv[2])
