"""Limit OpenBLAS to one thread in this process (ROS-free, no dependencies).

Everything the planner multiplies is tiny (SLSQP's ~100-variable least-squares subproblem,
3x3 and Nx3 arrays).  OpenBLAS's worker threads only add synchronisation for such sizes, and on
a shared machine, where other processes compete for the cores, they spin and cost several times
the CPU and the wall time of one thread (figures: docs/decisions.md).

The process owners (the planner node, the benchmark) call :func:`limit_blas_threads` once at
start; the library code never changes a caller's threading behind its back.  ``threadpoolctl``
would do the same but is not installed; this calls the OpenBLAS setter of every OpenBLAS library
already loaded into the process (numpy's and scipy's wheels each bundle one).
"""

from __future__ import annotations

import ctypes
import os

__all__ = ['limit_blas_threads']

_SETTERS = ('scipy_openblas_set_num_threads64_', 'scipy_openblas_set_num_threads',
            'openblas_set_num_threads64_', 'openblas_set_num_threads')


def limit_blas_threads(n: int = 1) -> int:
    """Set the thread count of every loaded OpenBLAS to ``n``; return how many were set.

    Also sets ``OPENBLAS_NUM_THREADS`` / ``OMP_NUM_THREADS`` (if unset) for child processes.
    """
    import numpy  # noqa: F401  (make sure numpy's BLAS is loaded)
    import scipy.linalg  # noqa: F401  (and scipy's)
    os.environ.setdefault('OPENBLAS_NUM_THREADS', str(n))
    os.environ.setdefault('OMP_NUM_THREADS', str(n))
    paths = set()
    try:
        with open('/proc/self/maps', 'r', encoding='utf-8', errors='replace') as fh:
            for line in fh:
                part = line.split()
                if len(part) >= 6 and 'openblas' in part[-1].lower() and '.so' in part[-1]:
                    paths.add(part[-1])
    except OSError:
        return 0
    done = 0
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in _SETTERS:
            fn = getattr(lib, name, None)
            if fn is not None:
                fn.argtypes = [ctypes.c_int]
                fn(int(n))
                done += 1
                break
    return done
