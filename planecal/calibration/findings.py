"""What the calibration report says, computed: identified errors with standard deviations, what
the data cannot identify and what would fix it (:mod:`.advice`), the robot's parameters three ways
as ``planecal identifiability`` counts them (:func:`robot_three_way`), plane residuals
before/after, k-fold cross-validated residuals on held-out touches and the candidate false
triggers: :func:`build` computes the :class:`Findings` of a :class:`~.record.Calibration`, and
:mod:`.report` writes them."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from planecal.calibration.advice import advise, tip_effect, workspace_jacobian
from planecal.calibration.evaluation import assign_folds, covariance, plane_residuals, refit
from planecal.calibration.map_fit import (
    WEIGHTED_NOISE,
    NoiseLevel,
    declared_noise,
    noise_level,
    on,
)
from planecal.models.build import build_problem
from planecal.models.data import PlaneSet, TouchSet
from planecal.models.errors import InputError
from planecal.models.files import ANGLE_UNITS
from planecal.models.formatting import format_number
from planecal.models.identifiability import (
    IdentifiabilityReport,
    analyze,
    structural_jacobian,
)
from planecal.models.kinematics import Robot
from planecal.models.noise import NoiseModel
from planecal.models.numerics import mad_sigma, rms
from planecal.models.planes import fit_planes
from planecal.models.priors import PriorScales
from planecal.models.problem import Problem
from planecal.models.tips import plane_deviations
from planecal.solvers import DEFAULT_SOLVER, Result, get_solver

if TYPE_CHECKING:
    from planecal.calibration.record import Calibration

MAX_SUSPECTS = 8
OUTLIER_SIGMAS = 4.0  # robust z-score above which a touch is a candidate false trigger
SCREEN_ROUNDS = 5


@dataclass
class ParameterRow:
    name: str
    nominal: float
    error: float
    std: float
    unit: str
    free: bool
    identified: bool
    note: str


@dataclass
class Direction:
    """An unidentifiable direction, what it means and would fix it, and how far one prior scale
    along it moves the tip over the workspace (:func:`.advice.tip_effect`; NaN: unknown)."""

    text: str
    advice: str
    tip_effect: float = float("nan")


@dataclass
class Fold:
    n_train: int
    n_held: int
    status: str
    time: float
    rms_before: float
    rms_after: float


@dataclass
class CrossValidation:
    folds: list[Fold]
    held_before: (
        np.ndarray
    )  # per touch, its residual when held out (NaN where its fold was skipped)
    held_after: np.ndarray

    @property
    def rms_before(self) -> float:
        held = self.held_before[~np.isnan(self.held_before)]
        return rms(held) if len(held) else float("nan")

    @property
    def rms_after(self) -> float:
        held = self.held_after[~np.isnan(self.held_after)]
        return rms(held) if len(held) else float("nan")


@dataclass
class Findings:
    calibration: Calibration
    parameters: list[ParameterRow]
    sigma: float
    dof: float
    directions: list[Direction]
    before: np.ndarray
    after: np.ndarray
    cv: CrossValidation | None
    screened: np.ndarray  # residuals against a refit without the candidate false triggers
    flagged: np.ndarray  # candidate false triggers (bool per touch)
    robust_sigma: float
    refitted: (
        bool  # whether the candidates were judged against refits without them (else in-sample)
    )
    three_way: IdentifiabilityReport  # what the summary counts: see :func:`three_way`
    three_way_noise: str  # the noise level the weak directions are judged at, and its source

    @property
    def judged(self) -> str:
        return "against a refit without them" if self.refitted else "in-sample, with no refit"

    @property
    def suspects(self) -> np.ndarray:
        """The flagged touches (largest first), then the largest other residuals, MAX_SUSPECTS at
        least."""
        flagged = np.flatnonzero(self.flagged)
        flagged = flagged[np.argsort(-np.abs(self.screened[flagged]))]
        order = np.argsort(-np.abs(self.after))
        others = order[~self.flagged[order]]
        return np.concatenate([flagged, others[: max(0, MAX_SUSPECTS - len(flagged))]]).astype(int)

    @property
    def lines(self) -> np.ndarray:
        touches = self.calibration.touches
        return touches.lines if touches.lines is not None else np.arange(len(touches)) + 2

    @property
    def unit(self) -> str:
        return self.calibration.nominal.length_unit


# -- computing ------------------------------------------------------------------------------------


def parameter_rows(calibration: Calibration, cov: np.ndarray) -> list[ParameterRow]:
    """One row per robot parameter; a free one is identified only where it is identifiable and its
    standard deviation is within its prior scale (else it is weakly identified)."""
    problem, robot = calibration.problem, calibration.nominal
    angle_factor = 1.0 / ANGLE_UNITS[robot.angle_unit]
    errors = problem.parameters_at(calibration.result.x) - problem.p0
    std = np.full(len(errors), np.nan)
    std[problem.free_index] = np.sqrt(np.diag(cov)[: problem.n_params]) * problem.param_scale
    prior = calibration.prior_scales.per_parameter(robot)
    hayati = {joint.held: joint for joint in calibration.hayati}
    weak = {w.name: w for w in calibration.weak}
    rows = []
    for j, name in enumerate(problem.parameter_names):
        factor, unit = angle_factor if robot.is_angle[j] else 1.0, robot.unit_of(j)
        unidentifiable = name in calibration.identifiability.fixed
        identified = not unidentifiable and name not in weak and not std[j] > prior[j]
        if name in problem.free_names:
            note = (
                "free but not identifiable: its value is arbitrary"
                if unidentifiable
                else "identified"
                if identified
                else "free but weakly identified: std above its prior scale "
                f"{format_number(prior[j] * factor)}"
            )
        elif name in weak:
            note = (
                "held at nominal: weakly identified (predicted std "
                f"{format_number(weak[name].sigma * factor)} above its prior scale "
                f"{format_number(prior[j] * factor)})"
            )
        elif name in hayati:
            joint = hayati[name]
            note = (
                f"held at nominal: Hayati's beta{joint.row} replaces it (axes of joints "
                f"{joint.joints[0]} and {joint.joints[1]} near-parallel)"
            )
        elif unidentifiable:
            note = "held at nominal: not identifiable from these touches"
        else:
            note = "held at nominal: not in the free set"
        rows.append(
            ParameterRow(
                name,
                problem.p0[j] * factor,
                errors[j] * factor,
                std[j] * factor,
                unit,
                name in problem.free_names,
                identified,
                note,
            )
        )
    return rows


def cross_validate(calibration: Calibration, folds: int) -> CrossValidation:
    """Refit on k-1 folds (see :func:`assign_folds`) and measure the held-out fold's touches
    against the planes fitted to the training touches with the trained robot."""
    touches = calibration.touches
    fold_of = assign_folds(touches, folds)
    held_before, held_after = np.full(len(touches), np.nan), np.full(len(touches), np.nan)
    results = []
    for k in range(folds):
        train, held = (
            touches.subset(np.flatnonzero(fold_of != k)),
            touches.subset(np.flatnonzero(fold_of == k)),
        )
        fold = _fit_fold(calibration, train, held)
        results.append(fold[0])
        if fold[1] is not None:
            held_before[fold_of == k], held_after[fold_of == k] = fold[1], fold[2]
    return CrossValidation(results, held_before, held_after)


def _refit(calibration: Calibration, train: TouchSet):
    """The calibration redone on a subset of the touches: (Result, None), or (None, why not)."""
    return refit(calibration.problem, calibration.solver, train)


def _fit_fold(calibration: Calibration, train: TouchSet, held: TouchSet):
    robot, planes = calibration.nominal, calibration.problem.judged_planes
    result, why_not = _refit(calibration, train)
    if result is None:
        return Fold(len(train), len(held), why_not, 0.0, np.nan, np.nan), None, None
    before = plane_deviations(robot, held, fit_planes(robot, planes, train))
    after = plane_deviations(result.robot, held, fit_planes(result.robot, planes, train))
    time = result.setup_time + result.solve_time
    return (
        Fold(len(train), len(held), result.status.value, time, rms(before), rms(after)),
        before,
        after,
    )


def screen(calibration: Calibration, after: np.ndarray, refit: bool = True):
    """Candidate false triggers: touches more than OUTLIER_SIGMAS robust sigmas off their plane,
    re-judged against a refit without them until the set settles (a least-squares fit spreads a
    false trigger over its neighbours and can hide a second one; up to SCREEN_ROUNDS refits).
    With ``refit`` False they are judged once, in-sample, with no refit.  Returns (residuals
    against the last refit, flagged mask, robust sigma of the kept touches)."""
    touches, planes = calibration.touches, calibration.problem.judged_planes
    residuals, flagged = after, np.zeros(len(after), bool)
    for _ in range(SCREEN_ROUNDS):
        sigma = mad_sigma(residuals[~flagged])
        new = np.abs(residuals) > OUTLIER_SIGMAS * sigma if sigma > 0 else flagged
        if not refit:
            return residuals, new, mad_sigma(residuals[~new])
        if np.array_equal(new, flagged):
            break
        kept = touches.subset(np.flatnonzero(~new))
        result, _ = _refit(calibration, kept)
        if result is None:
            break
        flagged = new
        residuals = plane_deviations(result.robot, touches, fit_planes(result.robot, planes, kept))
    return residuals, flagged, mad_sigma(residuals[~flagged])


def build(calibration: Calibration, folds: int = 0, refit: bool = True) -> Findings:
    """Compute the report's content; ``folds`` >= 2 adds k-fold cross-validation (k refits),
    ``refit`` re-judges the candidate false triggers against refits without them (see
    :func:`screen`; False: in-sample only, no refit)."""
    problem, result = calibration.problem, calibration.result
    robot = calibration.nominal
    cov, sigma, dof = covariance(problem, result.x, calibration.map_sigma)
    # the tips of the analysis at nominal and of the solver's last evaluation, where at hand
    full, planes = calibration.problem_all, problem.judged_planes
    before = plane_residuals(robot, planes, calibration.touches, full.tips(full.x0))
    after = plane_residuals(result.robot, planes, calibration.touches, problem.tips(result.x))
    screened, flagged, sigma_kept = screen(calibration, after, refit)
    counted, noise_source = three_way(calibration)
    return Findings(
        calibration,
        parameter_rows(calibration, cov),
        sigma,
        dof,
        unidentifiable_directions(calibration, counted),
        before,
        after,
        cross_validate(calibration, folds) if folds else None,
        screened,
        flagged,
        sigma_kept,
        refit,
        counted,
        noise_source,
    )


def unidentifiable_directions(
    calibration: Calibration, counted: IdentifiabilityReport
) -> list[Direction]:
    """Every direction of ``counted`` (:func:`three_way`) the touches cannot identify, with its
    advice and tip effect, the largest effect first (the tip's predictions elsewhere depend most
    on it); the analysis' order among equal ones, those whose effect is unknown last."""
    texts = counted.unidentifiable
    if not texts:
        return []
    structural = structural_jacobian(calibration.problem_all)[0]
    workspace = workspace_jacobian(calibration.nominal)
    directions = [
        Direction(
            text,
            advise(text, calibration, structural, workspace),
            tip_effect(text, calibration, structural, workspace),
        )
        for text in texts
    ]
    return sorted(directions, key=lambda d: -d.tip_effect if d.tip_effect >= 0 else np.inf)


