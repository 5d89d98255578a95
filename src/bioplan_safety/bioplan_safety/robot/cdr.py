"""Canonical CDR: the bytes bioplan publishes and records, exactly the message and nothing else.

Why this module exists: rclpy's ``serialize_message`` in the Jazzy wheels returns a buffer with
bytes past the message's end, and rmw_fastrtps leaves alignment padding unwritten (leftover memory
of the process) and pads a published payload to a multiple of 4. rclpy tolerates that; strict
readers (rosbags' CDR reader) reject it, and a recording must not carry a process's stray memory.
So every message bioplan sends goes out as bytes made here and published raw.

Canonical CDR (plain CDR, XCDR1, little endian; what rosbags' ``serialize_cdr`` writes):

- a 4-byte encapsulation header ``00 01 00 00`` (CDR_LE, options 0);
- alignment counts from after that header; a primitive of size n (1, 2, 4, 8) starts at a
  multiple of n; every padding byte is zero;
- a string is a uint32 length (bytes + 1), its UTF-8 bytes and a NUL; a sequence is a uint32
  count then its items; a fixed array is its items;
- the buffer ends at the last byte of the last field (no slack, no trailing padding).

:func:`serialize` writes a rosidl Python message this way, :func:`check_canonical` walks a buffer
by its type and raises :class:`CdrError` at the first dirty padding byte, wrong header or slack
(cheap: one walk, used at start-up on templates, not per sample). :class:`Canonicalizer` makes
received bytes canonical (the recorder: the DDS transport pads every payload to a multiple of 4
bytes, and another publisher may leave dirty padding) at a few microseconds per message, by
caching the layout of each message shape. :class:`CdrTemplate` is a
serialized message whose numeric fields are patched in place for the 1 kHz topics (the mock
driver) and the scene.

No rclpy here: only the message classes' rosidl introspection (``SLOT_TYPES``).
"""

from __future__ import annotations

import struct
from typing import Any, Callable, Dict, List, Sequence, Tuple

import numpy as np

from bioplan_safety.errors import BioplanError

__all__ = ['CdrError', 'ENCAPSULATION', 'message_type', 'serialize', 'check_canonical', 'message_layout',
           'Layout', 'Canonicalizer', 'CdrTemplate']

ENCAPSULATION = b'\x00\x01\x00\x00'

# rosidl BasicType name -> (struct code, size)
_PRIMITIVES: Dict[str, Tuple[str, int]] = {
    'boolean': ('?', 1), 'octet': ('B', 1), 'char': ('B', 1), 'uint8': ('B', 1), 'int8': ('b', 1),
    'int16': ('h', 2), 'uint16': ('H', 2), 'int32': ('i', 4), 'uint32': ('I', 4),
    'int64': ('q', 8), 'uint64': ('Q', 8), 'float': ('f', 4), 'double': ('d', 8),
}
_U32 = struct.Struct('<I')


class CdrError(BioplanError, ValueError):
    """A buffer that is not canonical CDR of its type, or a type this codec cannot write."""

    code = 'INVALID_ARGUMENT'


# --------------------------------------------------------------------------------------------
# Type plans: per message class, a list of (attribute, kind, detail) built once from SLOT_TYPES
# --------------------------------------------------------------------------------------------
_PLANS: Dict[type, list] = {}


def message_type(type_name: str) -> type:
    """The rosidl Python class of a ROS type name, e.g. ``'bioplan_msgs/msg/SafetyStatus'``
    (as bags and graph queries spell it)."""
    import importlib
    *namespaces, name = type_name.split('/')
    return getattr(importlib.import_module('.'.join(namespaces)), name)


def _message_class(namespaced) -> type:
    """The class of a rosidl NamespacedType (a field of another message)."""
    return message_type('/'.join((*namespaced.namespaces, namespaced.name)))


def _element(t) -> tuple:
    """('prim', code, size) | ('string',) | ('msg', class) for a rosidl element type."""
    from rosidl_parser import definition as d
    if isinstance(t, d.BasicType):
        if t.typename not in _PRIMITIVES:
            raise CdrError(f'CDR: primitive {t.typename!r} not supported')
        code, size = _PRIMITIVES[t.typename]
        return ('prim', code, size)
    if isinstance(t, (d.UnboundedString, d.BoundedString)):
        return ('string',)
    if isinstance(t, d.NamespacedType):
        return ('msg', _message_class(t))
    raise CdrError(f'CDR: type {t!r} not supported (wide strings are not used by bioplan)')


