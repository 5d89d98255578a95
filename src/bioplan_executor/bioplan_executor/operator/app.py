"""`ros2 run bioplan_executor operator_gui [--host 127.0.0.1] [--port 8080] [--token T]`: the
operator station, a web page served by one process that is also a ROS 2 node.

The process reaches the graph exactly as the `operator` command line does (the same
:class:`~bioplan_executor.operator.client.OperatorClient`: the planner's and executor's services,
the execute action, the monitor's status and stop/reset), plus the scene publisher's
``/bioplan/scene/markers``; it runs on the robot computer or on the operator's machine. It never
subscribes to the 1 kHz robot topics.

Threads: rclpy spins the client's node in its own thread (:class:`GuiBackend`); its callbacks
only store what arrived under a lock (the latest status, a force history, the latest marker
bytes). Each open page reads that snapshot from a ``ui.timer`` on NiceGUI's event loop, and
every blocking call (plan, robot plan, execute, stop, reset) runs in a worker thread through
``run.io_bound``: a slow or absent graph shows as "NOT CONNECTED", never as a frozen page.

Security (see the README): binds 127.0.0.1 by default; any other address needs a token
(``--token``, ``BIOPLAN_GUI_TOKEN`` or ``--generate-token``, printed once), which every page,
file, websocket and action checks (:class:`~bioplan_executor.operator.station_core.TokenGate`).
The page can show files inside the bags directory only, and runs no command but
``analyze_bag`` on a bag the executor reported.

Frames and operator presence: the page (:mod:`bioplan_executor.operator.page`) pushes what changed after a
round trip per frame and sends its own presence checks; an execution or recovery motion started
from a page carries a deadman (ExecutePlan's and Recover's ``deadman_*`` fields), and each
answered presence check of that page sends one heartbeat (:meth:`GuiBackend.beat`). A closed
tab, a lost network, a frozen station or a browser too far behind to show the live state stop
the beats, and the executor holds the robot ``deadman_timeout`` later (OPERATOR_LOST).
"""
from __future__ import annotations

import argparse
import math
import os
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool
from visualization_msgs.msg import MarkerArray

from bioplan_safety.biomech import SafetyLimits
from bioplan_safety.biomech.forces import DEFAULT_LIMITS
from bioplan_safety.monitor.scene_cdr import read_marker_array
from bioplan_safety.robot.cdr import CdrError
from bioplan_safety import names
from bioplan_safety.ros.convert import duration_to_sec
from bioplan_safety.ros.qos import LATCHED_QOS
from bioplan_safety.ros.services import code_name
from bioplan_safety.ros.processes import find_executable

from bioplan_executor.operator.client import OperatorClient, OperatorError
from bioplan_executor.operator.page import RECOVERY_ACTIONS, BusyError, OperatorPage
from bioplan_executor.operator.station_core import (NOT_CONNECTED_STYLE, STATE_STYLE,
                                                    ForceHistory, GuiConfig, GuiConfigError,
                                                    RunRecord, bag_relative_path, generate_token,
                                                    safe_bag_file, scene_shapes)

__all__ = ['GuiBackend', 'Snapshot', 'create_app', 'main', 'SCENE_MARKERS_TOPIC']

