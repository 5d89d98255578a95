"""The operator station's security rules on the running process: the bind rule, the token on
every request (page, assets, files, socket.io polling and websocket handshake), files only from
bags/, and a real browser that gets in with the token and sees nothing without it."""
from __future__ import annotations

import http.client
import subprocess

import pytest
from gui_helpers import TOKEN, free_port, http_status, launch_browser, require_chromium, wait_http

from bioplan_safety.ros.processes import find_executable

pytestmark = pytest.mark.browser


def test_a_non_loopback_bind_without_a_token_refuses_to_start(starts_nodes):
    gui = find_executable('bioplan_executor', 'operator_gui')
    for args in (['--host', '0.0.0.0'], ['--host', '::'], ['--host', '0.0.0.0', '--token', 'short']):
        done = subprocess.run([gui, *args, '--port', str(free_port())], capture_output=True, text=True,
                              timeout=60, env={**__import__('os').environ, 'BIOPLAN_GUI_TOKEN': ''})
        assert done.returncode == 2, (args, done.stdout, done.stderr)
        assert 'token' in done.stderr and 'serving' not in done.stdout


def _websocket_handshake(port: int, headers: dict) -> int:
    conn = http.client.HTTPConnection('127.0.0.1', port, timeout=5)
    conn.request('GET', '/_nicegui_ws/socket.io/?EIO=4&transport=websocket', headers={
        'Connection': 'Upgrade', 'Upgrade': 'websocket', 'Sec-WebSocket-Version': '13',
        'Sec-WebSocket-Key': 'dGhlIHNhbXBsZSBub25jZQ==', **headers})
    status = conn.getresponse().status
    conn.close()
    return status


def test_every_request_needs_the_token_and_files_come_only_from_bags(node_process, tmp_path):
    require_chromium()
    bags = tmp_path / 'bags'
    (bags / 'run1' / 'analysis').mkdir(parents=True)
    (bags / 'run1' / 'analysis' / 'forces_models.png').write_bytes(b'\x89PNG\r\n\x1a\n')
    (tmp_path / 'secret.png').write_bytes(b'\x89PNG secret')
    port = free_port()
    gui = node_process('bioplan_executor', 'operator_gui', '--port', str(port), '--bags-dir', str(bags),
                       env={'BIOPLAN_GUI_TOKEN': TOKEN})
    base = f'http://127.0.0.1:{port}'
    wait_http(base + '/', gui)
    good = {'Authorization': f'Bearer {TOKEN}'}
    # without the token: 401; a wrong one: 403 -- the page, an asset, a file, socket.io
    for path in ('/', '/_nicegui/3.18.0/static/nicegui.js', '/bags/run1/analysis/forces_models.png',
                 '/_nicegui_ws/socket.io/?EIO=4&transport=polling'):
        assert http_status(base + path) == 401, path
        assert http_status(base + path, {'Authorization': 'Bearer wrong-token-0123456789'}) == 403, path
        assert http_status(base + path, {'Cookie': 'bioplan_gui_token=wrong-token-0123456789'}) == 403, path
    assert _websocket_handshake(port, {}) == 403
    assert _websocket_handshake(port, {'Cookie': 'bioplan_gui_token=wrong-token-0123456789'}) == 403
    # with it
    assert http_status(base + '/', good) == 200
    assert http_status(base + f'/?token={TOKEN}') == 303          # sets the cookie, drops the query
    assert http_status(base + '/bags/run1/analysis/forces_models.png', good) == 200
    for path in ('/bags/../secret.png', '/bags/%2e%2e/secret.png', '/bags/run1/../../secret.png',
                 '/bags/%2Fetc%2Fpasswd'):
        assert http_status(base + path, good) in (403, 404), path
    assert http_status(base + '/bags/run1/analysis/missing.png', good) == 404

    # a real browser: with the token in the URL it sees the station; without, only the refusal
    from playwright.sync_api import sync_playwright
    with sync_playwright() as p:
        browser = launch_browser(p)
        try:
            page = browser.new_page()
            response = page.goto(base + '/')
            assert response.status == 401
            assert page.get_by_role('button', name='STOP').count() == 0
            page.goto(base + f'/?token={TOKEN}')
            page.get_by_role('button', name='STOP', exact=True).wait_for(timeout=20_000)
            assert 'token' not in page.url
            page.locator('.safety-state').wait_for(timeout=10_000)
        finally:
            browser.close()
    assert gui.alive()
