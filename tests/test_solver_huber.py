"""The ``huber`` back-end's own pieces: cvxpy status mapping, option checks, construction without
cvxpy, and its robust scale."""

import sys

import numpy as np
import pytest

from planecal.models.errors import InputError
from planecal.solvers import Status, UnknownOptionError, UnknownSolverError, available, get_solver
from planecal.solvers.huber import (
    CVXPY_STATUS,
    SCALE_FLOOR,
    Huber,
    cvxpy_status,
    huber_loss,
    mad_sigma,
    robust_scale,
)

EXPECTED_STATUS = {
    "optimal": None,
    "optimal_inaccurate": None,
    "infeasible": Status.INFEASIBLE,
    "infeasible_inaccurate": Status.INFEASIBLE,
    "infeasible_or_unbounded": Status.INFEASIBLE,
    "unbounded": Status.DIVERGED,
    "unbounded_inaccurate": Status.DIVERGED,
    "user_limit": Status.MAX_ITERATIONS,
    "solver_error": Status.NUMERICAL_ERROR,
}
needs_cvxpy = pytest.mark.skipif("huber" not in available(), reason="cvxpy is not installed")


def test_status_mapping():
    assert {status: cvxpy_status(status) for status in CVXPY_STATUS} == EXPECTED_STATUS
    for unknown in ("", "OPTIMAL", "time_limit", "optimal "):
        assert cvxpy_status(unknown) is Status.FAILED


@needs_cvxpy
def test_every_cvxpy_status_is_mapped():
    import cvxpy.settings as s

    statuses = {*s.SOLUTION_PRESENT, *s.INF_OR_UNB, *s.ERROR}
    assert statuses <= set(CVXPY_STATUS), statuses - set(CVXPY_STATUS)


def test_unknown_option_raises():
    with pytest.raises(UnknownOptionError, match="tol"):
        Huber(tol=1e-3)


@pytest.mark.parametrize(
    "option, value",
    [
        ("threshold", 0.0),
        ("threshold", -1.0),
        ("threshold", "big"),
        ("threshold", True),
        ("threshold", np.inf),
        ("max_iterations", 0),
        ("max_iterations", 2.5),
        ("xtol", 0.0),
        ("xtol", np.nan),
    ],
)
def test_bad_option_values_raise_input_errors(option, value):
    with pytest.raises(InputError) as info:
        Huber(**{option: value})
    assert f"huber.{option}" in str(info.value)


@needs_cvxpy
def test_unknown_cvxpy_solver_raises_at_construction():
    with pytest.raises(InputError) as info:
        Huber(solver="NO_SUCH_CONIC_SOLVER")
    assert "huber.solver" in str(info.value) and "not installed" in str(info.value)
    assert Huber()._cvxpy_solver(None) in ("CLARABEL", "ECOS", "OSQP")


def test_construction_without_cvxpy_does_not_import_it(monkeypatch):
    monkeypatch.setitem(
        sys.modules, "cvxpy", None
    )  # as if not installed: find_spec None, import fails
    backend = Huber(solver="ANY", threshold=0.1)  # the solver name cannot be checked: left as given
    assert backend.options["solver"] == "ANY"
    assert "huber" not in available()
    with pytest.raises(UnknownSolverError, match="cvxpy"):
        get_solver("huber")


def test_robust_scale():
    r = np.random.default_rng(0).normal(0.0, 2.0, 20001)
    assert mad_sigma(r) == pytest.approx(2.0, rel=0.03)
    assert robust_scale(r) == mad_sigma(r)
    spiky = np.zeros(100)
    spiky[:3] = 10.0  # MAD 0: floored at a fraction of the RMS
    assert mad_sigma(spiky) == 0.0 and robust_scale(spiky) == pytest.approx(
        SCALE_FLOOR * np.sqrt(3.0)
    )
    assert robust_scale(np.zeros(5)) == 1.0


