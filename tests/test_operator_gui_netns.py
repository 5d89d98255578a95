"""The operator station on "another machine": the graph in one network namespace, the station
in a second, and the operator's browser reaching the station across the link with its token.

Fast DDS is limited to UDPv4 (tests/netns.py), so the station's services, action and topics must
cross the veth link; the station binds its link address (not loopback), so it needs its token.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from e2e_helpers import wait_for_launcher
from gui_helpers import TOKEN, browser_test_params, free_port, require_chromium
from netns import in_namespace, netns_env, two_hosts

from bioplan_safety.ros.processes import find_executable

pytestmark = [pytest.mark.netns, pytest.mark.browser,
              pytest.mark.skipif(os.geteuid() != 0, reason='needs root to create network namespaces')]

CHECK = Path(__file__).parent / 'helpers' / 'gui_browser_check.py'


def test_station_in_another_namespace_plans_and_executes_from_a_remote_browser(tmp_path):
    require_chromium()
    domain = os.environ.get('BIOPLAN_TEST_DOMAIN_ID', str(100 + os.getpid() % 100))
    tag = str(13000 + os.getpid() % 1000)          # namespaces bp_robot_13xxx / bp_op_13xxx
    with two_hosts(tag) as (robot_ns, station_ns, robot_addr, station_addr):
        env = dict(os.environ, **netns_env(domain), BIOPLAN_ROOT=str(tmp_path))
        env.pop('PYTEST_CURRENT_TEST', None)
        launcher = subprocess.Popen(
            in_namespace(robot_ns, [find_executable('bioplan_executor', 'launch_graph'),
                                    '--log-dir', str(tmp_path / 'logs'),
                                    '--params', browser_test_params(tmp_path / 'graph.yaml')]),
            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        port = free_port()
        station_log = open(tmp_path / 'operator_gui.log', 'w')
        station = None
        try:
            wait_for_launcher(launcher, 150.0)
            station = subprocess.Popen(
                in_namespace(station_ns, [find_executable('bioplan_executor', 'operator_gui'),
                                          '--host', station_addr, '--port', str(port), '--no-analysis',
                                          '--scene-fps', '5']),
                env=dict(env, BIOPLAN_GUI_TOKEN=TOKEN), stdout=station_log, stderr=subprocess.STDOUT)
            # The operator's browser on the robot's side of the link: it reaches the station only
            # through the network, and only with the token.
            done = subprocess.run(in_namespace(robot_ns, [sys.executable, str(CHECK),
                                                          f'http://{station_addr}:{port}/', TOKEN]),
                                  env=env, capture_output=True, text=True, timeout=300)
            assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:] + \
                (tmp_path / 'operator_gui.log').read_text()[-3000:]
            result = json.loads(done.stdout.strip().splitlines()[-1])
            assert result['without_token'] == 401
            assert result['state'] == 'OK'
            assert result['plan'].startswith('plan ') and result['robot_plan'].startswith('robot plan for')
            assert result['outcome'] == 'SUCCESS', result
            assert station.poll() is None
        finally:
            for process in (station, launcher):
                if process is not None:
                    process.terminate()
                    try:
                        process.wait(timeout=60)
                    except subprocess.TimeoutExpired:
                        process.kill()
            station_log.close()
            print((tmp_path / 'operator_gui.log').read_text()[-2000:])
