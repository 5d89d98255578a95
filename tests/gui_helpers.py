"""Helpers of the operator-station tests: the GUI process, a real headless Chromium, pixels.

The browser is Debian's ``chromium`` package driven by Playwright (its PyPI wheel carries the
driver; no browser is ever downloaded). `make test` installs the package when it is missing; a
test that finds no browser fails with the one line that says so (never a silent skip).
"""
from __future__ import annotations

import io
import os
import socket
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = os.environ.get('BIOPLAN_CHROMIUM', '/usr/bin/chromium')
CHROMIUM_ARGS = ['--no-sandbox', '--enable-unsafe-swiftshader', '--disable-dev-shm-usage',
                 '--disable-background-networking', '--disable-component-update',
                 '--disable-default-apps', '--no-first-run', '--disable-sync']
TOKEN = 'test-token-0123456789abcdef'


def require_chromium() -> str:
    if not Path(CHROMIUM).exists():
        pytest.fail(f'{CHROMIUM} is missing: apt-get install -y chromium (make test does this as root)',
                    pytrace=False)
    return CHROMIUM


def free_port(host: str = '127.0.0.1') -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def http_status(url: str, headers: dict | None = None, timeout: float = 5.0) -> int:
    """Status of a GET (redirects not followed)."""
    class NoRedirect(urllib.request.HTTPRedirectHandler):
        def redirect_request(self, *args, **kwargs):
            return None
    opener = urllib.request.build_opener(NoRedirect)
    try:
        with opener.open(urllib.request.Request(url, headers=headers or {}), timeout=timeout) as r:
            return r.status
    except urllib.error.HTTPError as exc:
        return exc.code


def wait_http(url: str, process=None, timeout: float = 60.0, headers: dict | None = None) -> None:
    """Wait until the server answers (any status); fail with the process's log if it died."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process is not None and not process.alive():
            pytest.fail(f'operator_gui exited ({process.returncode()}):\n{process.log_text()[-3000:]}')
        try:
            http_status(url, headers, timeout=2.0)
            return
        except (urllib.error.URLError, ConnectionError, OSError):
            time.sleep(0.2)
    pytest.fail(f'no answer from {url} within {timeout:.0f} s')


def launch_browser(playwright):
    return playwright.chromium.launch(executable_path=require_chromium(), args=CHROMIUM_ARGS)


def image(png: bytes) -> np.ndarray:
    """PNG bytes -> (h, w, 3) uint8."""
    from PIL import Image
    return np.asarray(Image.open(io.BytesIO(png)).convert('RGB'))


def changed_fraction(a: np.ndarray, b: np.ndarray, threshold: int = 24) -> float:
    """Fraction of pixels whose colour changed by more than ``threshold`` (any channel)."""
    return float(np.mean(np.max(np.abs(a.astype(int) - b.astype(int)), axis=2) > threshold))


def distinct_colours(a: np.ndarray) -> int:
    return len(np.unique(a.reshape(-1, 3) // 8, axis=0))


#: The mock driver's rate in the browser tests [Hz]. On this 2-core machine the 1 kHz driver and
#: the monitor that follows it take ~1.3 cores, and a software-rendering Chromium beside them gets
#: its main thread so rarely that single tasks last 1-2 s and the page's presence checks miss the
#: product's 1 s deadman (docs/decisions.md, the operator station in real Chromium). What these
#: tests check (the page, the workflow, the STOP, the deadman) does not depend on the robot's
#: publishing rate; the 1 kHz graph is exercised by the rest of the suite.
BROWSER_TEST_DRIVER_RATE_HZ = 250.0


def browser_test_params(path) -> str:
    """graph.yaml with the mock driver at :data:`BROWSER_TEST_DRIVER_RATE_HZ`, written to ``path``."""
    from bioplan_executor.launcher import write_params
    return write_params(path, {'mock_franka_driver': {'rate_hz': BROWSER_TEST_DRIVER_RATE_HZ}})
