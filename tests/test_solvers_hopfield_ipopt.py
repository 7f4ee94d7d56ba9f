"""The ``hopfield`` and ``ipopt`` back-ends: the batch path, the integrators, the network's
equilibrium, the sigmoid; the CasADi residual, Ipopt's status table, bounds; noise-free recovery."""

from __future__ import annotations

import numpy as np
import pytest

from planecal import solvers
from planecal.experiments.metrics import identifiable_parameter_error, identifiable_position_rms
from planecal.models.build import build_problem
from planecal.models.errors import InputError
from planecal.models.simulate import SimulatedPlane, paper_spec, simulate
from planecal.solvers.ipopt import IPOPT_STATUS, ipopt_status, joint_readings, symbolic_residual

# Every ApplicationReturnStatus of Ipopt 3.14 (IpReturnCodes_inc.h), as CasADi names them.
IPOPT_RETURN_STATUSES = (
    "Solve_Succeeded",
    "Solved_To_Acceptable_Level",
    "Infeasible_Problem_Detected",
    "Search_Direction_Becomes_Too_Small",
    "Diverging_Iterates",
    "User_Requested_Stop",
    "Feasible_Point_Found",
    "Maximum_Iterations_Exceeded",
    "Restoration_Failed",
    "Error_In_Step_Computation",
    "Maximum_CpuTime_Exceeded",
    "Maximum_WallTime_Exceeded",
    "Not_Enough_Degrees_Of_Freedom",
    "Invalid_Problem_Definition",
    "Invalid_Option",
    "Invalid_Number_Detected",
    "Unrecoverable_Exception",
    "NonIpopt_Exception_Thrown",
    "Insufficient_Memory",
    "Internal_Error",
)
BATCH = 16  # trials solved as one batch: their networks stop after 5 or 6 outer iterations
TOUCHES = 40
CUT = 64  # the trials' worth of touches simulated at once, the first BATCH used


def free_set(formulation, gauge=True):
    probe = simulate(paper_spec(gauge=gauge, seed=0))
    return build_problem(probe.nominal, probe.planes, probe.touches, formulation).free_names


def gauss_newton_step(problem):
    """The direct solve of the first linearised step (eq. 8) at x0, in numpy."""
    r, J = problem.residual_jacobian(problem.x0)
    return np.linalg.solve(J.T @ J + np.diag(problem.ridge), -J.T @ r)


@pytest.fixture(scope="module")
def exact():
    """Noise-free paper setup with a gauge whose truth the free set represents exactly."""
    free = free_set("point-to-plane")
    data = simulate(paper_spec(gauge=True, seed=1, probe_step=1e-9, perturbed=tuple(free)))
    return (
        data,
        build_problem(data.nominal, data.planes, data.touches, "point-to-plane", free=free),
        build_problem(data.nominal, data.planes, data.touches, "point-to-plane", free="all"),
    )


@pytest.fixture(scope="module")
def small():
    """A small, well-conditioned network (10 touches
    per plane, ridge 10): cheap for explicit ODEs."""
    data = simulate(paper_spec(gauge=True, seed=0, touches_per_plane=10))
    return build_problem(data.nominal, data.planes, data.touches, "point-to-plane", ridge=10.0)


@pytest.fixture(scope="module")
def trials():
    """BATCH Monte Carlo trials of the paper setup: one free set, different noisy touches
    (one long simulation of CUT trials' worth cut into trials of TOUCHES per plane)."""
    free = free_set("aligned-difference", gauge=False)
    data = simulate(paper_spec(seed=3, touches_per_plane=TOUCHES * CUT, encoder_noise=1e-5))
    per_plane = [
        np.flatnonzero(data.touches.labels == label) for label in dict.fromkeys(data.touches.labels)
    ]
    trial = [
        np.concatenate([idx[k * TOUCHES : (k + 1) * TOUCHES] for idx in per_plane])
        for k in range(BATCH)
    ]
    return [
        build_problem(
            data.nominal,
            data.planes,
            data.touches.subset(rows),
            "aligned-difference",
            free=free,
            ridge=1e-3,
        )
        for rows in trial
    ]


