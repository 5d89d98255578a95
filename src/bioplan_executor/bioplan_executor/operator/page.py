"""The operator station's page: one browser tab's layout, its periodic refresh from the
station's snapshot, the workflow and recovery buttons, and the page's frames and presence
checks (see :mod:`operator_gui` for the process, its threads and its security rules).

Frames and operator presence: each refresh tick pushes what changed and then asks the browser
for a round trip (:func:`frame_js`); the browser handles its socket messages in order, so the
answer means it has applied that frame (and rendered the 3D scene if the frame changed it).
The next frame waits for it (at most ``frame_timeout``): a browser slower than the update rate
gets fewer, fresher frames instead of a growing backlog. Presence is its own tiny round trip
(:data:`BEAT_JS`, ``beat_rate`` a second): each answer of the page that started a motion,
while its last frame was applied less than ``stale_timeout`` ago, is one heartbeat of that
motion's deadman.

Frames: the 3D scene is the scene publisher's ``world`` (z up), as NiceGUI's scene is.
"""
from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from bioplan_safety import names

from bioplan_executor.operator.station_core import NOT_CONNECTED_STYLE, TOKEN_COOKIE, token_matches

if TYPE_CHECKING:
    from bioplan_executor.operator.app import GuiBackend

__all__ = ['OperatorPage', 'FrameStats', 'BusyError', 'RECOVERY_ACTIONS', 'FRAME_JS', 'BEAT_JS',
           'frame_js', 'IDLE_SCENE_FPS']

SCENE_MARKERS_TOPIC = names.SCENE_MARKERS_TOPIC
# The recovery actions: button name -> OperatorClient method (bioplan_msgs/action/Recover).
RECOVERY_ACTIONS = {'Resume': 'resume', 'Retreat': 'retreat', 'Recover': 'recover', 'Release': 'release'}
# The round trips (their comments name them for NiceGUI's simulated browser rules): after each
# frame, and the presence check.
FRAME_JS = '1 /* bioplan frame */'
BEAT_JS = '2 /* bioplan beat */'
# Without a change the 3D scene is redrawn this often (three.js' own loop) [Hz].
IDLE_SCENE_FPS = 1.0
# At most this many new 3D objects per frame: the robot's capsules appear at once when a run
# starts, and a browser without a GPU takes long to build and draw them (the frame would hold
# up the presence checks queued behind it).
MAX_NEW_OBJECTS_PER_FRAME = 8
MAX_BEATS_IN_FLIGHT = 8


def frame_js(scene_id: int | None) -> str:
    """The frame's round trip; with ``scene_id``, render that scene first (it changed)."""
    if scene_id is None:
        return FRAME_JS
    return (f'(() => {{ const s = getElement({int(scene_id)}); '
            f'if (s && s.renderer) s.renderer.render(s.scene, s.camera); '
            f'return {FRAME_JS}; }})()')



class BusyError(RuntimeError):
    """Another planning or execution request of this station is running."""



def _fmt(v: float, digits: int = 1) -> str:
    return '-' if not math.isfinite(v) else f'{v:.{digits}f}'


def _bar_color(fraction: float, warn: float) -> str:
    if not math.isfinite(fraction):
        return 'grey'
    return 'negative' if fraction >= 1.0 else 'warning' if fraction >= warn else 'positive'


_LOADS = (('shoulder force', 'N'), ('elbow force', 'N'), ('elbow torque', 'N·m'))
_SERIES_COLORS = ('#1565c0', '#2e7d32', '#ef6c00')


