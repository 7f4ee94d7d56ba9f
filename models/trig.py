"""cos and sin of many angles at once (the joint readings' trig of every kinematics pass).

numpy's float64 cos and sin are scalar libm calls, most of a forward kinematics pass.  Here an
angle is reduced to x = k h + r (h = 2 pi / TABLE_SIZE, |r| <= h / 2) and cos x, sin x come from a
correctly rounded table of cos kh, sin kh and short Taylor polynomials of r, in numpy's
elementwise operations: faster than libm for large arrays, slower for small ones, so up to
:data:`FEW` angles go one at a time in Python floats (the same bits) and callers with many small
sets compute them in one call (:meth:`.chain.Readings.many`).  Within 2 ulp of libm, cos 0 = 1 and
sin 0 = 0 exactly; h is split in three parts so that x - k h is as accurate as r while |k| < 2**21
(|x| below about 12 868 rad); beyond that, and for NaN and infinities, numpy's own.
"""

from __future__ import annotations

import decimal
import math
import threading
from functools import cache

import numpy as np

TABLE_SIZE = 1024  # a multiple of 8: the octant's symmetries map the table onto itself
BLOCK = 32768  # angles per block: a forward kinematics chunk's (4096 x 6 joints) in one
FEW = 24  # at most this many angles: one at a time in Python floats (numpy's calls cost more)
REDUCTION_LIMIT = 2.0**21 * 2.0 * math.pi / TABLE_SIZE  # |k| < 2**21 below it


