"""planecal's own tail probabilities and quantiles agree with scipy.special's over the degrees of
freedom a calibration meets (fractional Satterthwaite ones to a million touches) and the
probabilities its tests and intervals use, and keep the edge cases' values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import special

from planecal.models import distributions as D

DOFS = [0.5, 1.0, 1.7, 2.0, 3.0, 9.5, 10.0, 12.3, 30.0, 100.0, 1e3, 1e4, 1e5, 1e6]
PROBABILITIES = [1e-10, 1e-6, 1e-3, 0.025, 0.05, 0.3, 0.5, 0.7, 0.95, 0.975, 0.999, 1 - 1e-6]
RTOL = 1e-10  # measured: at most 5e-11, at a million degrees of freedom


@pytest.mark.parametrize("k", DOFS)
def test_chi_square_tail_and_its_inverse(k):
    for p in PROBABILITIES:
        x = float(special.chdtri(k, p))
        assert D.chi2_isf(k, p) == pytest.approx(x, rel=RTOL)
        assert D.chi2_sf(k, x) == pytest.approx(p, rel=RTOL)


@pytest.mark.parametrize("k", DOFS)
def test_student_t_quantiles(k):
    for p in PROBABILITIES:
        assert D.t_ppf(k, p) == pytest.approx(float(special.stdtrit(k, p)), rel=RTOL)


@pytest.mark.parametrize("d1", DOFS)
def test_f_tail_and_quantiles(d1):
    for d2 in (0.5, 3.0, 10.0, 25.5, 1e3, 1e6):
        for p in PROBABILITIES:
            x = float(special.fdtri(d1, d2, p))
            assert D.f_ppf(d1, d2, p) == pytest.approx(x, rel=RTOL)
            assert D.f_sf(d1, d2, x) == pytest.approx(1.0 - p, rel=RTOL, abs=1e-15)


def test_normal_quantiles():
    for p in PROBABILITIES + [1e-300, 1 - 2**-53]:
        assert D.normal_quantile(p) == pytest.approx(float(special.ndtri(p)), rel=1e-14)


def test_edges_match_scipy():
    cases = [
        (D.chi2_isf, special.chdtri, (3.0, 0.0)),
        (D.chi2_isf, special.chdtri, (3.0, 1.0)),
        (D.chi2_sf, special.chdtrc, (3.0, 0.0)),
        (D.chi2_sf, special.chdtrc, (3.0, -1.0)),
        (D.f_ppf, special.fdtri, (3.0, 4.0, 0.0)),
        (D.f_ppf, special.fdtri, (3.0, 4.0, 1.0)),
        (D.f_sf, special.fdtrc, (3.0, 4.0, 0.0)),
        (D.f_sf, special.fdtrc, (3.0, 4.0, math.inf)),
        (D.f_sf, special.fdtrc, (3.0, 4.0, -1.0)),
        (D.t_ppf, special.stdtrit, (5.0, 0.5)),
        (D.t_ppf, special.stdtrit, (5.0, 1.0)),
        (D.normal_quantile, special.ndtri, (0.0,)),
        (D.normal_quantile, special.ndtri, (1.0,)),
    ]
    for ours, theirs, args in cases:
        mine, scipys = ours(*args), float(theirs(*args))
        assert mine == scipys or (math.isnan(mine) and math.isnan(scipys)), (ours.__name__, args)
    assert D.t_ppf(5.0, 0.0) == -math.inf  # (scipy's stdtrit gives +inf there)
    for value in (D.chi2_isf(0.0, 0.5), D.chi2_isf(3.0, 1.5), D.f_sf(-1.0, 2.0, 1.0)):
        assert math.isnan(value)


def test_the_tails_are_monotone_and_complementary():
    """Newton's bracket only works on monotone tails: P + Q = 1 and Q falls with x, across the
    series / continued-fraction switch at x = a + 1."""
    for a in (0.25, 3.0, 50.0, 5e5):
        x = np.linspace(max(a - 5 * math.sqrt(a), 1e-3), a + 5 * math.sqrt(a) + 3, 301)
        tails = np.array([D._gamma_tails(a, v) for v in x])
        assert np.allclose(tails.sum(axis=1), 1.0, rtol=0, atol=1e-14)
        assert np.all(np.diff(tails[:, 1]) <= 1e-15)


def test_pivoted_qr_is_scipys_to_the_bit():
    """numerics.pivoted_qr (geqp3 called directly) gives what scipy.linalg.qr(mode="economic",
    pivoting=True) gives besides Q: tall, wide, rank-deficient (two equal columns) and empty."""
    import scipy.linalg

    from planecal.models.numerics import pivoted_qr

    rng = np.random.default_rng(2)
    tall = rng.standard_normal((9, 5))
    tall[:, 3] = tall[:, 1]
    for a in (tall, rng.standard_normal((4, 7)), np.zeros((3, 0)), rng.standard_normal((6, 6))):
        _, R, order = scipy.linalg.qr(a, mode="economic", pivoting=True)
        mine, my_order = pivoted_qr(a)
        assert np.array_equal(mine, R) and np.array_equal(my_order, order)


def test_lstsq_gelsy_is_scipys_to_the_bit():
    """numerics.lstsq_gelsy (gelsy called directly, lm's and huber's fallback on a nearly singular
    system) gives what scipy.linalg.lstsq(lapack_driver="gelsy") gives: tall, wide, badly
    scaled, rank-deficient and empty systems."""
    import scipy.linalg

    from planecal.models.numerics import lstsq_gelsy

    rng = np.random.default_rng(3)
    for trial in range(60):
        m, n = (int(v) for v in rng.integers(1, 30, 2))
        a = rng.standard_normal((m, n)) * 10.0 ** rng.uniform(-6, 6, n)
        if trial % 3 == 0 and n > 2:
            a[:, 1] = 3 * a[:, 0]
        b = rng.standard_normal(m)
        expected = scipy.linalg.lstsq(a, b, lapack_driver="gelsy")[0]
        assert np.array_equal(lstsq_gelsy(a, b), expected), (m, n)
    assert lstsq_gelsy(np.zeros((0, 3)), np.zeros(0)).tolist() == [0.0, 0.0, 0.0]
