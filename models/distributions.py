"""Tail probabilities and quantiles of the normal, chi-square, F and Student t distributions: the
thresholds of the plausibility gate, the model choice and the prediction intervals.

The standard library alone computes them (the regularised incomplete gamma and beta functions by
their series and continued fractions, inverted by Newton's method inside a bracket), so that a
calibration does not import scipy.special, whose import costs more than the small-data
calibration's arithmetic.  Degrees of freedom may be fractional (Satterthwaite's) or as large as a
million touches; the results agree with scipy.special's to 1e-10 relative
(``tests/test_distributions.py``).
"""

from __future__ import annotations

import functools
import math
from statistics import NormalDist

import numpy as np

EPS = 2.0**-52
TINY = 1e-300
MAX_TERMS = 100_000  # a series or continued fraction converges in O(sqrt(shape)) terms
MAX_NEWTON = 200
_STANDARD_NORMAL = NormalDist()


def _numpy_float(function):
    """Return a numpy float64, as scipy.special does: dividing by a quantile of 0 then gives inf
    (under the caller's np.errstate), not ZeroDivisionError."""

    @functools.wraps(function)
    def wrapped(*args):
        return np.float64(function(*args))

    return wrapped


@_numpy_float
def normal_quantile(p: float) -> float:
    """The standard normal quantile at ``p`` in (0, 1) (scipy.special.ndtri); -inf, inf at 0, 1."""
    if p <= 0.0:
        return -math.inf if p == 0.0 else math.nan
    if p >= 1.0:
        return math.inf if p == 1.0 else math.nan
    return _STANDARD_NORMAL.inv_cdf(p)


@_numpy_float
def chi2_sf(k: float, x: float) -> float:
    """P(X > x) for X chi-square with ``k`` degrees of freedom (scipy.special.chdtrc)."""
    if not (k > 0 and x >= 0):
        return math.nan
    return 1.0 if x == 0 else _gamma_tails(k / 2.0, x / 2.0)[1]


@_numpy_float
def chi2_isf(k: float, p: float) -> float:
    """The x with P(X > x) = ``p``, X chi-square with ``k`` degrees of freedom
    (scipy.special.chdtri)."""
    if not k > 0 or not 0.0 <= p <= 1.0:
        return math.nan
    if p == 0.0:
        return math.inf
    if p == 1.0:
        return 0.0
    a = k / 2.0
    # Wilson-Hilferty's cube of a normal, then Newton on the log of the smaller tail in
    # u = log(x / 2) (its slope: the gamma density times dx/du), which keeps a quantile near 0
    # to full relative precision
    z, c = normal_quantile(1.0 - p), 2.0 / (9.0 * k)
    cube = k * (1.0 - c + z * math.sqrt(c)) ** 3
    small = math.log(1e-3 * k) + 2.0 / k * math.log(p)  # (the lower tail near 0 ~ x^(k/2))
    start = min(max(math.log(cube) if cube > 0 else small, small, -700.0), 700.0) - math.log(2.0)

    def tail(u):
        y = math.exp(min(u, 700.0))
        lower, upper = _gamma_tails(a, y)
        slope = math.exp(_log_gamma_density(a, y) + u)
        return _log_tail(upper, -slope) if p < 0.5 else _log_tail(lower, slope)

    target = math.log(p) if p < 0.5 else math.log1p(-p)
    u = _newton(tail, target, start, -math.inf, math.inf, rising=p >= 0.5)
    return 2.0 * math.exp(u)


@_numpy_float
def f_sf(d1: float, d2: float, x: float) -> float:
    """P(X > x) for X F-distributed with (``d1``, ``d2``) degrees of freedom
    (scipy.special.fdtrc)."""
    if not (d1 > 0 and d2 > 0 and x >= 0):
        return math.nan
    if x == 0:
        return 1.0
    if math.isinf(x):
        return 0.0
    return _beta_tails(d2 / 2.0, d1 / 2.0, d2 / (d2 + d1 * x), d1 * x / (d2 + d1 * x))[0]


@_numpy_float
def f_ppf(d1: float, d2: float, p: float) -> float:
    """The x with P(X <= x) = ``p``, X F-distributed with (``d1``, ``d2``) degrees of freedom
    (scipy.special.fdtri)."""
    if not (d1 > 0 and d2 > 0) or not 0.0 <= p <= 1.0:
        return math.nan
    if p == 0.0:
        return 0.0
    if p == 1.0:
        return math.inf
    # P(X <= x) = I_w(d1/2, d2/2) with w = d1 x / (d1 x + d2)
    w, rest = _beta_inverse(d1 / 2.0, d2 / 2.0, p)
    return d2 * w / (d1 * rest) if rest > 0.0 else math.inf