@cache
def _constants() -> tuple:
    """(1 / h, the three parts of h, the cos and sin tables), built once on first use, in decimal
    arithmetic by the octant's symmetries."""
    context = decimal.Context(prec=50)
    step = context.divide(context.multiply(2, _decimal_pi(context)), TABLE_SIZE)
    parts, rest = [], step
    for bits in (32, 32):
        value = float(rest)
        exponent = math.frexp(value)[1]
        part = math.ldexp(round(math.ldexp(value, bits - exponent)), exponent - bits)
        parts.append(part)
        rest = context.subtract(rest, decimal.Decimal(part))
    parts.append(float(rest))
    octant = [
        _decimal_sin_cos(context.multiply(step, j), context) for j in range(TABLE_SIZE // 8 + 1)
    ]
    quarter = TABLE_SIZE // 4
    sin, cos = np.empty(TABLE_SIZE), np.empty(TABLE_SIZE)
    for j in range(TABLE_SIZE):
        turn, i = divmod(j, quarter)
        s, c = (
            octant[i] if i <= quarter // 2 else octant[quarter - i][::-1]
        )  # sin(pi/2 - b) = cos b
        for _ in range(turn):  # a quarter turn: (sin, cos) -> (cos, -sin)
            s, c = c, -s
        sin[j], cos[j] = s, c
    return 1.0 / float(step), tuple(parts), cos, sin


def _decimal_pi(context: decimal.Context) -> decimal.Decimal:
    """pi to the context's precision (the decimal module documentation's series recipe)."""
    with decimal.localcontext(context) as local:
        local.prec += 2
        three = decimal.Decimal(3)
        last, t, total, n, na, d, da = 0, three, 3, 1, 0, 0, 24
        while total != last:
            last = total
            n, na = n + na, na + 8
            d, da = d + da, da + 32
            t = (t * n) / d
            total += t
    return context.plus(total)


def _decimal_sin_cos(x: decimal.Decimal, context: decimal.Context) -> tuple[float, float]:
    """sin x and cos x (|x| <= pi / 4) by their Taylor series in ``context``, rounded to floats."""
    x2, tiny = context.multiply(x, x), decimal.Decimal(10) ** -(context.prec - 5)
    out = []
    for term, k in ((x, 1), (decimal.Decimal(1), 0)):
        total = term
        while abs(term) > tiny:
            term = context.divide(context.minus(context.multiply(term, x2)), (k + 1) * (k + 2))
            total, k = context.add(total, term), k + 2
        out.append(float(total))
    return out[0], out[1]


def cos_sin(angles) -> tuple[np.ndarray, np.ndarray]:
    """cos and sin of ``angles`` (float arrays of their shape, C-contiguous)."""
    x = np.asarray(angles, dtype=float)
    if x.size <= FEW:
        cos, sin = zip(*map(_scalar_cos_sin, x.ravel().tolist())) if x.size else ((), ())
        return np.array(cos).reshape(x.shape), np.array(sin).reshape(x.shape)
    cos, sin = np.empty(x.shape), np.empty(x.shape)
    if x.size <= BLOCK:
        _piece(x, cos.reshape(-1), sin.reshape(-1))
    else:  # the last axis's rows in blocks (a row of a transposed input is read strided)
        rows, cos_rows, sin_rows = (a.reshape(-1, x.shape[-1]) for a in (x, cos, sin))
        for row, cos_row, sin_row in zip(rows, cos_rows, sin_rows):
            for lo in range(0, len(row), BLOCK):
                block = slice(lo, lo + BLOCK)
                _piece(row[block], cos_row[block], sin_row[block])
    return cos, sin


def _scalar_cos_sin(x: float) -> tuple[float, float]:
    """:func:`_piece`'s operations on one Python float, in the same order: the same bits (IEEE
    doubles either way, numpy's operations one at a time), without numpy's cost per call."""
    inverse_step, (h1, h2, h3), cos_table, sin_table = _tables()
    if not abs(x) < REDUCTION_LIMIT:
        return float(np.cos(x)), float(np.sin(x))
    scaled = x * inverse_step
    k = math.copysign(round(scaled), scaled)  # as np.rint: half to even, a zero keeps the sign
    r = x - k * h1
    r -= k * h2
    r -= k * h3
    index = int(k) & (TABLE_SIZE - 1)
    c_k, s_k = cos_table[index], sin_table[index]
    r2 = r * r
    sin_r = r2 * (1.0 / 120.0)
    sin_r -= 1.0 / 6.0
    sin_r *= r2
    sin_r *= r
    sin_r += r
    cos_r1 = r2 * (1.0 / 24.0)
    cos_r1 -= 0.5
    cos_r1 *= r2
    sin = s_k * cos_r1
    sin += c_k * sin_r
    sin += s_k
    cos = c_k * cos_r1
    cos -= s_k * sin_r
    cos += c_k
    return cos, sin


@cache
def _tables() -> tuple:
    """:func:`_constants` with the tables as lists of
    Python floats (for :func:`_scalar_cos_sin`)."""
    inverse_step, parts, cos_table, sin_table = _constants()
    return inverse_step, parts, cos_table.tolist(), sin_table.tolist()


_SCRATCH = threading.local()


def _scratch() -> tuple[np.ndarray, np.ndarray]:
    """This thread's work arrays, allocated once: fresh temporaries of this size would be
    mapped and page-faulted at every call where the allocator returns them to the system."""
    found = getattr(_SCRATCH, "arrays", None)
    if found is None:
        found = _SCRATCH.arrays = np.empty((8, BLOCK)), np.empty(BLOCK, dtype=np.intp)
    return found


def _piece(x: np.ndarray, cos: np.ndarray, sin: np.ndarray) -> None:
    """cos and sin of the angles ``x`` (at most BLOCK,
    any layout) into the flat ``cos``, ``sin``."""
    work, index_work = _scratch()
    n = x.size
    angle, k, r, r2, sin_r, cos_r1, c_k, s_k = (row[:n] for row in work)
    index = index_work[:n]
    np.copyto(angle.reshape(x.shape), x)
    inverse_step, (h1, h2, h3), cos_table, sin_table = _constants()
    with np.errstate(invalid="ignore", over="ignore"):  # NaN, infinite or huge: numpy's below
        np.multiply(angle, inverse_step, out=k)
        np.rint(k, out=k)
        np.multiply(k, h1, out=r2)
        np.subtract(
            angle, r2, out=r
        )  # exact (Sterbenz): k h1 is exact and within a factor 2 of x, or k = 0
        np.multiply(k, h2, out=r2)
        r -= r2
        np.multiply(k, h3, out=r2)
        r -= r2
        np.copyto(index, k, casting="unsafe")
        index &= TABLE_SIZE - 1
        np.take(cos_table, index, out=c_k)
        np.take(sin_table, index, out=s_k)
        np.multiply(r, r, out=r2)
        np.multiply(
            r2, 1.0 / 120.0, out=sin_r
        )  # sin r = r - r^3/6 + r^5/120, cos r - 1 = -r^2/2 + r^4/24
        sin_r -= 1.0 / 6.0
        sin_r *= r2
        sin_r *= r
        sin_r += r
        np.multiply(r2, 1.0 / 24.0, out=cos_r1)
        cos_r1 -= 0.5
        cos_r1 *= r2
        np.multiply(s_k, cos_r1, out=sin)
        np.multiply(c_k, sin_r, out=k)
        sin += k
        sin += s_k
        np.multiply(c_k, cos_r1, out=cos)
        np.multiply(s_k, sin_r, out=k)
        cos -= k
        cos += c_k
    if n and not -REDUCTION_LIMIT < angle.min() <= angle.max() < REDUCTION_LIMIT:  # NaN fails too
        far = ~(np.abs(angle) < REDUCTION_LIMIT)
        cos[far], sin[far] = np.cos(angle[far]), np.sin(angle[far])
