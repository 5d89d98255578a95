"""``study_bench``: study throughput on Ray with 1 and 2 local workers against direct planning.

Usage::

    study_bench [--json FILE] [--config STUDY.yaml] [--tasks N] [--workers 1,2]

The same N tasks (every k-th task of the study, so all scenarios, models and limits appear) run,
in one process run:

1. directly in this process, one after the other (:func:`task.run_task`, the function a Ray
   worker runs): the baseline;
2. on a fresh local Ray with 1 worker, then with 2 (``ray.init(num_cpus=W)``), through the
   study's own engine (:func:`engine.run_tasks`) and store (a Parquet part per finished batch,
   in a temporary directory), after a warm-up of one task per worker (a new worker imports the
   planning stack once; that start-up is reported separately, as is ``ray.init``).

Figures: tasks/s of each; the scaling ratio (2 workers / 1 worker; aim >= 1.8); the overhead per
task of 1 Ray worker against the direct loop, (wall_ray1 - wall_direct) / wall_direct (aim
<= 10 %); the mean task time inside the workers (the planning itself), so a slower machine
phase shows as slower tasks, not as overhead.  Benchmarks are not tests: no pass/fail.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time

__all__ = ['main', 'run_bench']

_DEFAULT_CONFIG = os.path.join(os.path.dirname(__file__), '..', '..', 'config',
                               'study_example.yaml')


def _default_config() -> str:
    try:
        from ament_index_python.packages import get_package_share_directory
        return os.path.join(get_package_share_directory('bioplan_executor'), 'config',
                            'study_example.yaml')
    except Exception:
        return os.path.abspath(_DEFAULT_CONFIG)


def _load() -> tuple:
    return os.getloadavg() if hasattr(os, 'getloadavg') else (None, None, None)


def _direct(tasks, settings) -> dict:
    from bioplan_executor.study.task import run_task
    t0 = time.perf_counter()
    rows = [run_task(t, settings) for t in tasks]
    wall = time.perf_counter() - t0
    return {'wall_s': wall, 'tasks_per_s': len(rows) / wall,
            'mean_task_s': sum(r['task_time_s'] for r in rows) / len(rows),
            'successes': sum(1 for r in rows if r['success']), 'load_avg': list(_load())}


def _ray(tasks, warmup, settings, workers: int, max_retries: int) -> dict:
    import ray
    from bioplan_executor.study.engine import connect, run_tasks
    from bioplan_executor.study.store import ResultStore
    t0 = time.perf_counter()
    connect(None, workers)
    t_init = time.perf_counter() - t0
    try:
        with tempfile.TemporaryDirectory(prefix='study_bench_') as tmp:
            store = ResultStore(tmp)
            t1 = time.perf_counter()
            run_tasks(warmup, settings, lambda rows: None, 2 * workers, max_retries)
            t_warm = time.perf_counter() - t1
            rows = []

            def keep(batch):
                rows.extend(batch)
                store.append(batch)
            t2 = time.perf_counter()
            lost = run_tasks(tasks, settings, keep, 2 * workers, max_retries)
            wall = time.perf_counter() - t2
    finally:
        ray.shutdown()
    return {'workers': workers, 'wall_s': wall, 'tasks_per_s': len(rows) / wall,
            'mean_task_s': sum(r['task_time_s'] for r in rows) / max(1, len(rows)),
            'successes': sum(1 for r in rows if r['success']), 'lost': len(lost),
            'ray_init_s': t_init, 'warmup_s': t_warm,
            'worker_pids': len({r['worker_pid'] for r in rows}), 'load_avg': list(_load())}


def run_bench(config: str, n_tasks: int, workers=(1, 2), log=print) -> dict:
    """Run the three phases (see the module docstring); return the JSON-ready report."""
    from bioplan_planner.blas_threads import limit_blas_threads
    from bioplan_executor.study.config import load_study
    limit_blas_threads(1)
    study = load_study(config)
    every = study.tasks()
    step = max(1, len(every) // n_tasks)
    tasks = every[::step][:n_tasks]
    used = {t['task_id'] for t in tasks}
    warm = [t for t in every if t['task_id'] not in used][:max(workers)]
    settings = study.settings()
    log(f'study_bench: {len(tasks)} tasks of {study.name} (every {step}th), warm-up '
        f'{len(warm)} tasks; machine {os.cpu_count()} CPUs, load {_load()[0]}')
    _direct(warm[:1], settings)                  # imports and caches, as a warm worker has
    direct = _direct(tasks, settings)
    log(f'  direct, one process : {direct["wall_s"]:6.1f} s  {direct["tasks_per_s"]:.2f} tasks/s'
        f'  (mean task {direct["mean_task_s"]:.3f} s)')
    rays = {}
    for w in workers:
        rays[w] = _ray(tasks, warm[:w], settings, w, study.max_retries)
        r = rays[w]
        log(f'  Ray, {w} worker{"s" if w > 1 else " "}     : {r["wall_s"]:6.1f} s  '
            f'{r["tasks_per_s"]:.2f} tasks/s  (mean task {r["mean_task_s"]:.3f} s; ray.init '
            f'{r["ray_init_s"]:.1f} s, warm-up {r["warmup_s"]:.1f} s)')
    out = {'config': os.path.abspath(config), 'tasks': len(tasks), 'direct': direct,
           'ray': {str(w): v for w, v in rays.items()},
           'machine': {'cpus': os.cpu_count(), 'python': platform.python_version(),
                       'platform': platform.platform()}}
    if 1 in rays:
        out['overhead_per_task'] = (rays[1]['wall_s'] - direct['wall_s']) / direct['wall_s']
        out['overhead_per_task_s'] = (rays[1]['wall_s'] - direct['wall_s']) / len(tasks)
    if 1 in rays and 2 in rays:
        out['scaling_1_to_2'] = rays[2]['tasks_per_s'] / rays[1]['tasks_per_s']
    log(f'  scaling 1 -> 2 workers: {out.get("scaling_1_to_2", float("nan")):.2f}x (aim >= 1.8); '
        f'overhead per task, 1 Ray worker vs direct: '
        f'{100 * out.get("overhead_per_task", float("nan")):+.1f} % '
        f'({1000 * out.get("overhead_per_task_s", float("nan")):+.1f} ms; aim <= 10 %)')
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog='study_bench', description=__doc__.split('\n')[0])
    p.add_argument('--json', default=None, help='write the figures here')
    p.add_argument('--config', default=None, help='study YAML (default: the example study)')
    p.add_argument('--tasks', type=int, default=24, help='tasks per phase (default 24)')
    p.add_argument('--workers', default='1,2', help='local Ray worker counts (default 1,2)')
    args = p.parse_args(argv)
    from bioplan_executor.study.config import StudyError
    try:
        workers = tuple(int(x) for x in args.workers.split(','))
        if not workers or min(workers) < 1 or args.tasks < 1:
            raise ValueError
    except ValueError:
        print('study_bench: --workers must be a list of counts >= 1 and --tasks >= 1',
              file=sys.stderr)
        return 2
    try:
        out = run_bench(args.config or _default_config(), args.tasks, workers)
    except StudyError as exc:
        print(f'study_bench: {exc}', file=sys.stderr)
        return 2
    text = json.dumps(out, indent=1)
    print(text)
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, 'w', encoding='utf-8') as fh:
            fh.write(text)
        print(f'wrote {args.json}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
