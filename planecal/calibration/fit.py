"""One fit of a calibration: build the problem (free set judged on the all-free problem; weakly
identified parameters held; for small data the model chosen by cross-validation,
:mod:`.model_choice`; with a prior the MAP fit, :mod:`.map_fit`), solve it with one back-end (from
a second start too where the problem is large for its data, :mod:`.second_start`) and judge a
converged result with the plausibility gate (:mod:`.gate`).  Where small data or a prior call for
them, the touch noise and prior scales not declared come from the touches (:mod:`.evidence`):
the MAP fit weighs with them and the gate judges with them.  The flow (:mod:`.flow`) runs it
once, and the diagnosis of a refusal (:mod:`.causes`) again on altered data."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from planecal.calibration import evidence
from planecal.calibration.evidence import VarianceComponents
from planecal.calibration.gate import (
    Finding,
    Plausibility,
    check_geometry,
    check_result,
    sigmas_limit,
)
from planecal.calibration.map_fit import MIN_NOISE_DOF, NoiseLevel, map_problem, noise_level, on
from planecal.calibration.model_choice import Selection, choose_model, small_data
from planecal.calibration.second_start import Starts, compare_starts
from planecal.models.data import PlaneSet, TouchSet
from planecal.models.errors import InputError
from planecal.models.formatting import format_number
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
from planecal.models.noise import (
    EXACT_DESIGN_TOUCHES,
    NoiseModel,
    encoder_gain,
    tested_noise,
    variance_design,
)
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
    declared_scales: tuple[str, ...] = ()  # prior classes the user declared (never estimated)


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
    variance: VarianceComponents | None = None  # noise and prior scales estimated from the data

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
    every = [n for n in robot.parameter_names if n not in held]
    minimal = on(problem_all, findings.minimal_set)
    variance = components(problem, problem_all, every, settings, declared)
    if variance is not None and minimal.n_residuals - minimal.n_unknowns < MIN_NOISE_DOF:
        # too few residual degrees of freedom beyond the identifiable set: the parameter errors
        # can absorb the noise, so the evidence's estimate of it is not to be trusted
        variance = variance.without_noise()
    map_scales = scales if variance is None else variance.prior_scales(scales)
    estimated = reml_noise(variance)
    if settings.prior:
        level = estimated or noise_level(minimal, backend, settings.declared)
        problem = map_problem(
            problem_all, every if free == "auto" else problem.free_names, level, map_scales
        )
    elif free == "auto" and settings.ridge is None and small_data(problem):
        candidates = evidence_candidates(
            problem_all, every, settings, variance, estimated or declared
        )
        problem, selection, level = choose_model(
            problem,
            backend,
            estimated or settings.declared,
            scales,
            held,
            (declared or estimated).sigma if declared or estimated else None,
            tuple(candidate[:3] for candidate in candidates),
        )
        # a candidate of the evidence is judged by the scales it was fitted with
        variance = next((c[3] for c in candidates if c[1] is problem), variance)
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
        judged_level = estimated or level or settings.declared
        noise, dof, source = gate_noise(settings, problem, result, judged_level, variance)
        plausibility = check_result(
            problem,
            result,
            judged_scales(scales, variance),
            noise,
            backend,
            noise_declared=settings.noise_declared,
            geometry=check_geometry(robot, touches, settings.noise),
            noise_dof=dof,
            noise_source=source,
            geometric=geometric_scatter(
                problem, result, problem_all, every, scales, free in ("auto", "identifiable")
            )
            if np.isfinite(dof) and not measured_noise(settings)
            else None,
            scale_findings=scale_findings(scales, variance),
            noise_independent=measured_noise(settings),
        )
        plausibility = nominal_kept(plausibility, selection, source, robot.length_unit)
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
        variance,
    )


def lengths_unweighted(problem: Problem) -> bool:
    """Whether ``problem``'s residuals are lengths with one noise level (the evidence's model)."""
    rule = problem.formulation_rule
    return rule.degree == 1 and not rule.whitened and problem.noise is None


def components(
    problem: Problem, problem_all: Problem, every, settings: Settings, declared
) -> VarianceComponents | None:
    """The touch noise (unless declared) and the prior scales of the classes not declared, by
    restricted maximum likelihood on every parameter (:func:`.evidence.estimate`), where the fit
    is small for its data or under the prior and its residuals are lengths; None elsewhere (a
    ridge, a weighted fit, or data large enough that the fit's own residual estimates the noise).
    """
    if settings.ridge is not None and not small_data(problem):
        return None
    if not lengths_unweighted(problem) or not (settings.prior or small_data(problem)):
        return None
    if declared is not None and set(settings.declared_scales) >= modelled_classes(problem.robot):
        return None
    return evidence.estimate(
        on(problem_all, every),
        settings.prior_scales,
        noise=None if declared is None else declared.sigma,
        declared=settings.declared_scales,
    )


# noise levels tried, relative to the nominal robot's residual RMS, where the touches do not fix it
CV_NOISE_GRID = (0.3, 0.1, 0.03, 0.01)


def evidence_candidates(
    problem_all: Problem,
    every,
    settings: Settings,
    variance: VarianceComponents | None,
    level: NoiseLevel | None,
) -> tuple:
    """MAP candidates for the model choice with priors from the data: at the touch noise the
    evidence estimated (or the declared one), its estimated scales; where the touches do not
    identify the noise, one candidate per level of CV_NOISE_GRID times the nominal robot's
    residual RMS (the most the noise can be), each with the scales the evidence estimates at that
    noise, so that the held-out touches choose the noise the in-sample ones cannot.  Each is
    (name, problem, its noise level, its variance components: what the gate judges it by)."""
    if variance is None:
        return ()
    unit = problem_all.robot.length_unit
    everything = on(problem_all, every)
    if level is not None:
        scales = variance.prior_scales(settings.prior_scales)
        if scales == settings.prior_scales:
            return ()
        name = "MAP fit with the prior scales from the data"
        return ((name, map_problem(problem_all, every, level, scales), level, variance),)
    dof = everything.n_residuals - (everything.n_unknowns - everything.n_params)
    top = float(np.sqrt(everything.factor(everything.x0).rss / max(dof, 1)))
    out = []
    for fraction in CV_NOISE_GRID:
        sigma = fraction * top
        found = evidence.estimate(
            everything, settings.prior_scales, noise=sigma, declared=settings.declared_scales
        )
        if found is None:
            continue
        chosen_by = (
            f"chosen by cross-validation among {len(CV_NOISE_GRID)} levels up to the nominal "
            f"robot's residual RMS, the touches not fixing it, {everything.n_residuals} held out"
        )
        # the held-out residuals that chose it are its degrees of freedom
        noise = NoiseLevel(sigma, chosen_by, dof=float(everything.n_residuals))
        name = f"MAP fit at noise {format_number(sigma)} {unit}, scales from the data"
        found = replace(found, noise=replace(found.noise, declared=False, chosen_by=chosen_by))
        out.append(
            (
                name,
                map_problem(problem_all, every, noise, found.prior_scales(settings.prior_scales)),
                noise,
                found,
            )
        )
    return tuple(out)


def reml_noise(variance: VarianceComponents | None) -> NoiseLevel | None:
    """The evidence's touch noise as a :class:`NoiseLevel`, where it identified it; else None."""
    if variance is None or not variance.noise.estimated:
        return None
    return NoiseLevel(
        variance.sigma,
        "estimated by restricted maximum likelihood, "
        f"{format_number(variance.dof, 3)} degrees of freedom",
        dof=variance.dof,
    )


def gate_noise(
    settings: Settings,
    problem: Problem,
    result: Result,
    level: NoiseLevel | None,
    variance: VarianceComponents | None,
) -> tuple[float, float, str]:
    """The touch noise the gate judges the residual against, its degrees of freedom (inf: known)
    and where it came from: declared; else the evidence's estimate; else the residual sigma of the
    fit judged, where it fits robot parameters without a ridge and has MIN_NOISE_DOF degrees of
    freedom (the restricted maximum likelihood estimate under a flat prior), or the estimate a MAP
    fit was weighted with; else
    planecal's default for a touch probe, as the touches do not determine it."""
    if settings.noise_declared or not lengths_unweighted(problem):
        return settings.noise, np.inf, "declared" if settings.noise_declared else "default"
    if level is not None and np.isfinite(level.dof):  # estimated: the evidence's or a MAP's
        return level.sigma, level.dof, level.source
    dof = problem.n_residuals - problem.n_unknowns
    # a fit of no robot parameter leaves the robot's errors in its residual: no noise estimate
    if problem.n_params and not problem.ridge.any() and dof >= MIN_NOISE_DOF:
        sigma, dof = residual_sigma(problem, result.x)
        return sigma, float(dof), f"estimated from the fit's residual, {dof} degrees of freedom"
    return settings.noise, np.inf, "default"


def nominal_kept(
    plausibility: Plausibility, selection: Selection | None, source: str, unit: str
) -> Plausibility:
    """Where the held-out touches kept the nominal model over fitted models they scored and its
    residual fails against planecal's default noise (none declared or estimated), the refusal's
    reason is that the touches identify none of the robot's errors, not that the model cannot
    explain them: no model was fitted, and the default only says the residual is far above a
    touch probe's noise.  The residual and no-improvement findings become that one."""
    if selection is None or selection.chosen != 0 or source != "default":
        return plausibility
    scored = [
        (held, name)
        for name, held in zip(selection.names[1:], selection.held_rms[1:], strict=True)
        if np.isfinite(held)
    ]
    kept = [f for f in plausibility.findings if f.kind not in ("residual", "no improvement")]
    if not scored or len(kept) == len(plausibility.findings):
        return plausibility
    best, name = min(scored)
    p = plausibility
    finding = Finding(
        "model choice",
        "nominal model",
        f"the nominal robot's plane residual RMS {format_number(p.residual_rms)} {unit} is far "
        f"above a touch probe's noise (planecal's default {format_number(p.noise)} {unit}; limit "
        f"{format_number(p.residual_limit)} {unit}), and no model fitted to these touches "
        f"predicts the {selection.n_held} held out better (held-out RMS "
        f"{format_number(selection.held_rms[0])} {unit} nominal, {format_number(best)} {unit} "
        f"the best fitted, {name}): the touches do not identify the robot's errors; record more "
        "(planecal's `plan` chooses informative ones), or declare the touch noise with `noise` "
        "where it is that large",
    )
    return replace(p, findings=kept + [finding])


def judged_scales(scales: PriorScales, variance: VarianceComponents | None) -> PriorScales:
    """The scales each identified error is judged against: an estimated class's upper 95 % bound
    where it exceeds the declared or default scale, which is the least the test allows; not for
    a class whose estimate is itself implausible (:func:`scale_findings`)."""
    if variance is None:
        return scales
    classes = tested_classes(variance)
    wider = {
        c.name: max(c.high, getattr(scales, c.name))
        for c in variance.scales
        if c.estimated and not implausible_scale(c, scales, classes)
    }
    return replace(scales, **wider)


def modelled_classes(robot: Robot) -> set[str]:
    """The prior classes a robot's parameters can fall in: the geometric ones, and the compliance
    where it models one."""
    return set(PriorScales.GEOMETRIC) | ({"compliance"} if robot.compliance is not None else set())


def tested_classes(variance: VarianceComponents) -> int:
    """How many classes the scale test is Bonferroni-corrected over: the geometric ones, and the
    compliance where the robot models it."""
    return len(PriorScales.GEOMETRIC) + any(c.name == "compliance" for c in variance.scales)


def implausible_scale(component, scales: PriorScales, classes: int) -> bool:
    """Whether an estimated class scale's lower 95 % bound exceeds the gate's limit of prior
    scales (Bonferroni over ``classes`` classes) times the declared or default one."""
    k = sigmas_limit(classes)
    return component.estimated and component.low > k * getattr(scales, component.name)


def scale_findings(scales: PriorScales, variance: VarianceComponents | None) -> list[Finding]:
    """A class whose estimated scale lies, with its interval, more than the gate's limit of prior
    scales above the declared or default one: errors that large are a mistake in the input (a
    wrong unit or robot file), not manufacturing."""
    if variance is None:
        return []
    classes = tested_classes(variance)
    k = sigmas_limit(classes)
    return [
        Finding(
            "prior",
            f"class {c.name}",
            f"the {c.name} errors have scale {format_number(c.value)} {c.unit} (95 % interval "
            f"{format_number(c.low)} to {format_number(c.high)}), above {format_number(k, 3)} "
            f"times the prior's {format_number(getattr(scales, c.name))} {c.unit}",
        )
        for c in variance.scales
        if implausible_scale(c, scales, classes)
    ]


def measured_noise(settings: Settings) -> bool:
    """Whether the noise was measured by repeated samples of the contacts (a level with degrees of
    freedom that is not the user's): no fit's residual is in it, so no mistake hides in it."""
    level = settings.declared
    return level is not None and np.isfinite(level.dof) and not settings.noise_declared


def geometric_scatter(
    problem: Problem,
    result: Result,
    problem_all: Problem,
    every,
    scales: PriorScales,
    identifiable: bool,
) -> float | None:
    """The touches' RMS deviation from their planes that parameter errors of the declared or
    default prior scales cause (:func:`.evidence.geometric_deviation`): on the fitted problem at
    its result where it fits an ``identifiable`` set (the default free sets, which span every
    direction that moves a touch but the weak ones) and its residuals are point-to-plane lengths
    (its linearisation there is the one the fit ended on, kept), else on every parameter at the
    nominal robot (a free set the user chose may leave directions out that move the touches);
    None where it cannot be computed."""
    lengths = lengths_unweighted(problem) and problem.formulation_rule.per_touch
    if identifiable and problem.n_params and lengths:
        return evidence.geometric_deviation(problem, scales, x=result.x)
    if lengths and list(problem_all.free_names) == list(every):  # its start factor is kept
        return evidence.geometric_deviation(problem_all, scales)
    try:
        probe = Problem(
            problem_all.robot,
            problem_all.planes,
            problem_all.touches,
            DEFAULT_FORMULATION,
            every,
            None,
            None,
        )
        return evidence.geometric_deviation(probe, scales)
    except (InputError, np.linalg.LinAlgError):
        return None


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
    return noise_residuals(backend, robot, planes, touches, free, ridge).estimate()[0]


def noise_residuals(
    backend: Solver, robot: Robot, planes: PlaneSet, touches: TouchSet, free, ridge
) -> ResidualSample:
    """What the noise components are fitted to (:func:`fit_residuals`) from the unweighted
    point-to-plane fit with the given free set."""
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
            "the noise model (`noise_model`)"
        )
    return fit_residuals(problem, result)


