"""Numerical pieces shared by the problem spec, the identifiability analysis, the metrics, the
report and the back-ends: one home each."""

from __future__ import annotations

import contextlib
import ctypes
import functools
import importlib.machinery
import importlib.util
import sys
from pathlib import Path

import numpy as np

MAD_TO_SIGMA = 1.4826  # MAD of a normal sample / its standard deviation
# glibc's malloc, fixed where its dynamic rule ends up after freeing a large array: blocks below
# 32 MiB (its DEFAULT_MMAP_THRESHOLD_MAX) come from the heap, and up to twice that of freed memory
# at the heap's top stays mapped for reuse (see :func:`reuse_freed_memory`)
MMAP_THRESHOLD, TRIM_THRESHOLD = 32 << 20, 64 << 20
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # mallopt's parameter numbers (malloc.h)


FLAPACK = "scipy.linalg._flapack"  # the compiled module scipy.linalg.lapack's functions are


def load_lapack():
    """scipy's LAPACK wrappers (scipy.linalg.lapack's functions are those of its compiled module
    scipy.linalg._flapack, the same objects), loaded without scipy's packages, whose import
    (scipy.linalg's array-API layer pulls in numpy.testing, numpy.f2py and more) costs more than a
    small calibration's arithmetic.  scipy.linalg.lapack itself where scipy.linalg is loaded
    already or the module is not where scipy keeps it; a later import of scipy.linalg takes the
    module loaded here."""
    if "scipy.linalg" not in sys.modules:
        module = sys.modules.get(FLAPACK) or _load_flapack()
        if module is not None:
            return module
    from scipy.linalg import lapack

    return lapack


def _load_flapack():
    """scipy.linalg._flapack loaded from scipy's folder by itself (found, not imported: scipy's
    own ``__init__`` loads its test runner and more), or None where it is not there."""
    spec = importlib.util.find_spec("scipy")
    if spec is None or not spec.submodule_search_locations:
        return None
    directory = Path(spec.submodule_search_locations[0]) / "linalg"
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = directory / f"_flapack{suffix}"
        if path.is_file():
            loader = importlib.machinery.ExtensionFileLoader(FLAPACK, str(path))
            module = importlib.util.module_from_spec(
                importlib.util.spec_from_file_location(FLAPACK, path, loader=loader)
            )
            try:
                loader.exec_module(module)
            except ImportError:
                return None
            sys.modules[FLAPACK] = module
            return module
    return None


lapack = load_lapack()