def robot_three_way(
    robot: Robot,
    planes: PlaneSet,
    touches: TouchSet,
    formulation: str,
    *,
    declared: NoiseLevel | None = None,
    priors: PriorScales | None = None,
    rank_tolerance: float | None = None,
    noise_model: NoiseModel | None = None,
    solved: Solved | None = None,
) -> tuple[IdentifiabilityReport, str]:
    """What the touches identify of ``robot`` as given, three ways: the analysis of every
    parameter free (plane unknowns eliminated), its weak directions judged against ``priors`` at
    ``declared``, else at the noise of the least-squares fit of the minimal identifiable set
    (assumed where too few residuals; not judged where the residuals are not lengths and too
    few); and that noise level's description.  ``planecal identifiability`` prints it and the
    calibration summary counts it, so the two agree on the same files.  ``noise_model``: the
    weights of ``weighted-point-to-plane``, whose residuals have unit variance.  ``solved``: what
    a calibration already built and solved on these inputs (:func:`solved_here`), reused."""
    unit = robot.length_unit
    if noise_model is not None:
        declared = WEIGHTED_NOISE
    full = solved.full if solved is not None else None
    if full is None:
        full = build_problem(robot, planes, touches, formulation, free="all", noise=noise_model)
        if solved is not None and solved.with_beta is not None:
            full.start_from(solved.with_beta)  # its linearisation at nominal, no kinematics pass
    try:
        minimal = on(full, analyze(full, rank_tolerance=rank_tolerance).minimal_set)
        minimal.start_from(full)
        fit = solved.fit_of(minimal) if solved is not None else None
        solve = None if fit is None else (lambda _: fit)
        level = noise_level(minimal, get_solver(DEFAULT_SOLVER), declared, solve=solve)
        sigma, source = level.sigma, level.describe(unit)
    except InputError as exc:  # residuals that are not lengths, too few to estimate their noise
        sigma, source = None, f"no noise level: {exc}"
    report = analyze(full, rank_tolerance=rank_tolerance, noise=sigma, priors=priors)
    return report, source


