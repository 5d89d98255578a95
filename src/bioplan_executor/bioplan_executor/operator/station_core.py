"""The operator station's logic without ROS or a web server: configuration and its security
rules, the token gate, the force history, RViz markers as scene primitives, the session's runs.

Everything here is plain Python (the web page and the ROS node live in :mod:`operator_gui`), so
that it is tested without a graph or a browser.

Frames: markers are in ``world`` (the casualty frame, z up, ground at z = 0), as the scene
publisher writes them; the page's 3D scene uses the same frame (NiceGUI's scene is z up). A
marker's pose is wMm; its points are in m.
"""
from __future__ import annotations

import collections
import hmac
import ipaddress
import math
import secrets
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, NamedTuple, Optional, Sequence
from urllib.parse import parse_qsl, urlencode

from bioplan_safety.errors import BioplanError
from bioplan_safety.names import SafetyState
from bioplan_safety.robot.transforms import rotation_rows

__all__ = [
    'GuiConfigError', 'GuiConfig', 'is_loopback', 'generate_token', 'TokenGate', 'token_matches',
    'STATE_STYLE', 'NOT_CONNECTED_STYLE', 'ForceHistory', 'Shape', 'marker_shapes', 'RunRecord',
    'bag_relative_path', 'safe_bag_file', 'scene_shapes', 'MIN_TOKEN_LENGTH', 'TOKEN_COOKIE',
]

MIN_TOKEN_LENGTH = 16
_TOKEN_CHARS = frozenset('ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789-_.~')
TOKEN_COOKIE = 'bioplan_gui_token'

# SafetyStatus state -> (name, background colour) of the page's state badge.
STATE_STYLE = {state: (state.name, colour) for state, colour in zip(
    SafetyState, ('#1b7f3b', '#b7791f', '#c62828', '#6a1b9a'))}
NOT_CONNECTED_STYLE = ('NOT CONNECTED', '#546e7a')


class GuiConfigError(BioplanError):
    """A bad operator-station setting (exit code 2 at start)."""

    def __init__(self, message: str):
        super().__init__(message, 'INVALID_ARGUMENT')


# --- configuration and the bind rule -----------------------------------------------------------------
def is_loopback(host: str) -> bool:
    """True for addresses only this machine can reach (127.0.0.0/8, ::1, 'localhost')."""
    if host.strip().lower() == 'localhost':
        return True
    try:
        return ipaddress.ip_address(host.strip('[]')).is_loopback
    except ValueError:
        return False   # a host name: it may resolve to anything


def generate_token() -> str:
    """A random token (32 URL-safe characters, 192 bits)."""
    return secrets.token_urlsafe(24)


