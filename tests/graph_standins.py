"""Stand-ins for a node of the graph, for tests about its neighbours.

A stand-in is not a mock: it is real rclpy publishers and timers on a real node of the test
process (spun by an executor in a background thread, e.g. ``BackgroundSpinner``), on the same
topic, type and QoS as the node it replaces, so the node under test (in its own process) sees it
through DDS exactly as it would see the real one. Use one only where the test has to control what
the real node would decide (a STOP on cue, a monitor that dies at a given instant); everywhere
else run the real node.
"""

from __future__ import annotations

import threading

from bioplan_msgs.msg import SafetyStatus
from bioplan_safety import names
from bioplan_safety.ros.qos import LATCHED_QOS
class FakeMonitor:
    """The safety monitor's side of the contract: a latched SafetyStatus heartbeat at 20 Hz.

    Parameters
    ----------
    node : rclpy.node.Node
        A spun node of the test process; the publisher and the timer are created on it.
    margin : float
        The force margin every status carries.
    period : float
        Heartbeat period in seconds (the real monitor publishes at least this often).
    """

    def __init__(self, node, margin: float = 0.5, period: float = 0.05):
        self.node = node
        self.margin = margin
        self.period = period
        self.state = SafetyStatus.OK
        self.reason = ''
        self.publisher = None
        self.timer = None
        self.lock = threading.Lock()

    def start(self, state: int = SafetyStatus.OK, reason: str = '') -> None:
        """Join the graph (if not yet) and publish ``state`` from now on."""
        with self.lock:
            self.state, self.reason = state, reason
            if self.publisher is None:
                self.publisher = self.node.create_publisher(SafetyStatus, names.SAFETY_STATUS_TOPIC,
                                                            LATCHED_QOS)
                self.timer = self.node.create_timer(self.period, self.beat)
        self.beat()

    def set(self, state: int, reason: str = 'test') -> None:
        """Change the published state at once (no wait for the next beat)."""
        with self.lock:
            self.state, self.reason = state, reason
        self.beat()

    def beat(self) -> None:
        with self.lock:
            if self.publisher is None:
                return
            msg = SafetyStatus(state=self.state, reason=self.reason, margin=self.margin,
                               latched=self.state in (SafetyStatus.STOP, SafetyStatus.FAULT))
            msg.header.stamp = self.node.get_clock().now().to_msg()
            self.publisher.publish(msg)

    def kill(self) -> None:
        """The monitor dies: no more statuses (its writer leaves the graph)."""
        with self.lock:
            if self.timer is not None:
                self.node.destroy_timer(self.timer)
                self.node.destroy_publisher(self.publisher)
            self.timer = self.publisher = None
