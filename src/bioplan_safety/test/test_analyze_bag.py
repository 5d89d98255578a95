"""analyze_bag: numbers equal the biomech core's on a known bag; CLI, plots, salvage."""

import json
import subprocess

import numpy as np
import pytest

pytest.importorskip('rclpy')

from rclpy.serialization import serialize_message  # noqa: E402
from trajectory_msgs.msg import JointTrajectoryPoint  # noqa: E402

from bioplan_msgs.msg import (FrankaRobotState, LimbTrajectory, RobotPlan, SafetyStatus,  # noqa: E402
                              ZeroJacobian)
from bioplan_safety import ros_common as rc  # noqa: E402
from bioplan_safety.analyze_bag import analyze  # noqa: E402
from bioplan_safety.biomech import FORCE_MODELS, SafetyLimits, evaluate_reactions, solve_reactions  # noqa: E402
from bioplan_safety.monitor_bench import SyntheticScene  # noqa: E402
from bioplan_safety.processes import find_executable  # noqa: E402
from bioplan_safety.recorder_core import BagWriter  # noqa: E402

MS = 1_000_000
T0 = 1_700_000_000 * 1_000_000_000
N = 120
OVER = range(60, 90)  # samples with an axial push beyond the limits (30 ms)
PUSH = 600.0


@pytest.fixture(scope='module')
def scene():
    return SyntheticScene(model='min_reaction', period=0.2, amplitude_deg=5.0)


def write_known_bag(directory, scene, run_id='known'):
    writer = BagWriter(directory, run_id, chunk_size=8192)
    channels = {topic: writer.add_topic(topic, type_name) for topic, type_name in (
        (rc.ROBOT_PLAN_TOPIC, 'bioplan_msgs/msg/RobotPlan'),
        (rc.LIMB_PLAN_TOPIC, 'bioplan_msgs/msg/LimbTrajectory'),
        (rc.ROBOT_STATE_TOPIC, 'bioplan_msgs/msg/FrankaRobotState'),
        (rc.ZERO_JACOBIAN_TOPIC, 'bioplan_msgs/msg/ZeroJacobian'),
        (rc.SAFETY_STATUS_TOPIC, 'bioplan_msgs/msg/SafetyStatus'))}
    robot_plan = RobotPlan(plan_id='known')
    robot_plan.base_pose.pose = rc.pose_msg(scene.wMb)
    robot_plan.hand_to_grasp = rc.pose_msg(scene.eMg)
    limb_plan = LimbTrajectory(plan_id='known', side='right', force_model='balanced')
    for s in scene.samples[:N:10]:
        limb_plan.trajectory.points.append(JointTrajectoryPoint(positions=list(s.theta)))
    writer.write(channels[rc.ROBOT_PLAN_TOPIC], T0 - 10 * MS, serialize_message(robot_plan))
    writer.write(channels[rc.LIMB_PLAN_TOPIC], T0 - 9 * MS, serialize_message(limb_plan))
    status = SafetyStatus(state=SafetyStatus.STOP, latched=True, reason='test stop')
    status.limits.shoulder_force_max, status.limits.elbow_force_max = 150.0, 400.0
    status.limits.elbow_torque_max, status.limits.warn_fraction = 10.0, 0.8
    status.sample_stamp = rc.ns_to_stamp(T0 + OVER[0] * MS)
    truth = []
    for k in range(N):
        s = scene.samples[k]
        stamp = T0 + k * MS
        tau, wrench = (scene.overloaded_tau(s, PUSH) if k in OVER else (s.tau_J, s.wrench))
        state = FrankaRobotState()
        state.header.stamp = rc.ns_to_stamp(stamp)
        state.measured_joint_state.position = list(s.q)
        state.measured_joint_state.effort = list(tau)
        state.o_t_ee.pose = rc.pose_msg(s.bMe)
        jac = ZeroJacobian()
        jac.header.stamp = rc.ns_to_stamp(stamp)
        jac.q = s.q
        jac.zero_jacobian = s.J.reshape(-1, order='F')
        # the Jacobian arrives first on every other sample: pairing is by stamp, not order
        pair = [(rc.ROBOT_STATE_TOPIC, state), (rc.ZERO_JACOBIAN_TOPIC, jac)]
        for topic, msg in (pair if k % 2 else pair[::-1]):
            writer.write(channels[topic], stamp + 200_000, serialize_message(msg))
        if k == OVER[0]:
            writer.write(channels[rc.SAFETY_STATUS_TOPIC], stamp + 300_000, serialize_message(status))
        truth.append((s.theta, wrench))
    writer.close()
    return writer.directory, truth