@dataclass(frozen=True)
class GuiConfig:
    """Settings of the operator station.

    Attributes
    ----------
    host, port : where the web server listens; a non-loopback host requires ``token``.
    token : shared secret every request must carry ('' = none, loopback only).
    bags_dir : the only directory whose files (analysis PNGs) the page may show.
    update_rate : page refreshes per second [Hz] (state, forces, scene).
    plot_rate : force plot refreshes per second [Hz] (the plot is the page's heaviest update).
    scene_fps : at most this many 3D scene renders per second [Hz]; the page renders the scene
        after a frame that changed it (without a GPU a render is the page's main cost), and
        redraws it once a second otherwise.
    scene : show the live 3D scene (False: the page without it).
    history : seconds of force history in the plot.
    connected_timeout : a safety status older than this [s] shows "not connected".
    deadman_timeout : an execution started from a page holds when that page's presence has
        not been confirmed for this long [s] (sent with the goal; the executor enforces it).
    frame_timeout : a page's next frame waits at most this long [s] for the browser to answer
        the last one (a round trip after each frame).
    beat_rate : presence checks per second [Hz]: a tiny round trip to the browser, apart from the
        frames; each answer of the page that started a run is one heartbeat of its deadman.
    stale_timeout : a page whose last frame was applied longer ago than this [s] shows a stale
        robot: its heartbeats stop (and the run holds ``deadman_timeout`` later).
    service_timeout : timeout [s] of the quick calls (scenarios, stop, reset).
    plan_timeout : timeout [s] of planning calls.
    analyse : run ``analyze_bag`` on a finished run's bag when it is readable here.
    ws_compression : permessage-deflate on the page's websocket: less traffic over a slow link,
        at the cost of the station's CPU (NiceGUI's websocket is pure-Python wsproto; off by
        default).
    """

    host: str = '127.0.0.1'
    port: int = 8080
    token: str = ''
    bags_dir: Path = Path('bags')
    update_rate: float = 12.5
    plot_rate: float = 2.0
    scene_fps: float = 15.0
    scene: bool = True
    history: float = 20.0
    connected_timeout: float = 1.0
    deadman_timeout: float = 1.0
    frame_timeout: float = 1.0
    beat_rate: float = 5.0
    stale_timeout: float = 2.0
    service_timeout: float = 5.0
    plan_timeout: float = 120.0
    analyse: bool = True
    ws_compression: bool = False

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> 'GuiConfig':
        """Check every value and the bind rule; raise GuiConfigError naming the first problem."""
        if not 1 <= int(self.port) <= 65535:
            raise GuiConfigError(f'port must be in 1..65535, got {self.port}')
        for name in ('update_rate', 'plot_rate', 'scene_fps', 'history', 'connected_timeout', 'deadman_timeout',
                     'frame_timeout', 'beat_rate', 'stale_timeout', 'service_timeout', 'plan_timeout'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise GuiConfigError(f'{name} must be > 0, got {value}')
        if self.beat_rate * self.deadman_timeout < 2.0:
            raise GuiConfigError('beat_rate * deadman_timeout must be >= 2 (at least two '
                                 'presence checks per deadman timeout)')
        if self.token and len(self.token) < MIN_TOKEN_LENGTH:
            raise GuiConfigError(f'the token must have at least {MIN_TOKEN_LENGTH} characters')
        if self.token and not _TOKEN_CHARS.issuperset(self.token):
            raise GuiConfigError('the token may contain only letters, digits and - _ . ~ '
                                 '(it travels in a cookie and a URL)')
        if not self.token and not is_loopback(self.host):
            raise GuiConfigError(
                f'binding {self.host!r} (reachable from other machines) needs a token: pass '
                '--token T (or BIOPLAN_GUI_TOKEN=T), or --generate-token; or bind 127.0.0.1 and '
                'use an SSH tunnel')
        return self


def token_matches(presented: Optional[str], token: str) -> bool:
    """Constant-time comparison; an empty expected token matches everything."""
    if not token:
        return True
    return presented is not None and hmac.compare_digest(presented.encode(), token.encode())


def _cookies(header: str) -> dict:
    out = {}
    for part in header.split(';'):
        name, sep, value = part.strip().partition('=')
        if sep:
            out[name] = value
    return out


class TokenGate:
    """ASGI middleware: every HTTP request and websocket handshake must carry the token.

    Accepted carriers: the cookie ``bioplan_gui_token`` (set by the gate), an
    ``Authorization: Bearer <token>`` header, or ``?token=<token>`` in the URL. A page request
    with the right ``?token=`` is redirected (303) to the same URL without it, with the cookie
    set (HttpOnly, SameSite=Strict), so the token does not stay in the address bar or history.
    Without any token: 401; with a wrong one: 403. A refused websocket is closed before it is
    accepted (the server answers the handshake with 403). Nothing behind the gate runs.
    """

    def __init__(self, app, token: str):
        self.app = app
        self.token = token

    async def __call__(self, scope, receive, send):
        if scope['type'] not in ('http', 'websocket') or not self.token:
            return await self.app(scope, receive, send)
        headers = {k.decode('latin-1').lower(): v.decode('latin-1') for k, v in scope.get('headers', [])}
        query = dict(parse_qsl(scope.get('query_string', b'').decode('latin-1')))
        cookie = _cookies(headers.get('cookie', '')).get(TOKEN_COOKIE)
        auth = headers.get('authorization', '')
        bearer = auth[7:].strip() if auth.lower().startswith('bearer ') else None
        in_query = query.get('token')
        if token_matches(cookie, self.token) or token_matches(bearer, self.token):
            return await self.app(scope, receive, send)
        if in_query is not None and token_matches(in_query, self.token):
            if scope['type'] == 'http' and scope.get('method') == 'GET':
                rest = urlencode([(k, v) for k, v in query.items() if k != 'token'])
                location = scope.get('root_path', '') + scope['path'] + (f'?{rest}' if rest else '')
                await _respond(send, 303, b'', [(b'location', location.encode()), (
                    b'set-cookie', f'{TOKEN_COOKIE}={self.token}; HttpOnly; SameSite=Strict; '
                                   'Path=/'.encode())])
                return None
            return await self.app(scope, receive, send)
        presented = any(v is not None for v in (cookie, bearer, in_query))
        status = 403 if presented else 401
        if scope['type'] == 'websocket':
            await send({'type': 'websocket.close', 'code': 1008})
            return None
        text = ('403 forbidden: wrong token\n' if status == 403 else
                '401 unauthorized: this operator station needs its token: open '
                'http://HOST:PORT/?token=TOKEN (or send "Authorization: Bearer TOKEN")\n')
        await _respond(send, status, text.encode(), [(b'content-type', b'text/plain; charset=utf-8')])
        return None


async def _respond(send, status: int, body: bytes, headers: list) -> None:
    await send({'type': 'http.response.start', 'status': status,
                'headers': [*headers, (b'content-length', str(len(body)).encode()),
                            (b'cache-control', b'no-store')]})
    await send({'type': 'http.response.body', 'body': body})


# --- forces over time ------------------------------------------------------------------------------------
class ForceHistory:
    """The last ``seconds`` of measured and predicted loads as fractions of their limits.

    Statuses arrive at ~50 Hz; they are kept in ``bucket`` [s] wide bins holding each channel's
    maximum, so a short peak is never lost to decimation. Channels: shoulder |r1|, elbow |r2|,
    elbow |t2|, measured then predicted.
    """

    CHANNELS = ('shoulder', 'elbow', 'torque', 'shoulder_pred', 'elbow_pred', 'torque_pred')

    def __init__(self, seconds: float = 20.0, bucket: float = 0.1):
        self.seconds = float(seconds)
        self.bucket = float(bucket)
        self._bins: collections.deque = collections.deque()   # [t_bin, v0..v5]

    def add(self, t: float, values: Sequence[float]) -> None:
        """One sample at time ``t`` [s]: six fractions (NaN when unknown)."""
        k = math.floor(t / self.bucket) * self.bucket
        if self._bins and self._bins[-1][0] == k:
            row = self._bins[-1]
            for i, v in enumerate(values, start=1):
                if math.isfinite(v) and not (row[i] >= v):
                    row[i] = v
        else:
            self._bins.append([k, *[float(v) for v in values]])
        while self._bins and self._bins[0][0] < k - self.seconds:
            self._bins.popleft()

    def series(self, now: float) -> list[tuple[tuple[float, float], ...]]:
        """Per channel, ((t - now, percent), ...) (NaN values left out), for the plot.

        Tuples, not lists: NiceGUI wraps every list put into an element's options in an
        observable (1200 of them per plot refresh), and leaves tuples alone.
        """
        out: list = [[] for _ in self.CHANNELS]
        for row in self._bins:
            dt = round(row[0] - now, 2)
            if dt < -self.seconds:
                continue
            for i in range(len(self.CHANNELS)):
                v = row[i + 1]
                if math.isfinite(v):
                    out[i].append((dt, round(100.0 * v, 1)))
        return [tuple(points) for points in out]

    def __len__(self) -> int:
        return len(self._bins)


# --- markers as scene primitives ----------------------------------------------------------------------
class Shape(NamedTuple):
    """One NiceGUI scene object for (part of) a marker.

    ``kind`` and ``args`` are the scene constructor and its arguments (an object is re-created
    when they change; everything else is updated in place): 'sphere', 'box', 'cylinder' (unit
    geometries, sized by ``scale``) or 'line' (args = the two end points in world).
    """

    key: tuple            # (ns, id, part)
    kind: str
    args: tuple
    position: tuple       # (x, y, z) in world [m]
    rotation: list        # 3x3 wRo as nested lists
    scale: tuple
    color: str            # '#rrggbb'
    opacity: float


MARKER_ARROW, MARKER_CUBE, MARKER_SPHERE, MARKER_CYLINDER = 0, 1, 2, 3
MARKER_LINE_STRIP, MARKER_LINE_LIST = 4, 5
ACTION_ADD, ACTION_DELETE, ACTION_DELETEALL = 0, 2, 3

_SPHERE_ARGS = (0.5, 12, 8)    # few triangles: a browser without a GPU draws them in software
_BOX_ARGS = (1.0, 1.0, 1.0)
_CYLINDER_ARGS = (0.5, 0.5, 1.0, 12, 1)
_CONE_ARGS = (0.0, 0.5, 1.0, 12, 1)
_IDENTITY = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
_MAX_LINE_SEGMENTS = 200


def _r(v: float) -> float:
    """Rounded to 0.1 mm / 1e-4: unchanged objects send nothing, messages stay short."""
    return round(float(v), 4)


def _apply(R, t, p):
    return tuple(_r(R[i][0] * p[0] + R[i][1] * p[1] + R[i][2] * p[2] + t[i]) for i in range(3))


# three.js cylinders and cones lie along their local y; RViz's along z: y -> z is Rx(+90 deg).
_Y_TO_Z = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]


