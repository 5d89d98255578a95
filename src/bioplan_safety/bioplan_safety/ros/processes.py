"""Start and stop bioplan nodes as separate processes, the way `ros2 run` does (ROS-free).

Used by the launcher and by the tests, which run real nodes in real processes. An executable is
found like `ros2 run <package> <executable>`: ``<package prefix>/lib/<package>/<executable>``, the
prefix coming from the ament index (``AMENT_PREFIX_PATH``). Each process gets its own log file and
its own process group, so that stopping it also stops anything it spawned. And
:func:`raise_process_threads`: real-time scheduling for the 1 kHz readers (monitor, recorder).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

__all__ = ['describe_exit', 'find_executable', 'NodeProcess', 'raise_process_threads',
           'ros2_run_available']


def find_executable(package: str, executable: str) -> str:
    """Path of ``executable`` of ``package`` as `ros2 run` would find it.

    Raises
    ------
    FileNotFoundError
        If the package is not in the ament index or has no such executable.
    """
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    try:
        prefix = get_package_prefix(package)
    except PackageNotFoundError as exc:
        raise FileNotFoundError(f'package {package!r} not found in AMENT_PREFIX_PATH '
                                f'(is the workspace built and env.sh sourced?)') from exc
    path = Path(prefix) / 'lib' / package / executable
    if not os.access(path, os.X_OK):
        raise FileNotFoundError(f'no executable {executable!r} in {path.parent}')
    return str(path)


def ros2_run_available() -> bool:
    """True where ros2cli is installed (a real ROS 2 install), so `ros2 run` can be used."""
    return shutil.which('ros2') is not None


def describe_exit(code: int | None) -> str:
    """'exit code 3' or 'killed by SIGKILL' for a Popen return code (None: still running)."""
    if code is None:
        return 'still running'
    if code < 0:
        try:
            return f'killed by {signal.Signals(-code).name}'
        except ValueError:
            return f'killed by signal {-code}'
    return f'exit code {code}'


@dataclass
class NodeProcess:
    """One node process: start, check, stop (SIGINT, then SIGTERM, then SIGKILL).

    Parameters
    ----------
    package, executable:
        What `ros2 run` would be given.
    args:
        Extra command-line arguments, e.g. ``['--ros-args', '-p', 'rate_hz:=500.0']``.
    log_path:
        File that receives the process's stdout and stderr.
    env:
        Extra environment variables on top of the current environment.
    use_ros2_run:
        Start through `ros2 run` (default: where ros2cli exists).
    """

    package: str
    executable: str
    args: Sequence[str] = ()
    log_path: str | os.PathLike | None = None
    env: dict | None = None
    use_ros2_run: bool | None = None
    popen: subprocess.Popen | None = field(default=None, init=False, repr=False)

    @property
    def name(self) -> str:
        return f'{self.package}/{self.executable}'

    def command(self) -> list[str]:
        use_ros2 = ros2_run_available() if self.use_ros2_run is None else self.use_ros2_run
        if use_ros2:
            return ['ros2', 'run', self.package, self.executable, *self.args]
        return [find_executable(self.package, self.executable), *self.args]

    def start(self) -> 'NodeProcess':
        env = dict(os.environ)
        env.setdefault('PYTHONUNBUFFERED', '1')
        env.update(self.env or {})
        if self.log_path is not None:
            Path(self.log_path).parent.mkdir(parents=True, exist_ok=True)
            out = open(self.log_path, 'ab')
        else:
            out = subprocess.DEVNULL
        try:
            self.popen = subprocess.Popen(self.command(), stdout=out, stderr=subprocess.STDOUT,
                                          stdin=subprocess.DEVNULL, env=env, start_new_session=True)
        finally:
            if out is not subprocess.DEVNULL:
                out.close()
        return self

    @property
    def pid(self) -> int | None:
        return None if self.popen is None else self.popen.pid

    def alive(self) -> bool:
        return self.popen is not None and self.popen.poll() is None

    def returncode(self) -> int | None:
        return None if self.popen is None else self.popen.poll()

    def signal(self, sig: int) -> None:
        """Send ``sig`` to the process group (the node and anything it started)."""
        if self.alive():
            try:
                os.killpg(self.popen.pid, sig)
            except ProcessLookupError:
                pass

    def kill(self) -> None:
        """SIGKILL, as a crash would (no cleanup runs)."""
        self.signal(signal.SIGKILL)
        if self.popen is not None:
            self.popen.wait(timeout=5.0)

    def stop(self, timeout: float = 10.0) -> int | None:
        """Ask the node to shut down (SIGINT, like Ctrl-C), escalate if it does not; return its code."""
        if self.popen is None:
            return None
        for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            if not self.alive():
                break
            self.signal(sig)
            try:
                self.popen.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                continue
        return self.popen.poll()

    def log_text(self) -> str:
        """What the process has written so far (empty without a log file)."""
        if self.log_path is None or not Path(self.log_path).exists():
            return ''
        return Path(self.log_path).read_text(errors='replace')


def wait_until(predicate, timeout: float, period: float = 0.05) -> bool:
    """Poll ``predicate`` until it returns true or ``timeout`` seconds pass; return its last value."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value or time.monotonic() >= deadline:
            return bool(value)
        time.sleep(period)


# --------------------------------------------------------------------------------------------
# Real-time scheduling of a node process (OS level)
# --------------------------------------------------------------------------------------------
def raise_process_threads(priority: int) -> int:
    """SCHED_FIFO ``priority`` for every thread of this process; returns how many were raised.

    Used by the monitor and the recorder, whose receiving must keep up at 1-5 kHz on a loaded
    machine. All threads, not only the receiving one: Fast DDS's receive threads put the samples
    into the reader queue, and a normal-priority Python thread preempted while it holds the GIL
    (or a lock) stalls a SCHED_FIFO thread waiting for it (priority inversion: with only its
    sample thread raised the monitor's callbacks stalled, docs/decisions.md). Both nodes need
    well under one core, and the kernel's RT throttling caps SCHED_FIFO anyway. Threads started
    later inherit the policy from their creator.
    """
    raised = 0
    try:
        tasks = os.listdir('/proc/self/task')
    except OSError:
        return 0
    for tid in tasks:
        try:
            os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(min(99, priority)))
            raised += 1
        except (OSError, ValueError):
            continue
    return raised
