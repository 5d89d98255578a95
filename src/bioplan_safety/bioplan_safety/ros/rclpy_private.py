"""The one module that uses rclpy's private API: raw subscription reads, the action-client fix.

The 1 kHz readers (the safety monitor's samples, the recorder) and the executor's on-demand
reads take serialized messages straight from their subscriptions in a thread of their own: no
executor, no callback dispatch, no deserialisation they do not need. rclpy has no public API for
that, so this module uses its private one (``rclpy_implementation.WaitSet`` and
``Subscription.handle.take_message``), and nothing else in bioplan does. It was written for, and
checks at import, the rclpy of ROS 2 Jazzy (7.1.x): another rclpy must be read against this
module before the version below is changed. :class:`LockedActionClient` overrides private
methods of rclpy's ActionClient for the same reason (ros2/rclpy#1123).

Every call holds the subscription's handle (``with handle:``) while it uses it, so another
thread destroying the subscription waits instead of freeing it under the reader.
"""

from __future__ import annotations

import importlib.metadata
import threading
from contextlib import ExitStack, contextmanager
from typing import Iterator, Optional, Sequence

from rclpy.action import ActionClient
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

__all__ = ['RCLPY_SERIES', 'LockedActionClient', 'RawWaitSet', 'clock_now_ns', 'take', 'take_all']

RCLPY_SERIES = (7, 1)  # the rclpy of ROS 2 Jazzy, which this module was written for


def _check_rclpy_version() -> None:
    version = None
    for distribution in ('ros-jazzy-rclpy', 'rclpy'):
        try:
            version = importlib.metadata.version(distribution)
            break
        except importlib.metadata.PackageNotFoundError:
            continue
    if version is None:
        raise ImportError('bioplan_safety.ros.rclpy_private: cannot tell the installed rclpy version')
    series = tuple(int(part) for part in version.split('.')[:2])
    if series != RCLPY_SERIES:
        raise ImportError(f'bioplan_safety.ros.rclpy_private uses rclpy {".".join(map(str, RCLPY_SERIES))}.x '
                          f'private API (WaitSet, take_message); installed rclpy is {version}: '
                          'check this module against it first')


_check_rclpy_version()


def clock_now_ns(clock) -> int:
    """``clock.now().nanoseconds`` without building an ``rclpy.time.Time`` (for 1 kHz stamps).

    Same clock, same value: ``Clock.now`` reads ``Clock.handle.get_now()`` under the handle and
    wraps it in a Time, whose construction is most of its cost (7 us against 3 us here, under
    load); the monitor and the driver stamp every 1 kHz sample.
    """
    handle = clock.handle
    with handle:
        return handle.get_now().nanoseconds


def take(subscription) -> Optional[tuple[bytes, dict]]:
    """Take one pending message of a ``raw=True`` subscription, or None.

    Returns
    -------
    (bytes, dict) or None
        The serialized message and its message info (``source_timestamp``,
        ``received_timestamp`` in ns, ...).
    """
    handle = subscription.handle
    with handle:
        return handle.take_message(subscription.msg_type, True)


def take_all(subscription) -> Iterator[tuple[bytes, dict]]:
    """Every pending message of a ``raw=True`` subscription, oldest first, one at a time.

    The handle is held per message, not across the caller's work on it (the executor's
    supervisor decodes statuses between takes; holding the handle meanwhile made its status
    reads lag under a status flood, docs/decisions.md).
    """
    while True:
        item = take(subscription)
        if item is None:
            return
        yield item


class RawWaitSet:
    """Wait, in the calling thread, until one of a set of subscriptions has a message.

    Parameters
    ----------
    context : rclpy Context
        The context of the node that owns the subscriptions.
    """

    def __init__(self, context) -> None:
        self._context = context
        self._wait_set = None
        self._size = -1

    @contextmanager
    def wait(self, subscriptions: Sequence, timeout_ns: int) -> Iterator[list]:
        """Wait up to ``timeout_ns`` and yield the subscriptions that have a message.

        The subscriptions' handles stay held inside the ``with`` block, so the caller takes their
        messages (:func:`take`) without another thread destroying them meanwhile.
        """
        with ExitStack() as handles:
            for subscription in subscriptions:
                handles.enter_context(subscription.handle)
            if len(subscriptions) != self._size:
                self._wait_set = _rclpy.WaitSet(len(subscriptions), 0, 0, 0, 0, 0,
                                                self._context.handle)
                self._size = len(subscriptions)
            wait_set = self._wait_set
            wait_set.clear_entities()
            for subscription in subscriptions:
                wait_set.add_subscription(subscription.handle)
            wait_set.wait(int(timeout_ns))
            ready = set(wait_set.get_ready_entities('subscription'))
            yield [s for s in subscriptions if s.handle.pointer in ready]


# --- action client ----------------------------------------------------------------------------------------
class LockedActionClient(ActionClient):
    """rclpy's ActionClient with the race of ros2/rclpy#1123 closed.

    In rclpy 7.1.6 (the Jazzy wheels), ``send_goal_async`` sends the request and only then
    registers its sequence number. An executor spinning in another thread can take the response
    in between, log "Ignoring unexpected goal response" and leave the future pending forever. Seen
    in the malformed-request drill under load: a refused goal answers at once. The upstream fix
    (ros2/rclpy#1308, backported in #1517/#1519) takes one lock around send-and-register and
    around the response lookup. This class does the same from outside, without copying rclpy's
    code: the requests run under the lock, and so does the handling of goal, cancel and result
    responses. Feedback runs outside the lock (it calls user code).
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._request_lock = threading.Lock()

    def send_goal_async(self, *args, **kwargs):
        with self._request_lock:
            return super().send_goal_async(*args, **kwargs)

    def _cancel_goal_async(self, goal_handle):
        with self._request_lock:
            return super()._cancel_goal_async(goal_handle)

    def _get_result_async(self, goal_handle):
        with self._request_lock:
            return super()._get_result_async(goal_handle)

    async def execute(self, taken_data):
        responses = {k: v for k, v in taken_data.items() if k != 'feedback'}
        if responses:
            with self._request_lock:  # no await point on these paths: the lock is never held across one
                await super().execute(responses)
        if 'feedback' in taken_data:
            await super().execute({'feedback': taken_data['feedback']})
