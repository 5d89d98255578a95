"""Replay a bag into a live graph: ``replay_bag BAG [--rate R] [--topics ...] [--all] [--no-restamp]``.

Every recorded message is republished raw (the recorded CDR bytes, no decode/re-encode) on its
topic, with its type and the QoS it was offered with (reliability, durability, depth from the
channel's offered_qos_profiles), at its original log-time spacing divided by ``--rate``. A
truncated bag is replayed as far as it could be salvaged.

So that a live safety monitor can re-run on recorded data, messages whose first field is a
std_msgs/Header are restamped by default: a non-zero header stamp s becomes
``replay start + (s - first log time) / rate``, which keeps state/Jacobian pairs paired and their
spacing (scaled by the rate) intact while making them fresh for the monitor's staleness check;
zero stamps (a JointTrajectory's "start now") stay zero.

By default the live graph's own outputs are not replayed: /bioplan/safety_status and the scene
/bioplan/scene/* (the live monitor publishes them from the replayed samples) and
/panda_arm_controller/joint_trajectory (it would command a running driver). ``--all`` replays
them too (the scene's MarkerArray keeps its recorded stamps); ``--topics`` selects by glob pattern.

Bags recorded before the recorder wrote canonical CDR carry bytes past each message's end and
stray memory in the padding; every message is sent as canonical CDR
(:class:`~bioplan_safety.robot.cdr.Canonicalizer`; a message that is not CDR of its type goes out as
recorded).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from typing import List, Optional

from bioplan_safety.bags.reader import BagReadError, open_bag, starts_with_header
from bioplan_safety.robot.franka_cdr import with_header_stamp
from bioplan_safety.robot.cdr import Canonicalizer, message_type
from bioplan_safety.bags.writer import parse_qos_profiles_yaml, topic_matches
from bioplan_safety.names import SAFETY_STATUS_TOPIC, SCENE_TOPICS, TRAJECTORY_TOPIC

__all__ = ['main', 'DEFAULT_EXCLUDED']

DEFAULT_EXCLUDED = (SAFETY_STATUS_TOPIC, SCENE_TOPICS, TRAJECTORY_TOPIC)
_NS = 1_000_000_000


def _qos(offered_yaml: str):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    profiles = parse_qos_profiles_yaml(offered_yaml)
    first = profiles[0] if profiles else {}
    reliable = all(p.get('reliability', 'reliable') != 'best_effort' for p in profiles) if profiles else True
    latched = bool(profiles) and all(p.get('durability') == 'transient_local' for p in profiles)
    depth = int(first.get('depth') or 0) if first.get('history') == 'keep_last' else 0
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=max(depth, 1 if latched else 100),
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def main(argv: Optional[List[str]] = None) -> None:
    ap = argparse.ArgumentParser(prog='replay_bag', description=__doc__.split('\n\n')[0])
    ap.add_argument('bag', help='bag directory or .mcap file')
    ap.add_argument('--rate', type=float, default=1.0, help='playback speed factor (2 = twice as fast)')
    ap.add_argument('--topics', nargs='*', default=None, help='glob patterns of topics to replay')
    ap.add_argument('--all', action='store_true', help='also replay the default-excluded topics')
    ap.add_argument('--no-restamp', action='store_true', help='keep the recorded header stamps')
    ap.add_argument('--wait-subscribers', type=float, default=2.0,
                    help='wait up to this long for subscribers before starting [s]')
    ap.add_argument('--subscribers', type=int, default=1,
                    help='how many subscribers every replayed topic waits for (e.g. 2: the monitor '
                         'and a recorder)')
    ap.add_argument('--delay', type=float, default=0.0,
                    help='pause after the subscribers matched, before the first message [s]')
    ap.add_argument('--hold', type=float, default=1.0,
                    help='keep publishers alive this long after the last message [s]')
    args, ros_args = ap.parse_known_args(argv)
    if not (args.rate > 0.0):
        ap.error('--rate must be > 0')
    if args.subscribers < 0:
        ap.error('--subscribers must be >= 0')
    try:
        bag = open_bag(args.bag)
    except BagReadError as exc:
        print(f'replay_bag: {exc}', file=sys.stderr)
        sys.exit(2)
    print(bag.report.describe(), flush=True)

    import rclpy
    rclpy.init(args=ros_args, signal_handler_options=rclpy.SignalHandlerOptions.NO)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    node = rclpy.create_node('replay_bag')
    publishers, restamp, canonical = {}, {}, {}
    for name, topic in sorted(bag.topics.items()):
        wanted = topic_matches(name, args.topics) if args.topics else True
        if not args.all and not args.topics and topic_matches(name, DEFAULT_EXCLUDED):
            wanted = False
        if not wanted or topic.message_count == 0:
            continue
        try:
            msg_type = message_type(topic.type)
        except (ImportError, AttributeError, ValueError) as exc:
            print(f'skipping {name}: type {topic.type} not available ({exc})', file=sys.stderr)
            continue
        publishers[name] = node.create_publisher(msg_type, name, _qos(topic.offered_qos_profiles))
        restamp[name] = not args.no_restamp and starts_with_header(topic.schema_text)
        canonical[name] = Canonicalizer(msg_type)
    messages = [m for m in bag.messages if m.topic in publishers]
    if not messages:
        print('nothing to replay', file=sys.stderr)
        node.destroy_node()
        rclpy.try_shutdown()
        sys.exit(1)
    deadline = time.monotonic() + args.wait_subscribers
    while not stop.is_set():
        short = [name for name, p in publishers.items()
                 if p.get_subscription_count() < args.subscribers]
        if not short:
            break
        if time.monotonic() >= deadline:
            print(f'replay_bag: after {args.wait_subscribers:g} s fewer than {args.subscribers} '
                  f'subscribers on {", ".join(short)}; replaying anyway', file=sys.stderr, flush=True)
            break
        time.sleep(0.05)
    stop.wait(max(0.0, args.delay))

    t_bag0 = messages[0].log_time_ns
    wall0 = time.time_ns()
    mono0 = time.monotonic()
    sent = 0
    counts = ', '.join(f'{name} {pub.get_subscription_count()}' for name, pub in publishers.items())
    print(f'replaying {len(messages)} messages on {len(publishers)} topics at {args.rate:g}x '
          f'({(messages[-1].log_time_ns - t_bag0) / _NS / args.rate:.1f} s); subscribers: {counts}',
          flush=True)
    for message in messages:
        if stop.is_set():
            break
        due = mono0 + (message.log_time_ns - t_bag0) / _NS / args.rate
        while not stop.is_set():
            wait = due - time.monotonic()
            if wait <= 0:
                break
            time.sleep(min(wait, 0.05))
        data = canonical[message.topic].canonical(message.data)
        if restamp[message.topic]:
            try:
                stamp = int.from_bytes(data[4:8], 'little', signed=True) * _NS + \
                    int.from_bytes(data[8:12], 'little')
                if stamp != 0:
                    # the recorded time relative to the first message, scaled by the rate
                    data = with_header_stamp(data, wall0 + round((stamp - t_bag0) / args.rate))
            except ValueError:
                pass  # not plain CDR: publish as recorded
        publishers[message.topic].publish(data)
        sent += 1
    if not stop.is_set():
        stop.wait(args.hold)
    print(f'replayed {sent} messages', flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == '__main__':
    main()