def test_numbers_equal_the_core_on_a_known_bag(scene, tmp_path):
    bag, truth = write_known_bag(tmp_path, scene)
    result = analyze(bag, tmp_path / 'out', max_rate=0.0, panda=scene.panda)
    rows = [r for r in result.rows if 'measured_r1' in r]
    assert len(rows) == N
    limits = SafetyLimits()
    arm = scene.arm
    peaks = {m: [0.0, 0.0] for m in FORCE_MODELS}
    for row, (theta, wrench) in zip(rows, truth):
        assert np.allclose([row[f'theta{i}'] for i in range(5)], theta, atol=1e-7)
        assert np.allclose([row[k] for k in ('fx', 'fy', 'fz', 'tx', 'ty', 'tz')], wrench, atol=1e-7)
        # measured == the true (min_reaction + push) forces; null-space pushes keep equilibrium
        true_rx = solve_reactions(arm, theta, 'min_reaction')
        h = true_rx.humerus_axis
        push = PUSH if row['stamp_ns'] - T0 in [k * MS for k in OVER] else 0.0
        assert row['measured_r1'] == pytest.approx(np.linalg.norm(true_rx.shoulder_force + push * h), abs=1e-6)
        assert row['measured_r2'] == pytest.approx(np.linalg.norm(true_rx.elbow_force + push * h), abs=1e-6)
        assert row['measured_residual'] < 1e-6
        for model in FORCE_MODELS:
            rx = solve_reactions(arm, theta, model)
            assert row[f'{model}_r1'] == pytest.approx(np.linalg.norm(rx.shoulder_force), abs=1e-6)
            assert row[f'{model}_r2'] == pytest.approx(np.linalg.norm(rx.elbow_force), abs=1e-6)
            assert row[f'{model}_margin'] == pytest.approx(evaluate_reactions(rx, limits).margin, abs=1e-9)
            peaks[model][0] = max(peaks[model][0], np.linalg.norm(rx.shoulder_force))
            peaks[model][1] = max(peaks[model][1], np.linalg.norm(rx.elbow_force))
    s = result.summary
    for model in FORCE_MODELS:
        assert s['models'][model]['peak_r1']['value'] == pytest.approx(peaks[model][0], abs=1e-6)
        assert s['models'][model]['peak_r2']['value'] == pytest.approx(peaks[model][1], abs=1e-6)
    over = [k for k in OVER]
    # time over limit: the 30 overloaded 1 ms samples
    assert s['measured']['time_over_limit_s'] == pytest.approx(len(over) * 1e-3, abs=1e-9)
    assert s['measured']['min_margin']['value'] < 0 and s['measured']['min_margin']['t'] >= OVER[0] * 1e-3
    assert s['measured']['residual']['max'] < 1e-6
    err = s['measured_vs_predicted']
    assert err['model'] == ['balanced']
    expected = [row['measured_r2'] - row['balanced_r2'] for row in rows]
    assert err['error']['r2']['max_abs'] == pytest.approx(np.max(np.abs(expected)), abs=1e-9)
    assert s['monitor']['first_latched'] == {'state': 'STOP', 'reason': 'test stop'}
    assert s['bag']['complete'] and s['plans'] == ['known']
    for key in ('forces_models_png', 'measured_vs_predicted_png'):
        assert open(result.files[key], 'rb').read(8) == b'\x89PNG\r\n\x1a\n'
    header = open(result.files['samples_csv']).readline().strip().split(',')
    assert 'measured_r2' in header and 'balanced_margin' in header


def test_decimation_keeps_the_stamp_grid(scene, tmp_path):
    bag, _ = write_known_bag(tmp_path, scene)
    result = analyze(bag, tmp_path / 'out', max_rate=100.0, plots=False, panda=scene.panda)
    stamps = [r['stamp_ns'] for r in result.rows]
    assert len(stamps) == 12 and all(b - a == 10 * MS for a, b in zip(stamps, stamps[1:]))


def test_cli_json_and_truncated_bag(scene, tmp_path):
    bag, _ = write_known_bag(tmp_path, scene)
    data = (bag / 'known_0.mcap').read_bytes()
    cut = tmp_path / 'cut'
    cut.mkdir()
    (cut / 'cut_0.mcap').write_bytes(data[: int(len(data) * 0.7)])
    exe = find_executable('bioplan_safety', 'analyze_bag')
    out = subprocess.run([exe, str(cut), '--out', str(tmp_path / 'cli'), '--max-rate', '0', '--json'],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert not summary['bag']['complete'] and 'TRUNCATED' in summary['bag']['report']
    assert 0 < summary['samples']['analysed'] < N
    assert (tmp_path / 'cli' / 'summary.json').exists()
    text = subprocess.run([exe, str(bag), '--out', str(tmp_path / 'cli2'), '--no-plots'],
                          capture_output=True, text=True, timeout=300)
    assert text.returncode == 0 and 'peak r1' in text.stdout and 'intact' in text.stdout
    missing = subprocess.run([exe, str(tmp_path / 'nope'), '--out', str(tmp_path / 'x')],
                             capture_output=True, text=True, timeout=120)
    assert missing.returncode == 2 and 'does not exist' in missing.stderr
