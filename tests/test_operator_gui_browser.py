"""The operator station in a real headless Chromium, as an operator uses it.

One graph (the launcher's five nodes) and one `operator_gui` process serve the module; the
browser finds buttons by role and accessible name ("Plan", "Robot plan", "Execute", "STOP",
"Reset"), reads what the page shows, and the test checks the robot itself on
/panda/robot_state (the GUI never subscribes to it). Screenshots land in tmp_path (or
$BIOPLAN_SCREENSHOT_DIR).
"""
from __future__ import annotations

import os
import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from gui_helpers import (browser_test_params, changed_fraction, distinct_colours, free_port, image,
                         launch_browser, require_chromium, wait_http)

pytestmark = pytest.mark.browser

# The product's default deadman; the graph runs with the mock driver at
# gui_helpers.BROWSER_TEST_DRIVER_RATE_HZ so that the software-rendering browser gets the CPU it
# needs on this 2-core machine (see there).
DEADMAN = 1.0
SCENE_FPS = 5.0
VIEWPORT = {'width': 1280, 'height': 1000}
REST = 0.05                     # [rad/s] the executor's rest_velocity
#: [rad/s] above the Panda's joint speed limits (2.175-2.61 rad/s): a jump, not a motion
PLACEMENT_SPEED = 5.0


class RobotWatch:
    """Max joint speed of the robot, from the monitor's 25 Hz /bioplan/scene/robot_joints
    (measured q at the sample stamps; the 1 kHz robot state would cost this process a large
    share of a core the browser needs). The station never subscribes to either."""

    def __init__(self, node):
        from sensor_msgs.msg import JointState

        from bioplan_safety import names

        self.samples: list = []        # (monotonic, max |dq| since the previous sample)
        self._last = None              # (stamp [s], q)
        self._lock = threading.Lock()
        node.create_subscription(JointState, names.SCENE_ROBOT_JOINTS_TOPIC, self._on_joints, 10)

    def _on_joints(self, msg) -> None:
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        q = np.asarray(msg.position, dtype=float)
        last, self._last = self._last, (stamp, q)
        if last is None or stamp <= last[0] or len(q) != len(last[1]):
            return
        speed = float(np.max(np.abs(q - last[1]))) / (stamp - last[0]) if len(q) else 0.0
        if speed > PLACEMENT_SPEED:   # the idle mock placed at a new plan's start: not a motion
            return
        with self._lock:
            self.samples.append((time.monotonic(), speed))

    def since(self, t0: float) -> list:
        with self._lock:
            return [s for s in self.samples if s[0] >= t0]

    def moving(self) -> bool:
        recent = self.since(time.monotonic() - 0.2)
        return bool(recent) and max(v for _, v in recent) > REST

    def rest_since(self, t0: float, hold: float = 0.3) -> float | None:
        """First time after t0 from which the robot stayed below REST for ``hold`` seconds."""
        start = None
        for t, v in self.since(t0):
            if v <= REST:
                start = t if start is None else start
                if t - start >= hold:
                    return start
            else:
                start = None
        return None


@pytest.fixture(scope='module')
def station(tmp_path_factory, starts_graph):
    """The graph, the station on loopback, bags under a temporary BIOPLAN_ROOT."""
    from bioplan_executor.launcher import Graph
    from bioplan_safety.ros.processes import NodeProcess
    require_chromium()
    root = tmp_path_factory.mktemp('station')
    old_root = os.environ.get('BIOPLAN_ROOT')
    os.environ['BIOPLAN_ROOT'] = str(root)
    graph = Graph(params_file=browser_test_params(root / 'graph.yaml'), log_dir=root / 'logs')
    gui = None
    try:
        graph.start()
        missing = graph.wait_ready(timeout=120.0, progress=lambda *_: None)
        assert not missing, f'graph not ready: {missing}'
        port = free_port()
        gui = NodeProcess('bioplan_executor', 'operator_gui',
                          args=['--port', str(port), '--deadman-timeout', str(DEADMAN),
                                '--scene-fps', str(SCENE_FPS)],
                          log_path=root / 'operator_gui.log').start()
        url = f'http://127.0.0.1:{port}/'
        wait_http(url, gui)
        yield {'url': url, 'root': root, 'gui': gui}
    finally:
        if gui is not None:
            gui.stop(timeout=10.0)
            print(f'----- operator_gui -----\n{gui.log_text()[-3000:]}')
        graph.stop()
        for name, process in graph.processes.items():
            print(f'----- {name} (exit {process.returncode()}) -----\n{process.log_text()[-2000:]}')
        if old_root is None:
            os.environ.pop('BIOPLAN_ROOT', None)
        else:
            os.environ['BIOPLAN_ROOT'] = old_root


@pytest.fixture
def browser():
    from playwright.sync_api import sync_playwright
    with sync_playwright() as p:
        b = launch_browser(p)
        try:
            yield b
        finally:
            b.close()


