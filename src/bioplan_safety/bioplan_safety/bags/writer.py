"""MCAP bag writing for the bioplan recorder, in rosbag2's conventions (ROS-free).

What makes the file a rosbag2 MCAP bag (what `ros2 bag info/play` and Foxglove expect, read from
rosbag2_storage_mcap and the MCAP "ros2" profile):

- header profile ``ros2``; one schema per message type, named ``pkg/msg/Type``, encoding
  ``ros2msg``, whose data is the type's .msg text followed by every (transitive) dependency, each
  introduced by a line of 80 ``=`` and ``MSG: pkg/Type`` (the order rosbag2's
  MessageDefinitionCache produces: depth first, dependencies sorted, each once);
- one channel per topic, message encoding ``cdr``, channel metadata ``offered_qos_profiles`` (a
  YAML list of the publishers' QoS in rosbag2 metadata version 9 form: policy names as strings,
  durations as sec/nsec) and ``topic_type_hash`` (``RIHS01_<hex>``, empty when unknown);
- message log time = receive time [ns since the Unix epoch], publish time = the sender's
  timestamp when known;
- chunks with message indexes, a summary with statistics and chunk indexes, and a metadata
  record named ``rosbag2`` carrying ``serialized_metadata`` (the bag's metadata YAML) and
  ``ROS_DISTRO``; without that record rosbag2 would parse the QoS strings as a version-8 bag.

Beside the .mcap, :class:`BagWriter` writes ``metadata.yaml`` (``rosbag2_bagfile_information``)
on close, so a bag *directory* opens with `ros2 bag info` too.

Crash safety: chunks are kept small and the writer is flushed (the open chunk closed and written
to the OS) at least every ``flush_period`` seconds, so a kill -9 loses at most the messages of
the last period; everything already flushed is salvageable (see :mod:`bioplan_safety.bags.reader`).
"""

from __future__ import annotations

import json
import os
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, Iterable, List, Mapping, Optional, Sequence

from bioplan_safety.errors import BioplanError
from bioplan_safety.names import SCENE_TOPICS, TRAJECTORY_TOPIC

__all__ = [
    'RecorderError', 'InvalidRunIdError', 'BagExistsError', 'RecorderIOError',
    'MessageDefinitionSource', 'qos_profiles_yaml', 'parse_qos_profiles_yaml', 'qos_profile_dict',
    'validate_run_id', 'default_run_id', 'bag_paths', 'TopicInfo', 'BagWriter', 'BagSummary',
    'metadata_dict', 'ROS2_PROFILE', 'SCHEMA_ENCODING', 'MESSAGE_ENCODING', 'DEFAULT_TOPICS',
    'topic_matches',
]

ROS2_PROFILE = 'ros2'
SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'
METADATA_VERSION = 9  # rosbag2 in Jazzy
_DELIMITER = '=' * 80 + '\n'
_PRIMITIVES = frozenset({'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
                         'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'})
# Array and bound suffixes of a field type: "float64[7]", "Pose[]", "int32[<=3]", "string<=5".
_ARRAY_OR_BOUND = re.compile(r'(<=\d+)?(\[[^\]]*\])?$')
_TYPE_NAME = re.compile(r'^([a-zA-Z][a-zA-Z0-9_]*)/(?:(msg|srv|action)/)?([a-zA-Z][a-zA-Z0-9_]*)$')
_RUN_ID = re.compile(r'^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$')

# Every bioplan and robot topic (glob patterns, see topic_matches); the scene is a level down.
DEFAULT_TOPICS: tuple[str, ...] = ('/bioplan/*', SCENE_TOPICS, '/panda/*', TRAJECTORY_TOPIC)

INFINITE_DURATION = {'sec': 9223372036, 'nsec': 854775807}  # RMW_DURATION_INFINITE


class RecorderError(BioplanError):
    """Base of the recorder errors; ``code`` names a bioplan_msgs/ErrorCodes constant."""

    code = 'RECORDER_FAILED'


class InvalidRunIdError(RecorderError, ValueError):
    code = 'INVALID_ARGUMENT'


class BagExistsError(RecorderError):
    """A bag with this run id already exists (bags are never overwritten)."""

    code = 'INVALID_ARGUMENT'


