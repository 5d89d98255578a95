"""Running a study's tasks on Ray: a local Ray by default, or an existing cluster (ROS-free).

- :func:`connect`: ``ray.init`` with ``num_cpus=workers`` and no dashboard (the embedded
  default), or joins ``--address`` (``ray://HOST:PORT`` through Ray Client, which needs grpcio,
  ``HOST:PORT`` of a cluster's GCS, or ``auto``).  An address that does not answer a TCP connect within 3 s is
  refused before Ray is asked (Ray itself may retry for a long time).
- :func:`run_tasks`: every task is one Ray task (``num_cpus=1``, ``max_retries`` from the study:
  Ray re-runs a task whose worker process died; exceptions are not retried, because the task
  turns every planning outcome into a row).  At most ``window`` tasks are in flight, so a study of
  tens of thousands of tasks does not sit in the object store, and every batch that finishes is
  handed to ``on_rows`` at once (the store writes it).  A task whose worker died more than
  ``max_retries`` times writes no row: ``--resume`` runs it again.
- :class:`Progress`: a one-line progress bar with rate and ETA on stderr (a line every 10 s when
  stderr is not a terminal).

Workers run OpenBLAS single-threaded (``OPENBLAS_NUM_THREADS=1`` in the runtime environment,
and :func:`limit_blas_threads` once per worker), as the planner node does.  On a cluster every
node needs the bioplan workspace installed and sourced (the task function is imported by name).
"""

from __future__ import annotations

import logging
import os
import socket
import sys
import time
from collections import deque
from typing import Callable, Optional
from urllib.parse import urlparse

from bioplan_executor.study.task import run_task

__all__ = ['EngineError', 'connect', 'run_tasks', 'Progress', 'check_address', 'cluster_cpus']

_WORKER_ENV = {'OPENBLAS_NUM_THREADS': '1', 'OMP_NUM_THREADS': '1'}
#: Ray Client joins: connections tried (each gets a new session server) and the pause between
_CLIENT_ATTEMPTS = 3
_CLIENT_RETRY_DELAY = 1.0   # [s]
_blas_limited = False


class EngineError(Exception):
    """Ray could not be started or joined (the command line answers exit code 2)."""


def check_address(address: str, timeout: float = 3.0) -> None:
    """Raise EngineError unless ``HOST:PORT`` (or ``ray://HOST:PORT``) accepts a TCP connection."""
    if address == 'auto':
        return
    url = urlparse(address if '://' in address else f'tcp://{address}')
    try:
        host, port = url.hostname, url.port
    except ValueError:
        host, port = None, None
    if not host or not port:
        raise EngineError(f'--address {address!r} is not ray://HOST:PORT, HOST:PORT or auto')
    try:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except OSError as exc:
        raise EngineError(f'--address {address}: no Ray cluster answers at {host}:{port} '
                          f'({exc.strerror or exc})') from None


def connect(address: Optional[str], workers: Optional[int]) -> dict:
    """Start a local Ray (address None) or join a cluster; return what was started/joined."""
    import ray
    if address is not None:
        check_address(address)
    kw = dict(include_dashboard=False, log_to_driver=False, logging_level=logging.ERROR,
              runtime_env={'env_vars': dict(_WORKER_ENV)})
    # Ray Client: the proxy forks a session server per client, and that fork sometimes dies at
    # once ("SpecificServer startup failed" after gRPC's "skipping fork() handlers", or
    # "Initialization failure from server"; how often: docs/decisions.md); each new connection
    # gets a new one, so a few attempts, a second apart, make a join reliable.
    attempts = _CLIENT_ATTEMPTS if address is not None and address.startswith('ray://') else 1
    for attempt in range(attempts):
        try:
            if address is None:
                os.environ.update({k: os.environ.get(k, v) for k, v in _WORKER_ENV.items()})
                # 'local': always a new Ray of our own, even when `ray start` left a cluster
                # (or its /tmp/ray/ray_current_cluster file) on this machine.
                ray.init(address='local', num_cpus=workers or os.cpu_count() or 1, **kw)
            else:
                kw.pop('include_dashboard', None)
                if address.startswith('ray://'):
                    # Ray 2.61's client server failed to start a client's session when the job
                    # had a runtime_env here; the workers limit BLAS themselves (_ray_task).
                    kw.pop('runtime_env', None)
                ray.init(address=address, **kw)
            break
        except Exception as exc:   # ConnectionError, RuntimeError, grpc errors, ...
            if attempt + 1 < attempts:
                try:
                    ray.shutdown()
                except Exception:
                    pass
                time.sleep(_CLIENT_RETRY_DELAY)
                continue
            where = f'the Ray cluster at {address}' if address else 'a local Ray'
            text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            tries = f' ({attempts} attempts)' if attempts > 1 else ''
            raise EngineError(f'cannot start or join {where}{tries}: {text}') from None
    return {'address': address or 'local', 'cpus': cluster_cpus()}


