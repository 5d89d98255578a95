"""analyze_bag: numbers equal the biomech core's on a known bag; CLI, plots, salvage."""

import json
import subprocess

import numpy as np
import pytest

from bioplan_safety.bags.analyze import analyze
from bioplan_safety.biomech import FORCE_MODELS, SafetyLimits, evaluate_reactions, solve_reactions
from bioplan_safety.bench.monitor import SyntheticScene, write_scene_bag
from bioplan_safety.ros.processes import find_executable

MS = 1_000_000
T0 = 1_700_000_000 * 1_000_000_000
N = 120
OVER = range(60, 90)  # samples with an axial push beyond the limits (30 ms)
PUSH = 600.0


@pytest.fixture(scope='module')
def scene():
    return SyntheticScene(model='min_reaction', period=0.2, amplitude_deg=5.0)


def write_known_bag(directory, scene, run_id='known', legacy_cdr=False):
    return write_scene_bag(directory, scene, run_id, samples=N, overload=OVER, push=PUSH,
                           plan_model='balanced', t0_ns=T0, status_at=OVER[0],
                           legacy_cdr=legacy_cdr)


# legacy: a bag as recorded before issue 12 (rclpy's buffers: slack, stray padding)
@pytest.mark.parametrize('legacy_cdr', [False, True], ids=['canonical', 'legacy'])
def test_numbers_equal_the_core_on_a_known_bag(scene, tmp_path, legacy_cdr):
    bag, truth = write_known_bag(tmp_path, scene, legacy_cdr=legacy_cdr)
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
    # per model: the same statistics, independently recomputed (which model fits best is the
    # end-to-end test's question: here 600 N pushes dominate every rms)
    for model in FORCE_MODELS:
        d = np.array([row['measured_r1'] - row[f'{model}_r1'] for row in rows])
        e = s['measured_vs_models'][model]['r1']
        assert e['rms'] == pytest.approx(np.sqrt(np.mean(d ** 2)), abs=1e-9)
        assert e['p99_abs'] == pytest.approx(np.percentile(np.abs(d), 99.0), abs=1e-9)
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


@pytest.mark.parametrize('legacy_cdr', [False, True], ids=['canonical', 'legacy'])
def test_cli_json_and_truncated_bag(scene, tmp_path, legacy_cdr):
    bag, _ = write_known_bag(tmp_path, scene, legacy_cdr=legacy_cdr)
    data = (bag / 'known_0.mcap').read_bytes()
    cut = tmp_path / 'cut'
    cut.mkdir()
    (cut / "cut_0.mcap").write_bytes(data[: int(len(data) * 0.5)])  # (statuses grew: 0.7 kept every sample)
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
