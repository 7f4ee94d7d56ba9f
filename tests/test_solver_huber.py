"""The ``huber`` back-end's own pieces: cvxpy status mapping, option checks, construction without
cvxpy, and its robust scale."""

import sys

import numpy as np
import pytest

from planecal.models.errors import InputError
from planecal.solvers import Status, UnknownOptionError, UnknownSolverError, available, get_solver
from planecal.solvers.huber import CVXPY_STATUS, SCALE_FLOOR, Huber, cvxpy_status, mad_sigma, robust_scale

EXPECTED_STATUS = {
    "optimal": None, "optimal_inaccurate": None,
    "infeasible": Status.INFEASIBLE, "infeasible_inaccurate": Status.INFEASIBLE,
    "infeasible_or_unbounded": Status.INFEASIBLE,
    "unbounded": Status.DIVERGED, "unbounded_inaccurate": Status.DIVERGED,
    "user_limit": Status.MAX_ITERATIONS, "solver_error": Status.NUMERICAL_ERROR,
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


@pytest.mark.parametrize("option, value", [
    ("threshold", 0.0), ("threshold", -1.0), ("threshold", "big"), ("threshold", True), ("threshold", np.inf),
    ("max_iterations", 0), ("max_iterations", 2.5), ("xtol", 0.0), ("xtol", np.nan),
])
def test_bad_option_values_raise_input_errors(option, value):
    with pytest.raises(InputError) as info:
        Huber(**{option: value})
    assert f"huber.{option}" in str(info.value)


@needs_cvxpy
def test_unknown_cvxpy_solver_raises_at_construction():
    with pytest.raises(InputError) as info:
        Huber(solver="NO_SUCH_CONIC_SOLVER")
    assert "huber.solver" in str(info.value) and "not installed" in str(info.value)
    assert Huber().options["solver"] in ("CLARABEL", "ECOS", "OSQP")


def test_construction_without_cvxpy_does_not_import_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "cvxpy", None)  # as if not installed: find_spec None, import fails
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
    assert mad_sigma(spiky) == 0.0 and robust_scale(spiky) == pytest.approx(SCALE_FLOOR * np.sqrt(3.0))
    assert robust_scale(np.zeros(5)) == 1.0