@_numpy_float
def t_ppf(k: float, p: float) -> float:
    """The Student t quantile at ``p`` with ``k`` degrees of freedom (scipy.special.stdtrit)."""
    if not k > 0 or not 0.0 <= p <= 1.0:
        return math.nan
    if p == 0.5:
        return 0.0
    if p in (0.0, 1.0):
        return math.copysign(math.inf, p - 0.5)
    # P(|T| > t) = I_w(k/2, 1/2) with w = k / (k + t^2)
    w, rest = _beta_inverse(k / 2.0, 0.5, 2.0 * min(p, 1.0 - p))
    t = math.sqrt(k * rest / w) if w > 0 else math.inf
    return t if p > 0.5 else -t


def _log_tail(tail: float, slope: float) -> tuple[float, float]:
    """(log tail, its slope) from a tail probability and its slope (a tail underflowed to 0 has
    no finite log: the Newton step then bisects)."""
    if tail <= 0.0:
        return -math.inf, math.nan
    return math.log(tail), slope / tail


def _newton(log_tail, target: float, start: float, lo: float, hi: float, rising: bool) -> float:
    """The y in (lo, hi) where log_tail(y) = (value, slope), increasing in y where ``rising``
    (else decreasing), reaches ``target``, from ``start``: Newton's steps inside the bracket the
    evaluations narrow, a bisection where a step would leave it (a step of max(1, |y|) outwards
    while the bracket has no end on that side)."""
    y = start
    for _ in range(MAX_NEWTON):
        value, slope = log_tail(y)
        miss = value - target
        if miss == 0.0:
            return y
        if (miss < 0) == rising:
            lo = y
        else:
            hi = y
        candidate = y - miss / slope if math.isfinite(slope) and slope != 0.0 else math.nan
        if not lo < candidate < hi:  # bisect, or step out of a side the bracket has no end on
            if math.isfinite(lo) and math.isfinite(hi):
                candidate = (lo + hi) / 2.0
            else:
                candidate = y + (1.0 if math.isinf(hi) else -1.0) * max(1.0, abs(y))
        if abs(candidate - y) <= 4.0 * EPS * max(abs(candidate), 1.0):
            return candidate
        y = candidate
    return y


def _log_gamma_density(a: float, x: float) -> float:
    """log(x^(a-1) e^-x / Gamma(a)), the gamma(a) density at x: for large a as
    a (log(x/a) - (x/a - 1)) - log x + (log(a / 2 pi)) / 2 - Stirling's correction, which keeps the
    terms of size a from cancelling."""
    if x <= 0:
        return -math.inf
    if a < 10.0:
        return (a - 1.0) * math.log(x) - x - math.lgamma(a)
    t = x / a - 1.0
    return (
        a * (math.log1p(t) - t) - math.log(x) + 0.5 * math.log(a / (2.0 * math.pi)) - _stirling(a)
    )


def _stirling(a: float) -> float:
    """log Gamma(a) - ((a - 1/2) log a - a + log(2 pi) / 2), by its asymptotic series (a >= 10:
    the first omitted term is below 1e-12)."""
    inverse = 1.0 / a
    square = inverse * inverse
    return inverse * (
        1.0 / 12.0 - square * (1.0 / 360.0 - square * (1.0 / 1260.0 - square / 1680.0))
    )


def _gamma_tails(a: float, x: float) -> tuple[float, float]:
    """(P(a, x), Q(a, x)), the regularised lower and upper incomplete gamma functions: the series
    of P below x = a + 1, the continued fraction of Q above (each tail computed where it is the
    smaller, the other as its complement)."""
    if x <= 0:
        return 0.0, 1.0
    front = math.exp(_log_gamma_density(a, x) + math.log(x))  # x^a e^-x / Gamma(a)
    if x < a + 1.0:
        term = total = 1.0 / a
        for n in range(1, MAX_TERMS):
            term *= x / (a + n)
            total += term
            if abs(term) < abs(total) * EPS:
                break
        lower = min(front * total, 1.0)
        return lower, 1.0 - lower
    # Lentz's evaluation of Q's continued fraction
    b = x + 1.0 - a
    c, d = 1.0 / TINY, 1.0 / b
    h = d
    for n in range(1, MAX_TERMS):
        an = -n * (n - a)
        b += 2.0
        d = an * d + b
        d = TINY if abs(d) < TINY else d
        c = b + an / c
        c = TINY if abs(c) < TINY else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < EPS:
            break
    upper = min(front * h, 1.0)
    return 1.0 - upper, upper


