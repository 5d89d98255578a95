"""Launcher supervision (issue 16): restart policy with fake processes (no ROS, no processes)."""

from bioplan_executor.launcher import RestartPolicy, Supervisor


class FakeProcess:
    def __init__(self):
        self.popen = object()
        self.pid = 100
        self.code = None
        self.starts = 0

    def alive(self):
        return self.code is None

    def returncode(self):
        return self.code

    def start(self):
        self.starts += 1
        self.pid += 1
        self.code = None

    def log_text(self):
        return 'last words'


class FakeGraph:
    def __init__(self, *names, recording_state=None):
        self.processes = {n: FakeProcess() for n in names}
        self.recording_state = recording_state


def _supervisor(*names, recording_state=None, **policy):
    graph = FakeGraph(*names, recording_state=recording_state)
    lines, published = [], []
    sup = Supervisor(graph, RestartPolicy(**policy), log=lines.append, publish=published.append)
    return graph, sup, lines, published


def test_planner_restarts_with_doubling_backoff_then_gives_up():
    graph, sup, lines, published = _supervisor('planner', 'safety_monitor', backoff=1.0,
                                               max_restarts=3, window=300.0)
    planner = graph.processes['planner']
    t = 0.0
    delays = []
    for _ in range(3):
        planner.code = -9
        assert sup.step(t) == []                 # not fatal: scheduled
        died = t
        while planner.starts == len(delays):
            t += 0.1
            assert sup.step(t) == []
        delays.append(t - died)
        t += 1.0
    assert [round(d) for d in delays] == [1, 2, 4]     # (polled every 0.1 s)
    assert any('restarting it in 1.0 s' in x and 'killed by SIGKILL' in x for x in lines)
    # the fourth death within the window: reported, not restarted, and not fatal for the graph
    planner.code = -11
    assert sup.step(t) == []
    for _ in range(100):
        t += 0.1
        sup.step(t)
    assert planner.starts == 3
    assert any('not restarting it again' in x for x in lines)
    status = {name: (level, msg) for name, level, msg, _ in published[-1]}
    assert status['launcher: planner'][0] == 2 and 'gave up' in status['launcher: planner'][1]
    assert status['launcher: safety_monitor'] == (0, 'running')


def test_backoff_returns_to_its_start_after_a_stable_period():
    graph, sup, lines, _ = _supervisor('planner', backoff=1.0, stable_after=60.0)
    planner = graph.processes['planner']
    planner.code = 1
    sup.step(0.0)
    sup.step(1.0)
    assert planner.starts == 1
    sup.step(100.0)                              # up for 99 s
    planner.code = 1
    sup.step(100.0)
    sup.step(101.0)
    assert planner.starts == 2                   # again after 1 s, not 2 s


def test_driver_monitor_executor_deaths_are_fatal():
    for name in ('mock_franka_driver', 'safety_monitor', 'executor'):
        graph, sup, _, _ = _supervisor(name, 'planner')
        graph.processes[name].code = -9
        fatal = sup.step(0.0)
        assert [d.name for d in fatal] == [name] and 'SIGKILL' in fatal[0].description
        assert graph.processes[name].starts == 0


def test_recorder_restarts_only_when_idle(tmp_path):
    state = tmp_path / 'recorder.recording'
    graph, sup, _, _ = _supervisor('recorder', recording_state=state)
    rec = graph.processes['recorder']
    sup.step(0.0)
    rec.code = -9
    assert sup.step(0.1) == []
    sup.step(2.0)
    assert rec.starts == 1
    state.write_text('/bags/run/run_0.mcap\n')   # what the recorder writes on a start
    sup.step(2.5)
    assert sup.statuses()[0][3]['recording'] == 'true'
    rec.code = -9                                # killed before the launcher stepped again
    fatal = sup.step(2.6)
    assert [d.name for d in fatal] == ['recorder'] and rec.starts == 1
    assert 'while recording a run, bag /bags/run/run_0.mcap unfinished' in fatal[0].description


def test_recorder_killed_between_two_steps_of_the_launcher_is_still_seen_recording(tmp_path):
    """The race of a poll of open files: the start and the kill both fall between two steps."""
    state = tmp_path / 'recorder.recording'
    graph, sup, _, _ = _supervisor('recorder', recording_state=state)
    sup.step(0.0)
    state.write_text('/bags/run/run_0.mcap\n')
    graph.processes['recorder'].code = -9
    assert [d.name for d in sup.step(0.1)] == ['recorder']


def test_recording_state_reads_the_file():
    from pathlib import Path
    from bioplan_executor.launcher import read_recording_state
    assert read_recording_state(None) is None
    assert read_recording_state(Path('/nonexistent/recorder.recording')) is None
    # a folder where the file should be cannot be read: counted as recording, never as idle
    assert read_recording_state(Path('/')) is not None