def test_line_minimum_is_the_exact_minimum_on_the_segment():
    from scipy.optimize import minimize_scalar

    from planecal.solvers.huber import huber_loss, line_minimum

    rng = np.random.default_rng(1)
    for c0, c1 in ((-3.0, 0.0), (1.0, 2.0), (-50.0, 0.5), (0.0, 0.0)):
        u, v, M = rng.normal(0.0, 2.0, 300), rng.normal(0.0, 1.0, 300), 0.7

        def phi(t, u=u, v=v, M=M, c0=c0, c1=c1):
            return huber_loss(u + t * v, M).sum() + c0 * t + 0.5 * c1 * t**2

        t = line_minimum(u, v, M, c0, c1)
        best = minimize_scalar(phi, bounds=(0.0, 1.0), method="bounded", options={"xatol": 1e-12}).x
        best = min((best, 0.0, 1.0), key=phi)
        assert 0.0 <= t <= 1.0 and phi(t) <= phi(best) + 1e-12 * abs(phi(best))


@pytest.mark.parametrize("ridge", [0.0, 0.5])
def test_huber_step_is_the_exact_minimiser(ridge):
    """The finite Newton step is a stationary point of the convex step objective, so its minimum."""
    from planecal.solvers.huber import huber_step, unbounded_direction

    rng = np.random.default_rng(2)
    J, x = rng.normal(size=(400, 6)), rng.normal(size=6)
    r = rng.normal(0.0, 0.1, 400) + np.where(rng.random(400) < 0.1, rng.normal(0.0, 5.0, 400), 0.0)
    ridges, M = np.full(6, ridge), 0.13
    d, iterations, status = huber_step(J, r, M, ridges, x, unbounded_direction)
    gradient = J.T @ np.clip(r + J @ d, -M, M) + ridges * (x + d)
    assert status == "optimal" and 1 < iterations < 20
    assert np.abs(gradient).max() <= 1e-12 * np.abs(J).sum(axis=0).max() * M


@needs_cvxpy
def test_huber_honours_bounds():
    from planecal.models.build import build_problem
    from planecal.models.simulate import paper_spec, simulate

    data = simulate(
        paper_spec(
            gauge=True, seed=1, touches_per_plane=15, encoder_noise=1e-5, false_trigger_rate=0.05
        )
    )
    free = build_problem(data.nominal, data.planes, data.touches).free_names
    problem = build_problem(data.nominal, data.planes, data.touches, free=free)
    unbounded = get_solver("huber").solve(problem)
    errors = problem.parameter_errors(unbounded.x)
    name = max(
        (n for n in free if data.nominal.is_length[problem.parameter_names.index(n)]),
        key=lambda n: abs(errors[n]),
    )
    limit = abs(errors[name]) / 4
    bounded = build_problem(
        data.nominal, data.planes, data.touches, free=free, bounds={name: (-limit, limit)}
    )
    result = get_solver("huber").solve(bounded)
    assert unbounded.ok and result.ok, result.message
    assert np.all(result.x >= bounded.lower - 1e-9) and np.all(result.x <= bounded.upper + 1e-9)
    assert abs(bounded.parameter_errors(result.x)[name]) == pytest.approx(limit, rel=1e-6)  # active
    assert (
        result.info["cvxpy_solver"] == Huber()._cvxpy_solver(None)
        and unbounded.info["cvxpy_solver"] is None
    )
    # KKT of the Huber objective at its final threshold: stationary in the free unknowns, pushing
    # against the active bound in the bounded one
    r, J = bounded.residual_jacobian(result.x)
    M, k = result.info["threshold"], bounded.unknown_names.index(name)
    gradient = J.T @ np.clip(r, -M, M)
    scale = np.abs(J).sum(axis=0) * M
    assert np.all(np.abs(np.delete(gradient / scale, k)) < 1e-6)
    assert -np.sign(result.x[k]) * gradient[k] / scale[k] > 1e-3


