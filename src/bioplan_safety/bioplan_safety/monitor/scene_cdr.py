"""Fast reads of a visualization_msgs/MarkerArray in plain CDR: the fields a viewer draws.

The scene topic (:mod:`bioplan_safety.monitor.scene`) carries ~50 markers at 25 Hz; rclpy's
``deserialize_message`` builds ~15 Python objects per marker (header, pose, points, texture,
mesh file, ...) and took 2.3 ms per message here, the operator station's largest cost while a
run is live (docs/decisions.md). :func:`read_marker_array` walks the bytes once with ``struct``
and returns light :class:`MarkerView` tuples with the attribute names of a rosidl Marker
(``m.pose.position.x``, ``m.color.a``, ``m.points[i].y``), so code written for the message
objects reads them unchanged. Each view also carries its marker's bytes (``raw``, without the
stamp): a viewer can skip a marker that did not change.

Read: header.frame_id, ns, id, type, action, pose, scale, color, points. Walked over, not
returned: the header stamp, lifetime, frame_locked, colors, texture, uv_coordinates, text,
mesh_resource, mesh_file. Plain CDR (XCDR1) little endian, as :mod:`bioplan_safety.robot.cdr`
describes it; no rclpy here.
"""

from __future__ import annotations

import struct
from typing import List, NamedTuple, Tuple

from bioplan_safety.robot.cdr import CdrError

__all__ = ['MarkerView', 'read_marker_array']

_U32 = struct.Struct('<I')
_I3 = struct.Struct('<3i')
_POSE_SCALE = struct.Struct('<10d')   # position, orientation (x y z w), scale
_RGBA = struct.Struct('<4f')
_XYZ = struct.Struct('<3d')


class Vector(NamedTuple):
    x: float
    y: float
    z: float


class Quaternion(NamedTuple):
    x: float
    y: float
    z: float
    w: float


class Pose(NamedTuple):
    position: Vector
    orientation: Quaternion


class Color(NamedTuple):
    r: float
    g: float
    b: float
    a: float


class Header(NamedTuple):
    frame_id: str


class MarkerView(NamedTuple):
    """The drawn fields of one Marker; ``raw`` is the marker's bytes after its header stamp,
    behind one byte of its alignment phase: equal ``raw``, equal marker (whatever its stamp)."""

    header: Header
    ns: str
    id: int
    type: int
    action: int
    pose: Pose
    scale: Vector
    color: Color
    points: Tuple[Vector, ...]
    raw: bytes


def _align(pos: int, n: int) -> int:
    """``pos`` rounded up to a multiple of ``n`` counted from after the encapsulation header."""
    return 4 + ((pos - 4 + n - 1) & -n)


def _string(data: bytes, pos: int) -> Tuple[str, int]:
    pos = _align(pos, 4)
    length = _U32.unpack_from(data, pos)[0]
    start, end = pos + 4, pos + 4 + length
    if end > len(data):
        raise CdrError(f'MarkerArray: a string at byte {pos} runs past the end ({len(data)} bytes)')
    return data[start:max(start, end - 1)].decode('utf-8', 'replace'), end


def _skip_string(data: bytes, pos: int) -> int:
    pos = _align(pos, 4)
    end = pos + 4 + _U32.unpack_from(data, pos)[0]
    if end > len(data):
        raise CdrError(f'MarkerArray: a string at byte {pos} runs past the end ({len(data)} bytes)')
    return end


def _skip_sequence(data: bytes, pos: int, item_size: int) -> int:
    """Past a sequence of primitives or flat structs of ``item_size`` bytes, aligned to 4."""
    pos = _align(pos, 4)
    end = pos + 4 + item_size * _U32.unpack_from(data, pos)[0]
    if end > len(data):
        raise CdrError(f'MarkerArray: a sequence at byte {pos} runs past the end ({len(data)} bytes)')
    return end


def _marker(data: bytes, pos: int) -> Tuple[MarkerView, int]:
    start = _align(pos, 4)
    pos = start + 8                                   # header.stamp
    frame_id, pos = _string(data, pos)
    ns, pos = _string(data, pos)
    pos = _align(pos, 4)
    marker_id, kind, action = _I3.unpack_from(data, pos)
    pos = _align(pos + 12, 8)
    v = _POSE_SCALE.unpack_from(data, pos)
    pos += 80
    color = Color(*_RGBA.unpack_from(data, pos))
    pos += 16 + 8 + 1                                 # color, lifetime, frame_locked
    pos = _align(pos, 4)
    count = _U32.unpack_from(data, pos)[0]
    pos += 4
    points: Tuple[Vector, ...] = ()
    if count:
        pos = _align(pos, 8)
        if pos + 24 * count > len(data):
            raise CdrError(f'MarkerArray: {count} points at byte {pos} run past the end')
        points = tuple(Vector(*_XYZ.unpack_from(data, pos + 24 * i)) for i in range(count))
        pos += 24 * count
    pos = _skip_sequence(data, pos, 16)               # colors (ColorRGBA: 4 float32)
    pos = _skip_string(data, pos)                     # texture_resource
    pos = _skip_string(data, _align(pos, 4) + 8)      # texture.header: stamp, frame_id
    pos = _skip_string(data, pos)                     # texture.format
    pos = _skip_sequence(data, pos, 1)                # texture.data
    pos = _skip_sequence(data, pos, 8)                # uv_coordinates (2 float32)
    pos = _skip_string(data, pos)                     # text
    pos = _skip_string(data, pos)                     # mesh_resource
    pos = _skip_string(data, pos)                     # mesh_file.filename
    pos = _skip_sequence(data, pos, 1)                # mesh_file.data
    pos += 1                                          # mesh_use_embedded_materials
    if pos > len(data):
        raise CdrError(f'MarkerArray: a marker at byte {start} runs past the end ({len(data)} bytes)')
    view = MarkerView(Header(frame_id), ns, marker_id, kind, action,
                      Pose(Vector(*v[0:3]), Quaternion(*v[3:7])), Vector(*v[7:10]), color, points,
                      bytes([(start - 4) & 7]) + data[start + 8:pos])
    return view, pos


def read_marker_array(data: bytes) -> List[MarkerView]:
    """The markers of a serialized visualization_msgs/MarkerArray (plain CDR, little endian).

    Raises
    ------
    CdrError
        not little-endian plain CDR, or a length that runs past the end of ``data``.
    """
    data = bytes(data)
    if len(data) < 8 or data[:2] != b'\x00\x01':
        raise CdrError('MarkerArray: not little-endian plain CDR (encapsulation 00 01)')
    count = _U32.unpack_from(data, 4)[0]
    if count > len(data):
        raise CdrError(f'MarkerArray: claims {count} markers in {len(data)} bytes')
    pos, markers = 8, []
    try:
        for _ in range(count):
            view, pos = _marker(data, pos)
            markers.append(view)
    except struct.error as exc:
        raise CdrError(f'MarkerArray: ends inside marker {len(markers)} ({exc})') from exc
    return markers