@dataclass(frozen=True)
class Solved:
    """What a calibration built and solved that :func:`robot_three_way` would compute again:
    ``full``, the all-free problem of the robot as given on the same touches (None where the
    calibration's robot differs: a Hayati beta added), and ``result``, the default back-end's
    unridged least-squares fit of ``problem`` from the nominal start (None where it is not);
    ``with_beta``: where the robot differs by the Hayati beta added, the calibration's all-free
    problem, whose unknowns include the robot as given's and whose robot at beta 0 is the same
    (so its factor at nominal, less the beta columns, is the given robot's)."""

    full: Problem | None
    problem: Problem | None
    result: Result | None
    with_beta: Problem | None = None

    def fit_of(self, minimal: Problem) -> Result | None:
        """The kept fit where it is the fit of ``minimal`` (the same free set on ``full``)."""
        same = (
            self.full is not None
            and self.result is not None
            and self.problem.free_names == minimal.free_names
        )
        return self.result if same else None


def solved_here(calibration: Calibration) -> Solved:
    """The parts of ``calibration`` the three-way counts of the robot as given can reuse: its
    all-free problem where the robot is the one given, and its result where it is the default
    back-end's plain least-squares fit from the nominal start of all its touches (no prior or
    ridge, no second start: what the minimal set's noise fit would compute, bit for bit)."""
    given, nominal = given_robot(calibration), calibration.nominal
    same_robot = np.array_equal(given.parameters, nominal.parameters, equal_nan=True)
    problem, result, full = calibration.problem, calibration.result, calibration.problem_all
    same_inputs = (
        full.touches is calibration.touches
        and full.formulation == problem.formulation
        and full.noise is problem.noise
    )
    plain_fit = (
        same_robot
        and result.ok
        and calibration.solver.name == DEFAULT_SOLVER
        and calibration.starts is None
        and not np.any(problem.ridge)
        and problem.bounds is None
        and problem.touches is calibration.touches
        and problem.groups is calibration.problem_all.groups
    )
    return Solved(
        calibration.problem_all if same_robot else None,
        problem if plain_fit else None,
        result if plain_fit else None,
        calibration.problem_all if not same_robot and same_inputs else None,
    )


def given_robot(calibration: Calibration) -> Robot:
    """The robot as the calibration was given it: its nominal less the Hayati beta it added."""
    beta = calibration.nominal.beta.copy()
    for joint in calibration.hayati:
        if joint.added_beta:
            beta[joint.row - 1] = np.nan
    return dataclasses.replace(calibration.nominal, beta=beta)


def three_way(calibration: Calibration) -> tuple[IdentifiabilityReport, str]:
    """The robot parameters' directions three ways as ``planecal identifiability`` counts them on
    the same files (:func:`robot_three_way` of the robot as given, at the declared noise where
    one was), and the noise level they are judged at."""
    p = calibration.plausibility
    declared = (
        declared_noise(p.noise) if p is not None and p.noise_declared and not p.whitened else None
    )
    return robot_three_way(
        given_robot(calibration),
        calibration.planes,
        calibration.touches,
        calibration.problem.formulation,
        declared=declared,
        priors=calibration.prior_scales,
        noise_model=calibration.problem.noise,
        solved=solved_here(calibration),
    )