def _beta_tails(a: float, b: float, x: float, y: float | None = None) -> tuple[float, float]:
    """(I_x(a, b), 1 - I_x(a, b)), the regularised incomplete beta function and its complement,
    by the continued fraction on the side of x where it converges fast (each computed directly
    where it is the smaller); ``y``: 1 - x where the caller has it to more digits."""
    y = 1.0 - x if y is None else y
    if x <= 0:
        return 0.0, 1.0
    if y <= 0:
        return 1.0, 0.0
    if x > (a + 1.0) / (a + b + 2.0):
        upper, lower = _beta_tails(b, a, y, x)
        return lower, upper
    front = math.exp(_log_beta_front(a, b, x, y) - math.log(a))
    lower = min(front * _beta_fraction(a, b, x), 1.0)
    return lower, 1.0 - lower


def _log_beta_front(a: float, b: float, x: float, y: float) -> float:
    """log(x^a y^b / B(a, b)) with y = 1 - x (each log from the smaller of x and y); where a or b
    is large, through Stirling's form of the gamma functions, whose terms of size a + b would
    otherwise cancel."""
    log_x = math.log(x) if x < 0.5 else math.log1p(-y)
    log_y = math.log(y) if y < 0.5 else math.log1p(-x)
    s = a + b
    if max(a, b) < 10.0:
        return math.lgamma(s) - math.lgamma(a) - math.lgamma(b) + a * log_x + b * log_y
    if min(a, b) >= 10.0:
        return (
            a * (log_x + math.log(s / a))
            + b * (log_y + math.log(s / b))
            + 0.5 * math.log(a * b / (2.0 * math.pi * s))
            + _stirling(s)
            - _stirling(a)
            - _stirling(b)
        )
    big, small = (a, b) if a >= b else (b, a)
    # log Gamma(s) - log Gamma(big), both large
    ratio = (big - 0.5) * math.log1p(small / big) + small * (math.log(s) - 1.0)
    ratio += _stirling(s) - _stirling(big)
    return ratio - math.lgamma(small) + a * log_x + b * log_y


def _beta_fraction(a: float, b: float, x: float) -> float:
    """The continued fraction of I_x(a, b) (Lentz's method; fast for x < (a + 1) / (a + b + 2))."""
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (TINY if abs(d) < TINY else d)
    h = d
    for m in range(1, MAX_TERMS):
        m2 = 2 * m
        even = m * (b - m) * x / ((qam + m2) * (a + m2))
        odd = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        for coefficient in (even, odd):
            d = 1.0 + coefficient * d
            d = 1.0 / (TINY if abs(d) < TINY else d)
            c = 1.0 + coefficient / c
            c = TINY if abs(c) < TINY else c
            delta = d * c
            h *= delta
        if abs(delta - 1.0) < EPS:
            break
    return h


def _beta_inverse(a: float, b: float, p: float) -> tuple[float, float]:
    """(w, 1 - w) with I_w(a, b) = ``p``: Newton's method on the log of the smaller tail in
    u = log(w / (1 - w)), from which both w and 1 - w follow to full relative precision however
    near 0 or 1 the quantile lies (its slope: the density w^(a-1) (1-w)^(b-1) / B(a, b) times
    dw/du = w (1 - w))."""
    upper_side = p > 0.5
    target = math.log1p(-p) if upper_side else math.log(p)

    def parts(u):
        u = min(max(u, -700.0), 700.0)
        return 1.0 / (1.0 + math.exp(-u)), 1.0 / (1.0 + math.exp(u))

    def log_tail(u):
        w, rest = parts(u)
        lower, upper = _beta_tails(a, b, w, rest)
        slope = math.exp(_log_beta_front(a, b, w, rest)) if w > 0 and rest > 0 else 0.0
        return _log_tail(upper, -slope) if upper_side else _log_tail(lower, slope)

    # the start: the normal approximation of the beta's mean and sd, kept inside (0, 1)
    mean = a / (a + b)
    sd = math.sqrt(a * b / ((a + b) ** 2 * (a + b + 1.0)))
    w = min(max(mean + normal_quantile(p) * sd, mean * 1e-3), 1.0 - (1.0 - mean) * 1e-3)
    u = _newton(log_tail, target, math.log(w / (1.0 - w)), -math.inf, math.inf, not upper_side)
    return parts(u)
