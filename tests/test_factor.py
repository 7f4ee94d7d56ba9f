"""The streamed normal equations and R factor equal those of the whole Jacobian, and the solver,
the identifiability analysis and the covariance share them."""

import numpy as np
import pytest

from planecal.models import kinematics
from planecal.models.factor import factor_of
from planecal.models.identifiability import identifiable_problem
from planecal.models.simulate import paper_spec, simulate
from planecal.solvers import get_solver


@pytest.fixture(scope="module")
def paper():
    return simulate(paper_spec(gauge=True, touches_per_plane=15, encoder_noise=1e-5, seed=4))


def test_chunked_factors_equal_those_of_the_whole_matrix():
    rng = np.random.default_rng(0)
    J, r = rng.normal(size=(103, 7)), rng.normal(size=103)
    J[:, 6] = J[:, 0] - J[:, 1]  # an exact null direction survives the folding
    for triangular in (True, False):
        f = factor_of(J, r, chunk=10, triangular=triangular)
        np.testing.assert_allclose(f.gram, J.T @ J, atol=1e-12)
        np.testing.assert_allclose(f.gradient, J.T @ r, atol=1e-12)
        assert f.rss == pytest.approx(r @ r, rel=1e-14)
    f = factor_of(J, r, chunk=10, triangular=True)
    np.testing.assert_allclose(
        f.top.T @ f.top, np.column_stack([J, r]).T @ np.column_stack([J, r]), atol=1e-11
    )
    assert np.linalg.svd(f.R, compute_uv=False)[-1] < 1e-13 * np.linalg.norm(J, 2)
    sub = f.select([0, 2, 5])
    np.testing.assert_allclose(sub.gram, J[:, [0, 2, 5]].T @ J[:, [0, 2, 5]], atol=1e-12)


@pytest.mark.parametrize("formulation", ["point-to-plane", "aligned-difference"])
def test_problem_factor_streams_over_touch_chunks(paper, monkeypatch, formulation):
    monkeypatch.setattr("planecal.models.problem.CHUNK", 7)  # many chunks, one partial
    problem, full, _ = identifiable_problem(paper.nominal, paper.planes, paper.touches, formulation)
    x = np.linspace(-0.01, 0.01, problem.n_unknowns)
    r, J = problem.residual_jacobian(x)
    f = problem.factor(x, triangular=True)
    np.testing.assert_allclose(f.gram, J.T @ J, rtol=1e-10, atol=1e-8 * np.abs(J.T @ J).max())
    np.testing.assert_allclose(f.gradient, J.T @ r, rtol=1e-10, atol=1e-8 * np.abs(J.T @ r).max())
    np.testing.assert_array_equal(problem.residual(x), r)  # the same numbers as the whole pass
    # the solved problem starts from the analysed one's factor, restricted to its columns
    r0, J0 = problem.residual_jacobian(problem.x0)
    np.testing.assert_allclose(
        problem.factor(problem.x0).gram, J0.T @ J0, rtol=1e-9, atol=1e-9 * np.abs(J0).max() ** 2
    )


def test_lm_evaluates_at_most_one_jacobian_per_iteration(paper, monkeypatch):
    problem, _, _ = identifiable_problem(
        paper.nominal, paper.planes, paper.touches, "point-to-plane"
    )
    passes = []

    def counting(jacobian):
        def counted(*a):
            passes.append(1)
            return jacobian(*a)

        return counted

    # the full tip Jacobian, or along each touch's normal
    for name in ("tip_jacobian", "tip_jacobian_along"):
        monkeypatch.setattr(f"planecal.models.problem.{name}", counting(getattr(kinematics, name)))
    result = get_solver("lm").solve(problem)
    assert result.ok
    # at most one Jacobian pass per iteration; the start's comes from the identifiability analysis
    assert len(passes) == result.info["jacobians"] - 1 <= result.iterations


def test_both_folds_give_each_factor_as_its_own_fold_does():
    from planecal.models.factor import FactorBuilder

    rng = np.random.default_rng(1)
    J, r = rng.normal(size=(53, 6)) * [1, 1e3, 1e-3, 1, 5, 1], rng.normal(size=53)
    folds = {}
    for triangular, both in ((False, False), (True, False), (False, True)):
        builder = FactorBuilder(6, triangular, both)
        for lo in range(0, 53, 10):
            builder.add(J[lo : lo + 10], r[lo : lo + 10])
        folds[triangular, both] = builder.factor()
    gram, triangle, together = folds[False, False], folds[True, False], folds[False, True]
    np.testing.assert_array_equal(together.gram, gram.gram)
    np.testing.assert_array_equal(together.gradient, gram.gradient)
    np.testing.assert_array_equal(together.top, triangle.top)
    assert together.rss == gram.rss == triangle.rss and gram.top is None


def test_lm_folds_the_triangle_with_the_normal_equations_once_it_falls_back(paper, monkeypatch):
    """Every parameter free: the normal equations are singular and lm's steps fall back to the
    triangle.  After the first fallback asked for it (one pass of its own), each linearisation's
    pass folds the triangle too, and the solve is the one that folds them apart, to the bit."""
    from planecal.models import factor as factor_module
    from planecal.models.build import build_problem

    def problem():
        return build_problem(paper.nominal, paper.planes, paper.touches, free="all")

    def solve(fold_both: bool):
        own = []
        original = factor_module.FactorBuilder

        def builder(n, triangular, both=False):
            own.append(triangular)
            return original(n, triangular, both and fold_both)

        monkeypatch.setattr("planecal.models.problem.FactorBuilder", builder)
        result = get_solver("lm").solve(problem())
        monkeypatch.undo()
        return result, own

    together, passes = solve(True)
    apart, passes_apart = solve(False)
    assert together.info["lstsq_fallbacks"] >= 3 and together.ok
    np.testing.assert_array_equal(together.x, apart.x)
    assert together.history == apart.history
    assert passes.count(True) == 1 < passes_apart.count(True) == together.info["lstsq_fallbacks"]


def test_each_consumer_gets_its_own_fold_where_both_were_folded(paper):
    """After a triangle was asked where the Gram factor was held, the problem folds both: a Gram
    consumer gets the rows' J'J and a triangle consumer R'R, each bit for bit what its own pass
    on a fresh problem gives."""
    from planecal.models.build import build_problem

    def problem():
        return build_problem(paper.nominal, paper.planes, paper.touches, free="all")

    p, x = problem(), np.linspace(-0.01, 0.01, problem().n_unknowns)
    p.factor(x)
    p.factor(x, triangular=True)  # the Gram factor did not serve: both from now on
    y = 0.5 * x
    both = p.factor(y)
    assert both.top is not None and both.summed
    gram_pass, triangle_pass = problem().factor(y), problem().factor(y, triangular=True)
    np.testing.assert_array_equal(both.gram, gram_pass.gram)
    np.testing.assert_array_equal(both.gradient, gram_pass.gradient)
    triangle = p.factor(y, triangular=True)
    np.testing.assert_array_equal(triangle.top, triangle_pass.top)
    np.testing.assert_array_equal(triangle.gram, triangle_pass.gram)
    assert not triangle_pass.summed and gram_pass.top is None
