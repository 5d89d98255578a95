"""Population study on a real Ray: rows equal direct plans, a killed worker, a killed driver.

The study command runs as a real process (``python -m bioplan_executor.study.cli``, what
``ros2 run bioplan_executor study`` starts).  The first test uses the embedded default (the
command starts its own local Ray with 2 workers); the others share one Ray cluster that this
module starts (``ray start --head --block``, 2 CPUs) and join it with ``--address``, through its
GCS address or through Ray Client (``ray://``), as a study joins a real cluster.  Planning budgets are generous but the searches stop early (stall batches, TO
iterations), so seeded plans are reproducible and every task takes a fraction of a second.
"""

import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from bioplan_safety.biomech import ArmModel, SafetyLimits

from bioplan_planner.limb_planner import PlannerConfig, plan_limb_path
from bioplan_executor.study.config import load_study
from bioplan_executor.study.store import ResultStore

EXAMPLE = os.path.join(os.path.dirname(__file__), '..', 'config', 'study_example.yaml')
PLANNER = {'mp_time_budget': 10.0, 'to_time_budget': 10.0, 'to_max_iter': 20,
           'stall_batches': 2}


@pytest.fixture
def study_file(tmp_path):
    with open(EXAMPLE, encoding='utf-8') as fh:
        doc = yaml.safe_load(fh)
    doc['planner'] = dict(PLANNER)
    path = tmp_path / 'study.yaml'
    path.write_text(yaml.safe_dump(doc))
    return str(path)


def _cmd(*args):
    return [sys.executable, '-m', 'bioplan_executor.study.cli', *args]


def _run(*args, timeout=240):
    return subprocess.run(_cmd(*args), capture_output=True, text=True, timeout=timeout)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


@pytest.fixture(scope='module')
def cluster(tmp_path_factory):
    """One Ray cluster for the module (``ray start --head --block``, 2 CPUs, a child of this
    process, stopped by its pid): the GCS address and the Ray Client address."""
    gcs, client = _free_port(), _free_port()
    log = tmp_path_factory.mktemp('ray') / 'ray_start.log'
    ray_bin = os.path.join(os.path.dirname(sys.executable), 'ray')
    proc = subprocess.Popen([ray_bin, 'start', '--head', '--block', f'--port={gcs}',
                             f'--ray-client-server-port={client}', '--num-cpus=2',
                             '--include-dashboard=false', '--disable-usage-stats'],
                            stdout=open(log, 'w'), stderr=subprocess.STDOUT,
                            env={**os.environ, 'OPENBLAS_NUM_THREADS': '1'})
    deadline = time.monotonic() + 90
    while True:
        try:
            socket.create_connection(('127.0.0.1', client), 1.0).close()
            break
        except OSError:
            assert proc.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.3)
    yield {'gcs': f'127.0.0.1:{gcs}', 'client': f'ray://127.0.0.1:{client}'}
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=10)
    # `ray start` leaves its address for a later `ray.init()`: remove it if it names ours
    marker = '/tmp/ray/ray_current_cluster'
    try:
        with open(marker, encoding='utf-8') as fh:
            if fh.read().strip().endswith(f':{gcs}'):
                os.remove(marker)
    except OSError:
        pass


def test_first_tasks_on_a_local_ray_equal_the_same_plans_made_directly(tmp_path, study_file):
    out = str(tmp_path / 'out')
    r = _run('--config', study_file, '--out', out, '--workers', '2', '--tasks', '6')
    assert r.returncode == 0, r.stdout + r.stderr
    assert 'local Ray (2 CPUs' in r.stdout
    rows = ResultStore(out).read().to_pylist()
    assert [x['task_id'] for x in rows] == list(range(6))
    tasks = load_study(study_file).tasks()[:6]
    assert len({x['worker_pid'] for x in rows} - {os.getpid()}) >= 1
    for row, t in zip(rows, tasks):
        # the same plan, made here directly with the planner's own entry point
        arm = ArmModel.from_anthropometry(t['body_mass_kg'], t['height_m'], t['sex'], 'right')
        cfg = PlannerConfig(force_model=t['force_model'],
                            limits=SafetyLimits(t['shoulder_force_max'], t['elbow_force_max'],
                                                t['elbow_torque_max']), **PLANNER)
        direct = plan_limb_path(arm, t['start'], t['goal'], cfg, seed=t['seed'])
        assert row['key'] == t['key'] and row['success'] and row['error_code'] == 'SUCCESS'
        assert row['upper_mass_kg'] == pytest.approx(arm.upper_mass, rel=1e-12)
        for col, val in (('mp_pos_len_m', direct.mp.position_length),
                         ('mp_ori_len_rad', direct.mp.orientation_length),
                         ('to_pos_len_m', direct.to.position_length),
                         ('to_ori_len_rad', direct.to.orientation_length),
                         ('to_cost', direct.to.cost), ('lower_bound', direct.lower_bound),
                         ('min_force_margin', direct.min_force_margin),
                         ('min_clearance_m', direct.min_clearance)):
            assert row[col] == pytest.approx(val, rel=1e-9, abs=1e-12), (t['key'], col)
        assert row['to_status'] == direct.to_status
        assert row['recheck_valid'] is True and row['host']