class RecorderIOError(RecorderError):
    code = 'RECORDER_FAILED'


# --------------------------------------------------------------------------------------------
# Message definitions
# --------------------------------------------------------------------------------------------
def _ament_share_directory(package: str) -> str:
    from ament_index_python.packages import get_package_share_directory
    return get_package_share_directory(package)


class MessageDefinitionSource:
    """Full ros2msg definition text and RIHS01 type hash of installed message types.

    Parameters
    ----------
    share_directory : callable, optional
        ``package -> share directory``; default: the ament index (``AMENT_PREFIX_PATH``).
    """

    def __init__(self, share_directory: Optional[Callable[[str], str]] = None) -> None:
        self._share = share_directory or _ament_share_directory
        self._texts: Dict[str, str] = {}
        self._full: Dict[str, str] = {}

    @staticmethod
    def split(type_name: str) -> tuple[str, str, str]:
        """``pkg/msg/Type`` or ``pkg/Type`` -> (pkg, 'msg', Type).

        Raises
        ------
        RecorderError
            INVALID_ARGUMENT when the name is not a ROS interface type name.
        """
        match = _TYPE_NAME.match(type_name)
        if match is None:
            raise RecorderError(f'not a ROS message type name: {type_name!r}', 'INVALID_ARGUMENT')
        return match.group(1), match.group(2) or 'msg', match.group(3)

    def _msg_path(self, type_name: str, ext: str) -> Path:
        package, namespace, name = self.split(type_name)
        try:
            share = self._share(package)
        except Exception as exc:  # PackageNotFoundError, or whatever a custom lookup raises
            raise RecorderError(f'package {package!r} of {type_name} not found: {exc}') from exc
        return Path(share) / namespace / f'{name}{ext}'

    def msg_text(self, type_name: str) -> str:
        """The .msg file text of one type (cached)."""
        key = '/'.join(self.split(type_name)[::2])
        if key not in self._texts:
            path = self._msg_path(type_name, '.msg')
            try:
                self._texts[key] = path.read_text()
            except OSError as exc:
                raise RecorderError(f'no message definition for {type_name} at {path}') from exc
        return self._texts[key]

    @staticmethod
    def dependencies(text: str, package: str) -> List[str]:
        """Non-primitive field types of a .msg text as ``pkg/Type``, sorted, unique."""
        deps = set()
        for line in text.splitlines():
            parts = line.split('#', 1)[0].split()
            if len(parts) < 2:
                continue
            base = _ARRAY_OR_BOUND.sub('', parts[0])
            if base in _PRIMITIVES:
                continue
            if '/' not in base:
                base = f'{package}/{base}'
            pkg, _, name = MessageDefinitionSource.split(base)
            deps.add(f'{pkg}/{name}')
        return sorted(deps)

    def full_text(self, type_name: str) -> str:
        """The ros2msg schema text: the type's definition plus every dependency (rosbag2 order)."""
        root = '/'.join(self.split(type_name)[::2])
        if root in self._full:
            return self._full[root]
        seen = set()

        def append(name: str, depth: int) -> str:
            if depth > 50:
                raise RecorderError(f'message definition of {type_name} nests too deeply')
            text = self.msg_text(name)
            out = text
            for dep in self.dependencies(text, name.split('/')[0]):
                if dep not in seen:
                    seen.add(dep)
                    out += '\n' + _DELIMITER + f'MSG: {dep}\n' + append(dep, depth + 1)
            return out

        self._full[root] = append(root, 0)
        return self._full[root]

    def type_hash(self, type_name: str) -> str:
        """RIHS01 hash of the type from its generated type description (``''`` if unavailable)."""
        try:
            path = self._msg_path(type_name, '.json')
            data = json.loads(path.read_text())
        except (RecorderError, OSError, ValueError):
            return ''
        wanted = '/'.join(self.split(type_name))
        for entry in data.get('type_hashes', []):
            if entry.get('type_name') == wanted:
                return str(entry.get('hash_string', ''))
        return ''