SCENE_MARKERS_TOPIC = names.SCENE_MARKERS_TOPIC
# BEST_EFFORT matches a reliable or a best-effort publisher, and a slow station is never sent
# the 25 Hz scene again; depth 1: only the latest matters.
SCENE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)
ANALYSIS_PLOTS = ('forces_models.png', 'measured_vs_predicted.png')
@dataclass
class Snapshot:
    """What a page shows, copied under the backend's lock (never a live ROS message)."""

    connected: bool = False
    state_name: str = NOT_CONNECTED_STYLE[0]
    color: str = NOT_CONNECTED_STYLE[1]
    reason: str = ''
    latched: bool = False
    heartbeat_age: float = math.inf
    stamp: float = math.nan               # header stamp of the latest status [s, epoch]
    plan_id: str = ''
    waypoint: int = -1
    margin: float = math.nan
    measured: tuple = (math.nan, math.nan, math.nan)    # |r1| [N], |r2| [N], |t2| [N*m]
    predicted: tuple = (math.nan, math.nan, math.nan)
    limits: tuple = DEFAULT_LIMITS
    warn_fraction: float = SafetyLimits.warn_fraction
    busy: str = ''
    message: str = ''
    progress: float = 0.0
    progress_text: str = ''
    executing: bool = False
    owner: str = ''                       # deadman id of the page that started the execution
    plan: Optional[dict] = None
    robot_plan: Optional[dict] = None
    runs_version: int = 0
    holding: Optional[bool] = None        # /panda/grasp_state: the hand holds the limb (None: unknown)
    ground_supported: bool = False        # the monitor: the limb rests on the ground
    interrupted: bool = False             # this station's last motion ended before its goal

    def recovery_allowed(self) -> dict:
        """Which recovery buttons the graph's state allows now: {button name: bool}.

        Every one needs the graph connected, the hand holding the limb and no call running;
        Resume also an interrupted motion and no latch (it goes on towards the goal under the
        plain limits: Reset first); Release the limb resting on the ground (the executor
        refuses it held up). Retreat and Recover run under the monitor's recovery rule, so a
        latched STOP allows them.
        """
        base = self.connected and bool(self.holding) and not self.busy
        return {'Resume': base and self.interrupted and not self.latched,
                'Retreat': base, 'Recover': base,
                'Release': base and self.ground_supported}


def _norm(v) -> float:
    return math.sqrt(v.x * v.x + v.y * v.y + v.z * v.z)


def _loads(forces) -> tuple:
    return (_norm(forces.shoulder_force), _norm(forces.elbow_force), abs(float(forces.elbow_torque)))