class OperatorPage:
    """One browser tab's view: built once, refreshed from the backend's snapshot by timers."""

    def __init__(self, backend: GuiBackend):
        from nicegui import background_tasks, ui
        self.ui = ui
        self._background = background_tasks
        self.backend = backend
        self.config = backend.config
        self.client = ui.context.client
        self.deadman_id = f'{backend.station_id}-{self.client.id[:8]}'
        self._shown: dict = {}           # element -> last text/value pushed (send only changes)
        self._scene_seq = -1
        self._scene_objects: dict = {}   # shape key -> (kind, args, Object3D)
        self._scene_poses: dict = {}     # shape key -> the pose and colour last sent
        self._runs_version = -1
        self._present = True
        self._frame_sent: float | None = None   # monotonic time of the unanswered frame
        self._frame_applied = -math.inf  # monotonic time the browser answered the last frame
        self._beats_in_flight = 0        # presence checks sent, not yet answered or timed out
        self._scene_dirty = False        # the scene changed since its last render
        self._scene_rendered = -math.inf
        self.frames = FrameStats()
        self.beats = FrameStats()
        self.client.on_disconnect(self._on_disconnect)
        self._build()
        self._plot_shown = -math.inf     # monotonic time of the last plot refresh
        ui.timer(1.0 / self.config.update_rate, self.tick)
        ui.timer(1.0 / self.config.beat_rate, self._beat)
        ui.timer(0.1, self._load_scenarios, once=True)

    # --- layout ---------------------------------------------------------------------------------
    def _build(self) -> None:
        ui = self.ui
        ui.page_title('bioplan operator station')
        with ui.header().classes('items-center gap-4 bg-white text-black shadow'):
            self.state_badge = ui.label(NOT_CONNECTED_STYLE[0]) \
                .classes('text-4xl font-bold text-white px-6 py-2 rounded safety-state') \
                .style(f'background-color: {NOT_CONNECTED_STYLE[1]}; min-width: 14rem; text-align: center')
            with ui.column().classes('gap-0 grow'):
                self.reason = ui.label('waiting for the safety monitor').classes('text-lg safety-reason')
                self.heartbeat = ui.label('').classes('text-sm text-gray-600')
                self.stamp = ui.label('').classes('text-xs text-gray-400 status-stamp')
            self.stop_button = ui.button('STOP', on_click=self._stop, color='red') \
                .classes('text-3xl font-bold px-10 py-4').props('aria-label=STOP')
        with ui.row().classes('w-full no-wrap items-start gap-4'):
            with ui.column().classes('gap-2'):
                with ui.card().classes('p-2'):
                    ui.label('Scene').classes('font-bold')
                    self.scene = None
                    if self.config.scene:
                        self.scene = ui.scene(width=640, height=440, grid=(4, 40),
                                              background_color='#f4f6f8', fps=IDLE_SCENE_FPS)
                        self.scene.move_camera(x=0.9, y=-2.0, z=1.4, look_at_x=0.0, look_at_y=-0.3,
                                               look_at_z=0.2, duration=0)
                    self.scene_note = ui.label('no scene data yet (scene publisher: '
                                               f'{SCENE_MARKERS_TOPIC})').classes('text-xs text-gray-500')
                with ui.card().classes('p-2 w-full'):
                    ui.label('Execution').classes('font-bold')
                    # instant-feedback: no CSS transition, which would repaint the bar at every frame
                    self.progress = ui.linear_progress(value=0.0, show_value=False) \
                        .props('instant-feedback').classes('w-full')
                    self.progress_text = ui.label('idle').classes('text-sm progress-text')
            with ui.column().classes('gap-2 grow'):
                self._build_forces()
                self._build_workflow()
                self._build_recovery()
        self._build_runs()

    def _build_forces(self) -> None:
        ui = self.ui
        with ui.card().classes('p-2 w-full'):
            ui.label('Loads against their limits: measured (solid), predicted by the plan\'s '
                     'model (dashed)').classes('font-bold')
            self.bars, self.bar_labels = [], []
            for name, _ in _LOADS:
                with ui.row().classes('w-full items-center no-wrap'):
                    ui.label(name).classes('w-28 text-sm')
                    self.bars.append(ui.linear_progress(value=0.0, show_value=False, size='18px')
                                     .props('instant-feedback').classes('grow'))
                    self.bar_labels.append(ui.label('-').classes('w-72 text-sm font-mono'))
            series = []
            for i, (name, _) in enumerate(_LOADS):
                series.append({'name': name, 'type': 'line', 'showSymbol': False, 'data': [],
                               'lineStyle': {'color': _SERIES_COLORS[i]}, 'itemStyle': {'color': _SERIES_COLORS[i]}})
            for i, (name, _) in enumerate(_LOADS):
                series.append({'name': f'{name} (predicted)', 'type': 'line', 'showSymbol': False,
                               'data': [], 'lineStyle': {'type': 'dashed', 'color': _SERIES_COLORS[i]},
                               'itemStyle': {'color': _SERIES_COLORS[i]}})
            series[0]['markLine'] = {'silent': True, 'symbol': 'none', 'data': [
                {'yAxis': 100, 'label': {'formatter': 'limit'}, 'lineStyle': {'color': '#c62828'}},
                {'yAxis': 80, 'label': {'formatter': 'warn'}, 'lineStyle': {'color': '#b7791f'}}]}
            self.plot = ui.echart({
                'animation': False, 'grid': {'left': 45, 'right': 20, 'top': 30, 'bottom': 30},
                'legend': {'top': 0, 'textStyle': {'fontSize': 10},
                           'data': [name for name, _ in _LOADS]},
                'xAxis': {'type': 'value', 'min': -self.config.history, 'max': 0, 'name': 's'},
                'yAxis': {'type': 'value', 'min': 0, 'max': 120, 'name': '% of limit'},
                'series': series,
            }).classes('w-full h-56')

    def _build_workflow(self) -> None:
        ui = self.ui
        with ui.card().classes('p-2 w-full'):
            ui.label('Workflow').classes('font-bold')
            with ui.row().classes('items-end gap-2'):
                self.scenario = ui.select([], label='scenario', on_change=self._scenario_chosen) \
                    .classes('w-56')
                self.start = ui.select([], label='start pose').classes('w-48 start-select')
                self.goal = ui.select([], label='goal pose').classes('w-48 goal-select')
            with ui.row().classes('items-end gap-2'):
                self.side = ui.select(['right', 'left'], value='right', label='side',
                                      on_change=self._side_chosen).classes('w-28')
                self.model = ui.select([], label='force model').classes('w-40')
                self.planner = ui.select([], label='planner').classes('w-36')
                self.seed = ui.number('seed (-1: random)', value=1, min=-1, format='%d') \
                    .classes('w-36 seed-input')
                self.use_joints = ui.switch('joint values', on_change=self._joints_toggled)
            self.joint_box = ui.column().classes('w-full gap-0')
            self.joint_box.set_visibility(False)
            self.sliders = {'start': [], 'goal': []}
            with ui.row().classes('gap-2 items-center'):
                self.plan_button = ui.button('Plan', on_click=self._plan).props('no-caps')
                self.robot_button = ui.button('Robot plan', on_click=self._plan_robot).props('no-caps')
                self.execute_button = ui.button('Execute', on_click=self._confirm_execute,
                                                color='orange').props('no-caps')
                self.reset_button = ui.button('Reset', on_click=self._reset, color='grey').props('no-caps')
            self.message = ui.label('').classes('text-sm op-message')
            with ui.dialog() as self.confirm, ui.card():
                self.confirm_text = ui.label('')
                ui.label(f'The robot holds if this page closes or loses its connection for more than '
                         f'{self.config.deadman_timeout:g} s.').classes('text-sm text-gray-600')
                with ui.row():
                    ui.button('Move the robot', on_click=self._execute, color='orange').props('no-caps')
                    ui.button('Cancel', on_click=self.confirm.close).props('no-caps')

    def _build_recovery(self) -> None:
        """The recovery actions after a STOP or an interrupted run, the arm still held."""
        ui = self.ui
        with ui.card().classes('p-2 w-full'):
            ui.label('Recovery (the arm still held, the base fixed)').classes('font-bold')
            with ui.row().classes('gap-2 items-end'):
                self.recovery_buttons = {}
                for name in RECOVERY_ACTIONS:
                    self.recovery_buttons[name] = ui.button(
                        name, on_click=lambda _, n=name: self._recover(n), color='teal') \
                        .props('no-caps').classes(f'recovery-{name.lower()}')
                self.recover_to = ui.select([], value=None, label='recover to').classes('w-40 recover-to')
            ui.label('Resume: on to the goal (after Reset). Retreat: back along the executed path. '
                     'Recover: a new limb path to the chosen pose. Release: open the hand (the arm '
                     'resting on the ground). Enabled when the graph\'s state allows them.') \
                .classes('text-xs text-gray-600')

    def _build_runs(self) -> None:
        ui = self.ui
        with ui.card().classes('p-2 w-full'):
            ui.label('Runs of this session').classes('font-bold')
            columns = [{'name': k, 'label': label, 'field': k, 'align': 'left'} for k, label in (
                ('run_id', 'run'), ('action', 'action'), ('plan_id', 'plan'), ('outcome', 'outcome'), ('duration', 'duration [s]'),
                ('min_margin', 'min margin'), ('bag', 'bag'), ('analysis', 'analysis'))]
            self.runs_table = ui.table(columns=columns, rows=[], row_key='key').classes('w-full')
            self.plots_row = ui.row().classes('gap-2')

    # --- periodic refresh ------------------------------------------------------------------------
    def _set_text(self, element, text: str) -> None:
        if self._shown.get(id(element)) != text:
            self._shown[id(element)] = text
            element.set_text(text)

    def _set_value(self, element, value) -> None:
        if self._shown.get(id(element)) != value:
            self._shown[id(element)] = value
            element.set_value(value)

    def _set_prop(self, element, name: str, value) -> None:
        key = (id(element), name)
        if self._shown.get(key) != value:
            self._shown[key] = value
            element.props(f'{name}={value}')

    def _frame_in_flight(self) -> bool:
        sent = self._frame_sent
        return sent is not None and time.monotonic() - sent < self.config.frame_timeout

    def tick(self) -> None:
        """One frame unless the browser has not applied the last one yet."""
        if self._frame_in_flight():
            self.frames.skipped += 1
            return
        self.refresh()
        now = time.monotonic()
        if now - self._plot_shown >= 1.0 / self.config.plot_rate:
            # part of a frame (a timer of its own would almost always find a frame in flight)
            self._plot_shown = now
            self.refresh_plot()
        if self.client.has_socket_connection:
            self._present = True
            self._frame_sent = time.monotonic()
            self.frames.sent += 1
            scene = None
            if self._scene_dirty and now - self._scene_rendered >= 1.0 / self.config.scene_fps:
                scene, self._scene_dirty, self._scene_rendered = self.scene.id, False, now
            self._background.create(self._frame_answer(self._frame_sent, frame_js(scene)),
                                    name='bioplan frame')

    def refresh(self) -> None:
        """Push what changed since the last tick: state, forces, progress, scene, runs."""
        snap = self.backend.snapshot()
        if self._shown.get('badge') != (snap.state_name, snap.color):
            self._shown['badge'] = (snap.state_name, snap.color)
            self.state_badge.set_text(snap.state_name)
            self.state_badge.style(f'background-color: {snap.color}')
        if snap.connected:
            reason = snap.reason or ('no limit near' if snap.state_name == 'OK' else '')
            self._set_text(self.reason, reason + (' (latched until Reset)' if snap.latched else ''))
            self._set_text(self.heartbeat, f'monitor heartbeat {1e3 * snap.heartbeat_age:.0f} ms ago · '
                                           f'plan {snap.plan_id or "-"} · margin {_fmt(snap.margin, 2)}')
        else:
            age = 'never received' if math.isinf(snap.heartbeat_age) else \
                f'last {snap.heartbeat_age:.1f} s ago'
            self._set_text(self.reason, 'not connected: no safety status from the graph '
                                        '(is it running, on the same ROS_DOMAIN_ID?)')
            self._set_text(self.heartbeat, f'monitor heartbeat {age}')
        self._set_text(self.stamp, f'status stamp {snap.stamp:.3f}' if math.isfinite(snap.stamp) else '')
        for i, (name, unit) in enumerate(_LOADS):
            m, p, lim = snap.measured[i], snap.predicted[i], snap.limits[i]
            fraction = m / lim if lim > 0 and math.isfinite(m) else math.nan
            self._set_value(self.bars[i], round(min(1.0, fraction), 3) if math.isfinite(fraction) else 0.0)
            self._set_prop(self.bars[i], 'color', _bar_color(fraction, snap.warn_fraction))
            self._set_text(self.bar_labels[i], f'{_fmt(m):>6} / {lim:g} {unit}   predicted {_fmt(p)}')
        self._set_value(self.progress, round(snap.progress, 3))
        self._set_text(self.progress_text, snap.progress_text or 'idle')
        self._set_text(self.message, snap.message)
        busy = bool(snap.busy)
        enabled = {button: not busy for button in (self.plan_button, self.robot_button, self.execute_button)}
        allowed = snap.recovery_allowed()
        enabled.update({self.recovery_buttons[name]: allowed[name] for name in RECOVERY_ACTIONS})
        for button, on in enabled.items():
            if self._shown.get((id(button), 'enabled')) != on:
                self._shown[(id(button), 'enabled')] = on
                button.set_enabled(on)
        self._refresh_scene()
        if snap.runs_version != self._runs_version:
            self._runs_version = snap.runs_version
            self._refresh_runs()

    def refresh_plot(self) -> None:
        series = self.backend.force_series()
        for i, data in enumerate(series):
            self.plot.options['series'][i]['data'] = data
        peak = max((v for s in series for _, v in s), default=0.0)
        self.plot.options['yAxis']['max'] = 120 if peak <= 115 else int(peak * 1.1) + 1
        self.plot.update()

    def _refresh_scene(self) -> None:
        seq, shapes = self.backend.scene()
        if seq == self._scene_seq or self.scene is None:
            return
        wanted = {s.key: s for group in shapes.values() for s in group}
        created, changed, pending = 0, 0, False
        scene = self.scene
        # One websocket message for the whole update, not one per object and property.
        with scene._batch_calls():  # noqa: SLF001 - NiceGUI 3.18's own batching (pinned)
            for key in [k for k in self._scene_objects if k not in wanted]:
                self._scene_objects.pop(key)[2].delete()
                self._scene_poses.pop(key, None)
                changed += 1
            for key, s in wanted.items():
                known = self._scene_objects.get(key)
                if known is not None and (known[0], known[1]) != (s.kind, s.args):
                    known[2].delete()
                    self._scene_poses.pop(key, None)
                    known = None
                if known is None:
                    if created >= MAX_NEW_OBJECTS_PER_FRAME:
                        pending = True             # the rest in the next frames
                        continue
                    created += 1
                    factory = {'sphere': scene.sphere, 'box': scene.box, 'cylinder': scene.cylinder,
                               'line': scene.line}[s.kind]
                    obj = factory(*s.args)
                    known = (s.kind, s.args, obj)
                    self._scene_objects[key] = known
                obj = known[2]
                pose = (s.position, s.rotation, s.scale, s.color, s.opacity)
                if self._scene_poses.get(key) == pose:
                    continue                       # unchanged: nothing to send, nothing to draw
                self._scene_poses[key] = pose
                changed += 1
                if s.kind != 'line':
                    obj.move(*s.position).rotate_R(s.rotation).scale(*s.scale)
                obj.material(s.color, s.opacity)
        self._scene_seq = -1 if pending else seq        # pending: again at the next frame
        self._scene_dirty = self._scene_dirty or changed > 0
        self._set_text(self.scene_note, f'{len(shapes)} markers, {len(wanted)} objects from '
                                        f'{SCENE_MARKERS_TOPIC}')

    def _refresh_runs(self) -> None:
        rows = []
        for i, r in enumerate(self.backend.runs):
            rows.append({'key': i, 'run_id': r.run_id or '-', 'action': r.action,
                         'plan_id': r.plan_id or '-', 'outcome': r.outcome,
                         'duration': _fmt(r.duration), 'min_margin': _fmt(r.min_margin, 3),
                         'bag': r.bag_path or '-', 'analysis': r.analysis or '-'})
        self.runs_table.rows = rows
        self.runs_table.update()
        self.plots_row.clear()
        latest = next((r for r in self.backend.runs if r.plots), None)
        if latest is not None:
            with self.plots_row:
                for url in latest.plots:
                    self.ui.image(url).classes('w-[36rem]').props(f'alt="{Path(url).name} of run {latest.run_id}"')

    # --- workflow ----------------------------------------------------------------------------------
    async def _load_scenarios(self) -> None:
        from nicegui import run
        while not self.client.is_deleted:
            response = self.backend.scenarios or await run.io_bound(self.backend.load_scenarios)
            if response is not None:
                break
            await asyncio.sleep(2.0)
        else:
            return
        self._poses = {p.name: p for p in response.poses}
        self._scenarios = {s.name: s for s in response.scenarios}
        self.scenario.set_options(sorted(self._scenarios), value=response.default_scenario or None)
        self.start.set_options(sorted(self._poses))
        self.goal.set_options(sorted(self._poses))
        self.model.set_options(list(response.force_models))
        self.planner.set_options(list(response.planners))
        self.recover_to.set_options(sorted(self._poses),
                                    value='rest' if 'rest' in self._poses else None)
        self._scenario_chosen()

    def _scenario_chosen(self, *_) -> None:
        scenario = getattr(self, '_scenarios', {}).get(self.scenario.value)
        if scenario is not None:
            self.start.set_value(scenario.start_pose)
            self.goal.set_value(scenario.goal_pose)

    def _side_chosen(self, *_) -> None:
        if self.use_joints.value:
            self._build_sliders()

    def _joints_toggled(self, *_) -> None:
        self.joint_box.set_visibility(bool(self.use_joints.value))
        if self.use_joints.value:
            self._build_sliders()

    def _build_sliders(self) -> None:
        """Sliders bounded by the arm's passive range of motion, from the chosen named poses."""
        from bioplan_safety.biomech.model import ArmModel
        arm = ArmModel.default(self.side.value or 'right')
        poses = getattr(self, '_poses', {})
        self.joint_box.clear()
        self.sliders = {'start': [], 'goal': []}
        with self.joint_box:
            for which, select in (('start', self.start), ('goal', self.goal)):
                pose = poses.get(select.value)
                values = dict(zip(pose.joint_names, pose.positions)) if pose is not None else {}
                self.ui.label(f'{which} joints [deg] (range of motion)').classes('text-sm font-bold')
                for name, lo, hi in zip(arm.joint_names, arm.lower, arm.upper):
                    value = min(max(math.degrees(values.get(name, 0.0)), math.degrees(lo)), math.degrees(hi))
                    with self.ui.row().classes('w-full items-center no-wrap'):
                        self.ui.label(name).classes('w-40 text-xs')
                        slider = self.ui.slider(min=round(math.degrees(lo), 1), max=round(math.degrees(hi), 1),
                                                step=0.5, value=round(value, 1)).props('label').classes('grow')
                        self.sliders[which].append(slider)

    def _authorized(self) -> bool:
        """Every action checks the token again (the page's own request carried it)."""
        token = self.config.token
        if not token:
            return True
        try:
            request = self.client.request
        except RuntimeError:
            return False
        auth = request.headers.get('authorization', '')
        presented = [request.cookies.get(TOKEN_COOKIE), auth[7:].strip() if auth.lower().startswith('bearer ') else None]
        if any(token_matches(p, token) for p in presented if p is not None):
            return True
        self.ui.notify('not authorized', type='negative')
        return False

    def _plan_request(self) -> dict:
        request = dict(side=self.side.value or '', force_model=self.model.value or '',
                       planner=self.planner.value or '', seed=int(self.seed.value if self.seed.value is not None else -1))
        if self.use_joints.value and self.sliders['start']:
            request['start_joints'] = [math.radians(s.value) for s in self.sliders['start']]
            request['goal_joints'] = [math.radians(s.value) for s in self.sliders['goal']]
        else:
            request['start_pose'] = self.start.value or ''
            request['goal_pose'] = self.goal.value or ''
        return request

    async def _run(self, function, *args, **kwargs):
        from nicegui import run
        try:
            return await run.io_bound(function, *args, **kwargs)
        except BusyError as exc:
            self.ui.notify(str(exc), type='warning')
            return None

    async def _plan(self) -> None:
        if self._authorized():
            await self._run(self.backend.plan, **self._plan_request())

    async def _plan_robot(self) -> None:
        if self._authorized():
            seed = int(self.seed.value) if self.seed.value is not None else -1
            await self._run(self.backend.plan_robot, seed)

    def _confirm_execute(self) -> None:
        if not self._authorized():
            return
        robot = self.backend.snapshot().robot_plan
        if robot is None:
            self.ui.notify('make a robot plan first', type='warning')
            return
        self.confirm_text.set_text(f'Move the robot: execute plan {robot["plan_id"]} '
                                   f'({robot["duration"]:.0f} s)?')
        self.confirm.open()

    async def _execute(self) -> None:
        self.confirm.close()
        if not self._authorized():
            return
        self._present = True
        record = await self._run(self.backend.execute, self.deadman_id)
        if record is not None and self.config.analyse and record.bag_path:
            await self._run(self.backend.analyse, record)

    async def _recover(self, name: str) -> None:
        if not self._authorized():
            return
        # The graph's state is checked again here (the button may have been clicked just
        # before it was disabled); the executor checks it once more.
        if not self.backend.snapshot().recovery_allowed()[name]:
            self.ui.notify(f'{name}: not possible in this state', type='warning')
            return
        self._present = True
        record = await self._run(self.backend.recovery, name, self.recover_to.value or '',
                                 self.deadman_id)
        if record is not None and self.config.analyse and record.bag_path:
            await self._run(self.backend.analyse, record)

    async def _stop(self) -> None:
        # Never refused as busy and never queued behind a plan or a run: its own worker thread.
        from nicegui import run
        if not self._authorized():
            return
        text = await run.io_bound(self.backend.stop)
        if not self.client.is_deleted:
            self.ui.notify(text, type='negative' if 'not' in text else 'warning')

    async def _reset(self) -> None:
        if self._authorized():
            text = await self._run(self.backend.reset)
            if text:
                self.ui.notify(text)

    # --- operator presence ---------------------------------------------------------------------------
    def _on_disconnect(self) -> None:
        self._present = False    # no beats until this tab is back (a reconnect within the timeout)
        self._frame_sent = None
        print(f'operator_gui: page {self.client.id[:8]} disconnected: frames {self.frames}; '
              f'presence checks {self.beats}', flush=True)

    async def _frame_answer(self, sent: float, code: str) -> None:
        """Wait for the browser to answer a frame's round trip (``code``, :func:`frame_js`)."""
        try:
            # Awaited where it is made (NiceGUI's AwaitableResponse, handed to asyncio.wait_for,
            # is fired and forgotten first, and awaiting it then raises).
            answer = await self.client.run_javascript(code, timeout=self.config.frame_timeout)
        except TimeoutError:
            answer = None
        finally:
            if self._frame_sent == sent:
                self._frame_sent = None
        if answer != 1:
            self.frames.lost += 1
            return
        self._frame_applied = time.monotonic()
        rtt = self._frame_applied - sent
        self.frames.round_trip(rtt)
        if rtt > 0.5 * self.config.stale_timeout:
            print(f'operator_gui: page {self.client.id[:8]}: the browser took {1e3 * rtt:.0f} ms '
                  f'to apply a frame (stale after {self.config.stale_timeout:g} s)', flush=True)

    def _beat(self) -> None:
        """Send a presence check (``beat_rate`` a second). They overlap: the browser answers them
        in order as soon as it gets to them, so two beats are never further apart than the
        browser's longest pause (plus one period), not its round trip plus a period."""
        if self._beats_in_flight >= MAX_BEATS_IN_FLIGHT or not self.client.has_socket_connection:
            self.beats.skipped += 1
            return
        self._beats_in_flight += 1
        self.beats.sent += 1
        self._background.create(self._beat_answer(time.monotonic()), name='bioplan beat')

    async def _beat_answer(self, sent: float) -> None:
        """One heartbeat per answered presence check of a page that shows the live state."""
        try:
            answer = await self.client.run_javascript(BEAT_JS, timeout=self.config.deadman_timeout)
        except TimeoutError:
            answer = None
        finally:
            self._beats_in_flight -= 1
        if answer != 2:
            self.beats.lost += 1
            return
        self.beats.round_trip(time.monotonic() - sent)
        fresh = time.monotonic() - self._frame_applied <= self.config.stale_timeout
        if answer == 2 and fresh and self._present and self.client.has_socket_connection:
            self.backend.beat(self.deadman_id)


@dataclass
class FrameStats:
    """One page's frames: sent, skipped (the browser was still applying one), lost (no answer
    within ``frame_timeout``), and the round trips' mean and max [s]."""

    sent: int = 0
    skipped: int = 0
    lost: int = 0
    answered: int = 0
    mean_round_trip: float = 0.0
    max_round_trip: float = 0.0

    def round_trip(self, seconds: float) -> None:
        self.answered += 1
        self.mean_round_trip += (seconds - self.mean_round_trip) / self.answered
        self.max_round_trip = max(self.max_round_trip, seconds)

    def __str__(self) -> str:
        return (f'sent {self.sent} answered {self.answered} lost {self.lost} skipped {self.skipped}, '
                f'round trip mean {1e3 * self.mean_round_trip:.0f} ms max {1e3 * self.max_round_trip:.0f} ms')


