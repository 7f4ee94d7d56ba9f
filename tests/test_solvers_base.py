"""The shared machinery of solvers.base: the stop-message table, the capability attributes, the
option checks and the outer re-linearisation loop."""

from __future__ import annotations

import numpy as np
import pytest

from planecal.models.build import build_problem
from planecal.models.errors import InputError
from planecal.models.problem import Problem
from planecal.models.simulate import paper_spec, simulate
from planecal.solvers.base import (
    BATCH_RESIDUALS,
    REGISTRY,
    TERMINATION_MESSAGES,
    Status,
    Step,
    relinearise,
    relinearise_batch,
    solve_each,
    termination,
)


@pytest.fixture(scope="module")
def problems():
    """Two noisy paper-size problems of one shape (same free set)."""
    first = simulate(paper_spec(seed=0, touches_per_plane=20, encoder_noise=1e-5))
    free = build_problem(
        first.nominal, first.planes, first.touches, "aligned-difference", ridge=1e-3
    ).free_names
    out = []
    for seed in (0, 1):
        ds = simulate(paper_spec(seed=seed, touches_per_plane=20, encoder_noise=1e-5))
        out.append(
            build_problem(
                ds.nominal, ds.planes, ds.touches, "aligned-difference", free=free, ridge=1e-3
            )
        )
    return out


def gauss_newton(x, r, J, ridge):
    return Step(np.linalg.solve(J.T @ J + np.diag(ridge), -(J.T @ r + ridge * x)))


def test_every_stop_reason_formats():
    assert termination("max_iterations", iterations=7) == (
        Status.MAX_ITERATIONS,
        "no convergence in 7 iterations",
    )
    assert termination("xtol", "lmder info 2") == (
        Status.CONVERGED,
        "xtol: relative step below xtol (lmder info 2)",
    )
    for reason in TERMINATION_MESSAGES:
        assert isinstance(termination(reason, iterations=1, halvings=2, damping=3.0)[1], str)


def test_capabilities_are_declared():
    for cls in REGISTRY.values():
        assert cls.supports_batch == hasattr(cls, "solve_batch")
        assert cls.supports_device == ("device" in cls.defaults)
        assert isinstance(cls.defaults[cls.iteration_option], int)  # what --max-iterations sets
    assert REGISTRY["hopfield"].supports_batch and REGISTRY["hopfield"].supports_device


@pytest.mark.parametrize(
    "name, option, value",
    [
        ("lm", "ftol", -1.0),
        ("lm", "max_iterations", 2.5),
        ("lm", "method", "qr"),
        ("osqp", "polish", "yes"),
    ],
)
def test_option_checks_name_the_field(name, option, value):
    with pytest.raises(InputError) as info:
        REGISTRY[name](**{option: value})
    assert info.value.field == f"{name}.{option}"


def test_loop_converges_and_a_batch_equals_single_runs(problems):
    singles = [
        relinearise(
            p,
            lambda x, r, J, p=p: gauss_newton(x, r, J, p.ridge),
            max_iterations=20,
            xtol=1e-10,
            ftol=1e-12,
            halvings=30,
        )
        for p in problems
    ]
    batch = relinearise_batch(
        problems,
        lambda idx, X, R, J: [
            gauss_newton(x, r, j, problems[b].ridge) for b, x, r, j in zip(idx, X, R, J)
        ],
        max_iterations=20,
        xtol=1e-10,
        ftol=1e-12,
        halvings=30,
    )
    for single, batched, problem in zip(singles, batch, problems):
        assert single.status is Status.CONVERGED, single.message
        assert single.iterations == batched.iterations and single.history[0] == problem.start_cost
        assert single.history[-1] == pytest.approx(problem.cost(single.x), rel=1e-12)
        np.testing.assert_allclose(batched.x, single.x, rtol=0, atol=1e-9 * np.abs(single.x).max())


@pytest.mark.parametrize("name", ["lstsq", "osqp", "huber"])
@pytest.mark.parametrize("formulation", ["aligned-difference", "point-to-plane"])
def test_a_loop_back_ends_batch_is_its_lone_solves_to_the_bit(name, formulation):
    """solve_batch (one kinematics pass per evaluation for every problem) gives each problem's
    lone result bit for bit; point-to-plane's batched Jacobian rows came column-major, and
    products with them rounded differently."""
    data = [
        simulate(paper_spec(gauge=True, seed=seed, touches_per_plane=8, encoder_noise=1e-5))
        for seed in (1, 2, 3)
    ]
    free = build_problem(data[0].nominal, data[0].planes, data[0].touches, formulation).free_names
    problems = [build_problem(d.nominal, d.planes, d.touches, formulation, free=free) for d in data]
    alone = [REGISTRY[name]().solve(p.started_at(p.x0)) for p in problems]
    batch = REGISTRY[name]().solve_batch([p.started_at(p.x0) for p in problems])
    assert any(
        one.ok for one in alone
    )  # huber stops on some of these small noisy problems: those must agree too
    for one, batched in zip(alone, batch):
        assert (one.status, one.message, one.iterations) == (
            batched.status,
            batched.message,
            batched.iterations,
        )
        assert (
            np.array_equal(one.x, batched.x)
            and one.history == batched.history
            and one.cost == batched.cost
        )
        assert batched.info["batch"]["size"] == len(problems)