def shots_dir(tmp_path) -> Path:
    d = Path(os.environ.get('BIOPLAN_SCREENSHOT_DIR', tmp_path))
    d.mkdir(parents=True, exist_ok=True)
    return d


def open_station(browser, url):
    from playwright.sync_api import expect
    page = browser.new_page(viewport=VIEWPORT)
    t0 = time.monotonic()
    page.on('console', lambda m: print(f'[console {time.monotonic() - t0:7.2f}] {m.type}: {m.text}'))
    page.on('pageerror', lambda e: print(f'[pageerror {time.monotonic() - t0:7.2f}] {e}'))
    page.on('framenavigated', lambda f: print(f'[navigated {time.monotonic() - t0:7.2f}] {f.url}'))
    page.goto(url)
    expect(page.locator('.safety-state')).to_have_text('OK', timeout=30_000)
    # socket.io's own events in the console: a reconnect or a reload shows in the test's output
    page.evaluate('''() => {
        const s = window.socket;
        s.on('disconnect', (reason) => console.log('socket.io disconnect: ' + reason));
        s.on('connect', () => console.log('socket.io connect'));
        s.io.on('reconnect_attempt', (n) => console.log('socket.io reconnect attempt ' + n));
        new PerformanceObserver((list) => list.getEntries().forEach((e) => {
            if (e.duration > 250) console.log('long task ' + Math.round(e.duration) + ' ms');
        })).observe({type: 'longtask'});
    }''')
    return page


def default_start_pose() -> str:
    from bioplan_executor.operator.client import OperatorClient
    with OperatorClient(f'test_gui_scenarios_{os.getpid()}') as client:
        r = client.list_scenarios()
    return {s.name: s for s in r.scenarios}[r.default_scenario].start_pose


def plan_and_robot_plan(page, seed: int):
    from playwright.sync_api import expect
    expect(page.locator('.start-select')).to_contain_text(default_start_pose(), timeout=20_000)
    page.locator('.seed-input input').fill(str(seed))
    message = page.locator('.op-message')
    page.get_by_role('button', name='Plan', exact=True).click()
    expect(message).to_have_text(re.compile(r'^plan \S+: \d+ waypoints'), timeout=90_000)
    page.get_by_role('button', name='Robot plan', exact=True).click()
    expect(message).to_have_text(re.compile(r'^robot plan for \S+'), timeout=90_000)


def execute(page):
    page.get_by_role('button', name='Execute', exact=True).click()
    page.get_by_role('button', name='Move the robot', exact=True).click()


def progress_percent(page) -> float:
    m = re.match(r'(\d+) %', page.locator('.progress-text').inner_text())
    return float(m.group(1)) if m else -1.0


def wait_progress(page, percent: float, timeout: float = 60.0) -> float:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        p = progress_percent(page)
        if p >= percent:
            return p
        time.sleep(0.1)
    pytest.fail(f'progress stayed below {percent} % ({page.locator(".progress-text").inner_text()!r})')


def test_plan_execute_stop_and_reset_in_a_real_browser(station, browser, ros_node, tmp_path):
    from playwright.sync_api import expect
    robot = RobotWatch(ros_node)
    shots = shots_dir(tmp_path)
    t_test = time.monotonic()
    page = open_station(browser, station['url'])
    stop = page.get_by_role('button', name='STOP', exact=True)
    expect(stop).to_be_visible()
    expect(stop).to_be_enabled()
    plan_and_robot_plan(page, seed=1)
    canvas = page.locator('.nicegui-scene canvas').first
    canvas.wait_for()

    def shot():
        # a clipped page screenshot: an element screenshot waits for the canvas to be "stable",
        # which a software-rendered, animating WebGL canvas on a loaded machine may never be
        return image(page.screenshot(clip=canvas.bounding_box()))
    print(f'[test {time.monotonic() - t_test:7.2f}] planned')
    before = shot()
    print(f'[test {time.monotonic() - t_test:7.2f}] screenshot')

    print(f'[test {time.monotonic() - t_test:7.2f}] execute')
    execute(page)
    wait_progress(page, 25.0)
    print(f'[test {time.monotonic() - t_test:7.2f}] 25 %')
    mid = shot()
    time.sleep(0.5)
    later = shot()
    assert distinct_colours(mid) > 20, 'the 3D canvas is blank'
    assert changed_fraction(before, mid) > 0.002, 'the scene did not change when the run started'
    assert changed_fraction(mid, later) > 0.0005, 'the scene is not updated while the robot moves'
    assert robot.moving(), 'the robot is not moving at 25 % progress'

    # STOP mid-run: latched in the monitor, the executor aborts, the robot comes to rest.
    expect(stop).to_be_visible()
    t_stop = time.monotonic()
    stop.click()
    expect(page.locator('.safety-state')).to_have_text('STOP', timeout=5_000)
    expect(page.locator('.safety-reason')).to_contain_text('latched', timeout=5_000)
    expect(page.locator('.op-message')).to_contain_text('SAFETY_STOP', timeout=15_000)
    expect(page.locator('.op-message')).to_contain_text('robot at rest')
    # The page said "robot at rest" (the executor's hold); the robot itself, on its joints:
    deadline = time.monotonic() + 5.0
    while (rest := robot.rest_since(t_stop)) is None and time.monotonic() < deadline:
        time.sleep(0.1)
    assert rest is not None, 'the robot is not at rest after the STOP'
    print(f'STOP: robot at rest {rest - t_stop:.2f} s after the click')
    expect(page.get_by_role('row').filter(has_text='SAFETY_STOP')).to_have_count(1)
    page.screenshot(path=str(shots / 'station_stopped.png'), full_page=True)
    time.sleep(0.5)
    after = robot.since(rest)        # it stays at rest: every joint sample since, for >= 0.5 s
    assert after and after[-1][0] - rest >= 0.5, after
    assert max(v for _, v in after) <= REST, 'robot moved after the STOP'

    page.get_by_role('button', name='Reset', exact=True).click()
    expect(page.locator('.safety-state')).to_have_text('OK', timeout=5_000)
    # The run's bag, analysed by analyze_bag on this machine: its plots in the page.
    expect(page.get_by_role('img', name=re.compile(r'forces_models\.png'))).to_be_visible(timeout=120_000)
    page.screenshot(path=str(shots / 'station_after_run.png'), full_page=True)
    page.close()


