"""Start the bioplan node graph as separate processes, wait until it is ready, stop it cleanly.

`ros2 run bioplan_executor launch_graph [--params FILE] [--log-dir DIR]` (or the same installed
executable without ros2cli). Each node is started the way `ros2 run` starts it (``ros2 run`` where
ros2cli exists), with the one parameter file, and writes its own log file. The launcher waits until
every service is available and robot state and safety status are flowing, then runs until Ctrl-C or
SIGTERM. Shutdown is ordered so that nothing is lost: the monitor latches an operator STOP (the
driver holds the robot), then the executor, the recorder (the bag is finalised), the planner, the
monitor and the driver are stopped in turn, each with SIGINT first.

Supervision (:class:`Supervisor`): a node whose death does not endanger the casualty is restarted
instead: the planner always, the recorder when it had no bag open (no run being recorded: the
recorder keeps a state file, ``recorder.recording`` in the log folder, for as long as a bag is
open, so a kill -9 at any moment leaves the answer behind). Each
restart is logged and published on ``/diagnostics`` (one DiagnosticStatus per node, name
``launcher: <node>``, with its pid, restarts and last exit), after a back-off that doubles from
``--restart-backoff`` up to 30 s and returns to the start once a node has stayed up for 60 s;
after ``--max-restarts`` restarts within 300 s the launcher gives up on that node and reports it
as ERROR (the rest of the graph runs on). The driver, the monitor, the executor, or the recorder
in the middle of a run: the launcher says which died and how, brings the run to a safe stop and
exits non-zero, as before.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from bioplan_safety.ros.processes import NodeProcess, describe_exit

# Start order: the robot and its watchdog first, then the recorder, the planner, the executor.
GRAPH = (
    ('mock_franka_driver', 'bioplan_executor', 'mock_franka_driver'),
    ('safety_monitor', 'bioplan_safety', 'safety_monitor'),
    ('recorder', 'bioplan_safety', 'recorder'),
    ('planner', 'bioplan_planner', 'planner'),
    ('executor', 'bioplan_executor', 'executor'),
)
# Stop order: nothing commands motion any more before the robot and the recorder go.
STOP_ORDER = ('executor', 'recorder', 'planner', 'safety_monitor', 'mock_franka_driver')


def default_params_file() -> str:
    """The graph's parameter file installed with bioplan_executor (config/graph.yaml)."""
    from ament_index_python.packages import get_package_share_directory
    return str(Path(get_package_share_directory('bioplan_executor')) / 'config' / 'graph.yaml')


def write_params(path: str | os.PathLike, overrides: dict) -> str:
    """graph.yaml with ``{node: {parameter: value}}`` merged in, written to ``path``; returns it.

    For a graph started with a few parameters changed (tests, benchmarks): the rest of the file
    stays as installed.
    """
    import yaml
    with open(default_params_file()) as f:
        params = yaml.safe_load(f)
    for node, values in overrides.items():
        section = params.setdefault(node, {}).get('ros__parameters') or {}
        section.update(values)
        params[node]['ros__parameters'] = section
    Path(path).write_text(yaml.safe_dump(params))
    return str(path)


def default_log_dir() -> Path:
    root = Path(os.environ.get('BIOPLAN_ROOT', Path.cwd()))
    return root / 'ros2_ws' / 'log' / 'graph' / time.strftime('%Y%m%d-%H%M%S')




#: Nodes restarted instead of stopping the graph: 'always', or 'idle' (not while recording).
RESTARTABLE = {'planner': 'always', 'recorder': 'idle'}

#: The recorder's state file in the log folder (its ``state_file`` parameter).
RECORDING_STATE_FILE = 'recorder.recording'


def read_recording_state(path: Path | None) -> str | None:
    """What the recorder's state file says: the open bag's path, or None (no bag open).

    The recorder writes the file before a start is answered and removes it once the bag is
    finished, so the file outlives a recorder killed mid-run (a poll of its open files would race
    with the kill).
    """
    if path is None:
        return None
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    except OSError as exc:
        return f'(state file unreadable: {exc})'  # be safe: count it as recording
    return text.strip() or '(unnamed bag)'


@dataclass
class NodeDeath:
    name: str
    description: str
    log_tail: str