# -- hopfield ------------------------------------------------------------------------------------
def test_hopfield_batch_equals_single_solves(trials):
    hopfield = solvers.get_solver("hopfield")
    singles = [hopfield.solve(p) for p in trials]
    batch = hopfield.solve_batch(trials)
    assert len(batch) == BATCH
    assert len({single.iterations for single in singles}) > 1  # the batch's networks stop apart
    for single, batched in zip(singles, batch):
        assert batched.status == single.status == solvers.Status.CONVERGED
        assert batched.iterations == single.iterations
        np.testing.assert_allclose(batched.x, single.x, rtol=0, atol=1e-9)
        assert batched.info["batch"]["size"] == BATCH
    assert len({tuple(np.round(b.x, 3)) for b in batch}) == BATCH  # the trials really differ


def test_hopfield_batch_rejects_mixed_shapes(trials, small):
    with pytest.raises(InputError, match="one shape"):
        solvers.get_solver("hopfield").solve_batch([trials[0], small])


@pytest.mark.parametrize("integrator", ["exponential", "rk4", "euler", "dopri5"])
def test_hopfield_integrators_reach_the_direct_solve(small, integrator):
    result = solvers.get_solver("hopfield", integrator=integrator, outer_iterations=1).solve(small)
    direct = gauss_newton_step(small)
    assert np.linalg.norm(result.x - direct) <= 1e-8 * np.linalg.norm(direct)
    assert result.info["inner_stable"] == [True]
    assert result.info["equilibrium_distance"][0] < 1e-8


def test_hopfield_equilibrium_on_the_stiff_paper_problem(exact):
    _, problem, _ = exact
    result = solvers.get_solver("hopfield", outer_iterations=1).solve(problem)
    np.testing.assert_allclose(result.x, gauss_newton_step(problem), rtol=1e-8, atol=1e-8)
    assert result.info["stiffness"][0] > 1e4 and result.info["inner_steps"][0] > 10
    assert result.info["equilibrium_distance"][0] < 1e-8
    # an explicit integrator needs ~stiffness steps: within a small budget it cannot settle
    explicit = solvers.get_solver(
        "hopfield", integrator="rk4", max_steps=2000, outer_iterations=2
    ).solve(problem)
    assert explicit.info["inner_stable"] == [False, False] and not explicit.ok


@pytest.mark.parametrize("integrator", ["exponential", "rk4"])
def test_hopfield_sigmoid(small, integrator):
    linear = solvers.get_solver("hopfield", integrator=integrator).solve(small)
    wide = solvers.get_solver("hopfield", integrator=integrator, sigmoid=1e4).solve(small)
    np.testing.assert_allclose(wide.x, linear.x, rtol=0, atol=1e-8)
    # a saturation scale below the first step bounds every step by it, and still converges
    assert (
        np.abs(gauss_newton_step(small)).max() > 2.0
    )  # the linear first step exceeds the scale below
    first = solvers.get_solver(
        "hopfield", integrator=integrator, sigmoid=0.5, outer_iterations=1
    ).solve(small)
    assert np.abs(first.x).max() <= 0.5
    bounded = solvers.get_solver(
        "hopfield", integrator=integrator, sigmoid=0.5, outer_iterations=60
    ).solve(small)
    assert bounded.ok and bounded.iterations > linear.iterations
    np.testing.assert_allclose(bounded.x, linear.x, rtol=0, atol=1e-7)


def test_hopfield_unregularised_rank_deficient_network_stays_off_the_null_directions(exact):
    """Every parameter free, no ridge: d1 (with the Z offset) and alpha6 are exact null modes of
    the network (the d2/d3 split is one only at nominal, where axes 2 and 3 are parallel).
    Started at rest, its input never excites them, so it settles orthogonal to them and still
    fits the touches."""
    data, _, problem_all = exact
    result = solvers.get_solver("hopfield", outer_iterations=50).solve(problem_all)
    assert result.ok, result.message
    _, s, Vt = np.linalg.svd(problem_all.jacobian(result.x))
    null = Vt[(s > 1e-8 * s[0]).sum() :]
    assert len(null) == 2
    assert np.linalg.norm(null @ result.x) < 1e-4 * np.linalg.norm(result.x)  # measured 1e-5
    assert abs(problem_all.parameter_errors(result.x)["alpha6"]) < 1e-9
    assert identifiable_position_rms(problem_all, result.robot, data.actual, data.test_q) < 1e-6