# --------------------------------------------------------------------------------------------
# QoS in rosbag2's YAML
# --------------------------------------------------------------------------------------------
def _duration(value) -> dict:
    if value is None:
        return dict(INFINITE_DURATION)
    if isinstance(value, Mapping):
        return {'sec': int(value['sec']), 'nsec': int(value['nsec'])}
    ns = int(value)
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def qos_profile_dict(history: str = 'keep_last', depth: int = 10, reliability: str = 'reliable',
                     durability: str = 'volatile', deadline=None, lifespan=None,
                     liveliness: str = 'automatic', liveliness_lease_duration=None,
                     avoid_ros_namespace_conventions: bool = False) -> dict:
    """One QoS profile as rosbag2 stores it (durations: ns, a sec/nsec mapping, or None = infinite).

    Policy names are the rmw strings (``keep_last``, ``reliable``, ``transient_local``, ...).
    """
    return {
        'history': str(history), 'depth': int(depth), 'reliability': str(reliability),
        'durability': str(durability), 'deadline': _duration(deadline),
        'lifespan': _duration(lifespan), 'liveliness': str(liveliness),
        'liveliness_lease_duration': _duration(liveliness_lease_duration),
        'avoid_ros_namespace_conventions': bool(avoid_ros_namespace_conventions),
    }


def qos_profiles_yaml(profiles: Sequence[Mapping]) -> str:
    """The ``offered_qos_profiles`` string: a YAML sequence of :func:`qos_profile_dict` mappings."""
    import yaml
    if not profiles:
        return ''
    return yaml.safe_dump([dict(p) for p in profiles], sort_keys=False, default_flow_style=False)


def parse_qos_profiles_yaml(text: str) -> List[dict]:
    """Inverse of :func:`qos_profiles_yaml` (accepts version-8 integer policies too)."""
    import yaml
    if not text:
        return []
    data = yaml.safe_load(text) or []
    legacy = {'history': {1: 'keep_last', 2: 'keep_all', 0: 'system_default'},
              'reliability': {1: 'reliable', 2: 'best_effort', 0: 'system_default'},
              'durability': {1: 'transient_local', 2: 'volatile', 0: 'system_default'},
              'liveliness': {1: 'automatic', 3: 'manual_by_topic', 0: 'system_default'}}
    out = []
    for entry in data:
        entry = dict(entry)
        for key, names in legacy.items():
            if isinstance(entry.get(key), int):
                entry[key] = names.get(entry[key], 'unknown')
        out.append(entry)
    return out


# --------------------------------------------------------------------------------------------
# Run ids, paths, topic selection
# --------------------------------------------------------------------------------------------
def validate_run_id(run_id: str) -> str:
    """Check a run id: letters, digits, ``_ . -``, at most 128 characters, no path separators.

    Raises
    ------
    InvalidRunIdError
    """
    if not isinstance(run_id, str) or not _RUN_ID.match(run_id) or run_id in ('.', '..'):
        raise InvalidRunIdError(
            f'invalid run id {run_id!r}: use 1-128 letters, digits, "_", "." or "-" '
            '(starting with a letter or digit)')
    return run_id


def default_run_id(now: Optional[float] = None) -> str:
    """``run_YYYYmmdd_HHMMSS_mmm`` (local time) for a run started at ``now`` (epoch seconds)."""
    now = time.time() if now is None else now
    return time.strftime('run_%Y%m%d_%H%M%S', time.localtime(now)) + f'_{int(now * 1000) % 1000:03d}'


def bag_paths(bags_dir: str | os.PathLike, run_id: str) -> tuple[Path, Path]:
    """(bag directory ``bags/<run_id>``, file ``bags/<run_id>/<run_id>_0.mcap``)."""
    directory = Path(bags_dir) / validate_run_id(run_id)
    return directory, directory / f'{run_id}_0.mcap'


def topic_matches(topic: str, patterns: Iterable[str]) -> bool:
    """True when ``topic`` matches one of the glob patterns (``*`` does not cross ``/``)."""
    for pattern in patterns:
        regex = '^' + re.escape(pattern).replace(r'\*\*', '.*').replace(r'\*', '[^/]*') + '$'
        if re.match(regex, topic):
            return True
    return False


# --------------------------------------------------------------------------------------------
# The writer
# --------------------------------------------------------------------------------------------
@dataclass
class TopicInfo:
    """What a channel records: topic, type, offered QoS (rosbag2 YAML) and type hash."""

    name: str
    type: str
    offered_qos_profiles: str = ''
    type_description_hash: str = ''
    channel_id: int = 0
    message_count: int = 0