class Graph:
    """The running graph: one NodeProcess per node, readiness checks, ordered safe shutdown.

    Parameters
    ----------
    params_file:
        ROS 2 parameter YAML with one section per node name.
    log_dir:
        Folder for one log file per node.
    nodes:
        Subset of node names to start (default: all of GRAPH).
    env:
        Extra environment for the node processes.
    """

    def __init__(self, params_file: str | None = None, log_dir: str | os.PathLike | None = None,
                 nodes: list[str] | None = None, env: dict | None = None):
        self.params_file = params_file or default_params_file()
        self.log_dir = Path(log_dir) if log_dir else default_log_dir()
        wanted = set(nodes) if nodes else {name for name, _, _ in GRAPH}
        unknown = wanted - {name for name, _, _ in GRAPH}
        if unknown:
            raise ValueError(f'unknown node(s) {sorted(unknown)}; known: {[n for n, _, _ in GRAPH]}')
        self.processes: dict[str, NodeProcess] = {}
        self.recording_state = self.log_dir / RECORDING_STATE_FILE if 'recorder' in wanted else None
        for name, package, executable in GRAPH:
            if name in wanted:
                args = ['--ros-args', '--params-file', self.params_file]
                if name == 'recorder':
                    args += ['-p', f'state_file:={self.recording_state}']
                self.processes[name] = NodeProcess(package, executable, args=args,
                                                   log_path=self.log_dir / f'{name}.log', env=env)
        self._stopping = False

    def start(self) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        if self.recording_state is not None:
            self.recording_state.unlink(missing_ok=True)  # left by an earlier graph in this folder
        for process in self.processes.values():
            process.start()

    def dead_nodes(self) -> list[NodeDeath]:
        """Nodes that have exited (while the graph was not being stopped)."""
        deaths = []
        for name, process in self.processes.items():
            if process.popen is not None and not process.alive():
                deaths.append(NodeDeath(name, describe_exit(process.returncode()),
                                        process.log_text()[-1500:]))
        return deaths

    def wait_ready(self, timeout: float = 60.0, progress=print) -> list[str]:
        """Wait until services answer and robot state/status flow; return what is still missing."""
        import rclpy
        from rclpy.signals import SignalHandlerOptions
        from std_srvs.srv import Trigger

        from bioplan_msgs.msg import FrankaRobotState, SafetyStatus
        from bioplan_msgs.srv import ListScenarios, PlanRobotMotion, StartRecording
        from bioplan_safety import names
        from bioplan_safety.ros.qos import LATCHED_QOS, ROBOT_STATE_QOS
        checks_srv = {'planner': (ListScenarios, names.LIST_SCENARIOS_SERVICE),
                      'executor': (PlanRobotMotion, names.PLAN_ROBOT_SERVICE),
                      'recorder': (StartRecording, names.RECORDER_START_SERVICE),
                      'safety_monitor': (Trigger, names.MONITOR_RESET_SERVICE)}
        from rclpy.executors import SingleThreadedExecutor
        context = rclpy.context.Context()
        rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node(f'bioplan_launcher_{os.getpid()}', context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        seen = {'robot_state': False, 'safety_status': False}
        node.create_subscription(FrankaRobotState, names.ROBOT_STATE_TOPIC,
                                 lambda _: seen.__setitem__('robot_state', True), ROBOT_STATE_QOS)
        node.create_subscription(SafetyStatus, names.SAFETY_STATUS_TOPIC,
                                 lambda _: seen.__setitem__('safety_status', True), LATCHED_QOS)
        clients = {name: node.create_client(t, srv) for name, (t, srv) in checks_srv.items()
                   if name in self.processes}
        deadline = time.monotonic() + timeout
        missing: list[str] = []
        try:
            while time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.1)
                missing = [f'service of {name}' for name, c in clients.items() if not c.service_is_ready()]
                if 'mock_franka_driver' in self.processes and not seen['robot_state']:
                    missing.append('robot state')
                if 'safety_monitor' in self.processes and not seen['safety_status']:
                    missing.append('safety status')
                if self.dead_nodes():
                    missing.append('dead node(s): ' + ', '.join(d.name for d in self.dead_nodes()))
                    break
                if not missing:
                    break
        finally:
            executor.shutdown()
            node.destroy_node()
            rclpy.try_shutdown(context=context)
        return missing

    def safe_stop(self, timeout: float = 5.0) -> None:
        """Latch an operator STOP in the monitor (the driver holds, the executor aborts)."""
        if 'safety_monitor' not in self.processes or not self.processes['safety_monitor'].alive():
            return
        import rclpy
        from rclpy.signals import SignalHandlerOptions
        from std_srvs.srv import Trigger

        from bioplan_safety import names

        context = rclpy.context.Context()
        rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node(f'bioplan_launcher_stop_{os.getpid()}', context=context)
        try:
            client = node.create_client(Trigger, names.MONITOR_STOP_SERVICE)
            if client.wait_for_service(timeout_sec=timeout):
                from rclpy.executors import SingleThreadedExecutor
                executor = SingleThreadedExecutor(context=context)
                executor.add_node(node)
                future = client.call_async(Trigger.Request())
                executor.spin_until_future_complete(future, timeout_sec=timeout)
                executor.shutdown()
        finally:
            node.destroy_node()
            rclpy.try_shutdown(context=context)

    def stop(self, settle: float = 1.0) -> dict[str, str]:
        """Ordered, clean shutdown; returns how each node ended."""
        if self._stopping:
            return {}
        self._stopping = True
        try:
            self.safe_stop()
        except Exception as exc:  # noqa: BLE001 - shutdown must go on whatever the graph answers
            print(f'[launcher] could not latch STOP in the monitor: {exc}', file=sys.stderr)
        time.sleep(settle)  # let the executor see the STOP and stop the recording
        outcome = {}
        for name in STOP_ORDER:
            process = self.processes.get(name)
            if process is None or process.popen is None:
                continue
            code = process.stop(timeout=15.0 if name == 'recorder' else 10.0)
            outcome[name] = describe_exit(code)
        return outcome