def test_hopfield_device(small):
    import torch

    if not torch.cuda.is_available():
        with pytest.raises(solvers.UnsupportedProblemError, match="CUDA"):
            solvers.get_solver("hopfield", device="cuda").solve(small)
        return
    on_gpu = solvers.get_solver("hopfield", device="cuda").solve(small)
    np.testing.assert_allclose(
        on_gpu.x, solvers.get_solver("hopfield").solve(small).x, rtol=0, atol=1e-9
    )


def test_hopfield_options_are_checked():
    with pytest.raises(solvers.UnknownOptionError):
        solvers.get_solver("hopfield", integrtor="rk4")
    with pytest.raises(InputError, match="integrator"):
        solvers.get_solver("hopfield", integrator="rk45")
    with pytest.raises(InputError, match="gains"):
        solvers.get_solver("hopfield", gains=[1.0, -1.0])
    with pytest.raises(InputError, match="sigmoid"):
        solvers.get_solver("hopfield", sigmoid=0.0)


# -- ipopt ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "formulation", ["aligned-difference", "normal-consistency", "point-to-plane"]
)
def test_ipopt_casadi_residual_equals_numpy(formulation):
    import casadi as ca

    tilted = SimulatedPlane("T", (0.8, 0.3, 0.52), 420.0, normal_known=False)
    planes = paper_spec().planes + (() if formulation == "aligned-difference" else (tilted,))
    data = simulate(paper_spec(gauge=True, seed=2, planes=planes, touches_per_plane=12))
    problem = build_problem(data.nominal, data.planes, data.touches, formulation, free="all")
    x, q, r, f, hess = symbolic_residual(problem)
    evaluate = ca.Function("r", [x, q], [r, f, hess, ca.hessian(f, x)[0]])
    for point in np.random.default_rng(4).normal(0.0, 0.5, (3, problem.n_unknowns)):
        expected = problem.residual(point)
        got, cost, chain_rule, casadi_own = (
            np.array(v) for v in evaluate(point, joint_readings(problem))
        )
        np.testing.assert_allclose(
            got.ravel(), expected, rtol=0, atol=1e-9 * max(1.0, np.abs(expected).max())
        )
        assert cost.item() == pytest.approx(problem.cost(point), rel=1e-12)
        # the Hessian assembled from per-touch derivatives is CasADi's exact Hessian
        np.testing.assert_allclose(
            chain_rule, casadi_own, rtol=0, atol=1e-10 * np.abs(casadi_own).max()
        )


@pytest.mark.parametrize("hessian", ["gauss-newton", "exact"])
def test_ipopt_graph_does_not_grow_with_touches(hessian):
    """The NLP's graph is the n unknowns' (callbacks) or maps one touch's FK (the exact Hessian's
    symbolic graph): its size does not depend on the touch count."""
    nodes = []
    for per_plane in (10, 400):
        data = simulate(paper_spec(seed=0, touches_per_plane=per_plane))
        problem = build_problem(
            data.nominal,
            data.planes,
            data.touches,
            "point-to-plane",
            free=free_set("point-to-plane", gauge=False),
        )
        nodes.append(
            solvers.get_solver("ipopt", hessian=hessian).solve(problem).info["graph_nodes"]
        )
    assert nodes[0] == nodes[1]
    assert hessian != "exact" or nodes[0] > 10