class GuiBackend:
    """The station's ROS side: one OperatorClient (node spun in its own thread), the scene
    subscription, and the state every page reads.

    Parameters
    ----------
    config : GuiConfig
    node_name : the client node's name (default: unique per process).
    """

    def __init__(self, config: GuiConfig, node_name: str | None = None):
        self.config = config
        self.station_id = f'gui-{socket.gethostname()}-{os.getpid()}'
        self.client = OperatorClient(node_name or f'operator_gui_{os.getpid()}')
        self._lock = threading.Lock()
        self._history = ForceHistory(config.history)
        self._status = None
        self._holding: Optional[bool] = None
        self._markers_raw: bytes | None = None
        self._markers_seq = 0
        self._shapes: dict = {}
        self._shapes_seq = 0
        self._shape_cache: dict = {}    # (ns, id) -> (marker bytes, shapes): unchanged markers
        self._snap = Snapshot()
        self.scenarios = None         # ListScenarios.Response once loaded
        self.runs: list[RunRecord] = []
        self.client.add_status_listener(self._on_status)
        self.client.reader.subscribe(MarkerArray, SCENE_MARKERS_TOPIC, self._on_markers, SCENE_QOS)
        self.client.node.create_subscription(Bool, names.GRASP_STATE_TOPIC, self._on_grasp,
                                             LATCHED_QOS)

    def close(self) -> None:
        self.client.close()

    # --- callbacks of the client's threads (store only) -------------------------------------------
    def _on_status(self, msg) -> None:
        m, p = _loads(msg.measured), _loads(msg.predicted)
        lim = (msg.limits.shoulder_force_max, msg.limits.elbow_force_max, msg.limits.elbow_torque_max)
        fractions = [v / limit if limit > 0 else math.nan for v, limit in zip(m + p, lim + lim)]
        with self._lock:
            self._status = (msg, m, p, lim)
            self._history.add(time.monotonic(), fractions)

    def _on_grasp(self, msg: Bool) -> None:
        with self._lock:
            self._holding = bool(msg.data)

    def _on_markers(self, raw: bytes, _info: dict) -> None:
        with self._lock:
            self._markers_raw = raw
            self._markers_seq += 1

    # --- what pages read ---------------------------------------------------------------------------
    def snapshot(self) -> Snapshot:
        """A copy of the state to show (cheap: no message is converted twice)."""
        _, age = self.client.latest_status()
        with self._lock:
            snap = Snapshot(**self._snap.__dict__)
            status = self._status
            snap.holding = self._holding
        snap.heartbeat_age = age
        snap.connected = age <= self.config.connected_timeout
        if status is not None:
            msg, m, p, lim = status
            snap.reason, snap.latched = msg.reason, bool(msg.latched)
            snap.stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            snap.plan_id, snap.waypoint, snap.margin = msg.plan_id, int(msg.waypoint), float(msg.margin)
            snap.measured, snap.predicted, snap.limits = m, p, lim
            snap.warn_fraction = float(msg.limits.warn_fraction)
            snap.ground_supported = bool(msg.measured.ground_supported)
            if snap.connected:
                snap.state_name, snap.color = STATE_STYLE.get(int(msg.state), ('?', '#000000'))
        return snap

    def force_series(self) -> list:
        with self._lock:
            return self._history.series(time.monotonic())

    def scene(self) -> tuple[int, dict]:
        """(version, {(ns, id): [Shape]}): the latest markers, decoded at most once per arrival
        (read straight from the bytes, :mod:`bioplan_safety.monitor.scene_cdr`)."""
        with self._lock:
            raw, seq = self._markers_raw, self._markers_seq
        if seq != self._shapes_seq and raw is not None:
            try:
                markers = read_marker_array(raw)
            except CdrError:   # a malformed message leaves the scene as it was
                markers = []
            with self._lock:
                self._shapes = scene_shapes(markers, dict(self._shapes), self._shape_cache)
                self._shapes_seq = seq
        with self._lock:
            return self._shapes_seq, self._shapes

    def _update(self, **changes) -> None:
        with self._lock:
            for name, value in changes.items():
                setattr(self._snap, name, value)

    def _begin(self, what: str) -> None:
        with self._lock:
            if self._snap.busy:
                raise BusyError(f'busy: {self._snap.busy}')
            self._snap.busy = what
            self._snap.message = f'{what}...'

    def _end(self, message: str, **changes) -> None:
        self._update(busy='', message=message, **changes)

    def _start_run(self, record: 'RunRecord', **changes) -> None:
        """A motion starts: show it executing and list its record first in the runs."""
        self._update(executing=True, progress=0.0, **changes)
        with self._lock:
            self.runs.insert(0, record)
            self._snap.runs_version += 1

    def _progress(self, prefix: str):
        """The action-feedback callback of a motion: progress bar and text."""
        def on_feedback(fb) -> None:
            self._update(progress=float(fb.progress),
                         progress_text=f'{prefix}{100 * fb.progress:.0f} %  waypoint '
                                       f'{fb.waypoint + 1}/{fb.waypoint_count}')
        return on_feedback

    @staticmethod
    def _run_motion(record: 'RunRecord', call) -> None:
        """Run an execute or recover goal (``call()`` -> OperatorClient's outcome); fill ``record``."""
        try:
            r = call().result
            if r is None:
                record.outcome, record.message = 'REJECTED', 'goal rejected by the executor'
            else:
                record.outcome = 'SUCCESS' if r.success else code_name(r.error_code)
                record.message, record.run_id, record.bag_path = r.message, r.run_id, r.bag_path
                record.duration, record.min_margin = r.duration, r.min_margin
                record.plan_id = getattr(r, 'plan_id', '') or record.plan_id
        except OperatorError as exc:
            record.outcome, record.message = 'NOT_CONNECTED', str(exc)

    # --- blocking calls (pages run them through run.io_bound) --------------------------------------
    def load_scenarios(self):
        """The planner's poses, scenarios, models and planners (None while it is not reachable)."""
        try:
            response = self.client.list_scenarios(timeout=self.config.service_timeout)
        except OperatorError:
            return None
        if response.success:
            self.scenarios = response
        return self.scenarios

    def plan(self, **request) -> bool:
        """Plan a limb trajectory (OperatorClient.plan's keywords); True on success."""
        self._begin('planning')
        try:
            r = self.client.plan(**request, timeout=self.config.plan_timeout)
        except OperatorError as exc:
            self._end(f'plan: not connected: {exc}')
            return False
        except Exception as exc:  # noqa: BLE001 - e.g. a bad request value: the page says why
            self._end(f'plan: {type(exc).__name__}: {exc}')
            return False
        if not r.success:
            self._end(f'plan refused: {code_name(r.error_code)}: {r.message}')
            return False
        t = r.trajectory
        plan = {'plan_id': r.plan_id, 'waypoints': len(t.trajectory.points), 'model': t.force_model,
                'planner': t.planner, 'margin': t.min_force_margin, 'side': t.side}
        self._end(f'plan {r.plan_id}: {plan["waypoints"]} waypoints, {t.force_model}, {t.planner}, '
                  f'min force margin {t.min_force_margin:.2f}', plan=plan, robot_plan=None)
        return True

    def plan_robot(self, seed: int = -1) -> bool:
        """Stage 3 (base pose + robot motion) for the current plan; True on success."""
        plan = self._snap.plan
        if plan is None:
            self._update(message='robot plan: plan a limb trajectory first')
            return False
        self._begin('robot planning')
        try:
            r = self.client.plan_robot(plan['plan_id'], seed=seed, timeout=self.config.plan_timeout)
        except OperatorError as exc:
            self._end(f'robot plan: not connected: {exc}')
            return False
        if not r.success:
            self._end(f'robot plan refused: {code_name(r.error_code)}: {r.message}')
            return False
        p = r.robot_plan
        pts = p.joint_trajectory.points
        duration = duration_to_sec(pts[-1].time_from_start) if pts else 0.0
        pos = p.base_pose.pose.position
        robot = {'plan_id': p.plan_id, 'points': len(pts), 'duration': duration,
                 'base': (pos.x, pos.y, pos.z)}
        self._end(f'robot plan for {p.plan_id}: base at ({pos.x:.2f}, {pos.y:.2f}) m, '
                  f'{len(pts)} points, {duration:.1f} s', robot_plan=robot)
        return True

    def execute(self, deadman_id: str) -> Optional[RunRecord]:
        """Execute the current robot plan with the page's deadman; the finished run."""
        robot = self._snap.robot_plan
        if robot is None:
            self._update(message='execute: make a robot plan first')
            return None
        self._begin('executing')
        record = RunRecord(plan_id=robot['plan_id'])
        self._start_run(record, owner=deadman_id, progress_text='starting')
        try:
            self._run_motion(record, lambda: self.client.execute(
                robot['plan_id'], on_feedback=self._progress(''), deadman_id=deadman_id,
                deadman_timeout=self.config.deadman_timeout, heartbeat_rate=0.0))
        finally:
            record.bag_rel = bag_relative_path(self.config.bags_dir, record.bag_path)
            self._end(f'run {record.run_id or "-"}: {record.outcome}: {record.message}',
                      executing=False, owner='', progress_text=record.outcome,
                      interrupted=record.outcome not in ('SUCCESS', 'REJECTED', 'NOT_CONNECTED'))
            with self._lock:
                self._snap.runs_version += 1
        return record

    def recovery(self, button: str, to: str = '', deadman_id: str = '') -> Optional[RunRecord]:
        """One recovery motion (``button`` of :data:`RECOVERY_ACTIONS`; ``to``: Recover's
        named goal pose) through OperatorClient, as a run of this session, with the deadman of
        the page ``deadman_id`` (as for :meth:`execute`)."""
        method = RECOVERY_ACTIONS[button]
        if method == 'recover' and not to:
            self._update(message='recover: choose the pose to recover to')
            return None
        self._begin(button.lower())
        record = RunRecord(plan_id='', action=button.lower())
        self._start_run(record, owner=deadman_id, progress_text=f'{button.lower()}: starting')
        kwargs = {'to': to} if method == 'recover' else {}
        if deadman_id:
            kwargs.update(deadman_id=deadman_id, deadman_timeout=self.config.deadman_timeout,
                          heartbeat_rate=0.0)
        try:
            self._run_motion(record, lambda: getattr(self.client, method)(
                on_feedback=self._progress(f'{button.lower()}: '), **kwargs))
        finally:
            record.bag_rel = bag_relative_path(self.config.bags_dir, record.bag_path)
            # Is there still a plan to resume? Not after a resume or a recovery reached its goal
            # or a release; yes after a retreat (back at the start) or a motion cut short.
            changes = {}
            if record.outcome == 'SUCCESS':
                changes['interrupted'] = method == 'retreat'
            elif record.outcome not in ('REJECTED', 'NOT_CONNECTED') and method in ('retreat', 'recover'):
                changes['interrupted'] = True
            self._end(f'{button.lower()} {record.run_id or "-"}: {record.outcome}: {record.message}',
                      executing=False, owner='', progress_text=f'{button.lower()}: {record.outcome}', **changes)
            with self._lock:
                self._snap.runs_version += 1
        return record

    def analyse(self, record: RunRecord) -> None:
        """Run ``analyze_bag`` on a finished run's bag (if it is readable here) for its plots."""
        if not record.bag_rel:
            record.analysis = 'not here' if record.bag_path else ''
            self._bump_runs()
            return
        bag_dir = (Path(self.config.bags_dir) / record.bag_rel).resolve()
        out = bag_dir / 'analysis'
        record.analysis = 'running'
        self._bump_runs()
        # A fixed program and arguments, no shell; niced: it shares the cores with the graph.
        done = subprocess.run(['nice', '-n', '10', find_executable('bioplan_safety', 'analyze_bag'),
                               str(bag_dir), '--out', str(out)],
                              capture_output=True, text=True, timeout=600)
        if done.returncode == 0:
            record.analysis = 'done'
            record.plots = [f'/bags/{record.bag_rel}/analysis/{name}' for name in ANALYSIS_PLOTS
                            if (out / name).is_file()]
        else:
            record.analysis = f'failed (exit {done.returncode}): {done.stderr.strip()[-300:]}'
        self._bump_runs()

    def _bump_runs(self) -> None:
        with self._lock:
            self._snap.runs_version += 1

    def stop(self) -> str:
        """Operator STOP (never refused as busy: it must always get through)."""
        try:
            r = self.client.stop(timeout=self.config.service_timeout)
        except OperatorError as exc:
            text = f'STOP not delivered: not connected: {exc}'
        else:
            text = f'STOP: {r.message}' if r.success else f'STOP refused: {r.message}'
        self._update(message=text)
        return text

    def reset(self) -> str:
        """Clear a latched STOP/FAULT in the monitor."""
        try:
            r = self.client.reset(timeout=self.config.service_timeout)
        except OperatorError as exc:
            text = f'reset: not connected: {exc}'
        else:
            text = f'reset: {r.message}' if r.success else f'reset refused: {r.message}'
        self._update(message=text)
        return text

    def beat(self, deadman_id: str) -> None:
        """One operator heartbeat for the execution started by that page."""
        if self._snap.owner == deadman_id:
            self.client.send_heartbeat(deadman_id)