def _plan(cls: type) -> list:
    plan = _PLANS.get(cls)
    if plan is not None:
        return plan
    from rosidl_parser import definition as d
    plan = []
    for slot, t in zip(cls.__slots__, cls.SLOT_TYPES):
        name = slot[1:] if slot.startswith('_') else slot
        if isinstance(t, d.Array):
            plan.append((name, 'array', _element(t.value_type), t.size))
        elif isinstance(t, (d.UnboundedSequence, d.BoundedSequence)):
            plan.append((name, 'sequence', _element(t.value_type), None))
        else:
            plan.append((name, 'single', _element(t), None))
    _PLANS[cls] = plan
    return plan


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------
class _Writer:
    __slots__ = ('parts', 'pos')

    def __init__(self) -> None:
        self.parts: List[bytes] = []
        self.pos = 0  # offset from the end of the encapsulation header

    def align(self, n: int) -> None:
        pad = -self.pos % n
        if pad:
            self.parts.append(b'\x00' * pad)
            self.pos += pad

    def put(self, raw: bytes) -> None:
        self.parts.append(raw)
        self.pos += len(raw)


def _write_string(w: _Writer, value: str) -> None:
    raw = value.encode('utf-8') if isinstance(value, str) else bytes(value)
    w.align(4)
    w.put(_U32.pack(len(raw) + 1) + raw + b'\x00')


def _write_primitives(w: _Writer, code: str, size: int, values, count: int) -> None:
    if count == 0:
        return
    w.align(size)
    if code == 'B' and isinstance(values, (bytes, bytearray)):
        w.put(bytes(values))
        return
    if code in 'dfqQiIhH' and isinstance(values, np.ndarray):
        w.put(np.ascontiguousarray(values, dtype='<' + code).tobytes())
        return
    if code == 'B' and values and isinstance(values[0], (bytes, str)):
        values = [v[0] if isinstance(v, bytes) else ord(v) for v in values]
    w.put(struct.pack(f'<{count}{code}', *values))


def _write_value(w: _Writer, element: tuple, value) -> None:
    kind = element[0]
    if kind == 'prim':
        code, size = element[1], element[2]
        w.align(size)
        if code == 'B' and isinstance(value, (bytes, str)):
            value = value[0] if isinstance(value, bytes) else ord(value)
        w.put(struct.pack('<' + code, value))
    elif kind == 'string':
        _write_string(w, value)
    else:
        _write_message(w, value)


def _write_message(w: _Writer, msg) -> None:
    for name, shape, element, size in _plan(type(msg)):
        value = getattr(msg, name)
        if shape == 'single':
            _write_value(w, element, value)
            continue
        count = len(value)
        if shape == 'array':
            if count != size:
                raise CdrError(f'CDR: {type(msg).__name__}.{name} has {count} items, its array '
                               f'type {size}')
        else:
            w.align(4)
            w.put(_U32.pack(count))
        if element[0] == 'prim':
            _write_primitives(w, element[1], element[2], value, count)
        else:
            for item in value:
                _write_value(w, element, item)


def serialize(msg) -> bytes:
    """Canonical CDR of a rosidl Python message (module docstring); publish it raw.

    Raises
    ------
    CdrError
        For a wide string or a fixed array of the wrong length.
    """
    w = _Writer()
    _write_message(w, msg)
    return ENCAPSULATION + b''.join(w.parts)


# --------------------------------------------------------------------------------------------
# Checking
# --------------------------------------------------------------------------------------------
class _Reader:
    __slots__ = ('data', 'pos', 'end')

    def __init__(self, data: bytes) -> None:
        self.data = memoryview(data)
        self.pos = 4
        self.end = len(data)

    def align(self, n: int) -> None:
        pad = -(self.pos - 4) % n
        if pad:
            self.need(pad)
            chunk = self.data[self.pos:self.pos + pad]
            if any(chunk):
                raise CdrError(f'CDR: dirty padding at byte {self.pos} '
                               f'({bytes(chunk).hex()}), expected zeros')
            self.pos += pad

    def need(self, n: int) -> None:
        if self.pos + n > self.end:
            raise CdrError(f'CDR: message ends at byte {self.end}, needs {self.pos + n}')

    def u32(self) -> int:
        self.align(4)
        self.need(4)
        value = _U32.unpack_from(self.data, self.pos)[0]
        self.pos += 4
        return value


def _skip_value(r: _Reader, element: tuple) -> None:
    kind = element[0]
    if kind == 'prim':
        r.align(element[2])
        r.need(element[2])
        r.pos += element[2]
    elif kind == 'string':
        length = r.u32()
        r.need(length)
        if length < 1 or r.data[r.pos + length - 1] != 0:
            raise CdrError(f'CDR: string at byte {r.pos - 4} is not NUL-terminated')
        r.pos += length
    else:
        _skip_message(r, element[1])