def test_ipopt_status_table_covers_every_return_status():
    assert set(IPOPT_STATUS) == set(IPOPT_RETURN_STATUSES)
    converged = {name for name in IPOPT_RETURN_STATUSES if ipopt_status(name)[0].ok}
    assert converged == {"Solve_Succeeded", "Solved_To_Acceptable_Level"}
    assert ipopt_status("Maximum_Iterations_Exceeded")[0] is solvers.Status.MAX_ITERATIONS
    assert ipopt_status("Diverging_Iterates")[0] is solvers.Status.DIVERGED
    assert ipopt_status("Infeasible_Problem_Detected")[0] is solvers.Status.INFEASIBLE
    assert ipopt_status("Invalid_Number_Detected")[0] is solvers.Status.NUMERICAL_ERROR
    assert ipopt_status("Something_New")[0] is solvers.Status.FAILED


def test_ipopt_reports_its_iteration_limit(exact):
    result = solvers.get_solver("ipopt", max_iterations=2).solve(exact[1])
    assert (
        result.status is solvers.Status.MAX_ITERATIONS
        and "Maximum_Iterations_Exceeded" in result.message
    )
    assert result.iterations == 2 and len(result.history) == 3


def test_ipopt_honours_bounds(exact):
    data, problem, _ = exact
    errors = dict(zip(problem.parameter_names, data.actual.parameters - data.nominal.parameters))
    name = max(
        (n for n in problem.free_names if data.nominal.is_length[problem.parameter_names.index(n)]),
        key=lambda n: abs(errors[n]),
    )
    limit = abs(errors[name]) / 4
    bounded = build_problem(
        data.nominal,
        data.planes,
        data.touches,
        "point-to-plane",
        free=problem.free_names,
        bounds={name: (-limit, limit)},
    )
    result = solvers.get_solver("ipopt").solve(bounded)
    assert np.all(result.x >= bounded.lower - 1e-9) and np.all(result.x <= bounded.upper + 1e-9)
    assert abs(bounded.parameter_errors(result.x)[name]) == pytest.approx(limit, rel=1e-6)  # active
    assert result.cost > 1e3 * max(
        problem.cost(solvers.get_solver("ipopt").solve(problem).x), 1e-12
    )


def test_ipopt_options_are_checked():
    with pytest.raises(InputError, match="hessian"):
        solvers.get_solver("ipopt", hessian="bfgs")
    with pytest.raises(solvers.UnknownOptionError):
        solvers.get_solver("ipopt", linear_solver="ma27")


# -- both ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("solver", ["hopfield", "ipopt"])
def test_noise_free_exact_case_is_recovered(exact, solver):
    data, problem, problem_all = exact
    result = solvers.get_solver(solver).solve(problem)
    assert result.ok, result.message
    assert (
        identifiable_parameter_error(problem_all, result.robot, data.actual)["param_error_rel"]
        < 1e-6
    )
    assert identifiable_position_rms(problem_all, result.robot, data.actual, data.test_q) < 1e-4
    assert result.history[-1] <= 1e-12 * result.history[0]


def test_hopfield_batch_runs_on_one_cpu_thread_and_restores_it(monkeypatch, small):
    """On the CPU a batch runs torch single-threaded (OpenMP's waiting on a busy machine slows
    batches down); the caller's thread setting comes back afterwards."""
    import torch

    from planecal.solvers.hopfield import Hopfield

    seen, real = [], Hopfield._run

    def spy(self, problems, state):
        seen.append(torch.get_num_threads())
        return real(self, problems, state)

    monkeypatch.setattr(Hopfield, "_run", spy)
    threads = torch.get_num_threads()
    solvers.get_solver("hopfield").solve_batch([small, small])
    assert seen == [1] and torch.get_num_threads() == threads


def test_implicit_integrator_steps_the_stiff_network_to_the_direct_solution():
    """Extrapolated backward Euler with error control steps in network time (no matrix
    exponential) and still settles: its stable state is the exact equilibrium, in a few hundred
    steps per network where explicit steps would need the stiffness's worth."""
    data = simulate(paper_spec(gauge=True, seed=0, touches_per_plane=20, encoder_noise=1e-5))
    problem = build_problem(data.nominal, data.planes, data.touches, free="all", ridge=1e-2)
    reference = solvers.get_solver("lm").solve(problem)
    result = solvers.get_solver("hopfield", integrator="implicit").solve(problem)
    assert result.ok, result.message
    assert np.linalg.norm(result.x - reference.x) <= 1e-6 * np.linalg.norm(reference.x)
    info = result.info
    assert all(info["inner_stable"]) and min(info["network_time"]) > 1e3
    assert max(info["inner_steps"]) < 1000 < max(info["stiffness"])
    with pytest.raises(InputError, match="implicit integrator steps the linear network"):
        solvers.get_solver("hopfield", integrator="implicit", sigmoid=1.0)