@needs_cvxpy
@pytest.mark.parametrize("bounded", [False, True])
def test_newton_limit_is_reported_as_the_newton_steps_own(bounded, monkeypatch):
    """A step the finite Newton method did not finish is an iteration limit of huber's own, with
    or without the bounded step's cvxpy program beside it."""
    from planecal.models.build import build_problem
    from planecal.models.simulate import paper_spec, simulate
    from planecal.solvers import huber

    data = simulate(paper_spec(gauge=True, seed=2, touches_per_plane=10, encoder_noise=1e-5))
    free = build_problem(data.nominal, data.planes, data.touches).free_names
    bounds = {free[0]: (-1.0, 1.0)} if bounded else None
    problem = build_problem(data.nominal, data.planes, data.touches, free=free, bounds=bounds)
    monkeypatch.setattr(huber, "MAX_NEWTON_ITERATIONS", 0)
    result = get_solver("huber").solve(problem)
    assert result.status is Status.MAX_ITERATIONS
    assert result.message.startswith(f"the Newton step returned {huber.NEWTON_LIMIT!r}"), (
        result.message
    )


def test_a_singular_inlier_hessian_moves_outliers_to_the_band_and_finds_the_exact_step():
    """Outliers pull along a direction no inlier constrains (phi falls linearly along it): the step
    moves along it until outliers reach the threshold, then goes on by Newton, to the exact
    minimiser."""
    from planecal.solvers.huber import SINGULAR, huber_step, unbounded_direction

    rng = np.random.default_rng(3)
    a, b = rng.uniform(0.5, 1.5, 30), rng.uniform(0.5, 1.5, 10)
    J = np.zeros((40, 2))
    J[:30, 0], J[30:, 1] = a, b  # the inliers see only unknown 0, the outliers only unknown 1
    r = np.concatenate([rng.normal(0.0, 0.01, 30), rng.uniform(2.0, 3.0, 10)])
    d, iterations, status = huber_step(J, r, 0.1, np.zeros(2), np.zeros(2), unbounded_direction)
    gradient = J.T @ np.clip(r + J @ d, -0.1, 0.1)
    assert status == "optimal" and iterations > 1 and np.abs(gradient).max() < 1e-13
    # singular too, but the gradient lies in the Hessian's
    # range (no touch sees unknown 1): a usable step
    d, _, status = huber_step(J[:30], r[:30], 0.1, np.zeros(2), np.zeros(2), unbounded_direction)
    assert (
        status == SINGULAR
        and np.abs(J[:30].T @ np.clip(r[:30] + J[:30] @ d, -0.1, 0.1)).max() < 1e-14
    )


@pytest.mark.parametrize("seed", range(6))
def test_huber_step_with_fewer_inliers_than_unknowns_is_the_exact_minimiser(seed):
    """Few rows per unknown, most of them beyond the threshold at the start (as with a dozen touches
    a plane): the step still minimises the convex step objective (its gradient vanishes)."""
    from planecal.solvers.huber import huber_step, unbounded_direction

    rng = np.random.default_rng(seed)
    m, n, M = 30, 12, 0.1
    J, x = rng.normal(size=(m, n)), np.zeros(n)
    r = rng.normal(0.0, 0.05, m)
    r[rng.permutation(m)[:22]] += rng.choice([-1.0, 1.0], 22) * rng.uniform(
        0.5, 3.0, 22
    )  # 8 inliers < 12
    d, iterations, status = huber_step(J, r, M, np.zeros(n), x, unbounded_direction)
    assert d is not None, status
    gradient = J.T @ np.clip(r + J @ d, -M, M)
    assert np.abs(gradient).max() <= 1e-12 * np.abs(J).sum(axis=0).max() * M


