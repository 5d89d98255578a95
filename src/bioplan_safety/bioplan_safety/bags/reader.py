"""Read rosbag2 MCAP bags, including truncated ones (a recorder killed mid-run), ROS-free.

The whole file is scanned linearly, record by record, instead of trusting the summary at its end:
a bag whose writer was killed has no summary, no footer and possibly a half-written last chunk.
Every complete record before the damage is kept (schemas and channels live inside the chunks
too, so a file cut anywhere after its first chunk still decodes); the :class:`SalvageReport`
says how much of the file was readable and why reading stopped.

Messages decode with ``mcap_ros2`` from the schemas stored in the bag (no installed message
packages needed). Decoded messages have the ROS field names as attributes; sequences come back as
Python lists.

Times are integer nanoseconds: ``log_time_ns`` is when the recorder received the message,
``publish_time_ns`` the sender's timestamp (rosbag2's recv/send timestamps).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Optional


__all__ = ['BagReadError', 'BagMessage', 'BagTopic', 'SalvageReport', 'Bag', 'open_bag',
           'resolve_bag_path', 'starts_with_header']


class BagReadError(Exception):
    """The path is not a readable MCAP bag at all (missing, empty, not MCAP)."""

    code = 'INVALID_ARGUMENT'


@dataclass
class BagMessage:
    """One recorded message, still serialized."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes
    sequence: int = 0


@dataclass
class BagTopic:
    """A channel of the bag: topic name, type, and the channel metadata (QoS, type hash)."""

    name: str
    type: str
    message_encoding: str
    schema_encoding: str
    schema_text: str
    metadata: Dict[str, str]
    channel_id: int
    schema_id: int
    message_count: int = 0

    @property
    def offered_qos_profiles(self) -> str:
        return self.metadata.get('offered_qos_profiles', '')

    @property
    def type_hash(self) -> str:
        return self.metadata.get('topic_type_hash', '')


@dataclass
class SalvageReport:
    """How much of a bag could be read."""

    path: Path
    file_size: int
    bytes_read: int
    messages: int
    complete: bool                    # footer reached, counts match the summary statistics
    summary_messages: Optional[int]   # message count in the statistics record (None: no summary)
    stopped_because: str = ''         # why the scan ended early ('' when complete)

    @property
    def fraction_read(self) -> float:
        return self.bytes_read / self.file_size if self.file_size else 0.0

    def describe(self) -> str:
        """One line for a human: intact, or what was salvaged from a damaged bag."""
        if self.complete:
            return f'{self.path.name}: intact, {self.messages} messages'
        return (f'{self.path.name}: TRUNCATED or damaged ({self.stopped_because}); salvaged '
                f'{self.messages} messages from the first {self.bytes_read} of {self.file_size} '
                f'bytes ({100.0 * self.fraction_read:.1f} %)')


def resolve_bag_path(path: str | os.PathLike) -> Path:
    """The .mcap file of a bag given as a file or a bag directory (``<dir>/*_0.mcap`` first).

    Raises
    ------
    BagReadError
    """
    p = Path(path)
    if p.is_dir():
        files = sorted(p.glob('*.mcap'))
        if not files:
            raise BagReadError(f'no .mcap file in bag directory {p}')
        first = [f for f in files if f.name.endswith('_0.mcap')]
        return (first or files)[0]
    if not p.is_file():
        raise BagReadError(f'bag {p} does not exist')
    return p


@dataclass
class Bag:
    """The readable content of one bag: topics, messages in log-time order, salvage report."""

    path: Path
    profile: str
    topics: Dict[str, BagTopic]
    messages: List[BagMessage]
    report: SalvageReport
    metadata: Dict[str, Dict[str, str]] = field(default_factory=dict)  # MCAP metadata records
    _decoders: Dict[str, Callable[[bytes], Any]] = field(default_factory=dict, repr=False)

    def on(self, topic: str) -> List[BagMessage]:
        """Messages of one topic (log-time order)."""
        return [m for m in self.messages if m.topic == topic]

    def decoder(self, topic: str) -> Callable[[bytes], Any]:
        """A function ``bytes -> decoded message`` for the topic, built from the bag's schema."""
        if topic not in self._decoders:
            from mcap.records import Schema
            from mcap_ros2.decoder import DecoderFactory
            info = self.topics[topic]
            schema = Schema(id=info.schema_id, name=info.type, encoding=info.schema_encoding,
                            data=info.schema_text.encode())
            decoder = DecoderFactory().decoder_for(info.message_encoding, schema)
            if decoder is None:
                raise BagReadError(f'topic {topic}: cannot decode {info.message_encoding} / '
                                   f'{info.schema_encoding} messages')
            self._decoders[topic] = decoder
        return self._decoders[topic]

    def decoded(self, topic: str) -> Iterator[tuple[BagMessage, Any]]:
        """(raw message, decoded message) for every message of ``topic``."""
        decode = self.decoder(topic) if topic in self.topics else None
        for message in self.messages:
            if message.topic == topic:
                yield message, decode(message.data)

    @property
    def start_ns(self) -> int:
        return self.messages[0].log_time_ns if self.messages else 0

    @property
    def end_ns(self) -> int:
        return self.messages[-1].log_time_ns if self.messages else 0