def _frame_with_y_along(d) -> list:
    """A rotation whose y column is the unit vector d (for cylinders and cones along d)."""
    y = d
    helper = (1.0, 0.0, 0.0) if abs(y[0]) < 0.9 else (0.0, 0.0, 1.0)
    x = (helper[1] * y[2] - helper[2] * y[1], helper[2] * y[0] - helper[0] * y[2],
         helper[0] * y[1] - helper[1] * y[0])
    n = math.sqrt(sum(c * c for c in x))
    x = tuple(c / n for c in x)
    z = (x[1] * y[2] - x[2] * y[1], x[2] * y[0] - x[0] * y[2], x[0] * y[1] - x[1] * y[0])
    return [[_r(x[i]), _r(y[i]), _r(z[i])] for i in range(3)]


def _color(c) -> tuple:
    def channel(v):
        return max(0, min(255, int(round(255 * (v if math.isfinite(v) else 1.0)))))
    return f'#{channel(c.r):02x}{channel(c.g):02x}{channel(c.b):02x}', \
        max(0.0, min(1.0, float(c.a) if math.isfinite(c.a) else 1.0))


def _arrow(key, start, end, shaft_d, head_d, head_l, color, opacity) -> list:
    d = tuple(e - s for s, e in zip(start, end))
    length = math.sqrt(sum(c * c for c in d))
    if not math.isfinite(length) or length < 1e-6:
        return []
    u = tuple(c / length for c in d)
    head_l = min(length, head_l if head_l > 0 else 0.25 * length)
    head_d = head_d if head_d > 0 else 2.0 * shaft_d
    shaft_l = length - head_l
    R = _frame_with_y_along(u)
    shapes = []
    if shaft_l > 1e-6:
        mid = tuple(_r(s + u_i * 0.5 * shaft_l) for s, u_i in zip(start, u))
        shapes.append(Shape((*key, 'shaft'), 'cylinder', _CYLINDER_ARGS, mid, R,
                            (_r(shaft_d), _r(shaft_l), _r(shaft_d)), color, opacity))
    tip = tuple(_r(s + u_i * (shaft_l + 0.5 * head_l)) for s, u_i in zip(start, u))
    shapes.append(Shape((*key, 'head'), 'cylinder', _CONE_ARGS, tip, R,
                        (_r(head_d), _r(head_l), _r(head_d)), color, opacity))
    return shapes