def pivoted_qr(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R (min(m, n), n) and the column order of the QR factorisation of ``a`` (m, n) with column
    pivoting (LAPACK geqp3, its optimal workspace queried first): what
    ``scipy.linalg.qr(a, mode="economic", pivoting=True)`` returns besides Q, to the bit."""
    a = np.asarray_chkfinite(a)
    m, n = a.shape
    if a.size == 0:
        return np.empty((min(m, n), n)), np.arange(n, dtype=np.int32)
    lwork = int(lapack.dgeqp3(a, lwork=-1)[-2][0])
    packed, order, _, _, info = lapack.dgeqp3(a, lwork=lwork)
    if info < 0:
        raise ValueError(f"illegal value in {-info}th argument of internal geqp3")
    return np.triu(packed if m < n else packed[:n]), order - 1


def lstsq_gelsy(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The least-squares solution of ``a x = b`` (``a`` (m, n), ``b`` (m,)) by complete orthogonal
    factorisation (LAPACK gelsy, its optimal workspace queried first, rank cut at machine
    epsilon): what ``scipy.linalg.lstsq(a, b, lapack_driver="gelsy")[0]`` returns, to the bit,
    without the scipy.linalg package."""
    a, b = np.asarray_chkfinite(a, dtype=float), np.asarray_chkfinite(b, dtype=float)
    m, n = a.shape
    if m == 0 or n == 0:
        return np.zeros(n)
    if m < n:  # gelsy writes the solution into b: room for n entries
        b = np.concatenate([b, np.zeros(n - m)])
    cond = np.finfo(float).eps
    work, info = lapack.dgelsy_lwork(m, n, 1, cond)
    if info != 0:
        raise ValueError(f"internal work array size computation failed: {info}")
    pivots = np.zeros((n, 1), dtype=np.int32)
    x, info = lapack.dgelsy(a, b, pivots, cond, int(work.real), False, False)[1::3]
    if info < 0:
        raise ValueError(f"illegal value in {-info}-th argument of internal gelsy")
    return x[:n]


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane through ``points`` (m, 3): its unit normal n and offset c, n . p = c."""
    centre = points.mean(axis=0)
    normal = common_normal([points])
    return normal, float(centre @ normal)


def common_normal(point_sets: list[np.ndarray]) -> np.ndarray:
    """Unit normal of parallel planes, each through one
    of ``point_sets`` (m_k, 3), by least squares."""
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


def cholesky(A: np.ndarray) -> np.ndarray | None:
    """The upper Cholesky factor of A (LAPACK potrf, as ``scipy.linalg.cho_factor`` computes it,
    without the overhead of its wrappers, which every step of a small solve would pay), or None
    where A is not positive definite; non-finite A raises ValueError as cho_factor does."""
    if not np.all(np.isfinite(A)):
        raise ValueError("array must not contain infs or NaNs")
    factor, info = lapack.dpotrf(A, lower=0, clean=0)
    return None if info else factor


def cholesky_solve(factor: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with A x = b from A's :func:`cholesky` factor
    (LAPACK potrs, as ``scipy.linalg.cho_solve``)."""
    return lapack.dpotrs(factor, b, lower=0)[0]


def min_norm_lstsq(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.lstsq(A, b, rcond=None)[0]`` for one right-hand side (m, n) x (m,), to the bit:
    LAPACK's gelsd with the same cut (singular values below eps max(m, n) times the largest),
    without numpy's wrapper, a large part of a small solve's time (paid at every step of a row's
    alignment)."""
    m, n = A.shape
    lwork, iwork = _gelsd_work(m, n)
    rhs = b if m >= n else np.concatenate([b, np.zeros(n - m)])
    x, _, _, info = lapack.dgelsd(A, rhs, lwork, iwork, cond=np.finfo(float).eps * max(m, n))
    if info > 0:
        raise np.linalg.LinAlgError("SVD did not converge in Linear Least Squares")
    return x[:n]


@functools.cache
def _gelsd_work(m: int, n: int) -> tuple[int, int]:
    lwork, iwork, _ = lapack.dgelsd_lwork(m, n, 1)
    return int(lwork), int(iwork)


def condition_exceeds(A: np.ndarray, factor: np.ndarray, limit: float) -> bool:
    """``np.linalg.cond(A) > limit`` for a positive definite A with its :func:`cholesky` factor R
    (R'R = A), without A's SVD where a bound decides it.  First the cheapest: cond_2(A) <=
    |A|_F |R^-1|_F^2 (|A^-1|_2 <= trace A^-1 = |R^-1|_F^2), from the triangle's own inverse
    (trtri: a third of potri's work, and no product that BLAS threads); then cond_2(A) <=
    cond_1(A) for a symmetric A, from the inverse potri gives.  Each is off by at most about
    n eps cond (6e-5 at n = 27 and cond 1e10), so below limit / 2 the SVD's answer is no."""
    half = limit / 2
    inverse_R, info = lapack.dtrtri(factor, lower=0)  # its lower triangle: the factor's, ignored
    if info == 0:
        upper = np.square(inverse_R[_upper_triangle(len(A))]).sum()
        if np.sqrt(np.einsum("ij,ij->", A, A)) * upper < half:
            return False
    inverse = np.triu(lapack.dpotri(factor, lower=0)[0])
    inverse += np.triu(inverse, 1).T
    bound = np.abs(A).sum(axis=0).max() * np.abs(inverse).sum(axis=0).max()
    return bool(bound >= half and np.linalg.cond(A) > limit)


@functools.cache
def _upper_triangle(n: int) -> np.ndarray:
    """The mask of an n x n matrix's upper triangle, diagonal included."""
    mask = np.triu(np.ones((n, n), dtype=bool))
    mask.setflags(write=False)
    return mask


def median(a: np.ndarray) -> float:
    """``np.median`` of a 1-D float array, to the bit, without its overhead (twice in every
    robust scale): the middle of one partition, or the mean of the
    middle two; NaN where ``a`` has one (the partition's last), np.median's own answer if empty."""
    n = len(a)
    if n == 0:
        return float(np.median(a))
    middle = [n // 2 - 1, n // 2, n - 1] if n % 2 == 0 else [n // 2, n - 1]
    part = np.partition(a, middle)
    if np.isnan(part[-1]):
        return float("nan")
    return float((part[n // 2 - 1] + part[n // 2]) / 2.0 if n % 2 == 0 else part[n // 2])


def mad_sigma(r: np.ndarray) -> float:
    """MAD estimate of the standard deviation of ``r`` (0 when more than half are equal)."""
    r = np.asarray(r, dtype=float).ravel()
    return MAD_TO_SIGMA * median(np.abs(r - median(r)))


@functools.cache
def _blas_pools():
    """threadpoolctl's controller of the loaded BLAS libraries, or None without threadpoolctl; found
    once (``threadpool_limits`` searches the loaded libraries on every call, which costs more than
    a small solve's arithmetic at each of its factors; a failed import searches the path)."""
    try:
        from threadpoolctl import ThreadpoolController
    except ImportError:
        return None
    return ThreadpoolController().select(user_api="blas")


def reuse_freed_memory() -> bool:
    """Have glibc's malloc keep the memory numpy frees for its next arrays, for the rest of this
    process (:data:`MMAP_THRESHOLD`, :data:`TRIM_THRESHOLD`); whether it was set (False off glibc).
    By default glibc returns the heap's free top to the system once it exceeds twice the largest
    block freed so far, and a pass's temporaries, freed together, often do: the next pass then
    faults every page in again.  The ``planecal`` command and the processes a run starts call
    this; the process then keeps up to 64 MiB of freed memory mapped."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # no C library to ask, or one without mallopt
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return (
        mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
        and mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
    )


def one_blas_thread_from_now() -> None:
    """BLAS on one thread for the rest of this process (a pool worker forked from a process whose
    BLAS was loaded with a thread per core, so that the thread variables set for workers do not
    reach it); nothing to do without threadpoolctl."""
    pools = _blas_pools()
    if pools is not None:
        pools.limit(limits=1)


def one_blas_thread():
    """A context running BLAS on one thread (through threadpoolctl, where it is installed): the
    products and QRs of narrow blocks here gain little from threads, and on a machine whose
    cores are busy the threads spin against each other.  Nothing to do where BLAS runs on one
    thread already."""
    pools = _blas_pools()
    if pools is None or all(pool.num_threads == 1 for pool in pools.lib_controllers):
        return contextlib.nullcontext()
    return pools.limit(limits=1)


def rms(values) -> float:
    """Root mean square of values (m,), or of the lengths of vectors (m, k)."""
    values = np.asarray(values, dtype=float)
    return float(np.sqrt(np.mean(values**2 if values.ndim == 1 else np.sum(values**2, axis=-1))))
