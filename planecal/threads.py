"""BLAS on one thread inside planecal's calls, and the caller's own setting outside them.

planecal's matrices are narrow: products and factorisations of 25-70 columns, built chunk by
chunk, and the many small solves of a model choice.  Threads gain little on those, and on a
machine whose cores are busy OpenBLAS's threads spin against each other and the other work.  So
every public function (``planecal.calibrate``, ``planecal.predict``, ...) and every ``planecal``
command runs under :func:`planecal_blas`; nothing changes at import, and on leaving the call each
BLAS library is back at the number of threads it had (the caller's own limit, or the
library's default).  The limit is process-wide, as BLAS's own setting is: other threads of the
caller's that run BLAS while a planecal call is in progress run it on one thread too.

The ``planecal`` command's process is planecal's alone, and there BLAS is loaded on one thread
from the start (:func:`one_blas_thread_for_this_process`): a BLAS library loaded with threads
starts them as it loads, and they spin for a while, which costs CPU time at every start.

This module imports neither numpy nor the models, so the command can call it before they load.
"""

from __future__ import annotations

import contextlib
import functools
import os
import sys
from collections.abc import Callable, Iterator

BLAS_THREADS = 1  # inside a planecal call
# What the BLAS libraries read as they load: OpenBLAS (numpy's and scipy's wheels), MKL, BLIS,
# Apple's Accelerate.  Not OMP_NUM_THREADS, which sets more than BLAS (torch's own threads).
BLAS_VARIABLES = (
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "BLIS_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
)

_pools = None  # threadpoolctl's controllers of the loaded BLAS libraries (False: no threadpoolctl)
_modules_seen = -1  # len(sys.modules) when they were last searched


def blas_pools() -> list:
    """threadpoolctl's controllers of the BLAS libraries loaded now (numpy's and scipy's own
    OpenBLAS, and any other), empty without threadpoolctl.  Finding them searches the process's
    loaded libraries, which costs more than a small call's arithmetic, so the search is repeated
    only when a module has been imported since the last one: a library is loaded with the module
    that needs it."""
    global _pools, _modules_seen
    if _pools is False:
        return []
    if _pools is None or len(sys.modules) != _modules_seen:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:
            _pools = False
            return []
        _pools = ThreadpoolController().select(user_api="blas").lib_controllers
        _modules_seen = len(sys.modules)  # after the import, which may add modules
    return _pools


@contextlib.contextmanager
def planecal_blas() -> Iterator[None]:
    """A context (or, called, a decorator: ``@planecal_blas()``) running BLAS on
    :data:`BLAS_THREADS` threads, and leaving every BLAS library at the number of threads it had
    on entry.  A library already there is left alone, so a nested use changes nothing.

    Examples
    --------
    >>> from threadpoolctl import threadpool_limits
    >>> from planecal.threads import blas_threads, planecal_blas
    >>> with threadpool_limits(limits=2, user_api="blas"):
    ...     with planecal_blas():
    ...         inside = blas_threads()
    ...     after = blas_threads()
    >>> set(inside), set(after)
    ({1}, {2})
    """
    changed = []
    for pool in blas_pools():
        threads = pool.num_threads
        if threads != BLAS_THREADS:
            pool.set_num_threads(BLAS_THREADS)
            changed.append((pool, threads))
    try:
        yield
    finally:
        for pool, threads in changed:
            pool.set_num_threads(threads)


def blas_threads() -> list[int]:
    """The number of threads of each loaded BLAS library, now."""
    return [pool.num_threads for pool in blas_pools()]


def under_planecal_blas(function: Callable, name: str | None = None) -> Callable:
    """``function`` running under :func:`planecal_blas`, with its name, signature and docstring;
    published as ``planecal.<name>`` (its ``__module__`` and ``__qualname__``), so that pickle
    finds this wrapper there, as a process pool needs."""

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        with planecal_blas():
            return function(*args, **kwargs)

    if name is not None:
        wrapper.__module__, wrapper.__qualname__ = "planecal", name
    return wrapper


def one_blas_thread_for_this_process() -> bool:
    """For a process that runs planecal alone (the ``planecal`` command), before numpy loads
    BLAS: each of :data:`BLAS_VARIABLES` not set already set to :data:`BLAS_THREADS`, so that
    BLAS starts no threads of its own; the processes it starts (a run's workers) inherit them.
    Whether they were set: not where numpy is imported already (a caller's own process, where
    BLAS is loaded and the variables would reach only its children)."""
    if "numpy" in sys.modules:
        return False
    for name in BLAS_VARIABLES:
        os.environ.setdefault(name, str(BLAS_THREADS))
    return True
