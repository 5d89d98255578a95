"""Population study without Ray: the study file, bad input (exit 2), the store, tasks, the report.

The Ray engine is tested in test_study_ray.py.
"""

import json
import os
import socket
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from bioplan_executor.study import cli
from bioplan_executor.study.config import (DEFAULT_REFERENCE, StudyError, load_study, parse_study,
                                          percentile_value)
from bioplan_executor.study.report import build_report
from bioplan_executor.study.store import ResultStore
from bioplan_executor.study.task import run_task

EXAMPLE = os.path.join(os.path.dirname(__file__), '..', 'config', 'study_example.yaml')


def _doc(**changes):
    with open(EXAMPLE, encoding='utf-8') as fh:
        doc = yaml.safe_load(fh)
    doc.update(changes)
    return doc


def test_example_study_expands_to_about_200_distinct_tasks():
    s = load_study(EXAMPLE)
    tasks = s.tasks()
    assert s.n_tasks == len(tasks) == 216
    assert [t['task_id'] for t in tasks] == list(range(216))
    assert len({t['key'] for t in tasks}) == 216
    # the product: every combination once
    combos = {(t['sex'], t['mass_percentile'], t['height_percentile'], t['scenario'],
               t['force_model'], t['limits'], t['seed']) for t in tasks}
    assert len(combos) == 216
    assert s.fingerprint() == load_study(EXAMPLE).fingerprint()
    other = parse_study(_doc(seeds=2), source=EXAMPLE)
    assert other.fingerprint() != s.fingerprint()


def test_percentiles_follow_the_reference_distributions():
    for sex, ref in DEFAULT_REFERENCE.items():
        assert percentile_value(sex, 'height', 50, DEFAULT_REFERENCE) == pytest.approx(
            ref['height_mean'])
        # height is normal: P84.13 is one sd above the mean
        assert percentile_value(sex, 'height', 84.1345, DEFAULT_REFERENCE) == pytest.approx(
            ref['height_mean'] + ref['height_sd'], abs=1e-4)
        # body mass is log-normal with the given mean and sd (mid-point rule over percentiles)
        p = np.linspace(0.005, 99.995, 10000)
        m = np.array([percentile_value(sex, 'mass', x, DEFAULT_REFERENCE) for x in p])
        assert np.all(np.diff(m) > 0)
        assert m.mean() == pytest.approx(ref['mass_mean'], rel=2e-3)
        assert m.std() == pytest.approx(ref['mass_sd'], rel=2e-2)
        # right-skewed: the median is below the mean
        assert percentile_value(sex, 'mass', 50, DEFAULT_REFERENCE) < ref['mass_mean']


def test_explicit_grids_and_the_arm_of_a_task():
    s = parse_study(_doc(population={'sexes': ['female'], 'body_mass': {'values': [55, 95]},
                                     'height': {'values': [1.6]}}))
    assert [(p.body_mass, p.height, p.mass_percentile) for p in s.people] == [
        (55.0, 1.6, None), (95.0, 1.6, None)]
    from bioplan_executor.study.task import make_arm
    t = s.tasks()
    light = make_arm(t[0])
    heavy = make_arm(next(x for x in t if x['body_mass_kg'] == 95.0))
    # de Leva: segment masses linear in body mass, lengths in height only
    assert heavy.upper_mass / light.upper_mass == pytest.approx(95 / 55)
    assert heavy.upper_length == pytest.approx(light.upper_length)


