"""The operator station's ROS-free core: bind rule, token gate, force history, markers, bag files."""
from __future__ import annotations

import asyncio
import math
from pathlib import Path
from types import SimpleNamespace as NS

import numpy as np
import pytest

from bioplan_executor.operator.station_core import (TOKEN_COOKIE, ForceHistory, GuiConfig,
                                                    GuiConfigError, TokenGate, bag_relative_path,
                                                    generate_token, is_loopback, marker_shapes,
                                                    safe_bag_file, scene_shapes)
from bioplan_safety.robot.transforms import matrix_from_quaternion

TOKEN = 'a-token-of-sixteen-chars'


# --- the bind rule --------------------------------------------------------------------------------
@pytest.mark.parametrize('host,loop', [('127.0.0.1', True), ('127.4.5.6', True), ('::1', True),
                                       ('localhost', True), ('0.0.0.0', False), ('::', False),
                                       ('10.254.1.2', False), ('robot.example', False)])
def test_loopback_addresses(host, loop):
    assert is_loopback(host) is loop


def test_non_loopback_bind_needs_a_token_and_tokens_are_checked():
    GuiConfig().validate()
    GuiConfig(host='0.0.0.0', token=TOKEN).validate()
    for bad in (dict(host='0.0.0.0'), dict(host='10.0.0.5', token=''), dict(token='short'),
                dict(token='sixteen chars but ; a cookie breaker'), dict(port=0),
                dict(deadman_timeout=0.1, update_rate=12.5), dict(frame_timeout=0.0), dict(update_rate=math.nan)):
        with pytest.raises(GuiConfigError):
            GuiConfig(**bad).validate()
    token = generate_token()
    assert len(token) >= 32 and GuiConfig(host='0.0.0.0', token=token).validate()
    assert generate_token() != token


# --- the token gate ----------------------------------------------------------------------------------
def _call(gate, scope):
    """Run the gate on one request; return (status or 'app' or ('ws-close', code), headers)."""
    sent = []

    async def receive():
        return {'type': 'http.request'}

    async def send(message):
        sent.append(message)
    asyncio.run(gate(scope, receive, send))
    if not sent:
        return 'app', {}
    if sent[0]['type'] == 'websocket.close':
        return ('ws-close', sent[0]['code']), {}
    return sent[0]['status'], {k.decode(): v.decode() for k, v in sent[0]['headers']}


def _scope(path='/', query='', headers=(), kind='http'):
    return {'type': kind, 'method': 'GET', 'path': path, 'root_path': '', 'query_string': query.encode(),
            'headers': [(k.encode(), v.encode()) for k, v in headers]}


def test_token_gate_refuses_without_or_with_a_wrong_token_and_passes_the_right_one():
    reached = []

    async def app(scope, receive, send):
        reached.append(scope['path'])
    gate = TokenGate(app, TOKEN)
    assert _call(gate, _scope())[0] == 401
    assert _call(gate, _scope('/_nicegui_ws/socket.io/', 'EIO=4&transport=polling'))[0] == 401
    assert _call(gate, _scope(headers=[('cookie', f'{TOKEN_COOKIE}=wrong')]))[0] == 403
    assert _call(gate, _scope(query='token=wrong'))[0] == 403
    assert _call(gate, _scope(headers=[('authorization', 'Bearer nope')]))[0] == 403
    assert _call(gate, _scope(kind='websocket'))[0] == ('ws-close', 1008)
    assert reached == []
    # the right token, each way
    assert _call(gate, _scope(headers=[('cookie', f'x=1; {TOKEN_COOKIE}={TOKEN}')]))[0] == 'app'
    assert _call(gate, _scope(headers=[('authorization', f'Bearer {TOKEN}')]))[0] == 'app'
    assert _call(gate, _scope(kind='websocket', headers=[('cookie', f'{TOKEN_COOKIE}={TOKEN}')]))[0] == 'app'
    status, headers = _call(gate, _scope('/page', f'a=1&token={TOKEN}'))
    assert status == 303 and headers['location'] == '/page?a=1'
    assert headers['set-cookie'].startswith(f'{TOKEN_COOKIE}={TOKEN};') and 'HttpOnly' in headers['set-cookie']
    assert len(reached) == 3
    # no token configured (loopback): everything passes
    open_gate = TokenGate(app, '')
    assert _call(open_gate, _scope())[0] == 'app'