@dataclass
class BagSummary:
    """Result of closing a bag."""

    run_id: str
    directory: Path
    path: Path
    message_count: int
    start_ns: int
    end_ns: int
    topics: Dict[str, int] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        return max(0, self.end_ns - self.start_ns) * 1e-9


def metadata_dict(run_id: str, relative_file: str, topics: Sequence[TopicInfo], start_ns: int,
                  end_ns: int, ros_distro: str) -> dict:
    """rosbag2 bag metadata (version 9), the content of metadata.yaml's ``rosbag2_bagfile_information``."""
    count = sum(t.message_count for t in topics)
    duration = max(0, end_ns - start_ns)
    return {
        'version': METADATA_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start_ns},
        'message_count': count,
        'topics_with_message_count': [
            {'topic_metadata': {'name': t.name, 'type': t.type, 'serialization_format': MESSAGE_ENCODING,
                                'offered_qos_profiles': t.offered_qos_profiles,
                                'type_description_hash': t.type_description_hash},
             'message_count': t.message_count} for t in topics],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [relative_file],
        'files': [{'path': relative_file, 'starting_time': {'nanoseconds_since_epoch': start_ns},
                   'duration': {'nanoseconds': duration}, 'message_count': count}],
        'custom_data': {'run_id': run_id, 'recorder': 'bioplan_safety/recorder'},
        'ros_distro': ros_distro,
    }


