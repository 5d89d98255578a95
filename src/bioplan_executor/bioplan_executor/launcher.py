"""Start the bioplan node graph as separate processes, wait until it is ready, stop it cleanly.

`ros2 run bioplan_executor launch_graph [--params FILE] [--log-dir DIR]` (or the same installed
executable without ros2cli). Each node is started the way `ros2 run` starts it (``ros2 run`` where
ros2cli exists), with the one parameter file, and writes its own log file. The launcher waits until
every service is available and robot state and safety status are flowing, then runs until Ctrl-C or
SIGTERM. Shutdown is ordered so that nothing is lost: the monitor latches an operator STOP (the
driver holds the robot), then the executor, the recorder (the bag is finalised), the planner, the
monitor and the driver are stopped in turn, each with SIGINT first. If a node dies, the launcher
says which and how, brings the run to a safe stop the same way and exits non-zero.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from bioplan_safety.processes import NodeProcess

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


def default_log_dir() -> Path:
    root = Path(os.environ.get('BIOPLAN_ROOT', Path.cwd()))
    return root / 'ros2_ws' / 'log' / 'graph' / time.strftime('%Y%m%d-%H%M%S')


def describe_exit(code: int | None) -> str:
    """'exit code 3' or 'killed by SIGKILL' for a Popen return code."""
    if code is None:
        return 'still running'
    if code < 0:
        try:
            return f'killed by {signal.Signals(-code).name}'
        except ValueError:
            return f'killed by signal {-code}'
    return f'exit code {code}'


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
        for name, package, executable in GRAPH:
            if name in wanted:
                args = ['--ros-args', '--params-file', self.params_file]
                self.processes[name] = NodeProcess(package, executable, args=args,
                                                   log_path=self.log_dir / f'{name}.log', env=env)
        self._stopping = False

    def start(self) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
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
        from bioplan_safety import ros_common as rc

        checks_srv = {'planner': (ListScenarios, rc.LIST_SCENARIOS_SERVICE),
                      'executor': (PlanRobotMotion, rc.PLAN_ROBOT_SERVICE),
                      'recorder': (StartRecording, rc.RECORDER_START_SERVICE),
                      'safety_monitor': (Trigger, rc.MONITOR_RESET_SERVICE)}
        from rclpy.executors import SingleThreadedExecutor
        context = rclpy.context.Context()
        rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node(f'bioplan_launcher_{os.getpid()}', context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        seen = {'robot_state': False, 'safety_status': False}
        node.create_subscription(FrankaRobotState, rc.ROBOT_STATE_TOPIC,
                                 lambda _: seen.__setitem__('robot_state', True), rc.ROBOT_STATE_QOS)
        node.create_subscription(SafetyStatus, rc.SAFETY_STATUS_TOPIC,
                                 lambda _: seen.__setitem__('safety_status', True), rc.LATCHED_QOS)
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

        from bioplan_safety import ros_common as rc
        context = rclpy.context.Context()
        rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node(f'bioplan_launcher_stop_{os.getpid()}', context=context)
        try:
            client = node.create_client(Trigger, rc.MONITOR_STOP_SERVICE)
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='launch_graph', description=__doc__.split('\n\n')[0])
    parser.add_argument('--params', default=None, help='parameter YAML (default: config/graph.yaml)')
    parser.add_argument('--log-dir', default=None, help='folder for the node logs')
    parser.add_argument('--nodes', default='', help='comma-separated subset of nodes to start')
    parser.add_argument('--ready-timeout', type=float, default=90.0)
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
    try:
        graph.start()
        missing = graph.wait_ready(timeout=args.ready_timeout)
        if missing:
            print(f'[launcher] graph not ready: missing {", ".join(missing)}', flush=True)
        else:
            print('[launcher] graph ready', flush=True)
            exit_code = 0
            while not stop_requested.wait(0.1):
                deaths = graph.dead_nodes()
                if deaths:
                    for death in deaths:
                        print(f'[launcher] node {death.name} died ({death.description}); last log '
                              f'lines:\n{death.log_tail}', flush=True)
                    print('[launcher] bringing the run to a safe stop', flush=True)
                    exit_code = 1
                    break
    finally:
        # Whatever happened above (even a bug in the launcher), no node outlives it.
        outcome = graph.stop()
        print('[launcher] stopped: ' + ', '.join(f'{k} {v}' for k, v in outcome.items()), flush=True)
    return exit_code


if __name__ == '__main__':
    sys.exit(main())