def open_bag(path: str | os.PathLike) -> Bag:
    """Read everything readable from a bag file or directory.

    Raises
    ------
    BagReadError
        If the file does not exist or does not even start like an MCAP file.
    """
    from mcap.records import Channel, Footer, Header, Message, Metadata, Schema, Statistics
    from mcap.stream_reader import StreamReader

    file = resolve_bag_path(path)
    size = file.stat().st_size
    with open(file, 'rb') as stream:
        if stream.read(8) != b'\x89MCAP0\r\n':
            raise BagReadError(f'{file} is not an MCAP file')
        stream.seek(0)
        reader = StreamReader(stream, skip_magic=False)
        schemas: Dict[int, Schema] = {}
        channels: Dict[int, Channel] = {}
        messages: List[BagMessage] = []
        metadata: Dict[str, Dict[str, str]] = {}
        profile = ''
        statistics: Optional[Statistics] = None
        footer = False
        stopped = ''
        good_offset = 0
        records = reader.records
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except Exception as exc:  # truncated or corrupt tail: keep what came before
                stopped = f'{type(exc).__name__}: {exc}'.strip().rstrip(':') or type(exc).__name__
                break
            # Records inside a chunk come out after the chunk was fully read, so the stream
            # position is a safe "readable up to here" mark.
            good_offset = stream.tell()
            if isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None:
                    continue  # a message before its channel: not decodable, skip
                messages.append(BagMessage(channel.topic, record.log_time, record.publish_time,
                                           bytes(record.data), record.sequence))
            elif isinstance(record, Schema):
                schemas.setdefault(record.id, record)
            elif isinstance(record, Channel):
                channels.setdefault(record.id, record)
            elif isinstance(record, Header):
                profile = record.profile
            elif isinstance(record, Metadata):
                metadata[record.name] = dict(record.metadata)
            elif isinstance(record, Statistics):
                statistics = record
            elif isinstance(record, Footer):
                footer = True
        if not footer and not stopped:
            stopped = 'file ends without a footer'
    if not footer:
        good_offset = min(good_offset, size)
    else:
        good_offset = size

    topics: Dict[str, BagTopic] = {}
    for channel in channels.values():
        schema = schemas.get(channel.schema_id)
        topics[channel.topic] = BagTopic(
            name=channel.topic, type=schema.name if schema else '',
            message_encoding=channel.message_encoding,
            schema_encoding=schema.encoding if schema else '',
            schema_text=schema.data.decode(errors='replace') if schema else '',
            metadata=dict(channel.metadata), channel_id=channel.id,
            schema_id=schema.id if schema else 0)
    for message in messages:
        topics[message.topic].message_count += 1
    messages.sort(key=lambda m: m.log_time_ns)  # stable: file order among equal times
    summary_count = statistics.message_count if statistics is not None else None
    complete = footer and not stopped and summary_count == len(messages)
    if footer and summary_count is not None and summary_count != len(messages) and not stopped:
        stopped = f'summary counts {summary_count} messages, {len(messages)} readable'
    report = SalvageReport(file, size, good_offset, len(messages), complete, summary_count, stopped)
    return Bag(file, profile, topics, messages, report, metadata)


_CONSTANT = re.compile(r'^\S+\s+[A-Za-z][A-Za-z0-9_]*\s*=')


def starts_with_header(schema_text: str) -> bool:
    """True when the first field (constants skipped) of a ros2msg schema is a std_msgs/Header."""
    for line in schema_text.splitlines():
        line = line.split('#', 1)[0].strip()
        if line and not _CONSTANT.match(line):
            return line.split()[0] in ('std_msgs/Header', 'std_msgs/msg/Header', 'Header')
    return False