def marker_shapes(marker) -> list[Shape]:
    """The scene objects of one visualization_msgs/Marker (ADD/MODIFY) in world coordinates.

    Supported: SPHERE, CUBE, CYLINDER (scale = diameters/height, as RViz), ARROW (two points,
    or pose + scale = length, shaft and head diameter), LINE_STRIP and LINE_LIST (points in the
    marker frame, at most 200 segments). Other types, and poses with a NaN, give no shape.
    """
    p, q, s = marker.pose.position, marker.pose.orientation, marker.scale
    t = (p.x, p.y, p.z)
    R = rotation_rows(float(q.x), float(q.y), float(q.z), float(q.w))
    if not all(math.isfinite(v) for v in (*t, *R[0], *R[1], *R[2])):
        return []
    color, opacity = _color(marker.color)
    key = (marker.ns, int(marker.id))
    kind = marker.type
    position = tuple(_r(v) for v in t)
    if kind == MARKER_SPHERE:
        return [Shape((*key, ''), 'sphere', _SPHERE_ARGS, position, [[round(v, 4) for v in row] for row in R],
                      (_r(s.x), _r(s.y), _r(s.z)), color, opacity)]
    if kind == MARKER_CUBE:
        return [Shape((*key, ''), 'box', _BOX_ARGS, position, [[round(v, 4) for v in row] for row in R],
                      (_r(s.x), _r(s.y), _r(s.z)), color, opacity)]
    if kind == MARKER_CYLINDER:
        # R @ _Y_TO_Z: columns x, z, -y of R
        Rc = [[round(r[0], 4), round(r[2], 4), round(-r[1], 4)] for r in R]
        return [Shape((*key, ''), 'cylinder', _CYLINDER_ARGS, position, Rc,
                      (_r(s.x), _r(s.z), _r(s.y)), color, opacity)]
    if kind == MARKER_ARROW:
        if len(marker.points) >= 2:
            a, b = marker.points[0], marker.points[1]
            start, end = _apply(R, t, (a.x, a.y, a.z)), _apply(R, t, (b.x, b.y, b.z))
            return _arrow(key, start, end, s.x, s.y, s.z, color, opacity)
        end = _apply(R, t, (s.x, 0.0, 0.0))
        return _arrow(key, position, end, s.y, s.z, 0.0, color, opacity)
    if kind in (MARKER_LINE_STRIP, MARKER_LINE_LIST):
        pts = [_apply(R, t, (pt.x, pt.y, pt.z)) for pt in marker.points]
        pairs = (list(zip(pts[:-1], pts[1:])) if kind == MARKER_LINE_STRIP
                 else list(zip(pts[0::2], pts[1::2])))
        step = max(1, math.ceil(len(pairs) / _MAX_LINE_SEGMENTS))
        if step > 1:   # decimate a long strip: keep its shape, drop detail
            pairs = [(pairs[i][0], pairs[min(i + step, len(pairs)) - 1][1])
                     for i in range(0, len(pairs), step)]
        return [Shape((*key, i), 'line', (list(a), list(b)), (0.0, 0.0, 0.0), _IDENTITY,
                      (1.0, 1.0, 1.0), color, opacity) for i, (a, b) in enumerate(pairs)]
    return []


