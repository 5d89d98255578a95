"""Fixtures shared by every bioplan test: an isolated ROS graph, node processes, a test-side node.

Tests run real rclpy nodes in real processes. Each pytest session gets its own ROS_DOMAIN_ID and
localhost-only discovery, so concurrent test runs and developers' graphs on the same machine do
not see each other.
"""

from __future__ import annotations

import os
import random

import pytest

if 'BIOPLAN_TEST_DOMAIN_ID' in os.environ:
    os.environ['ROS_DOMAIN_ID'] = os.environ['BIOPLAN_TEST_DOMAIN_ID']
else:
    # Domain ids 1..100 map to distinct Fast DDS port ranges; 0 is the default users run in.
    os.environ['ROS_DOMAIN_ID'] = str(random.SystemRandom().randint(1, 100))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')


@pytest.fixture
def node_process(tmp_path):
    """Factory: ``node_process(package, executable, *args, env=None)`` -> started NodeProcess.

    Every process is stopped at teardown (SIGINT first); its log is tmp_path/<executable>.log and is
    printed when the test fails.
    """
    from bioplan_safety.ros.processes import NodeProcess
    started = []

    def start(package: str, executable: str, *args: str, env: dict | None = None, log_name=None):
        log = tmp_path / f'{log_name or executable}.log'
        process = NodeProcess(package, executable, args=list(args), log_path=log, env=env).start()
        started.append(process)
        return process

    yield start
    for process in reversed(started):
        process.stop(timeout=10.0)
    for process in started:
        text = process.log_text()
        if text:
            print(f'----- log of {process.name} (exit {process.returncode()}) -----\n{text[-4000:]}')


@pytest.fixture
def ros_node():
    """An rclpy node in the test process, spun by an executor in a background thread.

    A SingleThreadedExecutor: rclpy 7.1's MultiThreadedExecutor dispatches only ~40 messages/s
    here (measured against the 1 kHz driver: 39 Hz, against 928 Hz single-threaded), far too few
    for the 1 kHz robot topics. Test threads block on futures, never the executor.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = rclpy.create_node(f'test_client_{os.getpid()}_{random.randint(0, 1_000_000)}',
                             context=context)
    from bioplan_safety.ros.common import BackgroundSpinner
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = BackgroundSpinner(executor)
    yield node
    spinner.stop()
    node.destroy_node()
    rclpy.try_shutdown(context=context)


@pytest.fixture
def rclpy_context():
    """A private, initialised rclpy Context (shut down at teardown) for tests that make their
    own nodes and executors."""
    import rclpy
    context = rclpy.context.Context()
    rclpy.init(context=context)
    yield context
    rclpy.try_shutdown(context=context)