def test_ipopt_hessians_reach_one_optimum():
    """The Gauss-Newton Hessian (numpy callbacks) and the exact one (symbolic FK) solve the same
    NLP: the same optimum, on a noisy problem with an unknown plane and a ridge."""
    tilted = SimulatedPlane("T", (0.8, 0.3, 0.52), 420.0, normal_known=False)
    data = simulate(
        paper_spec(
            gauge=True,
            seed=5,
            planes=paper_spec().planes + (tilted,),
            touches_per_plane=10,
            encoder_noise=1e-5,
        )
    )
    problem = build_problem(data.nominal, data.planes, data.touches, "point-to-plane", ridge=1e-3)
    gauss_newton, exact = (
        solvers.get_solver("ipopt", hessian=h).solve(problem) for h in ("gauss-newton", "exact")
    )
    assert gauss_newton.ok and exact.ok
    assert gauss_newton.info["hessian"] == "gauss-newton" and gauss_newton.iterations >= 1
    np.testing.assert_allclose(gauss_newton.x, exact.x, rtol=0, atol=1e-6)
    assert gauss_newton.cost == pytest.approx(exact.cost, rel=1e-10)


def test_ipopt_jit_needs_the_exact_hessian():
    with pytest.raises(InputError, match="ipopt.jit"):
        solvers.get_solver("ipopt", jit=True)
    assert solvers.get_solver("ipopt", jit=True, hessian="exact").options["jit"] is True


def test_ipopt_reuses_its_numeric_nlp_to_the_bit():
    """The Gauss-Newton NLP is built once per size and reused: a solve after another problem's
    equals the first solve of the same problem bit for bit, and the cached NLP lets go of it."""
    from planecal.solvers import ipopt

    data = [
        simulate(paper_spec(gauge=True, seed=seed, touches_per_plane=8, encoder_noise=1e-5))
        for seed in (5, 6)
    ]
    free = free_set("point-to-plane")
    first, other = (build_problem(d.nominal, d.planes, d.touches, free=free) for d in data)
    ipopt._NUMERIC_NLPS.__dict__.pop("cache", None)
    before = solvers.get_solver("ipopt").solve(first.started_at(first.x0))
    solvers.get_solver("ipopt").solve(other)
    again = solvers.get_solver("ipopt").solve(first.started_at(first.x0))
    (nlp,) = ipopt._NUMERIC_NLPS.cache.values()
    assert nlp.target.problem is None
    assert np.array_equal(before.x, again.x) and before.history == again.history and before.ok
    assert before.iterations == again.iterations


def test_ipopt_makes_one_kinematics_pass_per_point(monkeypatch):
    """The objective's evaluation makes the factor pass that the gradient and Gauss-Newton
    Hessian at that point then reuse: no tips-only pass beside it."""
    from planecal.models import kinematics

    data = simulate(paper_spec(gauge=True, seed=3, touches_per_plane=8, encoder_noise=1e-5))
    problem = build_problem(
        data.nominal, data.planes, data.touches, free=free_set("point-to-plane")
    )
    passes = {"tips": 0, "jacobian": 0}

    def counting(real, kind):
        def counted(*a):
            passes[kind] += 1
            return real(*a)

        return counted

    for name, kind in (
        ("forward_kinematics", "tips"),
        ("tip_jacobian", "jacobian"),
        ("tip_jacobian_along", "jacobian"),
    ):
        monkeypatch.setattr(
            f"planecal.models.problem.{name}", counting(getattr(kinematics, name), kind)
        )
    result = solvers.get_solver("ipopt").solve(problem)
    assert result.ok
    assert passes["tips"] == 0 and 0 < passes["jacobian"] <= result.info["function_evaluations"]
