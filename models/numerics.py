"""Numerical pieces shared by the problem spec, the identifiability analysis, the metrics, the
report and the back-ends: one home each."""

from __future__ import annotations

import contextlib
import functools

import numpy as np

MAD_TO_SIGMA = 1.4826  # MAD of a normal sample / its standard deviation


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane through ``points`` (m, 3): its unit normal n and offset c, n . p = c."""
    centre = points.mean(axis=0)
    normal = common_normal([points])
    return normal, float(centre @ normal)


def common_normal(point_sets: list[np.ndarray]) -> np.ndarray:
    """Unit normal of parallel planes, each through one of ``point_sets`` (m_k, 3), by least squares."""
    centred = np.vstack([points - points.mean(axis=0) for points in point_sets])
    return np.linalg.svd(centred, full_matrices=False)[2][-1]


def numerical_rank(values: np.ndarray, tolerance: float) -> int:
    """How many of the descending singular values (or |R| diagonal) exceed ``tolerance`` times
    the largest (0 for an all-zero matrix)."""
    values = np.abs(np.asarray(values, dtype=float))
    if values.size == 0 or values[0] <= 0:
        return 0
    return int((values > tolerance * values[0]).sum())


def project_out(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``A`` with its component in the column space of ``B`` removed (eliminates e.g. the plane
    unknowns from a Jacobian's parameter columns)."""
    if B.shape[1] == 0:
        return A
    Q, _ = np.linalg.qr(B)
    return A - Q @ (Q.T @ A)


def mad_sigma(r: np.ndarray) -> float:
    """MAD estimate of the standard deviation of ``r`` (0 when more than half are equal)."""
    return MAD_TO_SIGMA * float(np.median(np.abs(r - np.median(r))))


@functools.cache
def _blas_pools():
    """threadpoolctl's controller of the loaded BLAS libraries, or None without threadpoolctl; found
    once (``threadpool_limits`` searches the loaded libraries on every call, ~3 ms: more than a
    paper-size solve's arithmetic, paid at each of its factors; a failed import searches the path)."""
    try:
        from threadpoolctl import ThreadpoolController
    except ImportError:
        return None
    return ThreadpoolController().select(user_api="blas")


def one_blas_thread():
    """A context running BLAS on one thread (through threadpoolctl, where it is installed): the
    products and QRs of narrow blocks here gain little from threads, and on a machine whose
    cores are busy the threads spin against each other (a calibration ran 2-5x slower so on the
    shared 2-core machine).  Nothing to do where BLAS runs on one thread already."""
    pools = _blas_pools()
    if pools is None or all(pool.num_threads == 1 for pool in pools.lib_controllers):
        return contextlib.nullcontext()
    return pools.limit(limits=1)