# --- force history ---------------------------------------------------------------------------------------
def test_force_history_keeps_peaks_and_only_the_window():
    h = ForceHistory(seconds=2.0, bucket=0.1)
    for k in range(100):                         # 50 Hz for 2 s, a spike of one sample at t = 1.0
        t = k * 0.02
        v = 0.9 if k == 50 else 0.3
        h.add(t, [v, 0.1, math.nan, 0.2, 0.2, 0.2])
    series = h.series(now=1.98)
    shoulder = dict((round(t, 2), v) for t, v in series[0])
    assert max(shoulder.values()) == 90.0        # the spike survives the 5:1 decimation
    assert len(series[0]) == len(h) <= 21
    assert series[2] == ()                       # NaN channel: no points
    assert all(isinstance(points, tuple) and all(isinstance(p, tuple) for p in points)
               for points in series)             # nothing for NiceGUI to wrap
    for k in range(100, 250):                    # 3 more seconds
        h.add(k * 0.02, [0.3] * 6)
    assert all(-2.0 <= t <= 0.0 for t, _ in h.series(now=4.98)[0])
    assert max(v for _, v in h.series(now=4.98)[0]) == 30.0


# --- markers -----------------------------------------------------------------------------------------------
def _marker(kind, ns='panda', mid=1, pos=(0.1, 0.2, 0.3), quat=(0.0, 0.0, 0.0, 1.0), scale=(0.1, 0.2, 0.3),
            points=(), action=0, frame='world', rgba=(1.0, 0.5, 0.0, 0.8)):
    P = NS
    return NS(ns=ns, id=mid, type=kind, action=action, header=NS(frame_id=frame),
              pose=NS(position=P(x=pos[0], y=pos[1], z=pos[2]),
                      orientation=P(x=quat[0], y=quat[1], z=quat[2], w=quat[3])),
              scale=P(x=scale[0], y=scale[1], z=scale[2]),
              color=NS(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
              points=[P(x=p[0], y=p[1], z=p[2]) for p in points])


def _world_axis(shape, local):
    R = np.array(shape.rotation)
    return R @ (np.array(local) * np.array(shape.scale))


def test_sphere_and_cube_keep_pose_scale_and_colour():
    q = (0.0, 0.0, math.sin(0.3), math.cos(0.3))
    (s,) = marker_shapes(_marker(2, quat=q))
    assert s.kind == 'sphere' and s.position == (0.1, 0.2, 0.3) and s.scale == (0.1, 0.2, 0.3)
    assert s.color == '#ff8000' and s.opacity == pytest.approx(0.8)
    assert np.allclose(s.rotation, matrix_from_quaternion(q), atol=1e-4)
    (b,) = marker_shapes(_marker(1))
    assert b.kind == 'box' and b.args == (1.0, 1.0, 1.0)


def test_cylinder_axis_is_the_markers_z_with_rviz_scale():
    """RViz: a CYLINDER's axis is its z, scale = (diameter x, diameter y, height); three.js's
    cylinder lies along its y: the shape's local y (times height) must be the marker's z."""
    q = (math.sin(0.4), 0.0, 0.0, math.cos(0.4))      # tilted about x
    (c,) = marker_shapes(_marker(3, quat=q, scale=(0.06, 0.08, 0.5)))
    wRm = matrix_from_quaternion(q)
    assert np.allclose(_world_axis(c, (0, 1, 0)), 0.5 * wRm[:, 2], atol=1e-3)    # height along z_m
    assert np.allclose(_world_axis(c, (1, 0, 0)), 0.06 * wRm[:, 0], atol=1e-3)   # x diameter
    assert np.isclose(np.linalg.norm(_world_axis(c, (0, 0, 1))), 0.08, atol=1e-3)


def test_arrow_from_two_points_ends_at_the_tip():
    m = _marker(0, pos=(1.0, 0.0, 0.0), points=[(0, 0, 0), (0, 0, 0.4)], scale=(0.01, 0.02, 0.05))
    shaft, head = marker_shapes(m)
    assert shaft.key[-1] == 'shaft' and head.kind == 'cylinder' and head.args[0] == 0.0   # a cone
    tip = np.array(head.position) + _world_axis(head, (0, 0.5, 0))
    assert np.allclose(tip, (1.0, 0.0, 0.4), atol=1e-3)
    base = np.array(shaft.position) - _world_axis(shaft, (0, 0.5, 0))
    assert np.allclose(base, (1.0, 0.0, 0.0), atol=1e-3)
    assert head.scale[1] == pytest.approx(0.05)
    # pose-based arrow: along the marker's x, length scale.x
    (_, head2) = marker_shapes(_marker(0, pos=(0, 0, 0), scale=(0.3, 0.01, 0.02)))
    tip2 = np.array(head2.position) + _world_axis(head2, (0, 0.5, 0))
    assert np.allclose(tip2, (0.3, 0.0, 0.0), atol=1e-3)
    assert marker_shapes(_marker(0, points=[(0, 0, 0), (0, 0, 0)])) == []   # zero length: nothing


def test_line_strip_in_world_and_decimated():
    m = _marker(4, pos=(0.0, 1.0, 0.0), points=[(0, 0, 0), (1, 0, 0), (1, 1, 0)])
    lines = marker_shapes(m)
    assert [s.args for s in lines] == [([0.0, 1.0, 0.0], [1.0, 1.0, 0.0]), ([1.0, 1.0, 0.0], [1.0, 2.0, 0.0])]
    long = marker_shapes(_marker(4, pos=(0, 0, 0), points=[(k * 1e-3, 0, 0) for k in range(1001)]))
    assert len(long) <= 200 and long[0].args[0] == [0.0, 0.0, 0.0] and long[-1].args[1] == [1.0, 0.0, 0.0]


def test_scene_shapes_add_delete_deleteall_and_frames():
    shapes = scene_shapes([_marker(2, ns='casualty', mid=0), _marker(2, ns='panda', mid=3),
                           _marker(2, ns='base', mid=0, frame='panda_link0')], {})
    assert set(shapes) == {('casualty', 0), ('panda', 3)}              # no tf: other frames skipped
    shapes = scene_shapes([_marker(2, ns='panda', mid=3, action=2)], shapes)
    assert set(shapes) == {('casualty', 0)}
    shapes = scene_shapes([_marker(2, ns='casualty', mid=0, action=3), _marker(1, ns='base', mid=0)], shapes)
    assert set(shapes) == {('base', 0)}
    assert marker_shapes(_marker(2, pos=(math.nan, 0, 0))) == []
    assert marker_shapes(_marker(9)) == []                              # TEXT: not drawn


def test_the_shape_cache_reuses_unchanged_markers_and_forgets_deleted_ones():
    def raw_marker(raw, **kw):
        m = _marker(2, **kw)
        m.raw = raw
        return m
    cache = {}
    first = scene_shapes([raw_marker(b'a', ns='casualty', mid=0), raw_marker(b'b', mid=3)], {}, cache)
    torso = first[('casualty', 0)]
    # same bytes: the cached shapes, even if the (stale) view said otherwise; new bytes: recomputed
    second = scene_shapes([raw_marker(b'a', ns='casualty', mid=0, pos=(9.0, 9.0, 9.0)),
                           raw_marker(b'c', mid=3, pos=(0.5, 0.5, 0.5))], dict(first), cache)
    assert second[('casualty', 0)] is torso
    assert second[('panda', 3)][0].position == (0.5, 0.5, 0.5)
    scene_shapes([raw_marker(b'', ns='casualty', mid=0, action=2)], second, cache)
    assert ('casualty', 0) not in cache and ('panda', 3) in cache
    scene_shapes([raw_marker(b'', action=3)], second, cache)
    assert cache == {} and second == {}


# --- files: only bags/ --------------------------------------------------------------------------------------
def test_only_pngs_inside_the_bags_directory_are_served(tmp_path):
    bags = tmp_path / 'bags'
    (bags / 'run1' / 'analysis').mkdir(parents=True)
    png = bags / 'run1' / 'analysis' / 'forces_models.png'
    png.write_bytes(b'\x89PNG')
    (bags / 'run1' / 'run1_0.mcap').write_bytes(b'')
    (tmp_path / 'secret.png').write_bytes(b'\x89PNG')
    (bags / 'link.png').symlink_to(tmp_path / 'secret.png')
    assert safe_bag_file(bags, 'run1/analysis/forces_models.png') == png.resolve()
    for bad in ('../secret.png', 'run1/../../secret.png', '/etc/passwd', 'link.png', 'run1/run1_0.mcap',
                'run1/analysis/forces_models.png\x00.txt'):
        with pytest.raises(PermissionError):
            safe_bag_file(bags, bad)
    with pytest.raises(FileNotFoundError):
        safe_bag_file(bags, 'run1/analysis/missing.png')
    assert bag_relative_path(bags, str(bags / 'run1' / 'run1_0.mcap')) == 'run1'
    assert bag_relative_path(bags, str(tmp_path / 'elsewhere' / 'x.mcap')) is None
    assert bag_relative_path(bags, '') is None
    assert bag_relative_path(Path(bags), str(bags)) is None


def test_recovery_buttons_follow_the_graph_state():
    """Which recovery buttons a snapshot of the graph allows (the page enables exactly those)."""
    from bioplan_executor.operator.app import Snapshot
    from bioplan_executor.operator.page import RECOVERY_ACTIONS

    def allowed(**state):
        base = dict(connected=True, holding=True, busy='', latched=False, interrupted=False,
                    ground_supported=False)
        base.update(state)
        return {k for k, v in Snapshot(**base).recovery_allowed().items() if v}

    assert set(RECOVERY_ACTIONS) == {'Resume', 'Retreat', 'Recover', 'Release'}
    assert set(RECOVERY_ACTIONS.values()) == {'resume', 'retreat', 'recover', 'release'}
    # Nothing without the graph, without the limb in the hand, or while a call runs.
    for state in (dict(connected=False), dict(holding=False), dict(holding=None), dict(busy='executing')):
        assert allowed(latched=True, interrupted=True, ground_supported=True, **state) == set(), state
    # STOP latched mid-lift: back or elsewhere under the recovery rule; Resume only after Reset.
    assert allowed(latched=True, interrupted=True) == {'Retreat', 'Recover'}
    assert allowed(latched=False, interrupted=True) == {'Resume', 'Retreat', 'Recover'}
    # A finished plan: nothing to resume; Release only with the arm on the ground.
    assert allowed() == {'Retreat', 'Recover'}
    assert allowed(ground_supported=True) == {'Retreat', 'Recover', 'Release'}


def test_presence_checks_must_fit_twice_into_the_deadman_timeout():
    GuiConfig(beat_rate=2.0, deadman_timeout=1.0).validate()
    for bad in (dict(beat_rate=1.5, deadman_timeout=1.0), dict(beat_rate=0.0),
                dict(stale_timeout=-1.0), dict(beat_rate=math.inf)):
        with pytest.raises(GuiConfigError):
            GuiConfig(**bad).validate()


def test_a_frame_renders_the_scene_only_when_asked_and_always_answers():
    from bioplan_executor.operator.page import BEAT_JS, FRAME_JS, frame_js
    assert frame_js(None) == FRAME_JS
    code = frame_js(42)
    assert 'getElement(42)' in code and 'renderer.render' in code
    assert code.rstrip().endswith(f'return {FRAME_JS}; }})()')
    assert BEAT_JS != FRAME_JS and 'bioplan frame' not in BEAT_JS   # the rules tell them apart
