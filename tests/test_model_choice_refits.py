"""The model choice's refits started from the candidate's fit on all touches (its downdated
Gauss-Newton step) reach the minima the cold refits from the nominal robot reach, in fewer
iterations, and fall back to the cold refit wherever a warm start is not sound."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from test_small_data import table_case

from planecal.calibration.evaluation import Refits, assign_folds, default_folds
from planecal.calibration.map_fit import map_problem, noise_level, on
from planecal.calibration.model_choice import held_out
from planecal.models.build import batch_tips
from planecal.models.chain import Readings
from planecal.models.identifiability import identifiable_problem
from planecal.models.kinematics import CHUNK, forward_kinematics
from planecal.models.planes import fit_planes
from planecal.models.priors import PriorScales
from planecal.models.simulate import paper_spec, simulate
from planecal.models.tips import plane_deviations
from planecal.solvers import get_solver


def map_candidate(ds):
    """The minimal set's problem and the MAP candidate of every parameter, as the choice builds
    them (no declared noise)."""
    minimal = identifiable_problem(ds.nominal, ds.planes, ds.touches, "point-to-plane")[0]
    solver = get_solver("lm")
    noise = noise_level(minimal, solver)
    return minimal, map_problem(minimal, ds.nominal.parameter_names, noise, PriorScales())


def two_planes():
    spec = paper_spec(robot="puma560-paper", touches_per_plane=12, seed=1)
    return simulate(replace(spec, planes=spec.planes[:2]))


@pytest.mark.parametrize("data", [lambda: table_case(21, 0), two_planes])
def test_warm_refits_reach_the_cold_refits_minima_in_fewer_iterations(data):
    ds = data()
    _, problem = map_candidate(ds)
    solver = get_solver("lm")
    fold_of = assign_folds(problem.touches, default_folds(problem.touches)[0])
    warm, cold = Refits(problem, solver), Refits(problem, solver, warm=False)
    iterations = {"warm": 0, "cold": 0}
    for k in np.unique(fold_of[fold_of >= 0]):
        rows = np.flatnonzero(fold_of == k)
        (a, _), (b, _) = warm.without(rows), cold.without(rows)
        assert a.ok and b.ok
        np.testing.assert_allclose(a.robot.parameters, b.robot.parameters, rtol=0, atol=1e-5)
        assert a.cost == pytest.approx(b.cost, rel=1e-10)
        iterations["warm"] += a.iterations
        iterations["cold"] += b.iterations
    folds = len(np.unique(fold_of[fold_of >= 0]))
    assert warm.counts == {"warm": folds, "downdated": folds, "cold": 0, "retried": 0}
    assert cold.counts == {"warm": 0, "downdated": 0, "cold": folds, "retried": 0}
    # the downdate's start saves a fifth of the iterations at least (measured: 28-45 %)
    assert iterations["warm"] <= 0.8 * iterations["cold"]


def test_held_out_distances_and_the_choice_do_not_depend_on_the_start():
    ds = table_case(21, 0)
    minimal, problem = map_candidate(ds)
    solver = get_solver("lm")
    fold_of = assign_folds(problem.touches, default_folds(problem.touches)[0])
    candidates = [on(problem, []), minimal, problem]
    found = {}
    for warm in (True, False):
        refits = [Refits(c, solver, warm=warm) for c in candidates]
        found[warm] = held_out(candidates, solver, fold_of, refits)
    (warm_held, warm_why), (cold_held, cold_why) = found[True], found[False]
    assert warm_why == cold_why and "too few touches" in warm_why[1]
    np.testing.assert_array_equal(np.isnan(warm_held), np.isnan(cold_held))
    np.testing.assert_array_equal(warm_held[0], cold_held[0])  # the nominal model: no refit
    scored = np.isfinite(cold_held)
    np.testing.assert_allclose(warm_held[scored], cold_held[scored], rtol=0, atol=1e-4)


def test_a_fit_that_is_no_minimum_of_the_shared_cost_refits_cold():
    """A back-end that stops where it starts converges, but at no minimum: its refits cannot
    start from it, and are those from the nominal robot."""
    ds = two_planes()
    _, problem = map_candidate(ds)
    solver = get_solver("lm")
    early = get_solver("lm", gtol=1.0)
    refits = Refits(problem, solver, solve=early.solve)
    assert refits.fit.ok and refits.fit.iterations == 0
    cold = Refits(problem, solver, warm=False)
    fold_of = assign_folds(problem.touches, default_folds(problem.touches)[0])
    rows = np.flatnonzero(fold_of == 0)
    (a, _), (b, _) = refits.without(rows), cold.without(rows)
    np.testing.assert_array_equal(a.x, b.x)
    assert refits.counts == {"warm": 0, "downdated": 0, "cold": 1, "retried": 0}


def test_a_weighted_problem_refits_cold():
    """Weights are evaluated on the planes a problem starts with: a refit keeping the parent's
    plane groups would weigh its touches differently from the cold refit, so it is not done."""
    spec = paper_spec(robot="puma560-paper", touches_per_plane=20, seed=1, encoder_noise=5e-5)
    ds = simulate(replace(spec, planes=spec.planes[:2]))
    problem = identifiable_problem(
        ds.nominal,
        ds.planes,
        ds.touches,
        "weighted-point-to-plane",
        noise=spec.noise_model(),
    )[0]
    assert problem.is_weighted
    refits = Refits(problem, get_solver("lm"))
    fold_of = assign_folds(problem.touches, default_folds(problem.touches)[0])
    result, _ = refits.without(np.flatnonzero(fold_of == 0))
    assert result is not None
    assert refits.counts == {"warm": 0, "downdated": 0, "cold": 1, "retried": 0}


def test_held_out_refits_solved_together_are_the_lone_refits_to_the_bit():
    """held_out solves a candidate's refits in lockstep and computes their tips in one pass: the
    held-out distances are bit for bit those of each refit solved and evaluated alone."""
    ds = table_case(21, 0)
    minimal, problem = map_candidate(ds)
    solver = get_solver("lm")
    fold_of = assign_folds(problem.touches, default_folds(problem.touches)[0])
    candidates = [on(problem, []), minimal, problem]
    held, why = held_out(candidates, solver, fold_of)
    touches, planes, scored = problem.touches, problem.judged_planes, [0, 0, 0]
    for c, candidate in enumerate(candidates[1:], start=1):
        refits = Refits(candidate, solver)
        for k in np.unique(fold_of[fold_of >= 0]):
            kept, rows = np.flatnonzero(fold_of != k), np.flatnonzero(fold_of == k)
            result, failure = refits.without(rows)
            if result is None:
                assert np.isnan(held[c, rows]).all() and failure in why[c]
                continue
            tips = forward_kinematics(result.robot, touches.readings)
            fitted = fit_planes(result.robot, planes, touches.subset(kept), tips[kept])
            expected = plane_deviations(result.robot, touches.subset(rows), fitted, tips[rows])
            np.testing.assert_array_equal(held[c, rows], expected)
            scored[c] += 1
    # the minimal set has too few touches to refit without one; the MAP candidate refits all
    assert scored == [0, 0, len(touches)] and "too few touches" in why[1]


def test_cold_refits_solved_together_are_the_lone_cold_refits_to_the_bit(monkeypatch):
    """Refits from the nominal robot (here every one, ``warm=False``; in a calibration those whose
    warm start is not sound) are solved in one lockstep batch: each is bit for bit the refit
    solved alone, in far fewer kinematics passes."""
    from planecal.calibration.evaluation import refit
    from planecal.solvers import lm

    ds = table_case(21, 0)
    _, problem = map_candidate(ds)
    solver = get_solver("lm")
    folds = [np.array([k]) for k in range(0, len(problem.touches), 3)]
    passes = []
    original = lm.batch_pass
    monkeypatch.setattr(lm, "batch_pass", lambda *a: passes.append(len(a[0])) or original(*a))
    together = Refits(problem, solver, warm=False).without_each(folds)
    assert all(result is not None for result, _ in together) and passes and min(passes) >= 2
    for (result, _), held in zip(together, folds):
        alone, _ = refit(problem, solver, problem.touches.subset(np.delete(np.arange(21), held)))
        np.testing.assert_array_equal(result.x, alone.x)
        assert result.history == alone.history and result.status == alone.status
    assert len(passes) < sum(result.info["evaluations"] for result, _ in together) / 2


def test_candidates_refitted_together_are_each_refitted_alone(monkeypatch):
    """The model choice's candidates' refits in one lockstep (:func:`refits_together`): each
    candidate's answers are those of its own refits to the bit, in fewer kinematics passes than
    the candidates' refits one candidate after another."""
    from planecal.calibration.evaluation import refits_together
    from planecal.solvers import lm

    ds = table_case(21, 0)
    minimal, problem = map_candidate(ds)
    solver = get_solver("lm")
    wider = PriorScales(**{c: 3 * getattr(PriorScales(), c) for c in PriorScales.CLASSES})
    other = map_problem(minimal, ds.nominal.parameter_names, noise_level(minimal, solver), wider)
    folds = [np.array([k]) for k in range(0, 21, 2)]
    passes = []
    original = lm.batch_pass
    monkeypatch.setattr(lm, "batch_pass", lambda *a: passes.append(1) or original(*a))
    together = refits_together([(Refits(c, solver), folds) for c in (problem, other)], solver)
    shared, passes[:] = len(passes), []
    apart = [Refits(c, solver).without_each(folds) for c in (problem, other)]
    assert 0 < shared < len(passes)
    for mine, alone in zip(together, apart):
        for (a, why_a), (b, why_b) in zip(mine, alone):
            assert why_a == why_b and (a is None) == (b is None)
            if a is not None:
                np.testing.assert_array_equal(a.x, b.x)
                assert a.history == b.history


def test_batch_tips_are_each_robots_own_in_passes_of_a_chunk():
    """batch_tips groups as many robots as a chunk of configurations holds (here two of five a
    pass, the last alone), and each robot's tips are its own pass's to the bit."""
    ds = two_planes()
    rng = np.random.default_rng(3)
    robots = [
        ds.nominal.with_parameters(
            ds.nominal.parameters + 1e-3 * rng.standard_normal(len(ds.nominal.parameters))
        )
        for _ in range(5)
    ]
    q = np.tile(ds.touches.q, (CHUNK // len(ds.touches), 1))[: CHUNK // 2 - 7]
    readings = Readings.with_trig(q)
    for robot, tips in zip(robots, batch_tips(robots, readings)):
        np.testing.assert_array_equal(tips, forward_kinematics(robot, readings))
