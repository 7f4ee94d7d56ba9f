"""The calibration flow shared by ``planecal calibrate`` and the library API: check the inputs,
switch near-parallel joints to Hayati's beta, build the problem (free set judged on the all-free
problem), solve it with one back-end, hold the weakly identified parameters at nominal and solve
again, and refuse a result that is not a success, naming the status and the fix."""

from __future__ import annotations

from planecal.models.checks import expect_choice
from planecal.models.data import PlaneSet, TouchSet
from planecal.models.errors import InputError
from planecal.models.identifiability import classify, identifiable_problem, residual_sigma, weak_parameters
from planecal.models.kinematics import Robot
from planecal.models.parallel_axes import near_parallel_joints, with_beta
from planecal.models.priors import PriorScales
from planecal.models.problem import FORMULATIONS, Problem
from planecal.solvers import Result, Solver, SolverError, Status, UnknownSolverError, available, get_solver

from .diagnostics import Calibration

DEFAULT_SOLVER = "lm"
DEFAULT_FORMULATION = "point-to-plane"

# What to do when a back-end ends in a status that is not a success.
FIXES = {
    Status.COLLAPSED: "the data do not fix the length scale: add a gauge between two parallel planes "
                      "('gauges:' in the planes file) or a known plane offset, keep the default "
                      "--free identifiable, or add --ridge",
    Status.DIVERGED: "try --solver lm or a --ridge, and check the touches for false triggers",
    Status.MAX_ITERATIONS: "the back-end ran out of iterations: try --solver lm or a --ridge",
    Status.STALLED: "the back-end stopped making progress: try --solver lm or a --ridge",
    Status.INFEASIBLE: "the constraints cannot be met: check the planes file's known offsets and gauges",
    Status.NUMERICAL_ERROR: "the problem is ill-conditioned: keep --free identifiable or add --ridge",
    Status.FAILED: "try another --solver",
}


def check_formulation(formulation: str) -> None:
    expect_choice(formulation, FORMULATIONS, field="--formulation")


def make_solver(name: str) -> Solver:
    try:
        return get_solver(name)
    except UnknownSolverError as exc:
        raise UnknownSolverError(f"--solver: {exc}") from None


def check_enough_touches(problem: Problem, problem_all: Problem) -> None:
    """More residuals than unknowns, so the fit is overdetermined and its residual variance (hence
    every standard deviation) is defined.  With too few touches the identifiable set shrinks to
    the number of residuals, so this is where too little data shows."""
    n, N = problem.n_unknowns, problem.n_residuals
    if N <= n:
        raise InputError(f"{len(problem.touches)} touches give {N} {problem.formulation} residuals, no more than the "
                         f"{n} unknowns they would have to fix ({problem.n_params} robot parameters + "
                         f"{n - problem.n_params} plane parameters), leaving nothing to check the fit: record more "
                         f"touches (the full model has {problem_all.n_unknowns} unknowns; a reliable fit needs "
                         "several residuals per unknown) or free fewer parameters (--free)",
                         file=problem.touches.source)


def check_supported(solver: Solver, problem: Problem) -> None:
    reason = solver.unsupported_reason(problem)
    if reason:
        takers = [name for name in available() if get_solver(name).unsupported_reason(problem) is None]
        raise SolverError(f"--solver: {reason}; for this problem use --solver "
                          f"{' or '.join(takers) or 'lm'}, or change --formulation")


def solve(solver: Solver, problem: Problem) -> Result:
    """Run the back-end; a status other than success is an error naming the status and the fix."""
    result = solver.solve(problem)
    if not result.ok:
        message = " ".join(result.message.split())
        raise SolverError(f"back-end {result.solver!r} ended {result.status.value} after {result.iterations} "
                          f"iterations ({message}); no calibrated robot written. Fix: {FIXES[result.status]}")
    return result


def calibrate(robot: Robot, planes: PlaneSet, touches: TouchSet, *, solver: str = DEFAULT_SOLVER,
              formulation: str = DEFAULT_FORMULATION, free="identifiable", ridge=None,
              sources: dict[str, str] | None = None, priors: PriorScales | None = None) -> Calibration:
    """Check, build the problem (the identifiable free set from the analysis of the problem with
    every parameter free) and solve it; with the default free set, parameters the fit's noise
    leaves weakly identified against ``priors`` are then held at nominal and the problem solved
    again.  Near-parallel joints get Hayati's beta (:mod:`planecal.models.parallel_axes`), so the
    calibrated robot carries it.  Raise a PlanecalError on anything that fails.
    ``sources``: where the robot, touches and planes came from, for the report."""
    check_formulation(formulation)
    backend = make_solver(solver)
    priors = priors or PriorScales()
    hayati = near_parallel_joints(robot, priors)
    robot = with_beta(robot, hayati)
    problem, problem_all, findings = identifiable_problem(robot, planes, touches, formulation, free=free,
                                                          ridge=ridge, held=[joint.held for joint in hayati])
    check_enough_touches(problem, problem_all)
    check_supported(backend, problem)
    result = solve(backend, problem)
    noise = residual_sigma(problem, result.x)[0]
    weak = weak_parameters(problem, noise, result.x, priors) if free == "identifiable" else []
    if weak:
        held = {w.name for w in weak}
        problem = Problem(robot, planes, touches, formulation, [n for n in problem.free_names if n not in held],
                          ridge, None, problem_all.groups)
        result = solve(backend, problem)
        noise = residual_sigma(problem, result.x)[0]
    return Calibration(robot, planes, touches, problem, problem_all, findings, backend, result, dict(sources or {}),
                       hayati, weak, classify(problem, noise, result.x, priors), noise, priors)
