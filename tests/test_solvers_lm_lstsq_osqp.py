"""Unit tests of the lm, lstsq and osqp back-ends: exact recovery, status tables, bounds,
options."""

import numpy as np
import pytest

from planecal.experiments.metrics import identifiable_parameter_error, identifiable_position_rms
from planecal.models.build import build_problem
from planecal.models.errors import InputError
from planecal.models.simulate import paper_spec, simulate
from planecal.solvers import Status, UnknownOptionError, UnsupportedProblemError, get_solver
from planecal.solvers.lm import MINPACK_STATUS, minpack_status
from planecal.solvers.osqp_ import OSQP_STATUS, osqp_status

BACK_ENDS = [("lm", {}), ("lm", {"method": "minpack"}), ("lstsq", {}), ("osqp", {})]
IDS = ["lm", "lm-minpack", "lstsq", "osqp"]


@pytest.fixture(scope="module")
def exact():
    """Noise-free paper setup with a gauge whose truth the chosen free set represents exactly."""
    probe = simulate(paper_spec(gauge=True, probe_step=1e-9))
    free = build_problem(probe.nominal, probe.planes, probe.touches, "point-to-plane").free_names
    ds = simulate(paper_spec(gauge=True, probe_step=1e-9, perturbed=tuple(free)))
    return ds, free


@pytest.fixture(scope="module")
def noisy():
    return simulate(paper_spec(gauge=True, encoder_noise=1e-4, seed=3))


@pytest.mark.parametrize("formulation", ["point-to-plane", "aligned-difference"])
@pytest.mark.parametrize("name, options", BACK_ENDS, ids=IDS)
def test_recovers_noise_free_truth(exact, name, options, formulation):
    ds, free = exact
    problem = build_problem(ds.nominal, ds.planes, ds.touches, formulation, free=free)
    problem_all = build_problem(ds.nominal, ds.planes, ds.touches, formulation, free="all")
    result = get_solver(name, **options).solve(problem)
    assert result.status is Status.CONVERGED, result.message
    assert (
        identifiable_parameter_error(problem_all, result.robot, ds.actual)["param_error_rel"] < 1e-8
    )
    assert identifiable_position_rms(problem_all, result.robot, ds.actual, ds.test_q) < 1e-8
    assert len(result.history) == result.iterations + 1
    assert result.history[0] == pytest.approx(problem.cost(problem.x0))
    assert result.history[-1] == pytest.approx(result.cost, rel=1e-6, abs=1e-15)
    assert result.info["evaluations"] >= result.iterations


@pytest.mark.parametrize("free, ridge", [("identifiable", None), ("all", 1e-3), ("all", None)])
def test_lm_agrees_with_minpack(noisy, free, ridge):
    problem = build_problem(
        noisy.nominal, noisy.planes, noisy.touches, "point-to-plane", free=free, ridge=ridge
    )
    ours = get_solver("lm").solve(problem)
    minpack = get_solver("lm", method="minpack").solve(problem)
    assert ours.status is Status.CONVERGED and minpack.status is Status.CONVERGED
    assert ours.cost == pytest.approx(minpack.cost, rel=1e-9)
    if free == "identifiable" or ridge:  # a unique minimiser: the solutions agree too
        np.testing.assert_allclose(ours.x, minpack.x, rtol=0, atol=1e-7 * np.abs(minpack.x).max())
    else:  # rank deficient without a ridge: the scaled system is singular and lstsq steps solve it
        assert ours.info["lstsq_fallbacks"] > 0


def test_minpack_status_table():
    documented = range(-2, 5)  # scipy.optimize.least_squares' status values
    assert set(MINPACK_STATUS) == set(documented)
    assert {minpack_status(c)[0] for c in (1, 2, 3, 4)} == {Status.CONVERGED}
    assert minpack_status(0)[0] is Status.MAX_ITERATIONS
    assert minpack_status(-1)[0] is Status.FAILED
    assert minpack_status(99) == (Status.FAILED, "unknown MINPACK status 99")


