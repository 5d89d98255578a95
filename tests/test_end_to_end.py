"""The product as a user meets it: the whole graph, the operator's calls, the bag, the analysis."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from e2e_helpers import joint_speeds, plan_default, read_bag, wait_for_launcher

from bioplan_msgs.msg import ErrorCodes, SafetyStatus
from bioplan_safety.ros.processes import find_executable


# A full real-time run on a shared 2-core VM: repeated (twice at most) when a host stall hits it.
@pytest.mark.realtime
def test_plan_execute_record_analyse(graph, operator, tmp_path):
    plan, robot = plan_default(operator, seed=2)
    limb = plan.trajectory
    assert len(limb.trajectory.points) >= 2
    assert limb.to_position_length + limb.to_orientation_length <= \
        limb.mp_position_length + limb.mp_orientation_length + 1e-9
    assert limb.min_force_margin > 0.0

    feedback = []
    outcome = operator.execute(plan.plan_id, record=True, on_feedback=feedback.append)
    assert outcome.accepted
    result = outcome.result
    assert result.success, f'{result.error_code}: {result.message}'
    assert result.error_code == ErrorCodes.SUCCESS
    assert result.final_safety_state in (SafetyStatus.OK, SafetyStatus.WARN)
    assert result.min_margin > 0.0
    progress = [f.progress for f in feedback]
    assert len(progress) >= 3 and progress[-1] >= 0.95
    assert all(b >= a - 1e-6 for a, b in zip(progress, progress[1:])), 'progress went backwards'

    # The bag holds the run: 1 kHz state, the plans, the command, the monitor's statuses.
    messages = read_bag(result.bag_path)
    topics = {}
    for topic, _, msg in messages:
        topics.setdefault(topic, []).append(msg)
    for required in ('/panda/robot_state', '/panda/zero_jacobian', '/bioplan/safety_status',
                     '/bioplan/limb_plan', '/bioplan/robot_plan', '/panda_arm_controller/joint_trajectory'):
        assert topics.get(required), f'{required} missing from the bag'
    assert topics['/bioplan/limb_plan'][-1].plan_id == plan.plan_id
    assert len(topics['/panda/robot_state']) >= 0.8 * 1000 * result.duration
    # The robot moved, and came to rest at the end.
    speeds = joint_speeds(topics['/panda/robot_state'])
    assert speeds.max() > 1e-3
    final_q = np.array(topics['/panda/robot_state'][-1].measured_joint_state.position)
    planned_q = np.array(robot.robot_plan.joint_trajectory.points[-1].positions)
    assert np.max(np.abs(final_q - planned_q)) < 0.02

    out = tmp_path / 'analysis'
    done = subprocess.run([find_executable('bioplan_safety', 'analyze_bag'), result.bag_path,
                           '--out', str(out), '--json'], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert (out / 'summary.json').exists()
    assert summary['bag']['complete']
    assert summary['topics']['/panda/robot_state'] == len(topics['/panda/robot_state'])
    # The recorded run stayed within the limits, as the live monitor said.
    assert summary['measured']['time_over_limit_s'] == 0.0
    assert summary['measured']['min_margin']['value'] > 0.0
    assert list(out.glob('*.png')) and list(out.glob('*.csv'))
    # Physics through the whole pipeline (driver torques -> monitor's wrench and limb IK ->
    # measured mode): the measured reactions are the mock arm's true ones, on the ground before
    # lift-off and in the air, up to sensor noise; and the analysis names that model as the fit.
    true_model = _true_arm_model(graph.params_file)
    fit = summary['measured_vs_models'][true_model]
    for q in ('r1', 'r2'):
        assert fit[q]['rms'] < 1.5, (q, fit[q])
        assert fit[q]['p99_abs'] < 3.0, (q, fit[q])
    others = {m: e['r1']['rms'] + e['r2']['rms'] for m, e in summary['measured_vs_models'].items()}
    assert min(others, key=others.get) == true_model, others


def _true_arm_model(params_file: str) -> str:
    """The mock driver's "true" distribution model: the launcher's parameters or the default."""
    import yaml
    from bioplan_executor.driver import LoadParams
    with open(params_file) as stream:
        params = (yaml.safe_load(stream).get('mock_franka_driver') or {}).get('ros__parameters') or {}
    return params.get('load', {}).get('model') or params.get('load.model') or LoadParams().model


@pytest.mark.realtime
def test_operator_command_line(graph, tmp_path):
    operator = find_executable('bioplan_executor', 'operator')
    listing = subprocess.run([operator, '--json', 'scenarios'], capture_output=True, text=True, timeout=60)
    assert listing.returncode == 0, listing.stderr
    data = json.loads(listing.stdout)
    assert data['success'] and data['default_scenario'] in [s['name'] for s in data['scenarios']]
    pose_names = [p['name'] for p in data['poses']]

    bad = subprocess.run([operator, 'plan', '--start', pose_names[0], '--goal', 'no_such_pose'],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 1
    assert 'UNKNOWN_POSE' in bad.stdout

    scenario = next(s for s in data['scenarios'] if s['name'] == data['default_scenario'])
    planned = subprocess.run([operator, '--json', 'plan', '--start', scenario['start_pose'],
                              '--goal', scenario['goal_pose'], '--seed', '4'],
                             capture_output=True, text=True, timeout=120)
    assert planned.returncode == 0, planned.stdout + planned.stderr
    plan_id = json.loads(planned.stdout)['plan_id']
    robot = subprocess.run([operator, 'robot-plan', plan_id, '--seed', '4'], capture_output=True,
                           text=True, timeout=120)
    assert robot.returncode == 0, robot.stdout + robot.stderr
    assert 'base at' in robot.stdout

    dry = subprocess.run([operator, '--json', 'execute', plan_id, '--dry-run', '--no-record'],
                         capture_output=True, text=True, timeout=120)
    assert dry.returncode == 0, dry.stdout + dry.stderr
    assert json.loads(dry.stdout)['success'] is True

    status = subprocess.run([operator, '--json', 'status'], capture_output=True, text=True, timeout=60)
    assert status.returncode == 0
    assert json.loads(status.stdout)['state'] in (SafetyStatus.OK, SafetyStatus.WARN)

    stop = subprocess.run([operator, 'stop'], capture_output=True, text=True, timeout=60)
    assert stop.returncode == 0
    latched = subprocess.run([operator, '--json', 'status'], capture_output=True, text=True, timeout=60)
    assert json.loads(latched.stdout)['state'] == SafetyStatus.STOP
    refused = subprocess.run([operator, '--json', 'execute', plan_id, '--no-record'],
                             capture_output=True, text=True, timeout=120)
    assert refused.returncode == 1
    assert json.loads(refused.stdout)['error_code'] == ErrorCodes.SAFETY_STOP
    reset = subprocess.run([operator, 'reset'], capture_output=True, text=True, timeout=60)
    assert reset.returncode == 0


def test_launcher_reports_a_dead_node(tmp_path, monkeypatch):
    """A node that dies is named with how it died, and the rest of the graph is stopped."""
    from bioplan_executor.launcher import Graph
    monkeypatch.setenv('BIOPLAN_ROOT', str(tmp_path))
    running = Graph(log_dir=tmp_path / 'logs', nodes=['mock_franka_driver', 'safety_monitor'])
    running.start()
    try:
        assert not running.wait_ready(timeout=90.0)
        running.processes['mock_franka_driver'].kill()
        deaths = running.dead_nodes()
        assert [d.name for d in deaths] == ['mock_franka_driver']
        assert 'SIGKILL' in deaths[0].description
    finally:
        outcome = running.stop()
    assert set(outcome) == {'mock_franka_driver', 'safety_monitor'}
    assert not any(p.alive() for p in running.processes.values())


def test_launch_graph_sigterm_leaves_no_orphans(tmp_path):
    """`launch_graph` starts every node, says ready, and on SIGTERM stops them all cleanly."""
    import os
    import signal

    import psutil

    env = dict(os.environ, BIOPLAN_ROOT=str(tmp_path))
    launcher = subprocess.Popen([find_executable('bioplan_executor', 'launch_graph'),
                                 '--log-dir', str(tmp_path / 'logs')], stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True, env=env)
    try:
        lines = wait_for_launcher(launcher, 120.0)
        children = psutil.Process(launcher.pid).children(recursive=True)
        assert len(children) >= 5
        launcher.send_signal(signal.SIGTERM)
        rest, _ = launcher.communicate(timeout=60)
        lines.append(rest)
        assert launcher.returncode == 0, ''.join(lines)
        assert 'stopped:' in rest
        gone, alive = psutil.wait_procs(children, timeout=5)
        assert not alive, f'orphans: {alive}'
        for name in ('mock_franka_driver', 'safety_monitor', 'recorder', 'planner', 'executor'):
            assert (tmp_path / 'logs' / f'{name}.log').exists()
    finally:
        if launcher.poll() is None:
            launcher.kill()


def test_every_node_parameter_is_described(graph, ros_node):
    """What `ros2 param describe` shows an operator: every parameter of every node has a
    description, and every number the monitor and the recorder take has its admissible range."""
    from rcl_interfaces.msg import ParameterType
    from rcl_interfaces.srv import DescribeParameters, ListParameters
    from bioplan_safety.ros.services import call_service
    builtin = {'use_sim_time', 'start_type_description_service'}
    numeric = (ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_INTEGER)
    for node in graph.processes:
        names = call_service(ros_node, ListParameters, f'/{node}/list_parameters',
                             ListParameters.Request(), timeout=20.0, retries=2).result.names
        names = [n for n in names if n not in builtin]
        assert names, node
        described = call_service(ros_node, DescribeParameters, f'/{node}/describe_parameters',
                                 DescribeParameters.Request(names=names), timeout=20.0,
                                 retries=2).descriptors
        assert [d.description for d in described if not d.description.strip()] == [], node
        if node in ('safety_monitor', 'recorder'):
            unbounded = [d.name for d in described if d.type in numeric
                         and not (d.floating_point_range or d.integer_range)]
            assert unbounded == [], (node, unbounded)
