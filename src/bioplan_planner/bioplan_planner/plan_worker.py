"""Planning in a supervised worker process: native code that crashes takes only the worker (ROS-free).

OMPL runs as native code under the Python objective and checkers; a fault in it (SIGSEGV, an
abort, a loop that never reaches the termination condition) would end whatever process runs it.
:class:`PlanWorker` keeps one persistent, pre-started child process (``python -m
bioplan_planner.plan_worker``) that runs :func:`limb_planner.plan_limb_path` per request; the
caller (the planner node, ``plan_bench``) stays alive whatever happens there:

- the time budget is enforced from outside: a request gets ``(mp + to) * deadline_factor +
  deadline_grace`` seconds; a worker that has not answered by then is killed (SIGKILL) and the
  request is answered ``hung``;
- a worker that dies during a request is answered ``crashed`` with how it died (e.g. killed by
  SIGSEGV) and the last lines it wrote to stderr;
- either way a new worker is started at once, in the background, so the next request (or the
  caller's fallback) finds it ready; :attr:`PlanWorker.restarts` counts them.

Protocol: two pipes, pickled tuples (``multiprocessing.connection.Connection``).  Parent to
worker: ``('plan', id, arm, start, goal, PlannerConfig, seed)`` (``arm`` an ArmModel, or a side
for that side's default arm); worker to parent: ``('ready',
pid)`` once at start, then per request ``('result', id, PlanResult)``, ``('error', id, code,
message, nominal_plannable)`` for a typed planner error, or ``('exception', id, text)`` for a bug.  The worker exits
when its request pipe closes, and the kernel kills it (PR_SET_PDEATHSIG) if its parent dies.

Fault drills (``fault``: ``"crash:<planner>"`` or ``"hang:<planner>"``): the worker dereferences
a null pointer (a real SIGSEGV in native code) or sleeps forever on every request that runs
that planner (start != goal); this is how the tests exercise isolation now that the BIT* crash of issue 16 is fixed.
"""

from __future__ import annotations

import ctypes
import faulthandler
import os
import queue
import signal
import subprocess
import sys
import threading
import time
import traceback
from collections import deque
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Optional

import numpy as np

from bioplan_safety.ros.processes import describe_exit

__all__ = ['PlanWorker', 'WorkerOutcome', 'WorkerError', 'parse_fault']

_PR_SET_PDEATHSIG = 1


class WorkerError(Exception):
    """The worker could not be started (it exited or stayed silent)."""


@dataclass
class WorkerOutcome:
    """How one request ended in the worker.

    Attributes
    ----------
    status : str
        'ok' (``result`` set), 'error' (a typed planner error: ``code``, ``message``),
        'exception' (a bug in the worker: ``message`` has the traceback), 'crashed' (the worker
        died: ``message`` says how), 'hung' (no answer by the deadline: the worker was killed).
    result : PlanResult or None
    code, message : str
        ``code`` names a bioplan_msgs/ErrorCodes constant for 'error'.
    elapsed : float
        Wall time of the request seen from the caller [s].
    pid : int
        The worker that served it.
    nominal_plannable : bool or None
        For a robust plan's 'error': whether the nominal casualty alone was plannable.
    """

    status: str
    result: object = None
    code: str = ''
    message: str = ''
    elapsed: float = 0.0
    pid: int = 0
    nominal_plannable: Optional[bool] = None


def parse_fault(spec: str) -> tuple[str, str]:
    """``"crash:bitstar"`` -> ``('crash', 'bitstar')``; ``""`` -> ``('', '')``; else ValueError."""
    if not spec:
        return '', ''
    kind, _, planner = spec.partition(':')
    if kind not in ('crash', 'hang') or not planner:
        raise ValueError(f'worker fault must be "crash:<planner>" or "hang:<planner>", got {spec!r}')
    return kind, planner.lower()




