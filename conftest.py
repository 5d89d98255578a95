"""Fixtures shared by every bioplan test (an isolated ROS graph, node processes, a test-side node)
and the test tiers.

Tests run real rclpy nodes in real processes. Each pytest session gets its own ROS_DOMAIN_ID and
localhost-only discovery, so concurrent test runs and developers' graphs on the same machine do
not see each other.

Tiers (markers applied here at collection, never by hand; ``-m core`` etc. selects one):

========  =====================================================================================
tier      what puts a test there
========  =====================================================================================
core      nothing below: ROS-free science and cores, no process of the graph
loop      the ``lockstep`` fixture: the cores stepped together by one simulated clock
node      a node process or a test-side node: the ``starts_nodes`` fixture, which
          ``node_process``, ``ros_node``, ``rclpy_context`` and ``operator`` use (and so must a
          test's own fixture that starts a node), or a test module that imports ROS
graph     the five-node graph: the ``starts_graph`` fixture (``graph``, ``graph_with`` and a
          test's own fixture that starts the graph use it)
realtime  the ``realtime`` marker (the outcome depends on wall-clock timing on this machine:
          latency budgets, 1 kHz keep-up, graph tests not yet on simulated time), ``netns``, or
          ``browser`` beside the graph
========  =====================================================================================

The highest tier that applies wins. Reruns are configured here once, for ``realtime`` only
(``REALTIME_RERUNS``): anywhere else a failure is a failure. The time per tier is printed at the
end of the run.
"""

from __future__ import annotations

import os
import random
import time
import types
from collections import defaultdict

import pytest

if 'BIOPLAN_TEST_DOMAIN_ID' in os.environ:
    os.environ['ROS_DOMAIN_ID'] = os.environ['BIOPLAN_TEST_DOMAIN_ID']
else:
    # Domain ids 1..100 map to distinct Fast DDS port ranges; 0 is the default users run in.
    os.environ['ROS_DOMAIN_ID'] = str(random.SystemRandom().randint(1, 100))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')


@pytest.fixture(scope='session')
def starts_nodes():
    """Declares that a test (through a fixture) starts node processes or a test-side node: it puts
    the test in the ``node`` tier. Nothing to set up."""


@pytest.fixture(scope='session')
def starts_graph(starts_nodes):
    """Declares that a test (through a fixture) starts the five-node graph: the ``graph`` tier."""


@pytest.fixture
def node_process(tmp_path, starts_nodes):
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
def ros_node(starts_nodes):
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
    from bioplan_safety.ros.lifecycle import BackgroundSpinner
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = BackgroundSpinner(executor)
    yield node
    spinner.stop()
    node.destroy_node()
    rclpy.try_shutdown(context=context)


@pytest.fixture
def rclpy_context(starts_nodes):
    """A private, initialised rclpy Context (shut down at teardown) for tests that make their
    own nodes and executors."""
    import rclpy
    context = rclpy.context.Context()
    rclpy.init(context=context)
    yield context
    rclpy.try_shutdown(context=context)


# --- tiers ------------------------------------------------------------------------------------
TIERS = ('core', 'loop', 'node', 'graph', 'realtime')
_FIXTURE_TIER = {'lockstep': 'loop', 'starts_nodes': 'node', 'starts_graph': 'graph'}
#: reruns of a failed realtime test (pytest-rerunfailures), and the pause before each [s]
REALTIME_RERUNS = dict(reruns=2, reruns_delay=2)
_ROS_TOP = ('rclpy', 'rosidl_runtime_py', 'rosbag2_py')


def _imports_ros(module: types.ModuleType) -> bool:
    """True when a test module holds a ROS module or a message class among its globals."""
    for value in vars(module).values():
        name = getattr(value, '__module__', None) if not isinstance(value, types.ModuleType) \
            else value.__name__
        if not isinstance(name, str):
            continue
        top = name.partition('.')[0]
        if top in _ROS_TOP or top.endswith(('_msgs', '_srvs', '_interfaces')):
            return True
    return False


def tier_of(item) -> str:
    """The tier of one collected test (see the module docstring)."""
    rank = 0
    for fixture in getattr(item, 'fixturenames', ()):
        rank = max(rank, TIERS.index(_FIXTURE_TIER.get(fixture, 'core')))
    module = getattr(item, 'module', None)
    if rank < TIERS.index('node') and module is not None and _imports_ros(module):
        rank = TIERS.index('node')
    marks = {m.name for m in item.iter_markers()}
    if 'realtime' in marks or 'netns' in marks or \
            ('browser' in marks and rank >= TIERS.index('graph')):
        rank = TIERS.index('realtime')
    return TIERS[rank]


def pytest_configure(config):
    for tier in TIERS:
        config.addinivalue_line('markers', f'{tier}: test tier (applied by the root conftest)')


def pytest_collection_modifyitems(config, items):
    for item in items:
        tier = tier_of(item)
        item.add_marker(getattr(pytest.mark, tier))
        item.stash[_TIER_KEY] = tier
        if tier == 'realtime':
            item.add_marker(pytest.mark.flaky(**REALTIME_RERUNS))


_TIER_KEY = pytest.StashKey[str]()
_TIER_TIME: dict = defaultdict(lambda: [0, 0.0, 0])   # tier -> [tests, seconds, reruns]


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    start = time.monotonic()
    yield
    entry = _TIER_TIME[item.stash.get(_TIER_KEY, 'core')]
    entry[0] += 1
    entry[1] += time.monotonic() - start


def pytest_runtest_logreport(report):
    if report.when == 'call' and report.outcome == 'rerun':
        tier = next((t for t in TIERS if t in report.keywords), 'core')
        _TIER_TIME[tier][2] += 1


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if not _TIER_TIME:
        return
    terminalreporter.section('time per tier')
    total = 0.0
    for tier in TIERS:
        if tier in _TIER_TIME:
            n, seconds, reruns = _TIER_TIME[tier]
            total += seconds
            terminalreporter.write_line(f'{tier:9s} {n:5d} tests  {seconds:7.1f} s'
                                        f'  {reruns} reruns')
    terminalreporter.write_line(f'{"all":9s} {sum(v[0] for v in _TIER_TIME.values()):5d} tests'
                                f'  {total:7.1f} s')