@dataclass(frozen=True)
class ResidualSample:
    """Touches of a point-to-plane least-squares fit: each one's encoder gain |J_q' n|^2, its
    residual and residual Jacobian row, the residuals' degrees of freedom (for a sample, its
    share), and the components' design with the fit's leverages (None for a sample)."""

    gain: np.ndarray
    residuals: np.ndarray
    jacobian: np.ndarray
    dof: int
    design: np.ndarray | None

    def estimate(self) -> tuple[NoiseModel, float]:
        """The noise model and the test statistic of its encoder part
        (:func:`models.noise.tested_noise`)."""
        return tested_noise(self.gain, self.residuals, self.dof, self.design)


def fit_residuals(problem: Problem, result: Result) -> ResidualSample:
    """The :class:`ResidualSample` of every touch of the fit, with the exact design
    (:func:`models.noise.variance_design`); above EXACT_DESIGN_TOUCHES touches that of a seeded
    sample of that many, on the fit's planes (two components need no more, and the kinematics
    passes are the sample's), without the leverages (about n / N)."""
    N, dof = problem.n_residuals, problem.n_residuals - problem.n_unknowns
    sampled = N > EXACT_DESIGN_TOUCHES
    if sampled:
        rows = np.sort(np.random.default_rng(0).choice(N, EXACT_DESIGN_TOUCHES, replace=False))
        problem = problem.on_touches(problem.touches.subset(rows))
    normals, _ = problem.plane_state(result.x[problem.n_params :])
    per_touch = np.array(normals, dtype=float)[problem.formulation_rule.layout.touch_group]
    gain = encoder_gain(joint_jacobian(result.robot, problem.touches.readings)[1], per_touch)
    residuals, jacobian = problem.residual_jacobian(result.x)
    if sampled:
        return ResidualSample(gain, residuals, jacobian, int(dof * EXACT_DESIGN_TOUCHES / N), None)
    return ResidualSample(gain, residuals, jacobian, dof, variance_design(gain, jacobian))
