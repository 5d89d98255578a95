"""Recorder node: records the run's topics to bags/<run_id>/<run_id>_0.mcap (rosbag2 MCAP).

Interfaces
----------
- service ``/recorder/start`` (bioplan_msgs/StartRecording): open a bag; ``run_id`` "" = generated,
  ``topics`` empty = the configured patterns.
- service ``/recorder/stop`` (bioplan_msgs/StopRecording): finish the bag, return its path and count.

Parameters
----------
bags_dir (str, "" = $BIOPLAN_ROOT/bags when set, else ./bags), topics (glob patterns, default every
/bioplan/*, /panda/* topic and /panda_arm_controller/joint_trajectory), exclude_topics,
discovery_period [s], flush_period [s], chunk_size [bytes], compression (zstd|lz4|none),
queue_limit (messages waiting for the disk before new ones are dropped and counted),
subscription_depth, record_on_start (a run id: start recording at once; "" = wait for the service).

How it records: messages arrive as raw CDR (``raw=True``: no decode, no re-encode) and go, with
their receive and source timestamps, through a queue to one writer thread that owns the
:class:`~bioplan_safety.recorder_core.BagWriter`; the ROS callbacks never touch the disk.
Subscriptions are made once per discovered topic and kept between runs, so a start records from
the first message on; the last message of every latched (transient-local) topic is kept while
idle and written at the start of each bag, as a late-joining subscriber would have received it.
SIGINT/SIGTERM finish an open bag before the process exits.
"""

from __future__ import annotations

import os
import queue
import signal
import threading
import time
from pathlib import Path
from typing import Dict, List, Optional

import rclpy
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from bioplan_msgs.msg import ErrorCodes
from bioplan_msgs.srv import StartRecording, StopRecording
from bioplan_safety import ros_common as rc
from bioplan_safety.recorder_core import (DEFAULT_TOPICS, BagWriter, MessageDefinitionSource,
                                          RecorderError, bag_paths, default_run_id,
                                          qos_profile_dict, qos_profiles_yaml, topic_matches,
                                          validate_run_id)

_INFINITE_NS = 2 ** 62


def default_bags_dir() -> str:
    """$BIOPLAN_ROOT/bags when BIOPLAN_ROOT is set, else ./bags."""
    root = os.environ.get('BIOPLAN_ROOT')
    return str(Path(root) / 'bags') if root else str(Path.cwd() / 'bags')


def _duration_ns(duration) -> Optional[int]:
    ns = int(duration.nanoseconds)
    return None if ns <= 0 or ns >= _INFINITE_NS else ns


def qos_to_dict(qos: QoSProfile) -> dict:
    """rclpy QoSProfile -> rosbag2 QoS mapping (see recorder_core.qos_profile_dict)."""
    def name(policy) -> str:
        return policy.name.lower() if hasattr(policy, 'name') else str(policy)
    return qos_profile_dict(
        history=name(qos.history), depth=qos.depth, reliability=name(qos.reliability),
        durability=name(qos.durability), deadline=_duration_ns(qos.deadline),
        lifespan=_duration_ns(qos.lifespan), liveliness=name(qos.liveliness),
        liveliness_lease_duration=_duration_ns(qos.liveliness_lease_duration),
        avoid_ros_namespace_conventions=qos.avoid_ros_namespace_conventions)


class _Topic:
    __slots__ = ('name', 'type', 'qos_yaml', 'type_hash', 'latched', 'subscription', 'last',
                 'failed')

    def __init__(self, name, type_name, qos_yaml, type_hash, latched):
        self.name = name
        self.type = type_name
        self.qos_yaml = qos_yaml
        self.type_hash = type_hash
        self.latched = latched
        self.subscription = None
        self.last = None      # latest (log_ns, pub_ns, data) of a latched topic
        self.failed = False   # no schema: cannot be recorded