@pytest.mark.parametrize('change, needle', [
    ({'scenarios': ['no_such_scenario']}, "unknown scenario 'no_such_scenario'"),
    ({'force_models': ['balanced', 'fancy']}, "unknown force model 'fancy'"),
    ({'colour': 'red'}, 'unknown field colour'),
    ({'planner': {'mp_budget': 1}}, 'unknown field planner.mp_budget'),
    ({'population': {'sexes': ['male'], 'body_mass': {'values': []},
                     'height': {'percentiles': [50]}}}, 'empty population'),
    ({'population': {'sexes': [], 'body_mass': {'values': [70]},
                     'height': {'percentiles': [50]}}}, 'empty population'),
    ({'seeds': -1}, 'seeds must be a count >= 1, got -1'),
    ({'limits': {'paper': {'shoulder_force_max': -3}}}, 'limits.paper'),
    ({'population': {'body_mass': {'percentiles': [0]}, 'height': {'percentiles': [50]}}},
     'not in (0, 100)'),
])
def test_bad_study_is_one_clear_line_and_exit_2_before_anything(tmp_path, capsys, change,
                                                                 needle):
    with pytest.raises(StudyError, match=None) as exc:
        parse_study(_doc(**change), source=EXAMPLE)
    assert needle in str(exc.value)
    cfg = tmp_path / 'study.yaml'
    cfg.write_text(yaml.safe_dump(_doc(**change)))
    out = tmp_path / 'out'
    rc = cli.main(['--config', str(cfg), '--out', str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count('\n') == 1 and needle in err and err.startswith('study: ')
    assert not out.exists()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


@pytest.mark.parametrize('address', ['ray://127.0.0.1:{port}', '127.0.0.1:{port}', 'nonsense'])
def test_unreachable_address_is_exit_2_before_any_task(tmp_path, capsys, address):
    out = tmp_path / 'out'
    rc = cli.main(['--config', EXAMPLE, '--out', str(out),
                   '--address', address.format(port=_free_port())])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count('\n') == 1 and '--address' in err
    assert not (out / 'study.json').exists()


def test_bad_options_and_directories_are_exit_2(tmp_path, capsys):
    assert cli.main(['--config', EXAMPLE, '--out', str(tmp_path / 'a'), '--workers', '0']) == 2
    assert '--workers must be >= 1' in capsys.readouterr().err
    assert cli.main(['--config', EXAMPLE, '--out', str(tmp_path / 'b'), '--resume']) == 2
    assert 'no study in' in capsys.readouterr().err
    assert cli.main(['--config', str(tmp_path / 'missing.yaml'), '--out', str(tmp_path)]) == 2
    assert 'cannot read the study file' in capsys.readouterr().err
    assert cli.main(['report', str(tmp_path / 'nothing')]) == 2


def _row(tid, **kw):
    from bioplan_executor.study.task import ROW_FIELDS
    r = {k: None for k in ROW_FIELDS}
    r.update(task_id=tid, key=f'k{tid}', success=True, limb_success=True, robot_enabled=False)
    r.update(kw)
    return r


def test_store_appends_atomically_dedupes_and_compacts(tmp_path):
    st = ResultStore(str(tmp_path))
    st.create({'fingerprint': 'x', 'n_tasks': 5}, 'name: t\n')
    st.append([_row(0), _row(1)])
    st.append([_row(2)])
    # a half-written part (killed mid-write) is ignored
    (tmp_path / 'parts' / 'part-dead-000001.parquet.tmp').write_bytes(b'PAR1garbage')
    assert st.done_ids() == {0, 1, 2}
    st.compact()
    assert st.part_files() == []
    # a crash after compaction but before the parts were removed: no duplicate on reading
    st2 = ResultStore(str(tmp_path))
    st2.append([_row(2, message='dup'), _row(3)])
    t = st2.read()
    assert t.column('task_id').to_pylist() == [0, 1, 2, 3]
    assert t.column('message').to_pylist()[2] is None   # the first row of task 2 is kept
    st2.compact()
    raw = pq.read_table(str(tmp_path / 'results.parquet'))
    assert raw.column('task_id').to_pylist() == [0, 1, 2, 3]


def _small_study(tmp_path):
    doc = _doc(population={'sexes': ['male'], 'body_mass': {'values': [60.0, 120.0]},
                           'height': {'values': [1.75]}},
               scenarios=['rest_to_raised_vertical'],
               planner={'mp_time_budget': 5.0, 'to_time_budget': 5.0, 'to_max_iter': 20})
    return parse_study(doc, source=EXAMPLE)


def test_task_rows_name_the_tightest_constraint_and_the_report_matches_the_parquet(tmp_path):
    s = _small_study(tmp_path)
    st = ResultStore(str(tmp_path / 'study'))
    st.create({'name': 'small', 'fingerprint': s.fingerprint(), 'n_tasks': s.n_tasks,
               'scenarios': list(s.scenarios), 'force_models': s.force_models,
               'limits': s.limits}, None)
    rows = [run_task(t, s.settings()) for t in s.tasks()]
    st.append(rows[:3])
    st.append(rows[3:])
    by = {(r['body_mass_kg'], r['force_model'], r['limits']): r for r in rows}
    for model in ('balanced', 'min_reaction'):
        ok = by[(60.0, model, 'paper')]
        assert ok['success'] and ok['recheck_valid'] and ok['error_code'] == 'SUCCESS'
        assert ok['tightest'] == 'shoulder_force' and 0 < ok['min_force_margin'] < 1
        assert ok['to_pos_len_m'] <= ok['mp_pos_len_m'] + 1e-9 or ok['to_cost'] <= ok['mp_cost']
        # 120 kg under the injured-shoulder limit: the raised goal itself is over the limit
        bad = by[(120.0, model, 'injured')]
        assert not bad['success'] and bad['error_code'] == 'GOAL_INVALID'
        assert bad['tightest'] == 'shoulder_force'
        # margins scale with the segment masses: the heavier arm has the smaller margin
        assert by[(120.0, model, 'paper')]['min_force_margin'] < ok['min_force_margin']

    rep = build_report(st.dir)
    rdir = os.path.join(st.dir, 'report')
    for name in rep['files']:
        p = os.path.join(rdir, name)
        assert os.path.getsize(p) > 100, name
    png = os.path.join(rdir, 'heatmap_injured_male.png')
    with open(png, 'rb') as fh:
        assert fh.read(8) == b'\x89PNG\r\n\x1a\n'
    # numbers of the report against the Parquet, recomputed here from the file
    table = pq.read_table(os.path.join(st.dir, 'parts')).to_pylist()
    assert len(table) == s.n_tasks
    for g in rep['groups']:
        rs = [r for r in table if all(r[k] == g[k] for k in
                                      ('limits', 'sex', 'scenario', 'force_model'))]
        ok = [r for r in rs if r['success']]
        assert g['tasks'] == len(rs) and g['successes'] == len(ok)
        assert g['success_rate'] == pytest.approx(len(ok) / len(rs))
        if ok:
            assert g['min_margin'] == pytest.approx(min(r['min_force_margin'] for r in ok))
        else:
            assert g['min_margin'] is None
    for c in rep['cells']:
        rs = [r for r in table if r['body_mass_kg'] == c['body_mass_kg']
              and r['force_model'] == c['force_model'] and r['limits'] == c['limits']]
        assert c['successes'] == sum(r['success'] for r in rs)
    injured = [g for g in rep['groups'] if g['limits'] == 'injured']
    assert all(g['success_rate'] == 0.5 and g['fail_shoulder_force'] == 1 for g in injured)
    # the CSV says the same as the JSON
    import csv
    with open(os.path.join(rdir, 'summary.csv'), encoding='utf-8') as fh:
        csv_rows = list(csv.DictReader(fh))
    assert [float(r['success_rate']) for r in csv_rows] == [g['success_rate']
                                                           for g in rep['groups']]
    assert json.load(open(os.path.join(rdir, 'report.json')))['n_rows'] == s.n_tasks


def test_robot_side_rows_match_the_robot_planner_called_directly():
    """Optional stage 3 (base sampling + Panda IK) on the planned limb path of the task."""
    doc = _doc(population={'sexes': ['male'], 'body_mass': {'values': [180.0]},
                           'height': {'values': [1.75]}},
               scenarios=['rest_to_raised_vertical'], force_models=['balanced'],
               limits={'paper': {}}, robot={'enabled': True, 'max_samples': 50,
                                            'time_budget': 20.0},
               planner={'mp_time_budget': 5.0, 'to_time_budget': 5.0, 'to_max_iter': 20})
    s = parse_study(doc, source=EXAMPLE)
    (task,) = s.tasks()
    row = run_task(task, s.settings())
    assert row['robot_enabled'] and row['limb_success']
    from bioplan_executor.robot.planner import RobotPlanner
    from bioplan_executor.study.task import make_arm, planner_config
    from bioplan_planner.limb_planner import plan_limb_path
    arm = make_arm(task)
    limb = plan_limb_path(arm, task['start'], task['goal'], planner_config(task, s.settings()),
                          seed=task['seed'])
    direct = RobotPlanner().plan_limb(arm, limb.path, seed=task['seed'], max_samples=50,
                                      time_budget=20.0)
    assert row['robot_success'] is True and row['success'] is True
    assert row['robot_error_code'] == 'SUCCESS'
    assert row['robot_samples'] == direct.samples_tried
    assert row['robot_ik_error_m'] == pytest.approx(direct.max_ik_position_error, rel=1e-9)
    assert row['robot_ik_error_m'] < 1e-3


def test_the_study_needs_no_ros():
    """The study's science and engine import no rclpy (they run on plain Ray workers)."""
    code = ('import sys\n'
            'import bioplan_executor.study.cli, bioplan_executor.study.engine, '
            'bioplan_executor.study.report, bioplan_executor.study.bench\n'
            'from bioplan_executor.study.task import run_task\n'
            'bad = [m for m in sys.modules if m.split(".")[0] in ("rclpy", "rcl_interfaces", '
            '"bioplan_msgs")]\n'
            'print(bad)\n'
            'sys.exit(1 if bad else 0)\n')
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
