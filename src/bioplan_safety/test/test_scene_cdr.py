"""scene_cdr.read_marker_array against rclpy's own serializer, field by field."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from bioplan_safety.monitor.scene_cdr import read_marker_array
from bioplan_safety.robot.cdr import CdrError


def _marker(rng, i: int, frame: str, ns: str, points: int, full: bool):
    from geometry_msgs.msg import Point
    from std_msgs.msg import ColorRGBA
    from visualization_msgs.msg import Marker, UVCoordinate
    m = Marker()
    m.header.frame_id = frame
    m.header.stamp.sec, m.header.stamp.nanosec = 1_797_000_000 + i, 123 * i
    m.ns, m.id, m.type, m.action = ns, int(rng.integers(-5, 1000)), int(rng.integers(0, 12)), i % 4
    m.pose.position.x, m.pose.position.y, m.pose.position.z = rng.normal(size=3).tolist()
    q = rng.normal(size=4)
    m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w = \
        (q / np.linalg.norm(q)).tolist()
    m.scale.x, m.scale.y, m.scale.z = rng.uniform(0.01, 1.0, size=3).tolist()
    m.color = ColorRGBA(r=0.25, g=0.5, b=0.75, a=float(rng.uniform()))
    m.frame_locked = bool(i % 2)
    m.points = [Point(x=x, y=y, z=z) for x, y, z in rng.normal(size=(points, 3)).tolist()]
    if full:  # every walked-over field non-empty, with lengths that shift the alignment
        m.colors = [ColorRGBA(r=1.0, a=0.5)] * (i + 1)
        m.texture_resource = 'file:///t' + 'x' * i
        m.texture.header.frame_id = 'tex' * (i + 1)
        m.texture.format = 'png'
        m.texture.data = bytes(range(i + 3))
        m.uv_coordinates = [UVCoordinate(u=0.1, v=0.2)] * (i + 2)
        m.text = 'text ' * i
        m.mesh_resource = 'package://m' * (i % 3)
        m.mesh_file.filename = 'f.stl'
        m.mesh_file.data = bytes(2 * i + 1)
        m.mesh_use_embedded_materials = True
    return m


def _array(seed: int, count: int, full: bool):
    from visualization_msgs.msg import MarkerArray
    rng = np.random.default_rng(seed)
    frames, names = ('world', '', 'panda_link0', 'w'), ('casualty', 'panda', 'a', 'grasp_path_')
    return MarkerArray(markers=[_marker(rng, i, frames[i % 4], names[(i * 7) % 4], int(rng.integers(0, 5)), full)
                                for i in range(count)])


@pytest.mark.parametrize('full', [False, True], ids=['drawn-fields', 'every-field'])
def test_every_drawn_field_matches_rclpy(full):
    from rclpy.serialization import deserialize_message, serialize_message
    from visualization_msgs.msg import MarkerArray
    for seed in range(6):
        data = serialize_message(_array(seed, 9, full))
        expected = deserialize_message(data, MarkerArray).markers
        views = read_marker_array(data)
        assert len(views) == len(expected) == 9
        for v, m in zip(views, expected):
            assert v.header.frame_id == m.header.frame_id and v.ns == m.ns
            assert (v.id, v.type, v.action) == (m.id, m.type, m.action)
            p, o = m.pose.position, m.pose.orientation
            assert tuple(v.pose.position) == (p.x, p.y, p.z)
            assert tuple(v.pose.orientation) == (o.x, o.y, o.z, o.w)
            assert tuple(v.scale) == (m.scale.x, m.scale.y, m.scale.z)
            assert tuple(v.color) == (m.color.r, m.color.g, m.color.b, m.color.a)
            assert [tuple(q) for q in v.points] == [(q.x, q.y, q.z) for q in m.points]


def test_the_scene_publishers_bytes_read_as_rclpy_reads_them():
    from rclpy.serialization import deserialize_message
    from visualization_msgs.msg import MarkerArray

    from bioplan_safety.biomech import JOINT_NAMES, ArmModel
    from bioplan_safety.monitor import scene
    from bioplan_safety.monitor.scene_msgs import SceneMessages
    from bioplan_safety.robot.panda import PandaModel
    panda = PandaModel.load()
    wMb = np.eye(4)
    wMb[:3, 3] = (0.6, -0.5, 0.0)
    geometry = scene.SceneGeometry(panda, ArmModel.default('right'), wMb,
                                   np.random.default_rng(3).uniform(size=(25, 3)))
    msgs = SceneMessages(geometry, JOINT_NAMES, panda.joint_names)
    state = geometry.state(np.array([0.2, 0.1, 0.0, 0.5, -0.3]), panda.q_neutral, np.zeros(6))
    data = msgs.markers(state, 1_797_000_000_000_000_001)
    views, markers = read_marker_array(data), deserialize_message(data, MarkerArray).markers
    assert len(views) == len(markers) == len(geometry.objects)
    for v, m in zip(views, markers):
        assert (v.ns, v.id, v.type, v.header.frame_id) == (m.ns, m.id, m.type, m.header.frame_id)
        assert tuple(v.pose.position) == (m.pose.position.x, m.pose.position.y, m.pose.position.z)
        assert [tuple(q) for q in v.points] == [(q.x, q.y, q.z) for q in m.points]
    # ``raw`` leaves the stamp out: the same scene a moment later reads as unchanged markers,
    # a moved robot as changed ones (and the casualty's torso as unchanged)
    later = read_marker_array(msgs.markers(state, 1_797_000_000_500_000_000))
    assert [v.raw for v in later] == [v.raw for v in views]
    moved = read_marker_array(msgs.markers(
        geometry.state(np.array([0.2, 0.1, 0.0, 0.5, -0.3]), panda.q_neutral + 0.1, np.zeros(6)),
        1_797_000_000_500_000_000))
    changed = {v.ns for v, w in zip(views, moved) if v.raw != w.raw}
    assert 'panda' in changed and 'casualty' not in changed


def test_truncated_or_foreign_bytes_are_refused():
    from rclpy.serialization import serialize_message
    data = bytes(serialize_message(_array(1, 3, True)))
    for end in range(0, len(data) - 1, 7):
        with pytest.raises(CdrError):
            read_marker_array(data[:end])
    with pytest.raises(CdrError, match='little-endian'):
        read_marker_array(b'\x00\x00' + data[2:])          # big-endian CDR
    with pytest.raises(CdrError, match='claims'):
        read_marker_array(data[:4] + struct.pack('<I', 10**6) + data[8:])