def test_minpack_evaluation_limit_maps_to_max_iterations(noisy):
    problem = build_problem(noisy.nominal, noisy.planes, noisy.touches, "point-to-plane")
    result = get_solver("lm", method="minpack", max_iterations=1).solve(problem)
    assert result.status is Status.MAX_ITERATIONS and result.info["minpack_status"] == 0


def test_osqp_status_table():
    import osqp

    assert set(OSQP_STATUS) == set(osqp.SolverStatus.__members__)
    expected = {
        "OSQP_SOLVED": Status.CONVERGED,
        "OSQP_PRIMAL_INFEASIBLE": Status.INFEASIBLE,
        "OSQP_MAX_ITER_REACHED": Status.MAX_ITERATIONS,
        "OSQP_NON_CVX": Status.NUMERICAL_ERROR,
    }
    for name, status in expected.items():
        assert osqp_status(osqp.SolverStatus[name].value) == (status, name)
    assert osqp_status(12345)[0] is Status.FAILED


def test_osqp_inner_iteration_limit_stops_with_max_iterations(noisy):
    problem = build_problem(noisy.nominal, noisy.planes, noisy.touches, "point-to-plane")
    result = get_solver("osqp", max_inner_iterations=1).solve(problem)
    assert result.status is Status.MAX_ITERATIONS
    assert "OSQP: maximum iterations reached" in result.message


@pytest.mark.parametrize("parameter", ["a2", "alpha3"])
def test_osqp_honours_a_bound_tighter_than_the_true_error(exact, parameter):
    ds, free = exact
    half = abs(ds.induced_errors[parameter]) / 2
    problem = build_problem(
        ds.nominal,
        ds.planes,
        ds.touches,
        "point-to-plane",
        free=free,
        bounds={parameter: (-half, half)},
    )
    result = get_solver("osqp").solve(problem)
    assert result.status is Status.CONVERGED, result.message
    at_bound = np.sign(ds.induced_errors[parameter]) * half
    assert problem.parameter_errors(result.x)[parameter] == pytest.approx(at_bound, rel=1e-9)
    assert result.info["active_bounds"] == [parameter] and parameter in result.message
    assert result.info["polished"] > 0
    unbounded = build_problem(ds.nominal, ds.planes, ds.touches, "point-to-plane", free=free)
    assert result.cost > get_solver("osqp").solve(unbounded).cost + 1e-6  # the bound costs fit


@pytest.mark.parametrize("name", ["lm", "lstsq"])
def test_back_ends_without_bounds_refuse_them(exact, name):
    ds, free = exact
    problem = build_problem(
        ds.nominal, ds.planes, ds.touches, free=free, bounds={"a2": (-1.0, 1.0)}
    )
    with pytest.raises(UnsupportedProblemError, match="bounds"):
        get_solver(name).solve(problem)


def test_lstsq_without_gauge_or_ridge_collapses():
    ds = simulate(paper_spec())
    problem = build_problem(ds.nominal, ds.planes, ds.touches, "aligned-difference", free="all")
    result = get_solver("lstsq").solve(problem)
    assert result.status is Status.COLLAPSED and not result.ok
    assert problem.length_ratio(result.x) < 0.5


@pytest.mark.parametrize("name", ["lm", "lstsq", "osqp"])
def test_no_cost_reducing_step_is_not_convergence(exact, name):
    ds, free = exact
    problem = build_problem(ds.nominal, ds.planes, ds.touches, free=free)
    real = problem.residual_jacobian

    def nowhere_but_the_start(x):
        r, J = real(x)
        return (r if not np.any(x) else np.full_like(r, np.nan)), J

    problem.residual_jacobian = nowhere_but_the_start
    problem.residual = lambda x: nowhere_but_the_start(x)[0]
    result = get_solver(name).solve(problem)
    assert result.status is Status.STALLED, result.message
    np.testing.assert_array_equal(result.x, problem.x0)


@pytest.mark.parametrize("name", ["lm", "lstsq", "osqp"])
def test_unknown_option_raises(name):
    with pytest.raises(UnknownOptionError, match="tolerance_typo"):
        get_solver(name, tolerance_typo=1.0)


