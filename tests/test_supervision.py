"""Launcher supervision on the real graph (issue 16): idle nodes are restarted, the rest stop it.

`launch_graph` runs as a process, as an operator starts it; nodes are killed with SIGKILL by pid
(a crash, not a request to stop).  The driver and the monitor must keep their pids throughout.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading

import psutil
import pytest
from e2e_helpers import plan_default, wait_for

from bioplan_safety.ros.processes import find_executable


class Launcher:
    """`launch_graph` in a process, its output collected by a thread."""

    def __init__(self, tmp_path, *args):
        env = dict(os.environ, BIOPLAN_ROOT=str(tmp_path))
        self.proc = subprocess.Popen(
            [find_executable('bioplan_executor', 'launch_graph'), '--log-dir',
             str(tmp_path / 'logs'), *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, env=env)
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line)

    def text(self) -> str:
        return ''.join(self.lines)

    def wait_for(self, words: str, timeout: float) -> bool:
        return bool(wait_for(lambda: words in self.text(), timeout, period=0.1))

    def node_pid(self, executable: str) -> int:
        """Pid of the node process started from .../lib/<package>/<executable>."""
        for child in psutil.Process(self.proc.pid).children(recursive=True):
            try:
                cmd = child.cmdline()
            except psutil.NoSuchProcess:
                continue
            if any(part.endswith('/' + executable) for part in cmd[:2]):
                return child.pid
        raise AssertionError(f'no {executable} process under the launcher')

    def close(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()


@pytest.fixture
def launcher(tmp_path, starts_graph):
    running = Launcher(tmp_path, '--restart-backoff', '0.5')
    try:
        assert running.wait_for('graph ready', 150.0), running.text()
        yield running
    finally:
        running.close()
        print(running.text()[-4000:])


def _launcher_statuses(ros_node, timeout=10.0) -> dict:
    """The launcher's DiagnosticStatus per node from the next /diagnostics messages."""
    from diagnostic_msgs.msg import DiagnosticArray
    seen: dict = {}
    sub = ros_node.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: seen.update({s.name: s for s in m.status if s.name.startswith('launcher: ')}),
        10)
    try:
        wait_for(lambda: len(seen) >= 5, timeout, period=0.1)
        return dict(seen)
    finally:
        ros_node.destroy_subscription(sub)


def test_kill_9_idle_planner_is_restarted_and_the_graph_plans_on(launcher, ros_node, operator):
    driver = launcher.node_pid('mock_franka_driver')
    monitor = launcher.node_pid('safety_monitor')
    planner = launcher.node_pid('planner')
    workers = psutil.Process(planner).children(recursive=True)
    assert workers, 'the planner has no pre-started worker process'
    os.kill(planner, signal.SIGKILL)
    assert launcher.wait_for('[launcher] restarted planner', 30.0), launcher.text()
    assert 'node planner died (killed by SIGKILL); restarting it' in launcher.text()
    gone, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive, f'the dead planner left its worker behind: {alive}'
    # the operator plans (and the robot side on top) once the new planner is up
    assert operator.wait_for_graph(60.0) == []
    assert wait_for(lambda: operator.list_scenarios().success, 60.0, period=0.5)
    plan, robot = plan_default(operator, seed=3)
    assert plan.success and robot.success
    status = _launcher_statuses(ros_node)
    planner_status = status['launcher: planner']
    values = {kv.key: kv.value for kv in planner_status.values}
    assert values['restarts'] == '1' and 'SIGKILL' in values['last_exit'], values
    assert status['launcher: safety_monitor'].message == 'running'
    # the driver and the monitor never stopped
    assert launcher.node_pid('mock_franka_driver') == driver
    assert launcher.node_pid('safety_monitor') == monitor
    assert launcher.proc.poll() is None
    assert operator.status().state is not None


def test_idle_recorder_is_restarted_but_a_recording_one_stops_the_graph(launcher, ros_node):
    from bioplan_msgs.srv import StartRecording
    from bioplan_safety import names
    from bioplan_safety.ros.services import call_service
    monitor = launcher.node_pid('safety_monitor')
    os.kill(launcher.node_pid('recorder'), signal.SIGKILL)
    assert launcher.wait_for('[launcher] restarted recorder', 30.0), launcher.text()
    assert launcher.node_pid('safety_monitor') == monitor
    client = ros_node.create_client(StartRecording, names.RECORDER_START_SERVICE)
    assert client.wait_for_service(timeout_sec=60.0)
    started = call_service(ros_node, StartRecording, names.RECORDER_START_SERVICE,
                           StartRecording.Request(run_id='supervision_drill'), timeout=60.0)
    assert started.success, started.message
    os.kill(launcher.node_pid('recorder'), signal.SIGKILL)   # at once: no poll to wait for
    launcher.proc.wait(timeout=90)
    assert launcher.proc.returncode == 1
    text = launcher.text()
    assert (f'node recorder died (killed by SIGKILL while recording a run, bag '
            f'{started.bag_path} unfinished)') in text, text
    assert 'bringing the run to a safe stop' in text