@dataclass
class RestartPolicy:
    """Back-off of the supervised restarts (see the module docstring)."""

    backoff: float = 1.0
    max_backoff: float = 30.0
    stable_after: float = 60.0
    max_restarts: int = 5
    window: float = 300.0


@dataclass
class _Supervised:
    restarts: int = 0
    restart_times: list = field(default_factory=list)
    backoff: float = 0.0
    due: float | None = None           # restart scheduled at this monotonic time
    started_at: float = 0.0
    last_exit: str = ''
    gave_up: bool = False


class Supervisor:
    """Restart policy of the running graph, one :meth:`step` per loop of the launcher.

    Parameters
    ----------
    graph : Graph
    policy : RestartPolicy
    log : callable
        ``log(text)``, e.g. print.
    publish : callable, optional
        ``publish(statuses)`` with a list of ``(name, level, message, {key: value})``; level is
        0 OK, 1 WARN, 2 ERROR (diagnostic_msgs/DiagnosticStatus).
    """

    def __init__(self, graph: 'Graph', policy: RestartPolicy | None = None, log=print,
                 publish=None):
        self.graph = graph
        self.policy = policy or RestartPolicy()
        self.log = log
        self.publish = publish
        now = time.monotonic()
        self.state = {name: _Supervised(backoff=self.policy.backoff,
                                        started_at=now) for name in graph.processes}
        self._last_publish = 0.0

    def step(self, now: float | None = None) -> list[NodeDeath]:
        """Poll the nodes once; restart what may be restarted; return the fatal deaths."""
        now = time.monotonic() if now is None else now
        fatal: list[NodeDeath] = []
        changed = False
        for name, process in self.graph.processes.items():
            st = self.state[name]
            if st.gave_up or process.popen is None:
                continue
            if process.alive():
                if st.restarts and now - st.started_at > self.policy.stable_after:
                    st.backoff = self.policy.backoff
                continue
            if st.due is not None:
                if now >= st.due:
                    process.start()
                    st.due, st.started_at = None, now
                    self.log(f'[launcher] restarted {name} (pid {process.pid}, restart '
                             f'{st.restarts})')
                    changed = True
                continue
            how = describe_exit(process.returncode())
            policy = RESTARTABLE.get(name)
            bag = self._open_bag() if policy == 'idle' else None
            if policy is None or bag is not None:
                why = f' while recording a run, bag {bag} unfinished' if bag is not None else ''
                fatal.append(NodeDeath(name, how + why, process.log_text()[-1500:]))
                continue
            st.last_exit = how
            st.restart_times = [t for t in st.restart_times if now - t < self.policy.window]
            if len(st.restart_times) >= self.policy.max_restarts:
                st.gave_up = True
                self.log(f'[launcher] node {name} died ({how}) after {len(st.restart_times)} '
                         f'restarts within {self.policy.window:.0f} s: not restarting it again; '
                         f'last log lines:\n{process.log_text()[-1500:]}')
                changed = True
                continue
            st.restarts += 1
            st.restart_times.append(now)
            st.due = now + st.backoff
            self.log(f'[launcher] node {name} died ({how}); restarting it in {st.backoff:.1f} s '
                     f'(restart {st.restarts}); last log lines:\n{process.log_text()[-800:]}')
            st.backoff = min(self.policy.max_backoff, 2.0 * st.backoff)
            changed = True
        if self.publish is not None and (changed or now - self._last_publish >= 1.0):
            self._last_publish = now
            self.publish(self.statuses())
        return fatal

    def _open_bag(self) -> str | None:
        return read_recording_state(self.graph.recording_state)

    def statuses(self) -> list[tuple]:
        """One ``(name, level, message, values)`` per node (see ``publish``)."""
        out = []
        for name, process in self.graph.processes.items():
            st = self.state[name]
            values = {'pid': str(process.pid or ''), 'restarts': str(st.restarts),
                      'last_exit': st.last_exit}
            if st.gave_up:
                level, msg = 2, (f'down: gave up after {len(st.restart_times)} restarts '
                                 f'within {self.policy.window:.0f} s ({st.last_exit})')
            elif st.due is not None:
                level, msg = 1, f'restarting after {st.last_exit}'
            elif not process.alive():
                level, msg = 2, f'dead ({describe_exit(process.returncode())})'
            elif st.restarts:
                level, msg = 1, f'running, restarted {st.restarts}x (last: {st.last_exit})'
            else:
                level, msg = 0, 'running'
            if name == 'recorder' and process.alive():
                values['recording'] = str(self._open_bag() is not None).lower()
            out.append((f'launcher: {name}', level, msg, values))
        return out