@pytest.mark.parametrize(
    "name, options",
    [
        ("lm", {"method": "qr"}),
        ("lm", {"ftol": -1.0}),
        ("lm", {"max_iterations": 2.5}),
        ("lstsq", {"rank_tolerance": 0}),
        ("osqp", {"polish": "yes"}),
        ("osqp", {"max_inner_iterations": 0}),
    ],
)
def test_bad_option_value_raises(name, options):
    with pytest.raises(InputError, match=next(iter(options))):
        get_solver(name, **options)


@pytest.mark.parametrize("name", ["lm", "lstsq"])
def test_a_partial_collapse_is_not_converged(name):
    """A light ridge slows the collapse of an unregularised scale but does not stop it: every
    link 22 % short is no calibration, whatever the optimiser's own criterion says."""
    ds = simulate(paper_spec(seed=0))
    problem = build_problem(
        ds.nominal, ds.planes, ds.touches, "aligned-difference", free="all", ridge=1e-6
    )
    result = get_solver(name).solve(problem)
    assert problem.length_ratio(result.x) < 0.95
    assert result.status is Status.COLLAPSED


def test_lm_stops_converged_at_the_rounding_level_of_a_noise_free_cost():
    """The Quickstart's point-to-plane + gauge trial of seed 814 ends at a cost of 1.6e-7, where
    F is known only to n_joints eps reach sum|r| (~6e-8 F): lm must not grow its damping there and
    report a stall while lstsq converges to the same cost."""
    import dataclasses
    from pathlib import Path

    from planecal.experiments import trials
    from planecal.experiments.config import load_config

    config = load_config(
        Path(__file__).resolve().parents[1] / "experiments" / "configs" / "paper_simulation.toml"
    )
    setting = next(s for s in config.settings if s.variant == "point-to-plane + gauge")
    problem = trials.prepare(
        dataclasses.replace(config.trials()[0], setting=setting, seed=814)
    ).problem
    lm, lstsq = get_solver("lm").solve(problem), get_solver("lstsq").solve(problem)
    assert lstsq.ok and lm.ok, lm.message
    assert "rounding level" in lm.message
    assert lm.cost == pytest.approx(lstsq.cost, rel=1e-6)


def test_osqp_finds_its_linear_algebra_once(monkeypatch):
    """OSQP() looks for its algebra by importing every candidate; the back-end asks once."""
    import osqp

    from planecal.solvers import osqp_

    calls = []
    found = osqp.default_algebra()
    monkeypatch.setattr(osqp, "default_algebra", lambda: calls.append(1) or found)
    osqp_.default_algebra.cache_clear()
    data = simulate(paper_spec(gauge=True, seed=4, touches_per_plane=6))
    problem = build_problem(data.nominal, data.planes, data.touches)
    try:
        results = [get_solver("osqp").solve(problem.started_at(problem.x0)) for _ in range(2)]
    finally:
        osqp_.default_algebra.cache_clear()
    assert (
        calls == [1] and all(r.ok for r in results) and np.array_equal(results[0].x, results[1].x)
    )


def test_the_condition_check_answers_as_the_svd_does():
    """lm's fallback test without an SVD where a bound decides it: the same answer as
    np.linalg.cond(M) > limit on conditions either side of the limit, and at it."""
    import scipy.linalg

    from planecal.models.numerics import cholesky, cholesky_solve, condition_exceeds
    from planecal.solvers.lm import CHOLESKY_CONDITION_LIMIT as LIMIT

    rng = np.random.default_rng(7)
    for condition in (1e2, 1e6, 4e9, 6e9, 9.9e9, 1e10, 1.01e10, 1e12, 1e15):
        Q = np.linalg.qr(rng.normal(size=(27, 27)))[0]
        M = (Q * np.geomspace(1.0, 1.0 / condition, 27)) @ Q.T
        M = (M + M.T) / 2
        factor = cholesky(M)
        if factor is None:
            continue
        assert condition_exceeds(M, factor, LIMIT) == (np.linalg.cond(M) > LIMIT), condition
        b = rng.normal(size=27)
        assert np.array_equal(
            cholesky_solve(factor, b), scipy.linalg.cho_solve(scipy.linalg.cho_factor(M), b)
        )
    assert cholesky(-np.eye(3)) is None
    with pytest.raises(ValueError):
        cholesky(np.full((2, 2), np.nan))
