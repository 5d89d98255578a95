"""``study``: run a population safety study on Ray, or write its report.

Usage::

    study --config STUDY.yaml --out DIR [--address ray://HOST:PORT | HOST:PORT | auto]
          [--workers N] [--resume] [--tasks N]
    study report DIR

Run: validates the study and the output directory, starts a local Ray with ``--workers`` CPUs
(default: all cores) or joins ``--address`` (then ``--workers`` caps the tasks in flight), and
streams one Parquet row per finished task into DIR.  ``--resume`` continues a study in DIR: the
study file must define the same tasks (same fingerprint); only the tasks without a row run.
``--tasks N`` runs only the first N tasks (a smoke run; resume later for the rest).

Exit codes: 0 every task has a row; 1 some tasks lost their worker more than ``max_retries``
times (resume re-runs them) or the run was interrupted; 2 bad input (the study file, the
options, the directory, an unreachable address), reported in one line before any task starts.
"""

from __future__ import annotations

import argparse
import os
import socket
import sys
import time

from bioplan_executor.study.config import StudyError, load_study

__all__ = ['main']


def _run_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='study', description=__doc__.split('\n')[0],
                                epilog='study report DIR: summary table and heat maps of DIR')
    p.add_argument('--config', required=True, help='study YAML')
    p.add_argument('--out', required=True, help='output directory')
    p.add_argument('--address', default=None,
                   help='join this Ray cluster (ray://HOST:PORT, HOST:PORT or auto); '
                        'default: start a local Ray')
    p.add_argument('--workers', type=int, default=None,
                   help='local Ray CPUs (default: all cores); with --address: tasks in flight')
    p.add_argument('--resume', action='store_true', help='continue the study in --out')
    p.add_argument('--tasks', type=int, default=None, help='run only the first N tasks')
    return p


class _Exit(Exception):
    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = code


def _prepare(args):
    """Validate everything that can be validated before Ray starts (StudyError -> exit 2)."""
    from bioplan_executor.study.store import ResultStore
    if args.workers is not None and args.workers < 1:
        raise StudyError(f'--workers must be >= 1, got {args.workers}')
    if args.tasks is not None and args.tasks < 1:
        raise StudyError(f'--tasks must be >= 1, got {args.tasks}')
    study = load_study(args.config)
    if study.n_tasks == 0:
        raise StudyError('the study has no tasks')
    store = ResultStore(args.out)
    fp = study.fingerprint()
    if store.exists():
        if not args.resume:
            raise StudyError(f'{args.out} already holds a study; use --resume to continue it '
                             f'or another --out')
        meta = store.meta()
        if meta.get('fingerprint') != fp:
            raise StudyError(f'--resume: {args.config} defines other tasks than the study in '
                             f'{args.out} (fingerprint {fp} != {meta.get("fingerprint")})')
    elif args.resume:
        raise StudyError(f'--resume: no study in {args.out} (no study.json)')
    elif os.path.exists(args.out) and os.listdir(args.out):
        raise StudyError(f'--out {args.out} exists and is not empty')
    return study, store, fp


def _run(argv) -> int:
    args = _run_parser().parse_args(argv)
    try:
        study, store, fp = _prepare(args)
    except StudyError as exc:
        print(f'study: {exc}', file=sys.stderr)
        return 2
    tasks = study.tasks()
    if args.tasks is not None:
        tasks = tasks[:args.tasks]
    done = store.done_ids() if store.exists() else set()
    todo = [t for t in tasks if t['task_id'] not in done]

    from bioplan_executor.study.engine import EngineError, Progress, connect, run_tasks
    try:
        info = connect(args.address, args.workers if args.address is None else None)
    except EngineError as exc:
        print(f'study: {exc}', file=sys.stderr)
        return 2
    if not store.exists():
        with open(args.config, 'r', encoding='utf-8') as fh:
            text = fh.read()
        store.create({'name': study.name, 'fingerprint': fp, 'n_tasks': study.n_tasks,
                      'config': os.path.abspath(args.config), 'created': time.time(),
                      'axes': study.axes, 'force_models': study.force_models,
                      'scenarios': list(study.scenarios), 'limits': study.limits,
                      'sexes': sorted({p.sex for p in study.people}),
                      'seeds': study.seeds}, text)
    cpus = info['cpus']
    if args.address is None:
        window = 2 * cpus
    else:
        window = args.workers if args.workers else 2 * cpus
    print(f'study {study.name}: {study.n_tasks} tasks ({len(study.people)} people x '
          f'{len(study.scenarios)} scenarios x {len(study.force_models)} force models x '
          f'{len(study.limits)} limits x {len(study.seeds)} seeds); {len(done)} done, '
          f'{len(todo)} to run on {info["address"]} Ray ({cpus} CPUs, {window} in flight) '
          f'from {socket.gethostname()}; rows -> {store.dir}', flush=True)
    progress = Progress(len(tasks), len([t for t in tasks if t['task_id'] in done]))
    t0 = time.monotonic()
    interrupted = False
    try:
        lost = run_tasks(todo, study.settings(), store.append, window, study.max_retries,
                         progress)
    except KeyboardInterrupt:
        interrupted, lost = True, []
    progress.close()
    wall = time.monotonic() - t0
    table = store.compact() if not interrupted else store.read()
    n = table.num_rows
    ok = sum(1 for v in table.column('success').to_pylist() if v)
    print(f'{n}/{study.n_tasks} tasks have a row ({ok} successful); this run: '
          f'{len(todo) - len(lost)} tasks in {wall:.1f} s; results {store.results_path}')
    if interrupted:
        print('interrupted: run again with --resume to finish', file=sys.stderr)
        return 1
    if lost:
        for t, why in lost[:5]:
            print(f'  task {t["task_id"]} ({t["key"]}) lost its worker: {why}', file=sys.stderr)
        print(f'{len(lost)} tasks lost their worker more than {study.max_retries} times; '
              f'--resume runs them again', file=sys.stderr)
        return 1
    print(f'report: study report {args.out}')
    return 0


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == 'report':
        from bioplan_executor.study.report import main as report_main
        return report_main(argv[1:])
    return _run(argv)


if __name__ == '__main__':
    sys.exit(main())