def _descendants_running_study_tasks():
    """(pid, task_id) of Ray workers under this process whose title names a study task."""
    me = os.getpid()
    out = []
    for d in os.listdir('/proc'):
        if not d.isdigit():
            continue
        try:
            with open(f'/proc/{d}/cmdline', 'rb') as fh:
                title = fh.read().replace(b'\0', b' ').decode(errors='replace').strip()
            if not title.startswith('ray::study_task '):
                continue
            pid, ppid = int(d), int(d)
            while ppid > 1 and ppid != me:    # only workers of this module's Ray
                with open(f'/proc/{ppid}/stat') as fh:
                    ppid = int(fh.read().rsplit(')', 1)[1].split()[1])
            if ppid == me:
                out.append((pid, int(title.split()[1])))
        except (OSError, ValueError, IndexError):
            continue
    return out


def test_a_worker_killed_mid_study_reruns_its_task_without_losing_or_duplicating_a_row(
        tmp_path, study_file, cluster):
    out = str(tmp_path / 'out')
    n = 12
    proc = subprocess.Popen(_cmd('--config', study_file, '--out', out, '--address', cluster['gcs'],
                                 '--tasks', str(n)),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    kills = []
    deadline = time.monotonic() + 150
    while proc.poll() is None and len(kills) < 2 and time.monotonic() < deadline:
        for pid, tid in _descendants_running_study_tasks():
            if tid not in {k[1] for k in kills} and tid >= 2 * len(kills):
                os.kill(pid, signal.SIGKILL)
                kills.append((pid, tid))
                break
        time.sleep(0.05)
    text, _ = proc.communicate(timeout=200)
    assert proc.returncode == 0, text
    assert kills, 'no study task seen running'
    table = ResultStore(out).read()
    rows = {r['task_id']: r for r in table.to_pylist()}
    assert sorted(rows) == list(range(n))
    raw = pq.read_table(os.path.join(out, 'results.parquet')).column('task_id').to_pylist()
    assert sorted(raw) == list(range(n))          # exactly once each, in the file itself
    assert all(r['success'] for r in rows.values())
    # a killed worker wrote no row; its task was re-run by another worker
    rerun = [tid for pid, tid in kills if rows[tid]['worker_pid'] != pid]
    assert rerun, f'every kill {kills} missed its task'
    killed = {pid for pid, _ in kills}
    assert all(rows[tid]['worker_pid'] not in killed for tid in rerun)


def test_resume_after_the_driver_is_killed_finishes_only_the_missing_tasks(
        tmp_path, study_file, cluster):
    out = str(tmp_path / 'out')
    n = 16
    args = ('--config', study_file, '--out', out, '--address', cluster['gcs'], '--tasks', str(n))
    proc = subprocess.Popen(_cmd(*args), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    store = ResultStore(out)
    deadline = time.monotonic() + 150
    while time.monotonic() < deadline and proc.poll() is None:
        if store.exists() and len(store.done_ids()) >= 4:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    before = {r['task_id']: r['finished_at'] for r in store.read().to_pylist()}
    assert 4 <= len(before) < n, before
    assert not os.path.exists(os.path.join(out, 'results.parquet'))   # killed before compaction
    t_kill = time.time()

    r = _run(*args, '--resume')
    assert r.returncode == 0, r.stdout + r.stderr
    assert f'{len(before)} done, {n - len(before)} to run' in r.stdout
    after = {x['task_id']: x for x in store.read().to_pylist()}
    assert sorted(after) == list(range(n))
    for tid, t in before.items():          # finished rows kept, not re-run
        assert after[tid]['finished_at'] == t
    for tid in set(after) - set(before):   # the missing ones ran in the resumed study
        assert after[tid]['finished_at'] > t_kill
    raw = pq.read_table(os.path.join(out, 'results.parquet')).column('task_id').to_pylist()
    assert sorted(raw) == list(range(n))
    assert store.part_files() == []
    # a second resume has nothing left to do
    r2 = _run(*args, '--resume')
    assert r2.returncode == 0 and f'{n} done, 0 to run' in r2.stdout
    # the same directory with another study is refused before anything runs
    other = tmp_path / 'other.yaml'
    doc = yaml.safe_load(open(study_file))
    doc['seeds'] = 2
    other.write_text(yaml.safe_dump(doc))
    r3 = _run('--config', str(other), '--out', out, '--address', cluster['gcs'], '--resume')
    assert r3.returncode == 2 and 'defines other tasks' in r3.stderr
    assert np.all(np.diff(sorted(raw)) == 1)


def test_joining_through_ray_client_gives_the_same_rows(tmp_path, study_file, cluster):
    """``--address ray://HOST:PORT``: the driver talks to the cluster through Ray Client."""
    a, b = str(tmp_path / 'a'), str(tmp_path / 'b')
    r = _run('--config', study_file, '--out', a, '--address', cluster['client'], '--tasks', '3')
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"on {cluster['client']} Ray" in r.stdout
    r = _run('--config', study_file, '--out', b, '--address', cluster['gcs'], '--tasks', '3')
    assert r.returncode == 0, r.stdout + r.stderr
    ra, rb = ResultStore(a).read().to_pylist(), ResultStore(b).read().to_pylist()
    assert [x['task_id'] for x in ra] == [0, 1, 2]
    for x, y in zip(ra, rb):
        assert x['success'] and y['success']
        for col in ('to_pos_len_m', 'to_ori_len_rad', 'mp_cost', 'min_force_margin'):
            assert x[col] == pytest.approx(y[col], rel=1e-9), col
