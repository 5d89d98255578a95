"""The operator station's page in NiceGUI's simulated browser (nicegui.testing.user_simulation,
the machinery of its `user` fixture), against a real graph or none: what the page shows and
what its buttons do, without a browser's cost. The token checks drive real Chromium (test_operator_gui_security.py).
"""
from __future__ import annotations

import asyncio
import math
import re
import time
from contextlib import asynccontextmanager

import pytest

pytestmark = pytest.mark.anyio


@pytest.fixture
def anyio_backend():
    return 'asyncio'


@asynccontextmanager
async def station(browser_answers: bool = True, **config):
    from nicegui.testing import user_simulation

    from bioplan_executor.operator.app import GuiBackend
    from bioplan_executor.operator.page import BEAT_JS, FRAME_JS, OperatorPage
    from bioplan_executor.operator.station_core import GuiConfig
    backend = GuiBackend(GuiConfig(**config).validate())
    try:
        async with user_simulation(root=lambda: OperatorPage(backend)) as user:
            if browser_answers:
                # the simulated browser applies every frame at once: it answers their round trips
                # (a frame that changed the scene renders it first) and the presence checks
                user.javascript_rules[re.compile(f'.*{re.escape(FRAME_JS)}', re.S)] = lambda _: 1
                user.javascript_rules[re.compile(re.escape(BEAT_JS))] = lambda _: 2
            yield user, backend
    finally:
        backend.close()


async def see(user, text: str, timeout: float = 10.0) -> None:
    """should_see, waiting up to ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            await user.should_see(text, retries=1)
            return
        except AssertionError:
            if time.monotonic() > deadline:
                raise
        await asyncio.sleep(0.1)


def button(user, name: str):
    from nicegui import ui
    found = [b for b in user.find(kind=ui.button, content=name).elements if b.text == name]
    assert len(found) == 1, f'{len(found)} buttons named {name!r}'
    return found[0]


async def test_without_a_graph_the_page_says_not_connected_and_never_freezes():
    async with station(service_timeout=1.0, plan_timeout=2.0) as (user, backend):
        await user.open('/')
        await see(user, 'NOT CONNECTED')
        await see(user, 'monitor heartbeat never received')
        stop = button(user, 'STOP')
        assert stop.enabled and stop.visible
        user.find(kind=type(stop), content='Plan').click()
        # The plan call blocks a worker thread for its timeout; the page keeps refreshing meanwhile.
        await see(user, 'planning...', timeout=1.0)
        await see(user, 'plan: not connected', timeout=10.0)
        button(user, 'STOP')   # still there
        user.find(kind=type(stop), content='STOP').click()
        await see(user, 'STOP not delivered: not connected', timeout=10.0)
        assert button(user, 'STOP').enabled
        assert backend.snapshot().connected is False


async def test_workflow_against_the_graph_in_the_simulated_browser(graph):
    from nicegui import ui

    from bioplan_safety.biomech.model import ArmModel
    async with station() as (user, backend):
        await user.open('/')
        await see(user, 'OK', timeout=20.0)
        for name in ('Plan', 'Robot plan', 'Execute', 'STOP', 'Reset'):
            assert button(user, name).enabled
        # The scenarios come from the planner; the default one fills start and goal.
        deadline = time.monotonic() + 20
        while backend.scenarios is None and time.monotonic() < deadline:
            await asyncio.sleep(0.2)
        r = backend.scenarios
        assert r is not None and r.default_scenario
        scenario = {s.name: s for s in r.scenarios}[r.default_scenario]
        await see(user, scenario.start_pose)
        await see(user, scenario.goal_pose)

        # Joint values: one slider per arm joint, bounded by the passive range of motion.
        user.find(kind=ui.switch, content='joint values').click()
        sliders = sorted(user.find(kind=ui.slider).elements, key=lambda e: e.id)   # creation order
        arm = ArmModel.default('right')
        assert len(sliders) == 2 * len(arm.joint_names)
        for k, slider in enumerate(sliders):
            j = k % len(arm.joint_names)
            assert slider.props['min'] == pytest.approx(math.degrees(arm.lower[j]), abs=0.1)
            assert slider.props['max'] == pytest.approx(math.degrees(arm.upper[j]), abs=0.1)
            assert slider.props['min'] <= slider.value <= slider.props['max']
        start = {p.name: p for p in r.poses}[scenario.start_pose]
        assert [s.value for s in sliders[:5]] == pytest.approx(
            [math.degrees(v) for v in start.positions], abs=0.5)

        # Plan the named poses (slider values are rounded to 0.5 deg: a pose resting on the
        # ground can round into it).
        user.find(kind=ui.switch, content='joint values').click()
        assert not backend.snapshot().busy
        user.find(kind=ui.button, content='Plan').click()
        await see(user, 'waypoints', timeout=90.0)
        plan = backend.snapshot().plan
        assert plan is not None and plan['plan_id'] and plan['margin'] > 0
        user.find(kind=ui.button, content='Robot plan').click()
        await see(user, f'robot plan for {plan["plan_id"]}', timeout=90.0)

        # Execute asks first; Cancel moves nothing.
        user.find(kind=ui.button, content='Execute').click()
        await see(user, f'Move the robot: execute plan {plan["plan_id"]}')
        user.find(kind=ui.button, content='Cancel').click()
        assert backend.runs == [] and not backend.snapshot().executing

        user.find(kind=ui.button, content='Reset').click()
        await see(user, 'reset:', timeout=10.0)
        assert backend.snapshot().state_name == 'OK'
