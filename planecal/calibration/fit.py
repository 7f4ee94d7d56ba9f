"""One fit of a calibration: build the problem (free set judged on the all-free problem; weakly
identified parameters held; for small data the model chosen by cross-validation,
:mod:`.model_choice`; with a prior the MAP fit, :mod:`.map_fit`), solve it with one back-end (from
a second start too where the problem is large for its data, :mod:`.second_start`) and judge a
converged result with the plausibility gate (:mod:`.gate`).  The flow (:mod:`.flow`) runs it
once, and the diagnosis of a refusal (:mod:`.causes`) again on altered data."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planecal.calibration.gate import Plausibility, check_geometry, check_result
from planecal.calibration.map_fit import MIN_NOISE_DOF, NoiseLevel, map_problem, noise_level, on
from planecal.calibration.model_choice import Selection, choose_model, small_data
from planecal.calibration.second_start import Starts, compare_starts
from planecal.models.data import PlaneSet, TouchSet
from planecal.models.errors import InputError
from planecal.models.identifiability import (
    Classification,
    IdentifiabilityReport,
    RobotBlock,
    WeakParameter,
    classify,
    identifiable_problem,
    residual_sigma,
    robot_block,
    weak_parameters,
)
from planecal.models.kinematics import Robot, joint_jacobian
from planecal.models.noise import NoiseModel, encoder_gain, estimate_noise
from planecal.models.parallel_axes import near_parallel_joints
from planecal.models.priors import PriorScales, assumed_noise
from planecal.models.problem import Problem
from planecal.solvers import Outcome, Result, Solver, SolverError, Status, available, get_solver
from planecal.solvers.base import finish

DEFAULT_FORMULATION = "point-to-plane"  # without a noise model


def check_enough_touches(problem: Problem, problem_all: Problem) -> None:
    """More equations (residuals, plus one prior row per parameter a ridge or prior covers) than
    unknowns, so the fit is well posed and its residual variance is defined.  With too few
    touches the identifiable set shrinks to the number of residuals, so this is where too little
    data shows."""
    n, N = problem.n_unknowns, problem.n_equations
    if N <= n:
        prior = N - problem.n_residuals
        raise InputError(
            f"{len(problem.touches)} touches give {problem.n_residuals} {problem.formulation} "
            f"residuals" + (f" (+ {prior} prior rows)" if prior else "") + f", no more than the "
            f"{n} unknowns they would have to fix ({problem.n_params} robot parameters + "
            f"{n - problem.n_params} plane parameters), leaving nothing to check the fit: record "
            f"more "
            f"touches (the full model has {problem_all.n_unknowns} unknowns; a reliable fit needs "
            "several residuals per unknown), free fewer parameters (`free`) or add `prior=True`",
            file=problem.touches.source,
        )


def check_supported(solver: Solver, problem: Problem) -> None:
    reason = solver.unsupported_reason(problem)
    if reason:
        takers = [
            name for name in available() if get_solver(name).unsupported_reason(problem) is None
        ]
        raise SolverError(
            f"`solver`: {reason}; for this problem use "
            + " or ".join(f"`solver={name!r}`" for name in takers or ["lm"])
            + ", or change `formulation`"
        )


def run_backend(solver: Solver, problem: Problem) -> Result:
    """The back-end's result; none runs where nothing is unknown (the nominal model under
    normal-consistency, which has no plane unknowns)."""
    if not problem.n_unknowns:
        return finish(
            solver.name,
            problem,
            Outcome(problem.x0, Status.CONVERGED, "nothing to fit: no unknowns", 0),
            0.0,
            0.0,
        )
    return solver.solve(problem)


@dataclass(frozen=True)
class Settings:
    """How a calibration is done, the same for the fit and every diagnostic refit.  ``declared``:
    the noise level the user declared (for the MAP weighting); ``noise``: the touch noise the
    gate judges the residual against (declared, else a touch probe's)."""

    solver: Solver
    formulation: str
    free: object
    ridge: object
    prior: bool
    prior_scales: PriorScales
    declared: NoiseLevel | None
    noise: float
    noise_declared: bool
    noise_model: NoiseModel | None = None  # what a weighted formulation weighs by


@dataclass
class Attempt:
    problem: Problem
    problem_all: Problem
    identifiability: IdentifiabilityReport
    result: Result
    plausibility: Plausibility | None  # None where the back-end did not converge
    noise: NoiseLevel | None  # the level a MAP fit weighted its prior with
    selection: Selection | None  # the cross-validated choice of the model, where one was made
    starts: Starts | None  # the minima from the nominal and a second start, where both were tried
    weak: list[WeakParameter]  # held at nominal as weakly identified
    classification: (
        Classification | None
    )  # the solved problem's directions, three ways (None: not converged)
    judged_noise: NoiseLevel | None  # the noise level they were judged at

    @property
    def passed(self) -> bool:
        """The back-end converged and the result passed the plausibility gate."""
        return self.result.ok and self.plausibility is not None and self.plausibility.passed


def dh_free_set(robot: Robot, free, held) -> tuple:
    """The free set and the parameters held at nominal that ``free`` means: ``"dh"`` is the minimal
    identifiable set of the DH rows (a, d, alpha, theta), base and tool, every Hayati beta held at
    nominal and the d's of near-parallel axes candidates again; it fits only what a DH-only
    format (Universal Robots' calibration) can hold.  Any other ``free`` is returned as given."""
    if isinstance(free, str) and free == "dh":
        return "identifiable", [name for name in robot.parameter_names if name.startswith("beta")]
    return free, held


def attempt(robot: Robot, planes: PlaneSet, touches: TouchSet, settings: Settings) -> Attempt:
    """Build the problem, solve it and judge a converged result; raises on a problem that cannot
    be solved (too few touches, a back-end that cannot take it).  The d of a link with Hayati's
    beta on near-parallel axes is held at nominal; with ``"auto"`` or ``"identifiable"`` and no
    prior or ridge, the minimal set's weakly identified parameters are held too (:func:`hold_weak`)
    before anything else is chosen or solved."""
    free, backend, scales = settings.free, settings.solver, settings.prior_scales
    held = [joint.held for joint in near_parallel_joints(robot, scales)]
    free, held = dh_free_set(robot, free, held)
    problem, problem_all, findings = identifiable_problem(
        robot,
        planes,
        touches,
        settings.formulation,
        free="identifiable" if free == "auto" else free,
        ridge=settings.ridge,
        held=held,
        noise=settings.noise_model,
    )
    check_supported(backend, problem)
    weak, fit, block = [], None, None
    # a declared noise is a length: it judges only residuals that are lengths
    declared = settings.declared if problem.formulation_rule.degree == 1 else None
    if not settings.prior and settings.ridge is None and free in ("auto", "identifiable"):
        problem, weak, fit, block = hold_weak(problem, problem_all, backend, declared, scales)
    selection = level = None
    if settings.prior:
        level = noise_level(on(problem_all, findings.minimal_set), backend, settings.declared)
        problem = map_problem(
            problem_all,
            [n for n in robot.parameter_names if n not in held]
            if free == "auto"
            else problem.free_names,
            level,
            scales,
        )
    elif free == "auto" and settings.ridge is None and small_data(problem):
        problem, selection, level = choose_model(problem, backend, settings.declared, scales, held)
        fit = None
    check_enough_touches(problem, problem_all)
    result = run_backend(backend, problem) if fit is None else fit
    starts = None
    if small_data(
        problem
    ):  # many unknowns for the data: look for a lower minimum from a second start
        result, starts = compare_starts(backend, problem, result, scales)
    plausibility = classification = judged = None
    if result.ok:
        plausibility = check_result(
            problem,
            result,
            scales,
            settings.noise,
            backend,
            noise_declared=settings.noise_declared,
            geometry=check_geometry(robot, touches, settings.noise),
        )
        judged = judging_noise(problem, result, declared or level)
        if (
            result is not fit
        ):  # the block of the minimal set's fit holds only where that fit is the result
            block = robot_block(problem, result.x, scales)
        classification = classify(block, judged.sigma)
    weak = [
        w for w in weak if w.name not in problem.free_names
    ]  # a MAP candidate chosen frees them again
    return Attempt(
        problem,
        problem_all,
        findings,
        result,
        plausibility,
        level,
        selection,
        starts,
        weak,
        classification,
        judged,
    )


def hold_weak(
    minimal: Problem,
    problem_all: Problem,
    backend: Solver,
    declared: NoiseLevel | None,
    scales: PriorScales,
) -> tuple[Problem, list[WeakParameter], Result | None, RobotBlock | None]:
    """The minimal identifiable set without its weakly identified parameters, those parameters, and
    the least-squares fit of the set with its robot block where it is still the one to solve (else
    None, None).  Judged at the declared noise or the fit's residual sigma, and only where that has
    MIN_NOISE_DOF degrees of freedom (with fewer the model choice of :mod:`.selection` decides)."""
    if declared is None and minimal.n_residuals - minimal.n_unknowns < MIN_NOISE_DOF:
        return minimal, [], None, None
    fit = backend.solve(
        minimal
    )  # a failure is reported by the final solve (or the model choice copes)
    if not fit.ok:
        return minimal, [], None, None
    block = robot_block(minimal, fit.x, scales)
    weak = weak_parameters(block, judging_noise(minimal, fit, declared).sigma)
    if not weak:
        return minimal, [], fit, block
    return (
        on(problem_all, [n for n in minimal.free_names if n not in {w.name for w in weak}]),
        weak,
        None,
        None,
    )


def judging_noise(problem: Problem, result: Result, given: NoiseLevel | None) -> NoiseLevel:
    """The noise level weak directions are judged at: ``given`` (declared, or what a MAP fit or
    the model choice used), else the residual sigma of the fit."""
    if given is not None:
        return given
    sigma, dof = residual_sigma(problem, result.x)
    if dof > 0:
        return NoiseLevel(sigma, f"the fit's residual sigma, {dof} degrees of freedom")
    return NoiseLevel(
        assumed_noise(problem.robot),
        "assumed, the paper's probe accuracy: the fit leaves no residual degrees of freedom",
    )


def estimated_noise(
    backend: Solver, robot: Robot, planes: PlaneSet, touches: TouchSet, free, ridge
) -> NoiseModel:
    """The noise model's variance components (encoder, constant) estimated from the residuals of
    the unweighted point-to-plane fit with the same free set
    (:func:`models.noise.estimate_noise`)."""
    free, held = dh_free_set(robot, free, ())
    problem, problem_all, _ = identifiable_problem(
        robot, planes, touches, DEFAULT_FORMULATION, free=free, ridge=ridge, held=held
    )
    check_enough_touches(problem, problem_all)
    check_supported(backend, problem)
    result = backend.solve(problem)
    if not result.ok:
        raise SolverError(
            f"the unweighted fit that estimates the noise model ended {result.status.value}: give "
            f"the "
            "noise model (`noise_model`)"
        )
    normals, _ = problem.plane_state(result.x[problem.n_params :])
    per_touch = np.array(normals, dtype=float)[problem.formulation_rule.layout.touch_group]
    gain = encoder_gain(joint_jacobian(result.robot, touches.readings)[1], per_touch)
    return estimate_noise(
        gain, problem.residual(result.x), problem.n_residuals - problem.n_unknowns
    )
