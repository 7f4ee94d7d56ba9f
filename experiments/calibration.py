"""The calibration flow shared by ``planecal calibrate`` and the library API: check the inputs,
switch near-parallel joints to Hayati's beta (:mod:`planecal.models.parallel_axes`), build the
problem (free set judged on the all-free problem; for small data the model chosen by
cross-validation, :mod:`.selection`, after the minimal set's weakly identified parameters are
held at nominal; with a prior the MAP fit, :mod:`.prior_fit`), solve it with one back-end (from a
second start too where the problem is large for its data, :mod:`.starts`), and refuse a result
that is not a success, naming the status and the fix."""

from __future__ import annotations

from planecal.models.checks import expect_choice
from planecal.models.data import PlaneSet, TouchSet
from planecal.models.errors import InputError
from planecal.models.identifiability import (RobotBlock, classify, identifiable_problem, residual_sigma, robot_block,
                                             weak_parameters)
from planecal.models.kinematics import Robot
from planecal.models.parallel_axes import near_parallel_joints, with_beta
from planecal.models.priors import ASSUMED_NOISE_MM, MM_PER_UNIT, PriorScales
from planecal.models.problem import FORMULATIONS, Problem
from planecal.solvers import Result, Solver, SolverError, Status, UnknownSolverError, available, get_solver

from .diagnostics import Calibration
from .prior_fit import MIN_NOISE_DOF, NoiseLevel, declared_noise, map_problem, noise_level, on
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
    where the robot, touches and planes came from, for the report.

    Near-parallel joints get Hayati's beta, so the calibrated robot carries it.  With ``"auto"`` or
    ``"identifiable"`` and no prior or ridge, the parameters a least-squares fit of the minimal
    identifiable set leaves weakly identified against ``prior_scales`` (at ``noise``, else the
    fit's residual sigma; :func:`planecal.models.identifiability.weak_parameters`) are held at
    nominal before anything else is chosen or solved."""
    check_formulation(formulation)
    check_prior(prior, ridge)
    backend = make_solver(solver)
    scales = prior_scales or PriorScales()
    declared = None if noise is None else declared_noise(noise)
    hayati = near_parallel_joints(robot, scales)
    robot = with_beta(robot, hayati)
    held = [joint.held for joint in hayati]
    problem, problem_all, findings = identifiable_problem(robot, planes, touches, formulation,
                                                          free="identifiable" if free == "auto" else free,
                                                          ridge=ridge, held=held)
    check_supported(backend, problem)
    weak, fit, block = [], None, None
    if not prior and ridge is None and free in ("auto", "identifiable"):
        problem, weak, fit, block = hold_weak(problem, problem_all, backend, declared, scales)
    selection = level = None
    if prior:
        level = noise_level(on(problem_all, findings.minimal_set), backend, declared)
        problem = map_problem(problem_all, [n for n in robot.parameter_names if n not in held] if free == "auto"
                              else problem.free_names, level, scales)
    elif free == "auto" and ridge is None and small_data(problem):
        problem, selection, level = choose_model(problem, backend, declared, scales, held)
        fit = None
    check_enough_touches(problem, problem_all)
    result = solve(backend, problem) if fit is None else fit
    starts = None
    if small_data(problem):  # many unknowns for the data: look for a lower minimum from a second start
        result, starts = compare_starts(backend, problem, result, scales)
    judged = judging_noise(problem, result, declared or level)
    if result is not fit:  # the block of the minimal set's fit holds only where that fit is the result
        block = robot_block(problem, result.x, scales)
    weak = [w for w in weak if w.name not in problem.free_names]  # a MAP candidate chosen frees them again
    return Calibration(robot, planes, touches, problem, problem_all, findings, backend, result, dict(sources or {}),
                       noise=level, selection=selection, starts=starts, hayati=hayati, weak=weak,
                       classification=classify(block, judged.sigma), judged_noise=judged,
                       prior_scales=scales)


def hold_weak(minimal: Problem, problem_all: Problem, backend: Solver, declared: NoiseLevel | None,
              scales: PriorScales) -> tuple[Problem, list, Result | None, RobotBlock | None]:
    """The minimal identifiable set without its weakly identified parameters, those parameters, and
    the least-squares fit of the set with its robot block where it is still the one to solve (else
    None, None).  Judged at the declared noise or the fit's residual sigma, and only where that has
    MIN_NOISE_DOF degrees of freedom (with fewer the model choice of :mod:`.selection` decides)."""
    if declared is None and minimal.n_residuals - minimal.n_unknowns < MIN_NOISE_DOF:
        return minimal, [], None, None
    fit = backend.solve(minimal)  # a failure is reported by the final solve (or the model choice copes)
    if not fit.ok:
        return minimal, [], None, None
    block = robot_block(minimal, fit.x, scales)
    weak = weak_parameters(block, judging_noise(minimal, fit, declared).sigma)
    if not weak:
        return minimal, [], fit, block
    return on(problem_all, [n for n in minimal.free_names if n not in {w.name for w in weak}]), weak, None, None


def judging_noise(problem: Problem, result: Result, given: NoiseLevel | None) -> NoiseLevel:
    """The noise level weak directions are judged at: ``given`` (declared, or what a MAP fit or
    the model choice used), else the residual sigma of the fit."""
    if given is not None:
        return given
    sigma, dof = residual_sigma(problem, result.x)
    if dof > 0:
        return NoiseLevel(sigma, f"the fit's residual sigma, {dof} degrees of freedom")
    return NoiseLevel(ASSUMED_NOISE_MM / MM_PER_UNIT[problem.robot.length_unit],
                      "assumed, the paper's probe accuracy: the fit leaves no residual degrees of freedom")