def scene_shapes(markers: Iterable, current: dict, cache: Optional[dict] = None) -> dict:
    """Apply a MarkerArray's markers to ``current`` ({(ns, id): [Shape]}) and return it.

    ADD/MODIFY replaces a marker's shapes, DELETE removes one, DELETEALL every marker (of every
    namespace, as RViz does). Markers outside ``world`` (or with no frame) are skipped: the
    station has no tf. With ``cache`` ({(ns, id): (raw, shapes)}, kept by the caller) a marker
    read by :func:`~bioplan_safety.monitor.scene_cdr.read_marker_array` whose bytes did not
    change since the last call reuses its shapes (the casualty's torso, the planned path).
    """
    for m in markers:
        key = (m.ns, int(m.id))
        if m.action == ACTION_DELETEALL:
            current.clear()
            if cache is not None:
                cache.clear()
        elif m.action == ACTION_DELETE:
            current.pop(key, None)
            if cache is not None:
                cache.pop(key, None)
        elif m.header.frame_id in ('world', ''):
            raw = getattr(m, 'raw', None) if cache is not None else None
            hit = cache.get(key) if raw is not None else None
            if hit is not None and hit[0] == raw:
                current[key] = hit[1]
                continue
            current[key] = marker_shapes(m)
            if raw is not None:
                cache[key] = (raw, current[key])
    return current


# --- runs of this session ----------------------------------------------------------------------------
@dataclass
class RunRecord:
    """One execution or recovery motion started from this station."""

    plan_id: str
    action: str = 'execute'           # execute | resume | retreat | recover | release
    started: float = field(default_factory=time.time)   # wall clock [s]
    run_id: str = ''
    outcome: str = 'running'          # ErrorCodes name once finished
    message: str = ''
    duration: float = math.nan
    min_margin: float = math.nan
    bag_path: str = ''
    bag_rel: Optional[str] = None     # the bag's directory relative to bags_dir, if readable here
    analysis: str = ''                # '', 'running', 'done', 'failed: ...', 'not here'
    plots: list = field(default_factory=list)   # URLs of the analysis PNGs


def bag_relative_path(bags_dir: Path, bag_path: str) -> Optional[str]:
    """``bag_path``'s directory relative to ``bags_dir`` when it lies inside it and exists here."""
    if not bag_path:
        return None
    try:
        root = Path(bags_dir).resolve()
        bag = Path(bag_path).resolve()
    except (OSError, RuntimeError):
        return None
    directory = bag.parent if bag.suffix == '.mcap' else bag
    if not directory.is_dir() or not directory.is_relative_to(root) or directory == root:
        return None
    return directory.relative_to(root).as_posix()


def safe_bag_file(bags_dir: Path, relative: str, suffixes: Sequence[str] = ('.png',)) -> Path:
    """The file ``bags_dir/relative`` if it is a regular file inside ``bags_dir`` (after
    resolving symlinks and '..') with one of ``suffixes``.

    Raises
    ------
    PermissionError
        outside bags_dir, or a suffix that is not served.
    FileNotFoundError
        no such file.
    """
    root = Path(bags_dir).resolve()
    if '\x00' in relative or Path(relative).is_absolute():
        raise PermissionError('only files inside the bags directory are served')
    path = (root / relative).resolve()
    if not path.is_relative_to(root):
        raise PermissionError('only files inside the bags directory are served')
    if path.suffix.lower() not in suffixes:
        raise PermissionError(f'only {", ".join(suffixes)} files are served')
    if not path.is_file():
        raise FileNotFoundError(relative)
    return path