class DiagnosticsPublisher:
    """The launcher's own node: publishes :meth:`Supervisor.statuses` on /diagnostics."""

    def __init__(self):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.signals import SignalHandlerOptions
        self._rclpy = rclpy
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(f'bioplan_launcher_{os.getpid()}', context=self.context)
        self.pub = self.node.create_publisher(DiagnosticArray, '/diagnostics', 10)

    def __call__(self, statuses) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
        msg = DiagnosticArray()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        for name, level, text, values in statuses:
            msg.status.append(DiagnosticStatus(
                level=bytes([level]), name=name, message=text, hardware_id='bioplan_launcher',
                values=[KeyValue(key=k, value=v) for k, v in values.items()]))
        self.pub.publish(msg)

    def close(self) -> None:
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='launch_graph', description=__doc__.split('\n\n')[0])
    parser.add_argument('--params', default=None, help='parameter YAML (default: config/graph.yaml)')
    parser.add_argument('--log-dir', default=None, help='folder for the node logs')
    parser.add_argument('--nodes', default='', help='comma-separated subset of nodes to start')
    parser.add_argument('--ready-timeout', type=float, default=90.0)
    parser.add_argument('--restart-backoff', type=float, default=1.0,
                        help='first delay before restarting a supervised node [s] (doubles)')
    parser.add_argument('--max-restarts', type=int, default=5,
                        help='restarts of one node within 300 s before the launcher gives up')
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    graph = Graph(args.params, args.log_dir, [n for n in args.nodes.split(',') if n] or None)
    stop_requested = threading.Event()

    def on_signal(signum, _frame):
        stop_requested.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    print(f'[launcher] starting {", ".join(graph.processes)}; logs in {graph.log_dir}', flush=True)
    exit_code = 1
    diagnostics = None
    try:
        graph.start()
        missing = graph.wait_ready(timeout=args.ready_timeout)
        if missing:
            print(f'[launcher] graph not ready: missing {", ".join(missing)}', flush=True)
        else:
            print('[launcher] graph ready', flush=True)
            exit_code = 0
            diagnostics = DiagnosticsPublisher()
            supervisor = Supervisor(graph, RestartPolicy(backoff=args.restart_backoff,
                                                         max_restarts=args.max_restarts),
                                    log=lambda text: print(text, flush=True), publish=diagnostics)
            while not stop_requested.wait(0.1):
                deaths = supervisor.step()
                if deaths:
                    for death in deaths:
                        print(f'[launcher] node {death.name} died ({death.description}); last log '
                              f'lines:\n{death.log_tail}', flush=True)
                    print('[launcher] bringing the run to a safe stop', flush=True)
                    exit_code = 1
                    break
    finally:
        # Whatever happened above (even a bug in the launcher), no node outlives it.
        if diagnostics is not None:
            diagnostics.close()
        outcome = graph.stop()
        print('[launcher] stopped: ' + ', '.join(f'{k} {v}' for k, v in outcome.items()), flush=True)
    return exit_code


if __name__ == '__main__':
    sys.exit(main())