class _Process:
    """One worker process: its Popen, its two pipe ends, its stderr tail."""

    def __init__(self, env: dict, fault: str):
        req_r, req_w = os.pipe()
        res_r, res_w = os.pipe()
        cmd = [sys.executable, '-m', 'bioplan_planner.plan_worker', str(req_r), str(res_w)]
        if fault:
            cmd.append(fault)
        self.popen = subprocess.Popen(cmd, pass_fds=(req_r, res_w), env=env,
                                      stdin=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                      close_fds=True)
        os.close(req_r)
        os.close(res_w)
        self.requests = Connection(req_w, readable=False)
        self.results = Connection(res_r, writable=False)
        self.pid = self.popen.pid
        self.stderr_tail: deque = deque(maxlen=200)
        # Forward the worker's stderr (OMPL, Python warnings, a crash report) to ours, keeping
        # its tail for the answer to a crashed request.
        threading.Thread(target=self._pump, name=f'plan_worker_{self.pid}_stderr',
                         daemon=True).start()

    def _pump(self) -> None:
        for raw in iter(self.popen.stderr.readline, b''):
            line = raw.decode('utf-8', 'replace').rstrip()
            self.stderr_tail.append(line)
            print(f'[plan_worker {self.pid}] {line}', file=sys.stderr, flush=True)

    def alive(self) -> bool:
        return self.popen.poll() is None

    def kill(self) -> None:
        if self.alive():
            self.popen.kill()
        try:
            self.popen.wait(timeout=5.0)
        except subprocess.TimeoutExpired:   # pragma: no cover - SIGKILL does not time out
            pass
        for c in (self.requests, self.results):
            try:
                c.close()
            except OSError:
                pass

    def close(self, timeout: float = 2.0) -> None:
        try:
            self.requests.close()          # the worker's recv sees EOF and exits
        except OSError:
            pass
        try:
            self.popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            pass
        self.kill()


