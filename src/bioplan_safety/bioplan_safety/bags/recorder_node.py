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
subscription_depth, match_timeout [s], record_on_start (a run id: start recording at once; "" = wait
for the service), state_file (while a bag is open this file holds its path, written before a start
is answered and removed once the bag is finished: the launcher's supervisor reads it after the
recorder died; "" = none), realtime_priority (20: SCHED_FIFO for the process's threads so that a
loaded machine does not make it drop messages; 0: normal scheduling).

How it records: messages arrive as raw CDR (``raw=True``: no decode, no re-encode) and go, with
their DDS receive and source timestamps, through a queue to one writer thread that owns the
:class:`~bioplan_safety.bags.writer.BagWriter`; nothing on the receiving side touches the disk.
The subscriptions belong to a second node that no executor spins: one reader thread waits on all
of them and takes every queued message per wake-up (rclpy's executor costs ~100 us per message,
several times the rest; at 5,000 msgs/s that decides whether the recorder keeps up).
The writer thread writes each message as canonical CDR (:class:`~bioplan_safety.robot.cdr.Canonicalizer`,
~5 us): the DDS transport pads every payload to a multiple of 4 bytes, and a publisher other than
bioplan's may leave stray memory in the alignment padding; a bag holds exactly the messages.
Latched (transient-local) topics stay subscribed between runs and their last message is written
at the start of each bag, as a late-joining subscriber would have received it; the other topics
are subscribed only while recording (an idle recorder costs nothing at 2 kHz of robot data), and
a start returns once every one of them has matched its publishers (``match_timeout``).
SIGINT/SIGTERM finish an open bag before the process exits.
"""

from __future__ import annotations

import os
import queue
from dataclasses import dataclass
import sys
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
from bioplan_safety import names
from bioplan_safety.ros.lifecycle import run_node
from bioplan_safety.ros.rclpy_private import RawWaitSet, take_all
from bioplan_safety.ros.params import declare
from bioplan_safety.ros.processes import raise_process_threads
from bioplan_safety.params import param
from bioplan_safety.robot.cdr import Canonicalizer, message_type
from bioplan_safety.bags.writer import (DEFAULT_TOPICS, BagWriter, MessageDefinitionSource,
                                          RecorderError, bag_paths, default_run_id,
                                          qos_profile_dict, qos_profiles_yaml,
                                          topic_matches, validate_run_id)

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
    __slots__ = ('name', 'type', 'msg_type', 'qos', 'qos_yaml', 'type_hash', 'latched',
                 'subscription', 'last', 'failed', 'canonical')

    def __init__(self, name, type_name, msg_type, qos, qos_yaml, type_hash, latched):
        self.name = name
        self.type = type_name
        self.msg_type = msg_type
        self.qos = qos
        self.qos_yaml = qos_yaml
        self.type_hash = type_hash
        self.latched = latched
        self.subscription = None
        self.last = None      # latest (topic, log_ns, pub_ns, data) of a latched topic
        self.failed = False   # no schema: cannot be recorded
        # received bytes -> canonical CDR (the transport's padding to 4 bytes trimmed)
        self.canonical = Canonicalizer(msg_type) if msg_type is not None else None


@dataclass(frozen=True)
class RecorderParams:
    """The recorder node's parameters."""

    bags_dir: str = param('', "where runs are written ('': $BIOPLAN_ROOT/bags, else ./bags)")
    topics: tuple = param(DEFAULT_TOPICS, "glob patterns of the recorded topics ('*' within one "
                          "name level, '**' across levels)")
    exclude_topics: tuple = param(('',), 'patterns never recorded')
    discovery_period: float = param(0.5, 'how often new topics are looked for [s]',
                                    range=(0.01, 60.0))
    flush_period: float = param(0.25, 'a kill -9 loses at most this much (plus one chunk) [s]',
                                range=(0.01, 60.0))
    chunk_size: int = param(256 * 1024, 'uncompressed bytes per MCAP chunk', range=(1024, 1 << 28))
    compression: str = param('zstd', 'chunk compression', choices=('zstd', 'lz4', 'none'))
    queue_limit: int = param(200_000, 'messages waiting for the disk before new ones are dropped',
                             range=(100, 100_000_000))
    subscription_depth: int = param(2000, 'reader queue per topic', range=(1, 1_000_000))
    match_timeout: float = param(2.0, 'a start waits this long for its subscriptions to match [s]',
                                 range=(0.0, 60.0))
    record_on_start: str = param('', "a run id: record at once ('': wait for the start service)")
    state_file: str = param('', "while a bag is open, this file holds its path (for the launcher; "
                            "'': none)")
    realtime_priority: int = param(20, 'SCHED_FIFO priority of the recorder threads (0: normal '
                                   'scheduling)', range=(0, 99))