def _skip_message(r: _Reader, cls: type) -> None:
    for name, shape, element, size in _plan(cls):
        if shape == 'single':
            _skip_value(r, element)
            continue
        count = size if shape == 'array' else r.u32()
        if count > r.end:
            raise CdrError(f'CDR: {cls.__name__}.{name} claims {count} items')
        if element[0] == 'prim' and count:
            r.align(element[2])
            r.need(count * element[2])
            r.pos += count * element[2]
        else:
            for _ in range(count):
                _skip_value(r, element)


def check_canonical(data: bytes, msg_type: type) -> None:
    """Raise :class:`CdrError` unless ``data`` is canonical CDR of ``msg_type`` (module docstring):
    the plain little-endian header, zero padding everywhere, NUL-terminated strings, and not one
    byte past the message's end."""
    data = bytes(data)
    if len(data) < 4 or data[:4] != ENCAPSULATION:
        raise CdrError(f'CDR: header {data[:4].hex()} is not plain little-endian CDR (00010000)')
    r = _Reader(data)
    _skip_message(r, msg_type)
    if r.pos != len(data):
        raise CdrError(f'CDR: {len(data) - r.pos} byte(s) past the end of the '
                       f'{msg_type.__name__} (message ends at byte {r.pos} of {len(data)})')


class _LayoutReader(_Reader):
    """A walk that records where the padding and the length fields are instead of judging."""

    __slots__ = ('lengths', 'pads')

    def __init__(self, data: bytes) -> None:
        super().__init__(data)
        self.lengths: List[Tuple[int, int]] = []
        self.pads: List[int] = []

    def align(self, n: int) -> None:
        pad = -(self.pos - 4) % n
        if pad:
            self.need(pad)
            self.pads.extend(range(self.pos, self.pos + pad))
            self.pos += pad

    def u32(self) -> int:
        value = super().u32()
        self.lengths.append((self.pos - 4, value))
        return value


