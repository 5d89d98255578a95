"""ros.raw.RawReader: a thread that takes raw messages of an executor-less node, over DDS."""

from __future__ import annotations

import os
import threading
import time

import rclpy
from rclpy.serialization import deserialize_message
from std_msgs.msg import Header, String

from bioplan_safety.ros.qos import ROBOT_STATE_QOS
from bioplan_safety.ros.raw import RawReader
from bioplan_safety.ros.processes import wait_until

QOS = ROBOT_STATE_QOS   # reliable, depth 100: a burst of fewer messages loses none


def test_every_message_in_order_a_bad_one_dropped_and_counted_and_a_late_subscription(rclpy_context, capfd):
    tag = f'{os.getpid()}_{time.monotonic_ns()}'
    publisher_node = rclpy.create_node(f'raw_reader_pub_{tag}', context=rclpy_context)
    reader_node = rclpy.create_node(f'raw_reader_{tag}', context=rclpy_context)
    reader = RawReader(reader_node, name='test_raw_reader').start()
    try:
        seen, strings, threads = [], [], set()
        lock = threading.Lock()

        def on_header(data, info):
            frame = deserialize_message(data, Header).frame_id
            threads.add(threading.current_thread().name)
            if frame == 'bad':
                raise ValueError('a handler that fails on one message')
            with lock:
                seen.append(int(frame))

        topic = f'/raw_reader_test_{tag}'
        reader.subscribe(Header, topic, on_header, QOS)
        pub = publisher_node.create_publisher(Header, topic, QOS)
        assert wait_until(lambda: pub.get_subscription_count() == 1, 10.0)
        for i in range(90):
            pub.publish(Header(frame_id='bad' if i == 50 else str(i)))
        assert wait_until(lambda: len(seen) == 89, 10.0), len(seen)
        assert seen == [i for i in range(90) if i != 50]          # arrival order, nothing lost
        assert reader.errors == 1 and threads == {'test_raw_reader'}
        assert 'was dropped' in capfd.readouterr().err

        # subscribed while the thread runs: read from its next wake-up on
        reader.subscribe(String, topic + '_late', lambda data, info: strings.append(
            deserialize_message(data, String).data), QOS)
        late = publisher_node.create_publisher(String, topic + '_late', QOS)
        assert wait_until(lambda: late.get_subscription_count() == 1, 10.0)
        late.publish(String(data='late'))
        assert wait_until(lambda: strings == ['late'], 5.0), strings
    finally:
        reader.stop()
        publisher_node.destroy_node()
        reader_node.destroy_node()
    assert not reader._thread.is_alive()  # noqa: SLF001 - stop() ends the thread