class RecorderNode(Node):
    """See the module docstring."""

    def __init__(self, **kwargs) -> None:
        super().__init__('recorder', **kwargs)
        self.params = v = declare(self, RecorderParams)   # frozen, typed and validated
        # What the parameters mean, resolved once: the default directory, and the patterns
        # without the '' a string array needs to be declared empty.
        self.bags_dir = v.bags_dir or default_bags_dir()
        self.patterns: List[str] = [t for t in v.topics if t]
        self.excluded: List[str] = [t for t in v.exclude_topics if t]

        self.definitions = MessageDefinitionSource()
        self._topics: Dict[str, _Topic] = {}
        self._lock = threading.Lock()          # recording flag, latched caches, subscriptions
        self._recording = False
        self._run_patterns: List[str] = []
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._writer: Optional[BagWriter] = None      # owned by the writer thread
        self.dropped = 0
        self.write_errors = 0
        self._closing = False
        # Subscriptions live on a node without an executor; the reader thread takes from them.
        self.sub_node = rclpy.create_node('recorder_subscriptions', context=self.context)
        self._subscribed: Dict[str, _Topic] = {}
        self._to_destroy: list = []
        self._stop_reader = threading.Event()

        self._thread = threading.Thread(target=self._writer_loop, name='bag_writer', daemon=True)
        self._thread.start()
        self._reader = threading.Thread(target=self._reader_loop, name='bag_reader', daemon=True)
        self._reader.start()
        priority = v.realtime_priority
        if priority > 0 and not raise_process_threads(priority):
            self.get_logger().warn(f'realtime_priority {priority}: SCHED_FIFO not permitted, '
                                   'recording with normal scheduling')
        services = MutuallyExclusiveCallbackGroup()
        self.create_service(StartRecording, names.RECORDER_START_SERVICE, self._on_start,
                            callback_group=services)
        self.create_service(StopRecording, names.RECORDER_STOP_SERVICE, self._on_stop,
                            callback_group=services)
        self._discover()
        self.create_timer(v.discovery_period, self._discover)
        run_id = v.record_on_start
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
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST, depth=self.params.subscription_depth,
                reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
            try:
                msg_type = message_type(type_name)
            except (ImportError, AttributeError, ValueError) as exc:
                self.get_logger().warn(f'cannot record {name}: type {type_name} not importable ({exc})')
                topic = _Topic(name, type_name, None, qos, '', '', latched)
                topic.failed = True
                self._topics[name] = topic
                continue
            topic = _Topic(name, type_name, msg_type, qos, qos_profiles_yaml(offered), type_hash,
                           latched)
            self._topics[name] = topic
            self.get_logger().info(f'discovered {name} [{type_name}]{" (latched)" if latched else ""}')
            with self._lock:
                recording = self._recording and topic_matches(name, self._run_patterns)
            if latched or recording:
                self._subscribe(topic)
            if recording:
                self._queue.put(('topic', topic))

    def _subscribe(self, topic: _Topic) -> None:
        with self._lock:
            if topic.subscription is None and not topic.failed:
                topic.subscription = self.sub_node.create_subscription(
                    topic.msg_type, topic.name, lambda *_: None, topic.qos, raw=True)
                self._subscribed[topic.name] = topic

    def _unsubscribe(self, topic: _Topic) -> None:
        with self._lock:
            if topic.subscription is not None:
                self._to_destroy.append(topic.subscription)  # the reader thread destroys it
                topic.subscription = None
                self._subscribed.pop(topic.name, None)

    # ---------------------------------------------------------------------------- reader thread
    def _reader_loop(self) -> None:
        context = self.sub_node.context
        waiter = RawWaitSet(context)
        while not self._stop_reader.is_set() and context.ok():
            with self._lock:
                for subscription in self._to_destroy:
                    self.sub_node.destroy_subscription(subscription)
                self._to_destroy.clear()
                # (topic, subscription) pairs: another thread may unsubscribe a topic meanwhile,
                # the subscription object itself stays valid until this thread destroys it
                active = {t.subscription: t for t in self._subscribed.values()}
            if not active:
                time.sleep(0.02)
                continue
            try:
                with waiter.wait(list(active), 20_000_000) as ready:  # 20 ms: new topics join quickly
                    for subscription in ready:
                        topic = active[subscription]
                        for data, info in take_all(subscription):
                            self._on_message(topic, data, info)
            except Exception as exc:  # keep recording the other topics; say what happened
                self.get_logger().error(f'reading subscriptions failed: {exc!r}',
                                        throttle_duration_sec=5.0)
                time.sleep(0.02)

    def _on_message(self, topic: _Topic, data: bytes, info) -> None:
        log_ns = info.get('received_timestamp') or time.time_ns()
        pub_ns = info.get('source_timestamp') or log_ns
        item = (topic, log_ns, pub_ns, data)
        if topic.latched:
            with self._lock:
                topic.last = item
                if self._recording:
                    self._enqueue(item)
        elif self._recording:
            self._enqueue(item)

    def _enqueue(self, item) -> None:
        if self._queue.qsize() >= self.params.queue_limit:
            self.dropped += 1
            return
        self._queue.put(item)

    # ---------------------------------------------------------------------------- writer thread
    def _writer_loop(self) -> None:
        timeout = max(0.01, self.params.flush_period / 2.0)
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
                if topic.canonical is not None:
                    data = topic.canonical.canonical(data)
                self._safe(self._writer.write, channel, log_ns, data, pub_ns)

    def _safe(self, fn, *args):
        try:
            return fn(*args)
        except Exception as exc:  # a full disk must not stop the node: count and report
            self.write_errors += 1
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
    def _wait_matched(self, topics: List[_Topic]) -> List[str]:
        """Wait until every subscription sees all publishers of its topic; the late ones."""
        deadline = time.monotonic() + self.params.match_timeout
        while True:
            late = [t.name for t in topics if t.subscription is not None and
                    t.subscription.get_publisher_count() < self.count_publishers(t.name)]
            if not late or time.monotonic() >= deadline:
                return late
            time.sleep(0.01)

    def start_recording(self, run_id: str, patterns: List[str]):
        """Open a bag; returns (ok, code, message, run_id, bag_path)."""
        if self._recording:
            return (False, ErrorCodes.BUSY, f'already recording {self._writer_run_id()}', '', '')
        try:
            run_id = validate_run_id(run_id or default_run_id())
            directory, bag_path = bag_paths(self.bags_dir, run_id)
        except RecorderError as exc:
            return (False, getattr(ErrorCodes, exc.code), str(exc), '', '')
        if directory.exists():
            return (False, ErrorCodes.INVALID_ARGUMENT, f'bag {directory} already exists', run_id, '')
        patterns = [t for t in patterns if t] or self.patterns
        for pattern in patterns:
            if not pattern.startswith('/'):
                return (False, ErrorCodes.INVALID_ARGUMENT,
                        f'topic pattern {pattern!r} must be absolute', run_id, '')
        try:
            self._write_state(bag_path)
        except OSError as exc:
            return (False, ErrorCodes.RECORDER_FAILED,
                    f'cannot write state_file {self.params.state_file}: {exc}', run_id, '')
        self._discover()  # everything published right now is in this bag from the start

        def open_bag():
            self._writer = BagWriter(self.bags_dir, run_id, self.definitions,
                                     chunk_size=self.params.chunk_size,
                                     compression=self.params.compression,
                                     flush_period=self.params.flush_period)
            for topic in list(self._topics.values()):
                if topic_matches(topic.name, patterns) and not topic.failed:
                    self._add_channel(topic)
            return self._writer.path

        box: dict = {}
        opened = threading.Event()
        with self._lock:
            self._run_patterns = patterns
            self._recording = True
            self.dropped = 0
            self.write_errors = 0
            self._queue.put(('call', open_bag, box, opened))
            for topic in self._topics.values():
                if topic.latched and topic.last is not None and topic_matches(topic.name, patterns):
                    self._queue.put(topic.last)
        volatile = [t for t in self._topics.values()
                    if not t.latched and not t.failed and topic_matches(t.name, patterns)]
        for topic in volatile:
            self._subscribe(topic)
        late = self._wait_matched(volatile)
        # The open ran first in the writer thread (FIFO); wait for its outcome.
        try:
            if not opened.wait(30.0):
                raise RecorderError('bag writer did not answer in time')
            if 'error' in box:
                raise box['error']
            path = box['result']
        except Exception as exc:
            with self._lock:
                self._recording = False
            for topic in volatile:
                self._unsubscribe(topic)
            self._clear_state()
            code = getattr(ErrorCodes, getattr(exc, 'code', 'RECORDER_FAILED'), ErrorCodes.RECORDER_FAILED)
            return (False, code, f'cannot start recording: {exc}', run_id, '')
        note = f' ({", ".join(late)} not matched yet)' if late else ''
        self.get_logger().info(f'recording {run_id} -> {path}{note}')
        return (True, ErrorCodes.SUCCESS, f'recording to {path}{note}', run_id, str(path))

    def _write_state(self, bag_path: Path) -> None:
        """The state file names the bag, complete on disk before a start is answered."""
        target = self.params.state_file
        if not target:
            return
        tmp = Path(target + '.tmp')
        tmp.write_text(f'{bag_path}\n')
        os.replace(tmp, target)

    def _clear_state(self) -> None:
        if self.params.state_file:
            try:
                Path(self.params.state_file).unlink(missing_ok=True)
            except OSError as exc:
                self.get_logger().error(f'cannot remove state_file {self.params.state_file}: {exc}')

    def _writer_run_id(self) -> str:
        writer = self._writer
        return writer.run_id if writer is not None else ''

    def stop_recording(self):
        """Finish the open bag; returns (ok, code, message, run_id, bag_path, message_count)."""
        with self._lock:
            if not self._recording:
                return (False, ErrorCodes.NOT_READY, 'not recording', '', '', 0)
            self._recording = False
        for topic in list(self._topics.values()):
            if not topic.latched:
                self._unsubscribe(topic)

        def close_bag():
            writer, self._writer = self._writer, None
            if writer is None:
                raise RecorderError('no bag open')
            return writer.close()

        try:
            summary = self._call_in_writer(close_bag)
        except Exception as exc:
            return (False, ErrorCodes.RECORDER_FAILED, f'finishing the bag failed: {exc}', '', '', 0)
        finally:
            self._clear_state()     # not recording any more, finished or not
        note = ''
        if self.dropped or self.write_errors:
            note = f'; {self.dropped} messages dropped, {self.write_errors} write errors'
        topics = [t.canonical for t in self._topics.values() if t.canonical is not None]
        trimmed = sum(c.changed for c in topics)
        invalid = sum(c.invalid for c in topics)
        self.get_logger().info(f'finished {summary.path}: {summary.message_count} messages{note} '
                               f'(made canonical: {trimmed} since start; not CDR of their type, '
                               f'kept as received: {invalid})')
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
        """Finish an open bag and stop the threads (called on SIGINT/SIGTERM)."""
        if self._closing:
            return
        self._closing = True
        if self._recording:
            ok, _, message, *_ = self.stop_recording()
            self.get_logger().info(f'shutdown: {message}')
        self._stop_reader.set()
        self._reader.join(timeout=2.0)
        self._queue.put(('quit',))
        self._thread.join(timeout=10.0)

    def destroy_node(self) -> None:
        self.sub_node.destroy_node()
        super().destroy_node()


def main(args=None) -> int:
    return run_node('recorder', RecorderNode, SingleThreadedExecutor, args=args)


if __name__ == '__main__':
    sys.exit(main())