def test_closing_the_page_mid_run_holds_the_robot_within_the_deadman_timeout(station, browser, ros_node):
    from playwright.sync_api import expect
    robot = RobotWatch(ros_node)
    page = open_station(browser, station['url'])
    plan_and_robot_plan(page, seed=2)
    execute(page)
    wait_progress(page, 15.0)
    deadline = time.monotonic() + 5.0
    while not robot.moving() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert robot.moving(), 'the robot is not moving before the page closes'

    t_close = time.monotonic()
    page.close()                                   # the operator's tab is gone
    deadline = t_close + DEADMAN + 5.0
    rest = None
    while rest is None and time.monotonic() < deadline:
        time.sleep(0.1)
        rest = robot.rest_since(t_close, hold=0.3)
    assert rest is not None, 'the robot kept moving after the page closed'
    # Within the timeout after the last beat (at or before the close) plus two supervision
    # ticks, the hold itself (0.1 s), DDS latency and the 25 Hz sampling of the joints.
    assert rest - t_close <= DEADMAN + 0.8, f'at rest {rest - t_close:.2f} s after close'
    print(f'deadman: robot at rest {rest - t_close:.2f} s after the page closed (timeout {DEADMAN} s)')

    again = open_station(browser, station['url'])    # still OK: a deadman hold latches nothing
    expect(again.get_by_role('row').filter(has_text='OPERATOR_LOST')).to_have_count(1, timeout=15_000)
    expect(again.locator('.op-message')).to_contain_text('operator presence lost')
    again.close()


def test_cli_deadman_holds_the_robot_when_the_command_freezes(station, ros_node):
    """`operator execute --deadman`: the command beats; frozen (SIGSTOP), the robot holds."""
    import json
    import signal
    import subprocess

    from bioplan_executor.operator.client import OperatorClient
    from bioplan_safety.ros.processes import find_executable
    robot = RobotWatch(ros_node)
    with OperatorClient(f'test_cli_deadman_{os.getpid()}') as client:
        r = client.list_scenarios()
        scenario = {s.name: s for s in r.scenarios}[r.default_scenario]
        plan = client.plan(scenario.start_pose, scenario.goal_pose, seed=3)
        assert plan.success, plan.message
        assert client.plan_robot(plan.plan_id, seed=3).success
    cli = subprocess.Popen([find_executable('bioplan_executor', 'operator'), '--json', 'execute',
                            plan.plan_id, '--deadman', '--no-record'],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30.0
        while not robot.moving() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert robot.moving(), 'the robot did not start moving'
        t_moving = time.monotonic()
        time.sleep(1.0)
        assert robot.moving(), [(round(t - t_moving, 2), round(v, 3)) for t, v in robot.since(t_moving - 1.0)]
        t_freeze = time.monotonic()
        os.kill(cli.pid, signal.SIGSTOP)             # the operator's process hangs
        rest = None
        while rest is None and time.monotonic() < t_freeze + DEADMAN + 5.0:
            time.sleep(0.1)
            rest = robot.rest_since(t_freeze)
        assert rest is not None and DEADMAN - 0.3 <= rest - t_freeze <= DEADMAN + 0.8, rest
        os.kill(cli.pid, signal.SIGCONT)
        out, err = cli.communicate(timeout=60)
    finally:
        if cli.poll() is None:
            os.kill(cli.pid, signal.SIGCONT)
            cli.kill()
    assert cli.returncode == 1, out + err
    result = json.loads(out)
    from bioplan_msgs.msg import ErrorCodes
    assert result['error_code'] == ErrorCodes.OPERATOR_LOST and 'operator presence lost' in result['message']
