"""Serialized messages in and out: a reader thread for an executor-less node's subscriptions,
and publishers of canonical CDR.
"""

from __future__ import annotations

import sys
import threading
from typing import Any

from bioplan_safety.robot import cdr


class RawReader:
    """A thread that takes the serialized messages of an executor-less node's subscriptions.

    For streams a client only stores (the operator's 50 Hz safety status, the 25 Hz scene):
    an executor's wake-up builds a wait set of every entity of its node in Python (the operator
    client's action and service clients too), while this thread waits on its own few
    subscriptions (:class:`~bioplan_safety.ros.rclpy_private.RawWaitSet`) and calls
    ``handler(data, info)`` for each message, in arrival order per subscription. Give it a node
    that no executor spins (an executor would take the same messages).

    Parameters
    ----------
    node : rclpy Node
        Owns the subscriptions; never added to an executor.
    name : str
        The thread's name.
    """

    def __init__(self, node, name: str = 'raw_reader'):
        self.node = node
        self.errors = 0                  # messages whose handler raised (dropped, counted)
        self._handlers: tuple = ()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def subscribe(self, msg_type, topic: str, handler, qos) -> Any:
        """A raw subscription whose messages go to ``handler(data: bytes, info: dict)``.

        May be called while the thread runs: it waits on the new subscription from its next
        wake-up (within 50 ms).
        """
        subscription = self.node.create_subscription(msg_type, topic, lambda *_: None, qos, raw=True)
        self._handlers = (*self._handlers, (subscription, handler))
        return subscription

    def start(self) -> 'RawReader':
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=timeout)

    def _run(self) -> None:
        from bioplan_safety.ros.rclpy_private import RawWaitSet, take_all
        context = self.node.context
        waiter = RawWaitSet(context)
        while not self._stop.is_set() and context.ok():
            handlers = dict(self._handlers)
            if not handlers:
                self._stop.wait(0.05)
                continue
            with waiter.wait(tuple(handlers), 50_000_000) as ready:  # 50 ms: notice stop()
                for subscription in ready:
                    for data, info in take_all(subscription):
                        try:
                            handlers[subscription](data, info)
                        except Exception as exc:  # noqa: BLE001 - one bad message, not the thread
                            self.errors += 1
                            if self.errors == 1:
                                print(f'{self._thread.name}: a message on {subscription.topic_name} '
                                      f'was dropped: {exc!r} (further ones are counted)',
                                      file=sys.stderr, flush=True)


# --- publishing canonical CDR ---------------------------------------------------------------------
class CanonicalPublisher:
    """A publisher whose every message leaves as canonical CDR (:mod:`bioplan_safety.robot.cdr`).

    rclpy's typed ``publish`` lets rmw_fastrtps serialise the message, which leaves alignment
    padding unwritten (stray memory on the wire and in the bag) and pads the payload to a
    multiple of 4; so messages are serialised here and published raw. Bytes (a
    :class:`~bioplan_safety.robot.cdr.CdrTemplate`'s buffer, already checked) are sent as they are.
    """

    def __init__(self, node, msg_type, topic: str, qos) -> None:
        self.msg_type = msg_type
        self.publisher = node.create_publisher(msg_type, topic, qos)

    @property
    def topic_name(self) -> str:
        return self.publisher.topic_name

    def publish(self, msg) -> None:
        """Publish a message of ``msg_type`` (serialised canonically) or canonical CDR bytes."""
        if isinstance(msg, (bytes, bytearray, memoryview)):
            self.publisher.publish(bytes(msg))
        elif isinstance(msg, self.msg_type):
            self.publisher.publish(cdr.serialize(msg))
        else:
            raise TypeError(f'{self.topic_name}: expected {self.msg_type.__name__} or bytes, '
                            f'got {type(msg).__name__}')

    def get_subscription_count(self) -> int:
        return self.publisher.get_subscription_count()

    def wait_for_all_acked(self, timeout) -> bool:
        return self.publisher.wait_for_all_acked(timeout)

    def destroy(self) -> None:
        self.publisher.destroy()


def create_publisher(node, msg_type, topic: str, qos) -> CanonicalPublisher:
    """``node.create_publisher`` for everything bioplan sends: canonical CDR on the wire."""
    return CanonicalPublisher(node, msg_type, topic, qos)