def lockstep_cases():
    """Point-to-plane problems of one robot with different touch counts and free sets (so of
    different shapes), one started from a larger problem's factor at x0, built afresh per call
    so that no evaluation is shared between the lone and the batched solves."""
    out = []
    for seed, per_plane, seeded in ((1, 8, False), (2, 10, False), (3, 9, True)):
        ds = simulate(paper_spec(gauge=True, seed=seed, touches_per_plane=per_plane))
        problem = build_problem(ds.nominal, ds.planes, ds.touches, "point-to-plane")
        if seeded:  # one parameter fewer, started from the larger problem's factor at x0
            fewer = build_problem(
                ds.nominal, ds.planes, ds.touches, "point-to-plane", free=problem.free_names[1:]
            )
            fewer.start_from(problem)
            problem = fewer
        out.append(problem)
    return out


def test_lm_batch_is_its_lone_solves_to_the_bit_with_one_pass_a_round(monkeypatch):
    """lm's solve_batch runs every problem's own loop in lockstep, each round's points evaluated
    by one kinematics pass: every Result is the lone solve's to the bit, and the passes number
    the rounds, not the sum of the problems' evaluations."""
    import planecal.models.build as build
    import planecal.models.problem as problem_module

    lm = REGISTRY["lm"]()
    alone, problems = [lm.solve(p) for p in lockstep_cases()], lockstep_cases()
    calls = {"batched": 0, "lone": 0}
    for module, key in ((build, "batched"), (problem_module, "lone")):
        real = module.tip_jacobian_along

        def counted(*args, _real=real, _key=key, **kwargs):
            calls[_key] += 1
            return _real(*args, **kwargs)

        monkeypatch.setattr(module, "tip_jacobian_along", counted)
    batch = lm.solve_batch(problems)
    for one, batched in zip(alone, batch):
        assert one.ok and (one.status, one.message, one.iterations) == (
            batched.status,
            batched.message,
            batched.iterations,
        )
        assert np.array_equal(one.x, batched.x) and one.history == batched.history
        assert one.cost == batched.cost and batched.info["batch"]["size"] == len(batch)
        assert {k: v for k, v in batched.info.items() if k != "batch"} == one.info
    jacobians = [one.info["jacobians"] for one in alone]
    assert calls["lone"] == 0 and calls["batched"] <= max(jacobians) < sum(jacobians) - 2


def test_solve_each_batches_problems_of_one_shape_and_solves_the_rest_alone():
    cases = lockstep_cases()
    mixed = [cases[0], cases[1], cases[0].on_touches(cases[0].touches)]
    for name in ("lm", "lstsq"):
        solver = REGISTRY[name]()
        alone = [solver.solve(p.on_touches(p.touches)) for p in mixed]
        each = solve_each(solver, [p.on_touches(p.touches) for p in mixed])
        for one, other in zip(alone, each):
            assert np.array_equal(one.x, other.x) and one.history == other.history
        assert [r.info.get("batch", {}).get("size") for r in each] == [2, None, 2]


def test_a_loop_back_end_solves_problems_over_the_batch_size_one_by_one():
    """Above BATCH_RESIDUALS a batched pass is slower than lone ones (out of cache): solve_batch
    solves such problems alone, each with its own time."""
    data = [simulate(paper_spec(gauge=True, seed=seed, touches_per_plane=300)) for seed in (1, 2)]
    problems = [build_problem(d.nominal, d.planes, d.touches, "point-to-plane") for d in data]
    assert problems[0].n_residuals > BATCH_RESIDUALS
    for one, batched in zip(
        [REGISTRY["lstsq"]().solve(p) for p in problems], REGISTRY["lstsq"]().solve_batch(problems)
    ):
        assert "batch" not in batched.info and np.array_equal(one.x, batched.x)


def test_loop_stops_on_a_step_stop_and_halves_a_rising_step(problems):
    problem = problems[0]
    stopped = relinearise(
        problem,
        lambda x, r, J: Step(stop=(Status.FAILED, "no")),
        max_iterations=5,
        xtol=1e-10,
        ftol=1e-12,
    )
    assert (stopped.status, stopped.message, stopped.iterations) == (Status.FAILED, "no", 0)
    uphill = relinearise(
        problem,
        lambda x, r, J: Step(-gauss_newton(x, r, J, problem.ridge).d),
        max_iterations=5,
        xtol=1e-10,
        ftol=1e-12,
        halvings=3,
    )
    assert uphill.status is Status.STALLED and uphill.info["halvings"] == 4
    np.testing.assert_array_equal(uphill.x, problem.x0)


@pytest.mark.parametrize("name", sorted(REGISTRY))
@pytest.mark.parametrize("formulation", ["normal-consistency", "aligned-difference"])
def test_a_problem_with_no_unknowns_is_the_nominal_model(name, formulation):
    """Nothing free and no plane unknowns (a candidate model, a refit of it): every back-end ends
    converged at the nominal robot; four of them crashed on the empty step before."""
    ds = simulate(paper_spec(seed=1, touches_per_plane=8))
    problem = Problem(ds.nominal, ds.planes, ds.touches, formulation, [], None, None)
    result = REGISTRY[name]().solve(problem)
    assert result.status is Status.CONVERGED and result.x.shape == (0,) and result.iterations == 0
    np.testing.assert_array_equal(result.robot.parameters, ds.nominal.parameters)
