"""A node process's life: ``rclpy.init`` without rclpy's signal handlers, bounded spinning until a
stop flag, ``run_node`` (the one ``main()`` of every node), a background spinner for clients.
"""

from __future__ import annotations

import signal
import sys
import threading
from typing import Sequence

import rclpy
from rclpy.exceptions import (InvalidHandle, InvalidParameterTypeException,
                              InvalidParameterValueException)
from rclpy.executors import ExternalShutdownException

from bioplan_safety.errors import BioplanError


# --- node process lifecycle ------------------------------------------------------------------
def init_node_process(args: Sequence[str] | None = None) -> threading.Event:
    """``rclpy.init`` for a node process that stops on a flag, not on rclpy's signal handlers.

    SIGINT and SIGTERM only set the returned event; the main thread polls it between bounded
    ``spin_once`` calls (:func:`spin_until_stopped`) and then shuts its node down with the context
    still alive. Two reasons: rclpy 7.1 ends ``spin`` on SIGTERM only through a guard condition,
    whose wake-up can be lost under load (the process then never exits; docs/decisions.md); and
    a node that must publish a hold or close a bag on shutdown needs a live context, which
    rclpy's handler shuts down first.

    Returns
    -------
    threading.Event
        Set by the first SIGINT or SIGTERM.
    """
    rclpy.init(args=args, signal_handler_options=rclpy.SignalHandlerOptions.NO)
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    return stop


#: Consecutive InvalidHandle errors of spin_once after which spin_until_stopped gives up.
_INVALID_HANDLE_LIMIT = 100


def spin_until_stopped(executor, stop: threading.Event, period: float = 0.1) -> None:
    """Spin ``executor`` until ``stop`` is set or its context shuts down.

    ``period`` bounds every wait, so the stop flag is seen within that many seconds whatever the
    executor is waiting for.

    An entity destroyed by another thread while ``spin_once`` builds its wait set does not end
    the spinning. rclpy 7.1 (Jazzy) copies the node's QoS event handlers first and adds them to
    the wait set after; a subscription destroyed in between makes ``add_to_wait_set`` raise
    InvalidHandle out of ``spin_once``, which killed a test client's spin thread (its futures then
    never completed). The next ``spin_once`` rebuilds the wait set from the live entities; an
    error that persists is raised after ``_INVALID_HANDLE_LIMIT`` tries in a row.
    """
    failures = 0
    while not stop.is_set() and executor.context.ok():
        try:
            executor.spin_once(timeout_sec=period)
            failures = 0
        except InvalidHandle:
            failures += 1
            if failures >= _INVALID_HANDLE_LIMIT:
                raise


def run_node(name: str, make_node, make_executor, config_errors: tuple = (BioplanError,),
             args: Sequence[str] | None = None, period: float = 0.1) -> int:
    """The body of a node's ``main()``: init, build, spin until SIGINT/SIGTERM, shut down.

    ``make_node()`` builds the node (a parameter outside its descriptor's range or type, or one
    of ``config_errors`` from the node's own validation -- by default any core's typed error --
    is printed as ``<name>: invalid configuration: ...`` with exit code 1, not a traceback);
    ``make_executor()`` the executor that spins it, ``period`` bounding each wait. The node's
    ``shutdown()`` (if it has one) runs first on the way out, with the context still alive, then
    the executor's, then ``destroy_node()``. Returns the process exit code.
    """
    stop = init_node_process(args)
    node = executor = None
    code = 0
    try:
        node = make_node()
        executor = make_executor()
        executor.add_node(node)
        spin_until_stopped(executor, stop, period)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (InvalidParameterTypeException, InvalidParameterValueException, *config_errors) as exc:
        print(f'{name}: invalid configuration: {exc}', file=sys.stderr)
        code = 1
    finally:
        if node is not None and hasattr(node, 'shutdown'):
            node.shutdown()
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


class BackgroundSpinner:
    """Spin an executor in a daemon thread until :meth:`stop`; for clients that block on futures.

    ``stop`` sets the flag, waits for the thread to leave ``spin_once`` and only then shuts the
    executor down: shutting it down under a running callback destroys guard conditions the
    callback still triggers (rclpy raises InvalidHandle in the spin thread).
    """

    def __init__(self, executor, period: float = 0.1):
        self.executor = executor
        self._stop = threading.Event()
        self._thread = threading.Thread(target=spin_until_stopped, args=(executor, self._stop, period),
                                        name='ros_spin', daemon=True)
        self._thread.start()

    @property
    def alive(self) -> bool:
        """The spin thread is running."""
        return self._thread.is_alive()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop spinning (within ``timeout`` seconds) and shut the executor down."""
        self._stop.set()
        self._thread.join(timeout=timeout)
        self.executor.shutdown(timeout_sec=timeout)


