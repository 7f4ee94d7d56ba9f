"""The calibration flow shared by ``planecal calibrate`` and the library API: check the inputs,
build the problem (free set judged on the all-free problem; for small data the model chosen by
cross-validation, :mod:`.selection`; with a prior the MAP fit, :mod:`.prior_fit`), solve it with
one back-end (from a second start too where the problem is large for its data, :mod:`.starts`),
and refuse a result that is not a success, naming the status and the fix."""

from __future__ import annotations

from planecal.models.checks import expect_choice
from planecal.models.data import PlaneSet, TouchSet
from planecal.models.errors import InputError
from planecal.models.identifiability import identifiable_problem
from planecal.models.kinematics import Robot
from planecal.models.priors import PriorScales
from planecal.models.problem import FORMULATIONS, Problem
from planecal.solvers import Result, Solver, SolverError, Status, UnknownSolverError, available, get_solver

from .diagnostics import Calibration
from .prior_fit import declared_noise, map_problem, noise_level, on
from .selection import choose_model, small_data
from .starts import compare_starts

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
    """More equations (residuals, plus one prior row per parameter a ridge or prior covers) than
    unknowns, so the fit is well posed and its residual variance is defined.  With too few
    touches the identifiable set shrinks to the number of residuals, so this is where too little
    data shows."""
    n, N = problem.n_unknowns, problem.n_equations
    if N <= n:
        prior = N - problem.n_residuals
        raise InputError(f"{len(problem.touches)} touches give {problem.n_residuals} {problem.formulation} residuals"
                         + (f" (+ {prior} prior rows)" if prior else "") + f", no more than the "
                         f"{n} unknowns they would have to fix ({problem.n_params} robot parameters + "
                         f"{n - problem.n_params} plane parameters), leaving nothing to check the fit: record more "
                         f"touches (the full model has {problem_all.n_unknowns} unknowns; a reliable fit needs "
                         "several residuals per unknown), free fewer parameters (--free) or add --prior",
                         file=problem.touches.source)


def check_prior(prior: bool, ridge) -> None:
    if prior and ridge is not None:
        raise InputError("--prior sets Lambda from the prior scales and the noise; give --prior or --ridge, "
                         "not both", field="--ridge")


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
              formulation: str = DEFAULT_FORMULATION, free="auto", ridge=None, prior: bool = False, noise=None,
              prior_scales: PriorScales | None = None, sources: dict[str, str] | None = None) -> Calibration:
    """Check, build the problem and solve it; raise a PlanecalError on anything that fails.

    ``free``: ``"auto"`` (default: the minimal identifiable set, or for small data the model
    cross-validation chooses, see :mod:`.selection`), ``"identifiable"``, ``"all"`` or names.
    ``prior``: a MAP fit with ``prior_scales`` (default :class:`PriorScales`) on the free set
    (every parameter with ``"auto"``) and ``noise``, the readings' standard deviation in the
    robot's length unit (default: estimated, or assumed where too few residuals).  ``sources``:
    where the robot, touches and planes came from, for the report."""
    check_formulation(formulation)
    check_prior(prior, ridge)
    backend = make_solver(solver)
    scales = prior_scales or PriorScales()
    declared = None if noise is None else declared_noise(noise)
    problem, problem_all, findings = identifiable_problem(robot, planes, touches, formulation,
                                                          free="identifiable" if free == "auto" else free,
                                                          ridge=ridge)
    check_supported(backend, problem)
    selection = level = None
    if prior:
        level = noise_level(on(problem_all, findings.minimal_set), backend, declared)
        problem = map_problem(problem_all, robot.parameter_names if free == "auto" else problem.free_names,
                              level, scales)
    elif free == "auto" and ridge is None and small_data(problem):
        problem, selection, level = choose_model(problem, backend, declared, scales)
    check_enough_touches(problem, problem_all)
    result = solve(backend, problem)
    starts = None
    if small_data(problem):  # many unknowns for the data: look for a lower minimum from a second start
        result, starts = compare_starts(backend, problem, result, scales)
    return Calibration(robot, planes, touches, problem, problem_all, findings, backend, result, dict(sources or {}),
                       noise=level, selection=selection, starts=starts)