class PlanWorker:
    """A supervised, persistent planning process (see the module docstring).

    Parameters
    ----------
    deadline_factor, deadline_grace : float
        A request's deadline is ``(mp_time_budget + to_time_budget) * deadline_factor +
        deadline_grace`` [s] (the checks before and after the two stages, a loaded machine).
    start_timeout : float
        How long a new worker may take to import and say ready [s]: generous, for a worker
        started with the whole graph on a saturated machine (docs/decisions.md, issue 16).
    fault : str
        Fault drill, see :func:`parse_fault` ("" in production).
    env : dict, optional
        Environment of the worker (default: ours).
    log : callable, optional
        ``log(text)`` for restarts and kills.

    Thread safety: one request at a time (the node serialises; a concurrent call waits).
    """

    def __init__(self, deadline_factor: float = 1.5, deadline_grace: float = 3.0,
                 start_timeout: float = 120.0, fault: str = '', env: dict | None = None,
                 log=None):
        parse_fault(fault)
        self.deadline_factor = float(deadline_factor)
        self.deadline_grace = float(deadline_grace)
        self.start_timeout = float(start_timeout)
        self.fault = fault
        self.env = dict(os.environ if env is None else env)
        self.log = log or (lambda text: None)
        self.restarts = 0
        self.crashes = 0
        self.hangs = 0
        self._proc: Optional[_Process] = None
        self._ready = threading.Event()
        self._start_error = ''
        self._lock = threading.Lock()          # one request at a time
        self._spawn_lock = threading.Lock()
        self._next_id = 0
        self._closed = False
        # Workers are started from one long-lived thread: PR_SET_PDEATHSIG fires when the
        # *thread* that forked the child ends, and a service callback's thread may not live on.
        self._spawn_requests: 'queue.Queue' = queue.Queue()
        threading.Thread(target=self._spawner, name='plan_worker_spawner', daemon=True).start()

    def _spawner(self) -> None:
        while True:
            box = self._spawn_requests.get()
            try:
                box['proc'] = _Process(self.env, self.fault)
            except Exception as exc:  # noqa: BLE001 - reported to the caller of start()
                box['error'] = exc
            box['done'].set()

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Start the worker in the background (returns at once; :meth:`wait_ready` waits)."""
        with self._spawn_lock:
            if self._closed:
                return
            self._ready.clear()
            self._start_error = ''
            box = {'done': threading.Event()}
            self._spawn_requests.put(box)
            box['done'].wait()
            if 'error' in box:
                self._proc = None
                self._start_error = f'cannot start a planning worker: {box["error"]}'
                self._ready.set()
                return
            proc = box['proc']
            self._proc = proc
        threading.Thread(target=self._await_ready, args=(proc,), daemon=True,
                         name='plan_worker_start').start()

    def _await_ready(self, proc: _Process) -> None:
        try:
            if not proc.results.poll(self.start_timeout):
                raise WorkerError(f'worker {proc.pid} did not say ready within '
                                  f'{self.start_timeout:.0f} s')
            msg = proc.results.recv()
            if msg[0] != 'ready':
                raise WorkerError(f'worker {proc.pid} sent {msg[0]!r} instead of ready')
        except (EOFError, OSError, WorkerError) as exc:
            proc.kill()
            self._start_error = (str(exc) if isinstance(exc, WorkerError) else
                                 f'worker {proc.pid} exited while starting '
                                 f'({describe_exit(proc.popen.poll())}): '
                                 + ' | '.join(list(proc.stderr_tail)[-3:]))
        self._ready.set()

    def wait_ready(self, timeout: float | None = None) -> bool:
        """Wait until a worker is ready; False if it failed to start (:attr:`start_error`)."""
        if self._proc is None:
            self.start()
        ok = self._ready.wait(self.start_timeout if timeout is None else timeout)
        return ok and not self._start_error

    @property
    def start_error(self) -> str:
        return self._start_error

    @property
    def pid(self) -> int:
        return self._proc.pid if self._proc is not None else 0

    def close(self) -> None:
        """Stop the worker (EOF on its pipe, then SIGKILL after 2 s)."""
        with self._spawn_lock:
            self._closed = True
            proc, self._proc = self._proc, None
        if proc is not None:
            proc.close()

    def _replace(self, proc: _Process, why: str) -> None:
        proc.kill()
        self.restarts += 1
        self.log(f'planning worker {proc.pid} {why}; starting a new one')
        self.start()

    # ------------------------------------------------------------------ requests
    def deadline_for(self, config) -> float:
        """Seconds a request with this PlannerConfig may take before the worker is killed."""
        to = config.to_time_budget if config.to_enabled else 0.0
        return (config.mp_time_budget + to) * self.deadline_factor + self.deadline_grace

    def plan(self, arm, start, goal, config, seed: Optional[int] = None) -> WorkerOutcome:
        """Plan in the worker; never raises for what happens inside it.

        Parameters
        ----------
        arm : ArmModel or str
            The casualty's arm to plan for, or a side ("right" | "left") for the default
            (Table I) arm of that side.

        Returns
        -------
        WorkerOutcome
            'crashed' also when no worker could be started (``message`` says why).
        """
        with self._lock:
            t0 = time.monotonic()
            if not self.wait_ready():
                why = self._start_error or 'the planning worker is not ready'
                if self._proc is not None and not self._closed:
                    self._replace(self._proc, 'failed to start')
                return WorkerOutcome('crashed', message=why, elapsed=time.monotonic() - t0)
            proc = self._proc
            self._next_id += 1
            req_id = self._next_id
            deadline = self.deadline_for(config)
            try:
                proc.requests.send(('plan', req_id, arm, np.asarray(start, float),
                                    np.asarray(goal, float), config, seed))
                while True:
                    left = deadline - (time.monotonic() - t0)
                    if left <= 0 or not proc.results.poll(left):
                        self.hangs += 1
                        self._replace(proc, f'gave no answer within {deadline:.1f} s (killed)')
                        return WorkerOutcome(
                            'hung', message=f'no answer within {deadline:.1f} s (the request\'s '
                            f'budgets x {self.deadline_factor:g} + {self.deadline_grace:g} s); '
                            f'worker {proc.pid} killed', elapsed=time.monotonic() - t0,
                            pid=proc.pid)
                    msg = proc.results.recv()
                    if msg[1] == req_id:
                        break
            except (EOFError, OSError, BrokenPipeError):
                try:
                    proc.popen.wait(timeout=2.0)
                except subprocess.TimeoutExpired:
                    pass
                how = describe_exit(proc.popen.poll())
                time.sleep(0.05)           # let the stderr pump catch the last lines
                where = _crash_site(list(proc.stderr_tail))
                self.crashes += 1
                self._replace(proc, f'died ({how})')
                return WorkerOutcome('crashed', message=f'worker {proc.pid} {how}'
                                     + (f' in {where}' if where else ''),
                                     elapsed=time.monotonic() - t0, pid=proc.pid)
            elapsed = time.monotonic() - t0
            if msg[0] == 'result':
                return WorkerOutcome('ok', result=msg[2], elapsed=elapsed, pid=proc.pid)
            if msg[0] == 'error':
                return WorkerOutcome('error', code=msg[2], message=msg[3], elapsed=elapsed,
                                     nominal_plannable=msg[4],
                                     pid=proc.pid)
            return WorkerOutcome('exception', code='INTERNAL_ERROR', message=msg[2],
                                 elapsed=elapsed, pid=proc.pid)


def _crash_site(lines: list[str]) -> str:
    """The innermost Python frame of a faulthandler report ('File "...", line N in f')."""
    for line in lines:
        line = line.strip()
        if line.startswith('File "'):
            return line[5:]
    return ''


# ---------------------------------------------------------------------- the worker process
def _die_with_parent() -> None:
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):   # not Linux: the closed pipe still ends the worker
        pass


def _inject(fault: tuple[str, str], planner: str) -> None:
    kind, target = fault
    if not kind or planner != target:
        return
    if kind == 'crash':
        ctypes.string_at(0)          # read address 0: SIGSEGV in native code
    while True:                      # 'hang'
        time.sleep(3600)


def worker_main(argv: list[str]) -> int:
    """Body of the worker process: ``plan_worker REQ_FD RES_FD [FAULT]``."""
    _die_with_parent()
    faulthandler.enable()        # a native crash prints the Python stack to the node's log
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the parent decides when the worker ends
    requests = Connection(int(argv[0]), writable=False)
    results = Connection(int(argv[1]), readable=False)
    fault = parse_fault(argv[2] if len(argv) > 2 else '')
    from .blas_threads import limit_blas_threads
    limit_blas_threads(1)
    from bioplan_safety.biomech import SIDES, ArmModel
    from .errors import PlannerError
    from .limb_planner import plan_limb_path
    from .mp import available_planners
    available_planners()                           # import OMPL now, not in the first request
    arms = {side: ArmModel.default(side) for side in SIDES}
    results.send(('ready', os.getpid()))
    while True:
        try:
            msg = requests.recv()
        except (EOFError, OSError):
            return 0
        _, req_id, arm, start, goal, config, seed = msg
        try:
            if np.any(np.asarray(start) != np.asarray(goal)):   # OMPL runs only then
                _inject(fault, config.planner.lower())
            arm = arms[arm] if isinstance(arm, str) else arm
            result = plan_limb_path(arm, start, goal, config, seed=seed)
            results.send(('result', req_id, result))
        except PlannerError as exc:
            results.send(('error', req_id, exc.code, exc.message, exc.nominal_plannable))
        except Exception:  # a bug: report it, keep serving
            results.send(('exception', req_id, traceback.format_exc()))


if __name__ == '__main__':
    sys.exit(worker_main(sys.argv[1:]))