@needs_cvxpy
def test_the_bounded_step_is_exact_at_a_small_residual_scale():
    """The box QP is posed in units of the threshold: at a residual scale of 1e-2 mm (encoder
    noise 1e-7 rad) its steps met KKT only to 1e-6 and stopped 4e-6 short of the active bound."""
    from planecal.models.build import build_problem
    from planecal.models.simulate import paper_spec, simulate

    data = simulate(paper_spec(gauge=True, seed=3, touches_per_plane=15, encoder_noise=1e-7))
    free = build_problem(data.nominal, data.planes, data.touches).free_names
    problem = build_problem(data.nominal, data.planes, data.touches, free=free)
    errors = problem.parameter_errors(get_solver("huber").solve(problem).x)
    name = max(
        (n for n in free if data.nominal.is_length[problem.parameter_names.index(n)]),
        key=lambda n: abs(errors[n]),
    )
    limit = abs(errors[name]) / 4
    bounded = build_problem(
        data.nominal, data.planes, data.touches, free=free, bounds={name: (-limit, limit)}
    )
    result = get_solver("huber").solve(bounded)
    r, J = bounded.residual_jacobian(result.x)
    M, k = result.info["threshold"], bounded.unknown_names.index(name)
    gradient = J.T @ np.clip(r, -M, M) / (np.abs(J).sum(axis=0) * M)
    assert result.ok and np.all(np.abs(np.delete(gradient, k)) < 1e-8)
    assert abs(bounded.parameter_errors(result.x)[name]) == pytest.approx(limit, rel=1e-7)


def test_a_robust_fit_above_the_squared_start_cost_is_not_divergence():
    """Only the plane offsets free at the nominal robot: the least-squares planes of the start have
    the least squared cost there, so huber's robust planes cost more of it while lowering the Huber
    objective it minimises; that is the fit, not a divergence."""
    from planecal.models.problem import Problem
    from planecal.models.simulate import paper_spec, simulate

    ds = simulate(paper_spec(seed=1, touches_per_plane=8))
    problem = Problem(ds.nominal, ds.planes, ds.touches, "point-to-plane", [], None, None)
    result = Huber().solve(problem)
    assert result.status is Status.CONVERGED, result.message
    assert result.cost > problem.start_cost  # the squared cost rose ...
    threshold = result.info["threshold"]
    end, start = (huber_loss(problem.residual(x), threshold).sum() for x in (result.x, problem.x0))
    assert end < start  # ... and the robust objective fell


def test_median_is_numpys_to_the_bit():
    from planecal.models.numerics import median

    rng = np.random.default_rng(4)
    for trial in range(500):
        a = rng.normal(size=int(rng.integers(1, 60))) * 10.0 ** rng.uniform(-8, 3)
        a = np.round(a, 1) if trial % 3 == 0 else a  # ties
        assert median(a) == np.median(a)
    assert np.isnan(median(np.array([1.0, np.nan, 2.0])))


@pytest.mark.parametrize("ridge", [0.0, 20.0])
def test_the_threshold_scale_of_a_fits_residuals_is_the_noise_with_few_residuals_per_unknown(ridge):
    """Two residuals per unknown: a fit's residuals understate the noise by sqrt(1/2), and the
    threshold's scale, corrected by fit_deflation, is the scale of the noise itself (the same MAD
    of the noise the fit saw; with a ridge, which fits less of the noise, the correction is
    smaller)."""
    from planecal.solvers.huber import fit_deflation

    rng = np.random.default_rng(4)
    m, n = 40, 20
    ridges = np.full(n, ridge)
    noise, plain, corrected = [], [], []
    for _ in range(400):
        J, e = rng.normal(size=(m, n)), rng.normal(0.0, 0.3, m)
        r = e - J @ np.linalg.solve(
            J.T @ J + np.diag(ridges), J.T @ e
        )  # the fit of pure noise (truth 0)
        noise.append(mad_sigma(e))
        plain.append(mad_sigma(r))
        corrected.append(mad_sigma(r) * fit_deflation(J, ridges))
    assert np.median(corrected) / np.median(noise) == pytest.approx(1.0, abs=0.03)
    if ridge == 0.0:
        assert np.median(plain) / np.median(noise) == pytest.approx(np.sqrt(0.5), abs=0.03)
        assert fit_deflation(J, ridges) == np.sqrt(2.0) and fit_deflation(J[:n], ridges) == np.inf
    else:
        assert np.sqrt(0.5) + 0.03 < np.median(plain) / np.median(noise) < 0.9
