"""The calibration flow shared by ``planecal calibrate`` and the library API: check the inputs,
build the problem (free set judged on the all-free problem), solve it with one back-end, pass the
result through the plausibility gate (:mod:`.plausibility`), and refuse a result that failed or is
implausible with the cause the evidence shows (:mod:`.diagnosis`)."""

from __future__ import annotations

from dataclasses import dataclass

from planecal.models.checks import expect_choice, expect_number
from planecal.models.data import PlaneSet, TouchSet
from planecal.models.errors import InputError, PlanecalError
from planecal.models.identifiability import IdentifiabilityReport, identifiable_problem
from planecal.models.kinematics import Robot
from planecal.models.priors import PriorScales
from planecal.models.problem import FORMULATIONS, Problem
from planecal.solvers import Result, Solver, SolverError, UnknownSolverError, available, get_solver

from .diagnosis import diagnose
from .diagnostics import Calibration
from .plausibility import Plausibility, check_geometry, check_nominal, check_result, refusal, touch_noise

DEFAULT_SOLVER = "lm"
DEFAULT_FORMULATION = "point-to-plane"


def check_formulation(formulation: str) -> None:
    expect_choice(formulation, FORMULATIONS, field="--formulation")


class ImplausibleResultError(PlanecalError):
    """A converged result that failed the plausibility gate; the message names what and why."""


def make_solver(name: str, max_iterations: int | None = None) -> Solver:
    """The back-end ``name``, its own iteration option set to ``max_iterations`` where given."""
    try:
        cls = type(get_solver(name))
    except UnknownSolverError as exc:
        raise UnknownSolverError(f"--solver: {exc}") from None
    if max_iterations is None:
        return cls()
    expect_number(max_iterations, field="--max-iterations", integer=True, minimum=1)
    return cls(**{cls.iteration_option: int(max_iterations)})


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


@dataclass(frozen=True)
class Settings:
    """How a calibration is done, the same for the fit and every diagnostic refit."""

    solver: Solver
    formulation: str
    free: object
    ridge: object
    priors: PriorScales
    noise: float
    noise_declared: bool


@dataclass
class Attempt:
    problem: Problem
    problem_all: Problem
    identifiability: IdentifiabilityReport
    result: Result
    plausibility: Plausibility | None  # None where the back-end did not converge


def attempt(robot: Robot, planes: PlaneSet, touches: TouchSet, settings: Settings) -> Attempt:
    """Build the problem, solve it and judge a converged result; raises on a problem that cannot
    be solved (too few touches, a back-end that cannot take it)."""
    problem, problem_all, findings = identifiable_problem(robot, planes, touches, settings.formulation,
                                                          free=settings.free, ridge=settings.ridge)
    check_enough_touches(problem, problem_all)
    check_supported(settings.solver, problem)
    result = settings.solver.solve(problem)
    plausibility = None
    if result.ok:
        plausibility = check_result(problem, result, settings.priors, settings.noise, settings.solver,
                                    noise_declared=settings.noise_declared,
                                    geometry=check_geometry(robot, touches, settings.noise))
    return Attempt(problem, problem_all, findings, result, plausibility)


def calibrate(robot: Robot, planes: PlaneSet, touches: TouchSet, *, solver: str = DEFAULT_SOLVER,
              formulation: str = DEFAULT_FORMULATION, free="identifiable", ridge=None,
              priors: PriorScales | None = None, noise: float | None = None, max_iterations: int | None = None,
              accept_implausible: bool = False, sources: dict[str, str] | None = None) -> Calibration:
    """Check, build the problem (the identifiable free set from the analysis of the problem with
    every parameter free), solve it and gate the result; raise a PlanecalError on anything that
    fails, naming its cause.  ``priors``: prior scales of the parameter errors (default: the robot
    file's ``prior:`` over planecal's defaults); ``noise``: the RMS touch noise in the robot's
    length unit (default: a touch probe's); ``max_iterations``: the back-end's iteration cap;
    ``accept_implausible``: return a result that fails the gate (its ``plausibility`` says so)
    instead of raising.  ``sources``: where the robot, touches and planes came from, for the report."""
    sources = dict(sources or {})
    check_formulation(formulation)
    check_nominal(robot, file=sources.get("robot"))
    if noise is not None:
        expect_number(noise, field="--noise", minimum=0.0, exclusive_minimum=True)
    settings = Settings(make_solver(solver, max_iterations), formulation, free, ridge,
                        PriorScales.for_robot(robot) if priors is None else priors, *touch_noise(robot, noise))
    fit = attempt(robot, planes, touches, settings)
    result = fit.result
    if not result.ok or not (fit.plausibility.passed or accept_implausible):
        causes = diagnose(robot, planes, touches, formulation, settings.solver, result,
                          lambda p, t: _refit(robot, p, t, settings))
        if not result.ok:
            message = " ".join(result.message.split())
            raise SolverError(f"back-end {result.solver!r} ended {result.status.value} after {result.iterations} "
                              f"iterations ({message}); no calibrated robot written."
                              + (" Cause: " + " ".join(map(str, causes)) if causes else ""))
        raise ImplausibleResultError(refusal(fit.plausibility, [str(c) for c in causes]))
    return Calibration(robot, planes, touches, fit.problem, fit.problem_all, fit.identifiability, settings.solver,
                       result, sources, fit.plausibility)


def _refit(robot: Robot, planes: PlaneSet, touches: TouchSet, settings: Settings):
    fit = attempt(robot, planes, touches, settings)
    return fit.result, fit.plausibility