class RecorderNode(Node):
    """See the module docstring."""

    def __init__(self, **kwargs) -> None:
        super().__init__('recorder', **kwargs)
        self.declare_parameter('bags_dir', '')
        self.declare_parameter('topics', list(DEFAULT_TOPICS))
        self.declare_parameter('exclude_topics', [''])
        self.declare_parameter('discovery_period', 0.5)
        self.declare_parameter('flush_period', 0.25)
        self.declare_parameter('chunk_size', 256 * 1024)
        self.declare_parameter('compression', 'zstd')
        self.declare_parameter('queue_limit', 200_000)
        self.declare_parameter('subscription_depth', 2000)
        self.declare_parameter('record_on_start', '')
        p = self.get_parameter
        self.bags_dir = p('bags_dir').value or default_bags_dir()
        self.patterns: List[str] = [t for t in p('topics').value if t]
        self.excluded: List[str] = [t for t in p('exclude_topics').value if t]
        self.flush_period = float(p('flush_period').value)
        self.chunk_size = int(p('chunk_size').value)
        self.compression = str(p('compression').value)
        self.queue_limit = int(p('queue_limit').value)
        self.depth = int(p('subscription_depth').value)

        self.definitions = MessageDefinitionSource()
        self._topics: Dict[str, _Topic] = {}
        self._lock = threading.Lock()
        self._recording = False
        self._run_patterns: List[str] = []
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._writer: Optional[BagWriter] = None      # owned by the writer thread
        self.dropped = 0
        self.write_errors = 0
        self._last_error = ''
        self._closing = False

        self._thread = threading.Thread(target=self._writer_loop, name='bag_writer', daemon=True)
        self._thread.start()
        services = MutuallyExclusiveCallbackGroup()
        self.create_service(StartRecording, rc.RECORDER_START_SERVICE, self._on_start,
                            callback_group=services)
        self.create_service(StopRecording, rc.RECORDER_STOP_SERVICE, self._on_stop,
                            callback_group=services)
        self._discover()
        self.create_timer(float(p('discovery_period').value), self._discover)
        run_id = p('record_on_start').value
        if run_id:
            ok, code, message, *_ = self.start_recording(run_id, [])
            if not ok:
                self.get_logger().error(f'record_on_start failed: {message}')
        self.get_logger().info(f'recorder ready: bags in {self.bags_dir}, topics {self.patterns}')

    # ---------------------------------------------------------------------------- discovery
    def _wanted(self, topic: str) -> bool:
        return topic_matches(topic, self.patterns) and not topic_matches(topic, self.excluded)

    def _discover(self) -> None:
        for name, types in self.get_topic_names_and_types():
            if name in self._topics or not types or not self._wanted(name):
                continue
            publishers = self.get_publishers_info_by_topic(name)
            if not publishers:
                continue  # only subscribers so far: the offered QoS is not known yet
            type_name = types[0]
            offered = [qos_to_dict(info.qos_profile) for info in publishers
                       if info.topic_type == type_name]
            hashes = [str(info.topic_type_hash) for info in publishers]
            type_hash = next((h for h in hashes if h.startswith('RIHS')), '')
            reliable = all(o['reliability'] == 'reliable' for o in offered)
            latched = bool(offered) and all(o['durability'] == 'transient_local' for o in offered)
            topic = _Topic(name, type_name, qos_yaml=qos_profiles_yaml(offered),
                           type_hash=type_hash, latched=latched)
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST, depth=self.depth,
                reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
            try:
                msg_type = _import_type(type_name)
            except (ImportError, AttributeError, ValueError) as exc:
                self.get_logger().warn(f'cannot record {name}: type {type_name} not importable ({exc})')
                topic.failed = True
                self._topics[name] = topic
                continue
            topic.subscription = self.create_subscription(
                msg_type, name, self._make_callback(topic), qos, raw=True)
            self._topics[name] = topic
            self.get_logger().info(f'subscribed {name} [{type_name}]'
                                   f'{" (latched)" if latched else ""}')
            with self._lock:
                if self._recording and topic_matches(name, self._run_patterns):
                    self._queue.put(('topic', topic))

    def _make_callback(self, topic: _Topic):
        put = self._queue.put
        lock = self._lock

        def on_message(data: bytes, info) -> None:
            log_ns = info.get('received_timestamp') or time.time_ns()
            pub_ns = info.get('source_timestamp') or log_ns
            item = (topic, log_ns, pub_ns, data)
            if topic.latched:
                with lock:
                    topic.last = item
                    if self._recording:
                        self._enqueue(item)
            elif self._recording:
                self._enqueue(item)
        return on_message

    def _enqueue(self, item) -> None:
        if self._queue.qsize() >= self.queue_limit:
            self.dropped += 1
            return
        self._queue.put(item)

    # ---------------------------------------------------------------------------- writer thread
    def _writer_loop(self) -> None:
        timeout = max(0.01, self.flush_period / 2.0)
        while True:
            try:
                item = self._queue.get(timeout=timeout)
            except queue.Empty:
                item = None
            if item is None:
                if self._writer is not None:
                    self._safe(self._writer.maybe_flush)
                continue
            kind = item[0]
            if kind == 'call':
                _, fn, box, done = item
                try:
                    box['result'] = fn()
                except Exception as exc:  # reported to the caller, never kills the thread
                    box['error'] = exc
                done.set()
            elif kind == 'topic':
                self._add_channel(item[1])
            elif kind == 'quit':
                return
            else:
                topic, log_ns, pub_ns, data = item
                if self._writer is None or topic.failed:
                    continue
                info = self._writer.topics.get(topic.name)
                channel = info.channel_id if info is not None else self._add_channel(topic)
                if channel is None:
                    continue
                self._safe(self._writer.write, channel, log_ns, data, pub_ns)

    def _safe(self, fn, *args):
        try:
            return fn(*args)
        except Exception as exc:  # a full disk must not stop the node: count and report
            self.write_errors += 1
            self._last_error = str(exc)
            if self.write_errors == 1 or self.write_errors % 1000 == 0:
                self.get_logger().error(f'bag write failed ({self.write_errors}x): {exc}')
            return None

    def _add_channel(self, topic: _Topic) -> Optional[int]:
        if self._writer is None or topic.failed:
            return None
        try:
            return self._writer.add_topic(topic.name, topic.type, topic.qos_yaml,
                                          topic.type_hash or None)
        except RecorderError as exc:
            topic.failed = True
            self.get_logger().error(f'cannot record {topic.name}: {exc}')
            return None

    def _call_in_writer(self, fn, timeout: float = 30.0):
        box: dict = {}
        done = threading.Event()
        self._queue.put(('call', fn, box, done))
        if not done.wait(timeout):
            raise RecorderError('bag writer did not answer in time')
        if 'error' in box:
            raise box['error']
        return box['result']

    # ---------------------------------------------------------------------------- start / stop
    def start_recording(self, run_id: str, patterns: List[str]):
        """Open a bag; returns (ok, code, message, run_id, bag_path)."""
        if self._recording:
            return (False, ErrorCodes.BUSY, f'already recording {self._writer_run_id()}', '', '')
        try:
            run_id = validate_run_id(run_id or default_run_id())
            directory, path = bag_paths(self.bags_dir, run_id)
        except RecorderError as exc:
            return (False, getattr(ErrorCodes, exc.code), str(exc), '', '')
        if directory.exists():
            return (False, ErrorCodes.INVALID_ARGUMENT, f'bag {directory} already exists', run_id, '')
        patterns = [t for t in patterns if t] or self.patterns
        for pattern in patterns:
            if not pattern.startswith('/'):
                return (False, ErrorCodes.INVALID_ARGUMENT,
                        f'topic pattern {pattern!r} must be absolute', run_id, '')

        def open_bag():
            self._writer = BagWriter(self.bags_dir, run_id, self.definitions,
                                     chunk_size=self.chunk_size, compression=self.compression,
                                     flush_period=self.flush_period)
            for topic in self._topics.values():
                if topic_matches(topic.name, patterns) and not topic.failed:
                    self._add_channel(topic)
            return self._writer.path

        with self._lock:
            self._run_patterns = patterns
            self._recording = True
            self.dropped = 0
            self.write_errors = 0
            box: dict = {}
            opened = threading.Event()
            self._queue.put(('call', open_bag, box, opened))
            for topic in self._topics.values():
                if topic.latched and topic.last is not None and topic_matches(topic.name, patterns):
                    self._queue.put(topic.last)
        # The open runs first in the writer thread (FIFO); wait for its outcome.
        try:
            if not opened.wait(30.0):
                raise RecorderError('bag writer did not answer in time')
            if 'error' in box:
                raise box['error']
            path = box['result']
        except Exception as exc:
            with self._lock:
                self._recording = False
            code = getattr(ErrorCodes, getattr(exc, 'code', 'RECORDER_FAILED'), ErrorCodes.RECORDER_FAILED)
            return (False, code, f'cannot start recording: {exc}', run_id, '')
        self.get_logger().info(f'recording {run_id} -> {path}')
        return (True, ErrorCodes.SUCCESS, f'recording to {path}', run_id, str(path))

    def _writer_run_id(self) -> str:
        writer = self._writer
        return writer.run_id if writer is not None else ''

    def stop_recording(self):
        """Finish the open bag; returns (ok, code, message, run_id, bag_path, message_count)."""
        with self._lock:
            if not self._recording:
                return (False, ErrorCodes.NOT_READY, 'not recording', '', '', 0)
            self._recording = False

        def close_bag():
            writer, self._writer = self._writer, None
            if writer is None:
                raise RecorderError('no bag open')
            return writer.close()

        try:
            summary = self._call_in_writer(close_bag)
        except Exception as exc:
            return (False, ErrorCodes.RECORDER_FAILED, f'finishing the bag failed: {exc}', '', '', 0)
        note = ''
        if self.dropped or self.write_errors:
            note = f'; {self.dropped} messages dropped, {self.write_errors} write errors'
        self.get_logger().info(f'finished {summary.path}: {summary.message_count} messages{note}')
        return (True, ErrorCodes.SUCCESS,
                f'{summary.message_count} messages in {summary.duration_s:.1f} s{note}',
                summary.run_id, str(summary.path), summary.message_count)

    def _on_start(self, request, response):
        ok, code, message, run_id, path = self.start_recording(request.run_id, list(request.topics))
        response.success, response.error_code, response.message = ok, code, message
        response.run_id, response.bag_path = run_id, path
        return response

    def _on_stop(self, request, response):
        ok, code, message, run_id, path, count = self.stop_recording()
        response.success, response.error_code, response.message = ok, code, message
        response.run_id, response.bag_path, response.message_count = run_id, path, count
        return response

    def shutdown(self) -> None:
        """Finish an open bag and stop the writer thread (called on SIGINT/SIGTERM)."""
        if self._closing:
            return
        self._closing = True
        if self._recording:
            ok, _, message, *_ = self.stop_recording()
            self.get_logger().info(f'shutdown: {message}')
        self._queue.put(('quit',))
        self._thread.join(timeout=10.0)


def _import_type(type_name: str):
    package, namespace, name = type_name.split('/')
    module = __import__(f'{package}.{namespace}', fromlist=[name])
    return getattr(module, name)


def main(args=None) -> None:
    rclpy.init(args=args, signal_handler_options=rclpy.SignalHandlerOptions.NO)
    node = RecorderNode()
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    stop = threading.Event()

    def on_signal(signum, frame):
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    finally:
        node.shutdown()
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
