"""The gate's refit without outliers starts from the fit's normal equations with the outliers'
rows taken out: the same refit as one that linearises afresh, for fewer kinematics passes."""

from __future__ import annotations

import numpy as np
import pytest

import planecal.calibration.gate as gate_module
import planecal.models.problem as problem_module
from planecal.calibration.gate import outliers, refit_without_outliers, result_residuals
from planecal.models.build import build_problem
from planecal.models.problem import Problem
from planecal.models.simulate import paper_spec, simulate
from planecal.solvers import get_solver

PASSES = ("forward_kinematics", "tip_jacobian", "tip_jacobian_along")


@pytest.fixture(scope="module")
def fitted():
    """A gauge-block simulation with false triggers, fitted by lm, and its residuals."""
    ds = simulate(
        paper_spec(
            gauge=True, encoder_noise=1e-5, touches_per_plane=150, seed=11, false_trigger_rate=0.04
        )
    )
    assert ds.false_trigger.sum() >= 10
    problem = build_problem(ds.nominal, ds.planes, ds.touches)
    result = get_solver("lm").solve(problem)
    assert result.ok
    return ds, problem, result, result_residuals(problem, result)


def counted_refit(monkeypatch, fitted, downdate: bool):
    """The refit without outliers on a fresh copy of the fitted problem (its memos as the fit
    left them), and the touches the kinematics passes went over, per kind of pass."""
    ds, problem, result, r = fitted
    again = build_problem(ds.nominal, ds.planes, ds.touches)
    again.factor(result.x)  # as the fit's last linearisation left it
    touched = dict.fromkeys((*PASSES, "gate"), 0)
    for name in PASSES:
        original = getattr(problem_module, name)

        def counting(robot, readings, *args, _name=name, _original=original, **kwargs):
            touched[_name] += len(readings.q if hasattr(readings, "q") else readings)
            return _original(robot, readings, *args, **kwargs)

        monkeypatch.setattr(problem_module, name, counting)
    original_gate = gate_module.forward_kinematics

    def counting_gate(robot, readings, *args, **kwargs):
        touched["gate"] += len(readings.q)
        return original_gate(robot, readings, *args, **kwargs)

    monkeypatch.setattr(gate_module, "forward_kinematics", counting_gate)
    judged = refit_without_outliers(again, get_solver("lm"), result.x, r, downdate=downdate)
    monkeypatch.undo()
    return judged, touched


def test_the_downdated_refit_is_the_fresh_one_for_fewer_passes(monkeypatch, fitted):
    ds, problem, result, r = fitted
    assert outliers(r).sum() >= 5  # the false triggers are set apart
    down, down_touched = counted_refit(monkeypatch, fitted, downdate=True)
    fresh, fresh_touched = counted_refit(monkeypatch, fitted, downdate=False)
    assert np.array_equal(down[3], fresh[3])  # the same outliers
    assert np.array_equal(down[2], fresh[2])
    assert down[3][ds.false_trigger].mean() >= 0.8  # most false triggers are among them
    # the same minimum to the solver's tolerance: xtol 1e-10 on the step, ftol 1e-12 on the cost
    scale = np.linalg.norm(fresh[4]) + 1.0
    np.testing.assert_allclose(down[4], fresh[4], rtol=0, atol=1e-7 * scale)
    np.testing.assert_allclose(down[1], fresh[1], rtol=0, atol=1e-9 * problem.reach)
    cost = [0.5 * float(j[1] @ j[1]) for j in (down, fresh)]
    assert abs(cost[0] - cost[1]) <= 1e-10 * cost[1]
    # the fresh refit linearises at the fit's x over every kept touch; the downdated one goes
    # over the outliers' touches there instead
    kept = int((~down[3]).sum())
    assert sum(down_touched.values()) <= sum(fresh_touched.values()) - kept + len(r) - kept
    assert down_touched["tip_jacobian_along"] < fresh_touched["tip_jacobian_along"]
    # re-flagging every touch takes the kept tips from the refit: a pass over the outliers only
    assert 0 < down_touched["gate"] <= 2 * int(down[3].sum())


def test_the_downdated_refit_is_a_cold_one(monkeypatch, fitted):
    """A fit of the kept touches from the nominal robot reaches the same minimum."""
    ds, problem, result, r = fitted
    down, _ = counted_refit(monkeypatch, fitted, downdate=True)
    kept = ds.touches.subset(np.flatnonzero(~down[3]))
    cold_problem = Problem(
        problem.robot,
        problem.planes,
        kept,
        problem.formulation,
        problem.free_names,
        None,
        None,
        problem.groups,
    )
    cold = get_solver("lm").solve(cold_problem)
    assert cold.ok
    scale = np.linalg.norm(cold.x) + 1.0
    np.testing.assert_allclose(down[4], cold.x, rtol=0, atol=1e-6 * scale)
    np.testing.assert_allclose(down[1], result_residuals(cold_problem, cold), atol=1e-8)


def test_a_factor_updated_by_touches_is_the_factor_of_the_rest(fitted):
    """The fit's factor less some touches' rows is the factor of the others, and adding them back
    restores it."""
    ds, problem, result, r = fitted
    rng = np.random.default_rng(0)
    leave = np.sort(rng.choice(len(ds.touches), 25, replace=False))
    keep = np.setdiff1d(np.arange(len(ds.touches)), leave)
    whole = problem.factor(result.x)
    gone, r_gone = problem.touch_factor(result.x, leave)
    np.testing.assert_array_equal(r_gone, problem.residual(result.x)[leave])
    rest = Problem(
        problem.robot,
        problem.planes,
        ds.touches.subset(keep),
        problem.formulation,
        problem.free_names,
        None,
        None,
        problem.groups,
    ).factor(result.x)
    less = whole.updated(removed=[gone])
    scale = np.abs(whole.gram).max()
    np.testing.assert_allclose(less.gram, rest.gram, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(
        less.gradient, rest.gradient, rtol=0, atol=1e-12 * np.abs(whole.gram).max() ** 0.5
    )
    np.testing.assert_allclose(less.rss, rest.rss, rtol=1e-9)
    back = less.updated(added=[gone])
    np.testing.assert_allclose(back.gram, whole.gram, rtol=0, atol=1e-12 * scale)