class Layout:
    """Where a message's bytes end and which are padding, for one message shape.

    The shape of a CDR message is fixed by its length fields (string lengths, sequence counts):
    each one's offset depends only on the ones before it, so a buffer whose uint32 at every
    recorded offset holds the recorded value has exactly this layout (checked in one numpy
    comparison).
    """

    __slots__ = ('end', 'pads', 'word_index', 'word_values', '_signature')

    def __init__(self, end: int, pads: Sequence[int], lengths: Sequence[Tuple[int, int]]) -> None:
        self.end = int(end)
        self.pads = np.asarray(pads, dtype=np.intp)
        # every uint32 of plain CDR sits at a multiple of 4 from the buffer's start
        self.word_index = np.asarray([o // 4 for o, _ in lengths], dtype=np.intp)
        self.word_values = np.asarray([v for _, v in lengths], dtype='<u4')
        self._signature = self.word_values.tobytes()

    def matches(self, words: np.ndarray) -> bool:
        return words[self.word_index].tobytes() == self._signature


def message_layout(data: bytes, msg_type: type) -> Layout:
    """The :class:`Layout` of ``data`` as a ``msg_type`` (raises CdrError when it is not one)."""
    if len(data) < 4 or bytes(data[:4]) != ENCAPSULATION:
        raise CdrError(f'CDR: header {bytes(data[:4]).hex()} is not plain little-endian CDR')
    r = _LayoutReader(data)
    _skip_message(r, msg_type)
    return Layout(r.pos, r.pads, r.lengths)


class Canonicalizer:
    """Received CDR of one type -> canonical CDR (trimmed to the message, padding zeroed).

    Layouts are cached by buffer length (a few shapes per topic in practice); a new shape costs
    one walk (~0.1 ms), a known one a numpy comparison. ``changed`` counts the buffers that had
    bytes past the end or dirty padding, ``invalid`` those that are not a ``msg_type`` at all
    (returned as received: a recorder loses nothing).
    """

    MAX_SHAPES = 256

    def __init__(self, msg_type: type) -> None:
        self.msg_type = msg_type
        self._layouts: Dict[int, List[Layout]] = {}
        self._shapes = 0
        self.changed = 0
        self.invalid = 0

    def _layout(self, data: bytes, words: np.ndarray) -> Layout:
        known = self._layouts.get(len(data))
        if known:
            for layout in known:
                if layout.matches(words):
                    return layout
        layout = message_layout(data, self.msg_type)
        if self._shapes >= self.MAX_SHAPES:
            self._layouts.clear()
            self._shapes = 0
        self._layouts.setdefault(len(data), []).append(layout)
        self._shapes += 1
        return layout

    def canonical(self, data: bytes) -> bytes:
        """``data`` if it is canonical already (no copy), else its canonical form."""
        if len(data) < 4 or data[:4] != ENCAPSULATION:
            self.invalid += 1
            return data
        raw = np.frombuffer(data, dtype=np.uint8)
        words = raw[:len(data) & ~3].view('<u4')
        try:
            layout = self._layout(data, words)
        except CdrError:
            self.invalid += 1
            return data
        if layout.end == len(data) and not raw[layout.pads].any():
            return data
        self.changed += 1
        out = raw[:layout.end].copy()
        out[layout.pads] = 0
        return out.tobytes()


# --------------------------------------------------------------------------------------------
# Templates patched in place
# --------------------------------------------------------------------------------------------
class CdrTemplate:
    """A serialized message whose numeric fields are overwritten in place before each publish.

    Why: filling a FrankaRobotState through the Python message classes and serialising it costs
    ~150 us per cycle (seven headers, 21 joint-name strings, type checks on every setter), a sixth
    of the 1 ms budget. Every field a publisher updates has a fixed size and, with the strings and
    sequence lengths fixed by the template, a fixed offset in the CDR buffer; so the buffer is
    serialised once (canonically, :func:`serialize`) and each cycle only copies the new numbers
    to their offsets, which never touches a padding byte. The offsets are found by serialising
    the template with unique marker values and locating them; the buffer is then checked with
    :func:`check_canonical` (the start-up check) after the markers are replaced by the template's
    own values.

    Parameters
    ----------
    template : the message with every string and sequence length as it will be published
    fields : {name: (setter(msg, values), n_float64)} for float64 blocks,
        {name: (setter(msg, (sec, nanosec)), 'stamp')} for builtin_interfaces/Time fields, and
        {name: (setter(msg, value), 'uint8')} for single bytes

    Raises
    ------
    CdrError
        A field not found exactly once, or the serialized buffer not canonical.
    """

    def __init__(self, template, fields: Dict[str, Tuple[Callable[[Any, Any], None], Any]]):
        rng = np.random.default_rng(12345)
        self.msg_type = type(template)
        self.offsets: Dict[str, int] = {}
        markers = {}
        for name, (setter, kind) in fields.items():
            if kind == 'stamp':
                value = (int(rng.integers(1 << 29, 1 << 30)), int(rng.integers(1 << 29, 1 << 30)))
                markers[name] = struct.pack('<iI', *value)
            elif kind == 'uint8':
                continue  # located below by varying it
            else:
                value = rng.uniform(1e3, 1e6, kind)
                markers[name] = value.astype('<f8').tobytes()
            setter(template, value)
        buf = serialize(template)
        for name, marker in markers.items():
            at = buf.find(marker)
            if at < 0 or buf.find(marker, at + 1) >= 0:
                raise CdrError(f'CDR template: field {name} not found exactly once')
            self.offsets[name] = at
        for name, (setter, kind) in fields.items():
            if kind != 'uint8':
                continue
            bufs = []
            for value in (0, 5, 0xA5):
                setter(template, value)
                bufs.append(serialize(template))
            at = [i for i in range(len(bufs[0]))
                  if (bufs[0][i], bufs[1][i], bufs[2][i]) == (0, 5, 0xA5)]
            if len(at) != 1 or len({len(b) for b in bufs}) != 1:
                raise CdrError(f'CDR template: byte field {name} not found exactly once')
            self.offsets[name] = at[0]
            setter(template, 0)
        self.buffer = np.frombuffer(bytearray(serialize(template)), dtype=np.uint8)
        self.check()

    def check(self) -> None:
        """The start-up check: the buffer is canonical CDR of its type (raises CdrError)."""
        check_canonical(self.buffer.tobytes(), self.msg_type)

    def set_floats(self, name: str, values: np.ndarray) -> None:
        """Write float64 values (a contiguous little-endian array on every Linux target)."""
        o = self.offsets[name]
        raw = np.ascontiguousarray(values, dtype='<f8').view(np.uint8)
        self.buffer[o:o + raw.size] = raw

    def set_floats_at(self, offset: int, values: np.ndarray) -> None:
        """Write float64 values at a byte offset (one found through :attr:`offsets`)."""
        raw = np.ascontiguousarray(values, dtype='<f8').view(np.uint8)
        self.buffer[offset:offset + raw.size] = raw

    def set_stamp(self, name: str, ns: int) -> None:
        struct.pack_into('<iI', self.buffer, self.offsets[name], ns // 1_000_000_000,
                         ns % 1_000_000_000)

    def set_byte(self, offset: int, value: int) -> None:
        self.buffer[offset] = value

    def bytes(self) -> bytes:
        return self.buffer.tobytes()