def cluster_cpus() -> int:
    import ray
    return int(ray.cluster_resources().get('CPU', 1))


def _ray_task(settings: dict, task: dict) -> dict:
    """The Ray task: one row.  The process title names the task (tests kill a worker by it)."""
    global _blas_limited
    try:
        import ray._raylet
        ray._raylet.setproctitle(f'ray::study_task {task["task_id"]}')
    except Exception:
        pass
    if not _blas_limited:
        from bioplan_planner.blas_threads import limit_blas_threads
        limit_blas_threads(1)
        _blas_limited = True
    return run_task(task, settings)


def run_tasks(tasks: list, settings: dict, on_rows: Callable[[list], None], window: int,
              max_retries: int = 3, progress: Optional['Progress'] = None) -> list:
    """Run tasks on the connected Ray; return the tasks that lost their worker too often.

    ``on_rows(rows)`` is called with every batch of finished rows as soon as Ray returns it.
    """
    import ray
    from ray.exceptions import RayError
    remote = ray.remote(_ray_task).options(num_cpus=1, max_retries=max_retries,
                                           retry_exceptions=False)
    settings_ref = ray.put(settings)
    queue = deque(tasks)
    pending: dict = {}
    lost = []
    while queue or pending:
        while queue and len(pending) < window:
            t = queue.popleft()
            pending[remote.remote(settings_ref, t)] = t
        ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
        if ready and len(pending) > 1:
            ready, _ = ray.wait(list(pending), num_returns=len(pending), timeout=0)
        rows = []
        for ref in ready:
            t = pending.pop(ref)
            try:
                rows.append(ray.get(ref))
            except RayError as exc:
                lost.append((t, f'{type(exc).__name__}: {str(exc).splitlines()[0][:200]}'))
        if rows:
            on_rows(rows)
        if progress is not None:
            progress.update(rows, lost=len(lost))
    return lost


class Progress:
    """``[#####-----] 120/216  55 %  3.1 tasks/s  ETA 0:00:31  ok 110 failed 10`` on stderr."""

    def __init__(self, total: int, done: int = 0, stream=None, width: int = 30):
        self.total, self.done, self.start_done = total, done, done
        self.ok = self.failed = self.lost = 0
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, 'isatty', lambda: False)())
        self.width = width
        self.t0 = time.monotonic()
        self._last = self.t0
        self._drawn = None

    def update(self, rows: list, lost: int = 0) -> None:
        self.done += len(rows)
        self.ok += sum(1 for r in rows if r.get('success'))
        self.failed += sum(1 for r in rows if not r.get('success'))
        self.lost = lost
        now = time.monotonic()
        if now - self._last >= (0.2 if self.tty else 10.0) or self.done >= self.total:
            self._last = now
            self.draw()

    def rate(self) -> float:
        dt = time.monotonic() - self.t0
        return (self.done - self.start_done) / dt if dt > 0 else 0.0

    def line(self) -> str:
        frac = self.done / self.total if self.total else 1.0
        n = int(round(frac * self.width))
        rate = self.rate()
        left = self.total - self.done
        eta = '--:--:--' if rate <= 0 else time.strftime('%H:%M:%S', time.gmtime(left / rate))
        extra = f' lost {self.lost}' if self.lost else ''
        return (f'[{"#" * n}{"-" * (self.width - n)}] {self.done}/{self.total} '
                f'{100 * frac:3.0f} %  {rate:.2f} tasks/s  ETA {eta}  ok {self.ok} '
                f'failed {self.failed}{extra}')

    def draw(self) -> None:
        self._drawn = self.done
        if self.tty:
            self.stream.write('\r' + self.line())
        else:
            self.stream.write(self.line() + '\n')
        self.stream.flush()

    def close(self) -> None:
        if self._drawn != self.done:
            self.draw()
        if self.tty:
            self.stream.write('\n')
            self.stream.flush()
