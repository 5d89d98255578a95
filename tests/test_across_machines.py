"""The operator on "another machine": robot graph and operator in two network namespaces.

The namespaces are joined by a veth pair; Fast DDS is limited to UDPv4, so discovery, services,
the action and the status topic must all cross that link. Needs root (CI and the dev machines run
as root): skipped, with the reason in the summary, only for a non-root user; as root a missing
`ip` or a kernel without network namespaces fails the test (a broken machine, not a skip).
"""

from __future__ import annotations

import json
import os
import subprocess

import pytest
from e2e_helpers import wait_for_launcher
from netns import in_namespace, netns_env, two_hosts

from bioplan_safety.ros.processes import find_executable

pytestmark = [pytest.mark.netns,
              pytest.mark.skipif(os.geteuid() != 0, reason='needs root to create network namespaces')]


def _operator(ns, env, *args, timeout=180):
    command = in_namespace(ns, [find_executable('bioplan_executor', 'operator'), '--json', *args])
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=timeout)
    return done.returncode, done.stdout, done.stderr


def test_operator_in_another_namespace_plans_and_executes(tmp_path):
    domain = 100 + os.getpid() % 100
    with two_hosts() as (robot_ns, operator_ns, robot_addr, operator_addr):
        env = dict(os.environ, **netns_env(domain), BIOPLAN_ROOT=str(tmp_path))
        launcher = subprocess.Popen(
            in_namespace(robot_ns, [find_executable('bioplan_executor', 'launch_graph'),
                                    '--log-dir', str(tmp_path / 'logs')]),
            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            wait_for_launcher(launcher, 150.0)

            # Discovery across the link: the operator sees the planner's scenarios.
            code, out, err = _operator(operator_ns, env, 'scenarios')
            assert code == 0, out + err
            scenarios = json.loads(out)
            scenario = next(s for s in scenarios['scenarios'] if s['name'] == scenarios['default_scenario'])

            code, out, err = _operator(operator_ns, env, 'plan', '--start', scenario['start_pose'],
                                       '--goal', scenario['goal_pose'], '--seed', '3')
            assert code == 0, out + err
            plan_id = json.loads(out)['plan_id']
            code, out, err = _operator(operator_ns, env, 'robot-plan', plan_id, '--seed', '3')
            assert code == 0, out + err
            code, out, err = _operator(operator_ns, env, 'execute', plan_id, timeout=300)
            assert code == 0, out + err
            result = json.loads(out)
            assert result['success'] and result['bag_path']
            code, out, err = _operator(operator_ns, env, 'status')
            assert code == 0 and json.loads(out)['state'] in (0, 1)

            # And the operator cannot see the graph from outside both namespaces' link:
            # the host's own namespace has no route to it (UDP only, no shared memory).
            isolated = subprocess.run([find_executable('bioplan_executor', 'operator'), '--timeout', '3',
                                       'scenarios'], env=env, capture_output=True, text=True, timeout=60)
            assert isolated.returncode == 2
        finally:
            launcher.terminate()
            try:
                launcher.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                launcher.kill()