def create_app(backend: GuiBackend):
    """Register the page, the bags route and the token gate on NiceGUI's app; return the root."""
    from fastapi import HTTPException
    from fastapi.responses import FileResponse
    from nicegui import app

    from bioplan_executor.operator.station_core import TokenGate

    config = backend.config
    if config.token:
        app.add_middleware(TokenGate, token=config.token)

    @app.get('/bags/{relative:path}')
    def bag_file(relative: str):
        try:
            path = safe_bag_file(config.bags_dir, relative)
        except PermissionError as exc:
            raise HTTPException(status_code=403, detail=str(exc)) from exc
        except FileNotFoundError as exc:
            raise HTTPException(status_code=404, detail='no such file') from exc
        return FileResponse(path, media_type='image/png')

    app.on_shutdown(backend.close)

    def root() -> None:
        OperatorPage(backend)
    return root


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='operator_gui', description=__doc__.split('\n\n')[0])
    parser.add_argument('--host', default='127.0.0.1',
                        help='address to listen on (default 127.0.0.1; any other needs a token)')
    parser.add_argument('--port', type=int, default=8080)
    parser.add_argument('--token', default=os.environ.get('BIOPLAN_GUI_TOKEN', ''),
                        help='shared secret every request must carry (default $BIOPLAN_GUI_TOKEN; '
                             'prefer the variable: command lines are visible to other users)')
    parser.add_argument('--generate-token', action='store_true',
                        help='make a random token and print it once')
    parser.add_argument('--bags-dir', default='',
                        help='the runs\' directory ($BIOPLAN_ROOT/bags, else ./bags)')
    parser.add_argument('--deadman-timeout', type=float, default=GuiConfig.deadman_timeout,
                        help='a run started from a page holds when the page is gone this long [s]')
    parser.add_argument('--update-rate', type=float, default=GuiConfig.update_rate,
                        help='page refreshes per second')
    parser.add_argument('--scene-fps', type=float, default=GuiConfig.scene_fps,
                        help='frames per second the browser renders the 3D scene at (its main cost '
                             'on a machine without a GPU)')
    parser.add_argument('--no-scene', action='store_true',
                        help='leave the 3D scene out of the page (a slow browser, or a benchmark baseline)')
    parser.add_argument('--no-analysis', action='store_true', help='do not run analyze_bag after a run')
    parser.add_argument('--ws-compression', action='store_true',
                        help='compress the websocket (permessage-deflate): less traffic over a slow '
                             'link, more CPU for the station')
    return parser