class BagWriter:
    """One rosbag2-compatible MCAP bag being written (not thread-safe: one writer thread owns it).

    Parameters
    ----------
    bags_dir : path
        Parent directory; the bag goes to ``bags_dir/<run_id>/<run_id>_0.mcap``.
    run_id : str
        See :func:`validate_run_id`. An existing bag directory is an error (never overwritten).
    definitions : MessageDefinitionSource, optional
    chunk_size : int
        Uncompressed chunk size [bytes] at which a chunk is closed (small: crash loses little).
    compression : {"zstd", "lz4", "none"}
    flush_period : float
        Longest time [s] a written message stays in memory before it reaches the OS.
    ros_distro : str
        Stored in the bag metadata (``ROS_DISTRO`` of the environment by default).

    Raises
    ------
    InvalidRunIdError, BagExistsError, RecorderIOError
    """

    def __init__(self, bags_dir: str | os.PathLike, run_id: str,
                 definitions: Optional[MessageDefinitionSource] = None, chunk_size: int = 256 * 1024,
                 compression: str = 'zstd', flush_period: float = 0.25,
                 ros_distro: Optional[str] = None, clock: Callable[[], float] = time.monotonic) -> None:
        from mcap.writer import CompressionType, IndexType, Writer
        self.run_id = validate_run_id(run_id)
        self.directory, self.path = bag_paths(bags_dir, run_id)
        self.definitions = definitions or MessageDefinitionSource()
        self.flush_period = float(flush_period)
        self.ros_distro = ros_distro or os.environ.get('ROS_DISTRO', 'jazzy')
        self._clock = clock
        kinds = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4, 'none': CompressionType.NONE}
        if compression not in kinds:
            raise RecorderError(f'compression must be one of {sorted(kinds)}, got {compression!r}',
                                'INVALID_ARGUMENT')
        if chunk_size < 1024:
            raise RecorderError('chunk_size must be >= 1024 bytes', 'INVALID_ARGUMENT')
        try:
            self.directory.parent.mkdir(parents=True, exist_ok=True)
            self.directory.mkdir()
        except FileExistsError as exc:
            raise BagExistsError(f'bag {self.directory} already exists') from exc
        except OSError as exc:
            raise RecorderIOError(f'cannot create {self.directory}: {exc}') from exc
        try:
            self._stream = open(self.path, 'wb')
        except OSError as exc:
            raise RecorderIOError(f'cannot open {self.path}: {exc}') from exc
        self._writer = Writer(self._stream, chunk_size=int(chunk_size), compression=kinds[compression],
                              index_types=IndexType.ALL, repeat_channels=True, repeat_schemas=True,
                              use_chunking=True, use_statistics=True, use_summary_offsets=True)
        self._writer.start(profile=ROS2_PROFILE, library='bioplan_safety recorder (python mcap)')
        self._schemas: Dict[str, int] = {}
        self.topics: Dict[str, TopicInfo] = {}
        self._by_channel: Dict[int, TopicInfo] = {}
        self.message_count = 0
        self.start_ns: Optional[int] = None
        self.end_ns = 0
        self._last_flush = self._clock()
        self._stream.flush()
        self.closed = False

    # ----------------------------------------------------------------------------------------
    def add_topic(self, name: str, type_name: str, offered_qos_profiles: str = '',
                  type_description_hash: Optional[str] = None) -> int:
        """Register a topic (schema + channel); returns its channel id. Idempotent per topic.

        Raises
        ------
        RecorderError
            When the type's definition cannot be found (no schema, no decodable bag).
        """
        if name in self.topics:
            return self.topics[name].channel_id
        package, namespace, short = self.definitions.split(type_name)
        full_type = f'{package}/{namespace}/{short}'
        schema_id = self._schemas.get(full_type)
        if schema_id is None:
            text = self.definitions.full_text(full_type)
            schema_id = self._writer.register_schema(full_type, SCHEMA_ENCODING, text.encode())
            self._schemas[full_type] = schema_id
        if type_description_hash is None:
            type_description_hash = self.definitions.type_hash(full_type)
        metadata = {'offered_qos_profiles': offered_qos_profiles,
                    'topic_type_hash': type_description_hash}
        channel_id = self._writer.register_channel(name, MESSAGE_ENCODING, schema_id, metadata)
        info = TopicInfo(name, full_type, offered_qos_profiles, type_description_hash, channel_id)
        self.topics[name] = info
        self._by_channel[channel_id] = info
        return channel_id

    def write(self, channel_id: int, log_time_ns: int, data: bytes,
              publish_time_ns: Optional[int] = None, sequence: int = 0) -> None:
        """Append one serialized (CDR) message; flushes when ``flush_period`` has passed."""
        info = self._by_channel[channel_id]
        self._writer.add_message(channel_id=channel_id, log_time=int(log_time_ns), data=data,
                                 publish_time=int(log_time_ns if publish_time_ns is None
                                                  else publish_time_ns),
                                 sequence=int(sequence) & 0xFFFFFFFF)
        info.message_count += 1
        self.message_count += 1
        if self.start_ns is None or log_time_ns < self.start_ns:
            self.start_ns = int(log_time_ns)
        self.end_ns = max(self.end_ns, int(log_time_ns))
        self.maybe_flush()

    def maybe_flush(self) -> bool:
        """Flush if the last flush is older than ``flush_period``; True when it flushed."""
        if self._clock() - self._last_flush >= self.flush_period:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """Close the open chunk and hand everything to the OS (survives a kill -9 of this process)."""
        try:
            self._writer.flush()
        except OSError as exc:
            raise RecorderIOError(f'writing {self.path} failed: {exc}') from exc
        self._last_flush = self._clock()

    def metadata(self) -> dict:
        start = self.start_ns or 0
        return metadata_dict(self.run_id, self.path.name, list(self.topics.values()), start,
                             max(self.end_ns, start), self.ros_distro)

    def close(self) -> BagSummary:
        """Finish the bag: rosbag2 metadata record, summary, indexes, footer; metadata.yaml."""
        import yaml
        if not self.closed:
            meta = self.metadata()
            try:
                self._writer.add_metadata('rosbag2', {
                    'serialized_metadata': yaml.safe_dump(meta, sort_keys=False),
                    'ROS_DISTRO': self.ros_distro})
                self._writer.finish()
                self._stream.flush()
                os.fsync(self._stream.fileno())
                self._stream.close()
                with open(self.directory / 'metadata.yaml', 'w') as out:
                    yaml.safe_dump({'rosbag2_bagfile_information': meta}, out, sort_keys=False)
            except OSError as exc:
                raise RecorderIOError(f'finishing {self.path} failed: {exc}') from exc
            self.closed = True
        start = self.start_ns or 0
        return BagSummary(self.run_id, self.directory, self.path, self.message_count, start,
                          max(self.end_ns, start),
                          {t.name: t.message_count for t in self.topics.values()})