def main(argv=None) -> int:
    from rclpy.utilities import remove_ros_args
    argv = remove_ros_args(sys.argv if argv is None else ['operator_gui', *argv])[1:]
    args = build_parser().parse_args(argv)
    from bioplan_safety.bags.recorder_node import default_bags_dir
    token = generate_token() if args.generate_token else args.token
    try:
        config = GuiConfig(host=args.host, port=args.port, token=token,
                           bags_dir=Path(args.bags_dir or default_bags_dir()),
                           deadman_timeout=args.deadman_timeout, update_rate=args.update_rate,
                           scene_fps=args.scene_fps, scene=not args.no_scene,
                           analyse=not args.no_analysis, ws_compression=args.ws_compression).validate()
    except GuiConfigError as exc:
        print(f'operator_gui: {exc}', file=sys.stderr)
        return 2
    # NiceGUI switches to its test mode when it sees pytest's variable (a test starts this process).
    os.environ.pop('PYTEST_CURRENT_TEST', None)
    from nicegui import ui
    backend = GuiBackend(config)
    root = create_app(backend)
    where = f'http://{config.host}:{config.port}/'
    if args.generate_token:
        print(f'operator_gui: token (shown once): {token}', flush=True)
    print(f'operator_gui: serving {where}' + ('?token=...' if config.token else ''), flush=True)
    try:
        ui.run(root, host=config.host, port=config.port, title='bioplan operator station',
               reload=False, show=False, show_welcome_message=False, favicon='🚑',
               # A browser busy rendering (software WebGL) may answer socket.io's pings late:
               # a longer grace period keeps it connected. The deadman does not rely on it.
               binding_refresh_interval=None, reconnect_timeout=10.0,
               ws_per_message_deflate=config.ws_compression)
    except KeyboardInterrupt:
        pass
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0


if __name__ == '__main__':
    sys.exit(main())
