"""What the calibration report says, computed: identified errors with standard deviations, what
the data cannot identify and what would fix it (:mod:`.advice`), plane residuals before/after, k-fold
cross-validated residuals on held-out touches and the candidate false triggers.
:class:`Calibration` holds what a calibration run produced and :func:`build` computes its
:class:`Findings`; :mod:`.report` writes them."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from planecal.models.data import MIN_TOUCHES_PER_PLANE, PlaneSet, TouchSet
from planecal.models.errors import InputError
from planecal.models.files import ANGLE_UNITS
from planecal.models.formatting import format_number
from planecal.models.identifiability import (DEFAULT_RANK_TOLERANCE, Classification, IdentifiabilityReport,
                                             WeakParameter, structural_jacobian)
from planecal.models.kinematics import Robot, forward_kinematics
from planecal.models.parallel_axes import HayatiJoint
from planecal.models.planes import fit_planes
from planecal.models.priors import PriorScales
from planecal.models.numerics import mad_sigma, numerical_rank
from planecal.models.problem import Problem, build_problem
from planecal.solvers import Result, Solver

from .advice import advise
from .metrics import plane_deviations, rms
from .prior_fit import NoiseLevel

if TYPE_CHECKING:  # both use this module (plausibility its covariance)
    from .plausibility import Plausibility
    from .selection import Selection
    from .starts import Starts

MAX_SUSPECTS = 8
OUTLIER_SIGMAS = 4.0  # robust z-score above which a touch is a candidate false trigger
SCREEN_ROUNDS = 5
CV_SEED = 0
LEAVE_ONE_OUT_BELOW = 60  # touches: below this, cross-validation leaves one out
DEFAULT_FOLDS = 5


@dataclass
class Calibration:
    """Everything a calibration run produced: inputs (``robot`` with Hayati's beta where the
    joints needed it), the problem solved, the result, how the model was chosen, and its
    three-way identifiability (the classification of the solved problem's directions at
    ``judged_noise``)."""

    robot: Robot
    planes: PlaneSet
    touches: TouchSet
    problem: Problem
    problem_all: Problem
    identifiability: IdentifiabilityReport
    solver: Solver
    result: Result
    sources: dict[str, str]
    noise: NoiseLevel | None = None  # the noise level a MAP fit weighted its prior with
    selection: Selection | None = None  # the cross-validated choice of the model, where one was made
    plausibility: Plausibility | None = None  # the gate's verdict (failed only with --accept-implausible)
    starts: Starts | None = None  # the minima from the nominal and a second start, where both were tried
    hayati: list[HayatiJoint] = field(default_factory=list)  # links switched to Hayati's beta
    weak: list[WeakParameter] = field(default_factory=list)  # held at nominal as weakly identified
    classification: Classification | None = None  # the solved problem's directions, three ways
    judged_noise: NoiseLevel | None = None  # the noise level they were judged at
    prior_scales: PriorScales = field(default_factory=PriorScales)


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
    text: str
    advice: str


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
    held_before: np.ndarray  # per touch, its residual when held out (NaN where its fold was skipped)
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
    refitted: bool  # whether the candidates were judged against refits without them (else in-sample)

    @property
    def judged(self) -> str:
        return "against a refit without them" if self.refitted else "in-sample, with no refit"

    @property
    def suspects(self) -> np.ndarray:
        """The flagged touches (largest first), then the largest other residuals, MAX_SUSPECTS at least."""
        flagged = np.flatnonzero(self.flagged)
        flagged = flagged[np.argsort(-np.abs(self.screened[flagged]))]
        order = np.argsort(-np.abs(self.after))
        others = order[~self.flagged[order]]
        return np.concatenate([flagged, others[:max(0, MAX_SUSPECTS - len(flagged))]]).astype(int)

    @property
    def lines(self) -> np.ndarray:
        touches = self.calibration.touches
        return touches.lines if touches.lines is not None else np.arange(len(touches)) + 2

    @property
    def unit(self) -> str:
        return self.calibration.robot.length_unit


# -- computing ------------------------------------------------------------------------------------

def plane_residuals(robot: Robot, planes, touches: TouchSet, tips=None) -> np.ndarray:
    """Signed distance of each touch's tip from its plane fitted to these touches; ``tips``: the
    touches' tips with ``robot``, where known."""
    tips = forward_kinematics(robot, touches.readings) if tips is None else tips
    return plane_deviations(robot, touches, fit_planes(robot, planes, touches, tips), tips)


def covariance(problem: Problem, x, noise: float | None = None) -> tuple[np.ndarray, float, float]:
    """Covariance of the scaled unknowns and the sigma and degrees of freedom it used.  For a MAP
    fit (``noise``: the sigma its prior was weighted with) the posterior sigma^2 (J'J + L)^-1;
    otherwise sigma^2 (J'J + L)^+ J'J (J'J + L)^+ (= sigma^2 (J'J)^-1 without a ridge) with
    sigma^2 = |r|^2 / dof, dof = N - n, or where a ridge leaves no more residuals than unknowns
    N minus the effective number of parameters, trace J (J'J + L)^+ J'.  Unidentified
    combinations get infinite variance.  All from the problem's R factor of [J | r] at x (R'R =
    J'J), never the tall Jacobian."""
    factor = problem.factor(x, triangular=True)
    J, N = factor.R, problem.n_residuals  # R stands for J in every product below
    # the SVD of the small R factor (n x n): same singular values and right vectors, never an N x N U
    R = np.linalg.qr(np.vstack([factor.R, np.diag(np.sqrt(problem.ridge))]), mode="r")
    _, s, Vt = np.linalg.svd(R)
    rank = numerical_rank(s, DEFAULT_RANK_TOLERANCE)
    V, Vnull = Vt[:rank].T, Vt[rank:].T
    inverse = (V / s[:rank] ** 2) @ V.T
    spread = J @ inverse  # (J'J+L)^+ J'J (J'J+L)^+ = spread' spread, positive semi-definite in rounding too
    dof = N - problem.n_unknowns
    if dof <= 0:
        dof = N - float(np.sum(spread * J))  # minus the trace of the hat matrix J (J'J+L)^+ J'
    if noise is not None:
        sigma2, cov = noise ** 2, noise ** 2 * inverse
    else:
        sigma2 = factor.rss / dof if dof > 0 else float("nan")
        cov = sigma2 * spread.T @ spread
    cov[np.linalg.norm(Vnull, axis=1) > 1e-6] = np.inf
    return cov, float(np.sqrt(sigma2)), dof


def parameter_rows(calibration: Calibration, cov: np.ndarray) -> list[ParameterRow]:
    """One row per robot parameter; a free one is identified only where it is identifiable and its
    standard deviation is within its prior scale (else it is weakly identified)."""
    problem, robot = calibration.problem, calibration.robot
    angle_factor = 1.0 / ANGLE_UNITS[robot.angle_unit]
    errors = problem.parameters_at(calibration.result.x) - problem.p0
    std = np.full(len(errors), np.nan)
    std[problem.free_index] = np.sqrt(np.diag(cov)[:problem.n_params]) * problem.param_scale
    prior = calibration.prior_scales.per_parameter(robot)
    hayati = {joint.held: joint for joint in calibration.hayati}
    weak = {w.name: w for w in calibration.weak}
    rows = []
    for j, name in enumerate(problem.parameter_names):
        factor = 1.0 if robot.is_length[j] else angle_factor
        unit = robot.length_unit if robot.is_length[j] else robot.angle_unit
        unidentifiable = name in calibration.identifiability.fixed
        identified = not unidentifiable and name not in weak and not std[j] > prior[j]
        if name in problem.free_names:
            note = ("free but not identifiable: its value is arbitrary" if unidentifiable else "identified" if identified
                    else f"free but weakly identified: std above its prior scale {format_number(prior[j] * factor)}")
        elif name in weak:
            note = (f"held at nominal: weakly identified (predicted std {format_number(weak[name].sigma * factor)} "
                    f"above its prior scale {format_number(prior[j] * factor)})")
        elif name in hayati:
            joint = hayati[name]
            note = (f"held at nominal: Hayati's beta{joint.row} replaces it (axes of joints {joint.joints[0]} and "
                    f"{joint.joints[1]} near-parallel)")
        elif unidentifiable:
            note = "held at nominal: not identifiable from these touches"
        else:
            note = "held at nominal (--free)"
        rows.append(ParameterRow(name, problem.p0[j] * factor, errors[j] * factor, std[j] * factor, unit,
                                 name in problem.free_names, identified, note))
    return rows


def default_folds(touches: TouchSet) -> tuple[int, str]:
    """The cross-validation scheme for these touches: leave-one-out (one touch of each plane per
    fold) below LEAVE_ONE_OUT_BELOW touches, else DEFAULT_FOLDS folds; (folds, its name)."""
    if len(touches) < LEAVE_ONE_OUT_BELOW:
        return max(len(touches.indices_of(label)) for label in touches.plane_labels), "leave-one-out"
    return DEFAULT_FOLDS, f"{DEFAULT_FOLDS}-fold"


def assign_folds(touches: TouchSet, folds: int) -> np.ndarray:
    """Each touch's fold (stratified by plane, seeded); -1 for the touches of a plane with too few
    to spare one fold's share: those are never held out."""
    fold_of = np.empty(len(touches), dtype=int)
    rng = np.random.default_rng(CV_SEED)
    for label in touches.plane_labels:
        idx = touches.indices_of(label)
        if len(idx) - -(-len(idx) // folds) < MIN_TOUCHES_PER_PLANE:
            fold_of[idx] = -1  # too few to hold any out: always in training
        else:
            fold_of[idx[rng.permutation(len(idx))]] = np.arange(len(idx)) % folds
    return fold_of


def cross_validate(calibration: Calibration, folds: int) -> CrossValidation:
    """Refit on k-1 folds (see :func:`assign_folds`) and measure the held-out fold's touches
    against the planes fitted to the training touches with the trained robot."""
    touches = calibration.touches
    fold_of = assign_folds(touches, folds)
    held_before, held_after = np.full(len(touches), np.nan), np.full(len(touches), np.nan)
    results = []
    for k in range(folds):
        train, held = touches.subset(np.flatnonzero(fold_of != k)), touches.subset(np.flatnonzero(fold_of == k))
        fold = _fit_fold(calibration, train, held)
        results.append(fold[0])
        if fold[1] is not None:
            held_before[fold_of == k], held_after[fold_of == k] = fold[1], fold[2]
    return CrossValidation(results, held_before, held_after)


def refit(problem: Problem, solver: Solver, train: TouchSet):
    """``problem`` (its free set and Lambda) solved again on a subset of its touches: (Result,
    None), or (None, why not)."""
    counts = [int((train.labels == label).sum()) for label in problem.touches.plane_labels]
    if min(counts) < MIN_TOUCHES_PER_PLANE:
        return None, f"skipped: a plane keeps fewer than {MIN_TOUCHES_PER_PLANE} touches"
    try:
        subset_problem = build_problem(problem.robot, problem.planes, train, problem.formulation,
                                       free=problem.free_names,
                                       ridge=dict(zip(problem.free_names, problem.ridge[:problem.n_params])),
                                       noise=problem.noise)
    except InputError as exc:
        return None, f"skipped: {exc}"
    if subset_problem.n_equations <= subset_problem.n_unknowns:
        return None, "skipped: too few touches for the free parameters"
    result = solver.solve(subset_problem)
    return (result, None) if result.ok else (None, result.status.value)


def _refit(calibration: Calibration, train: TouchSet):
    """The calibration redone on a subset of the touches: (Result, None), or (None, why not)."""
    return refit(calibration.problem, calibration.solver, train)


def _fit_fold(calibration: Calibration, train: TouchSet, held: TouchSet):
    robot, planes = calibration.robot, calibration.problem.judged_planes
    result, why_not = _refit(calibration, train)
    if result is None:
        return Fold(len(train), len(held), why_not, 0.0, np.nan, np.nan), None, None
    before = plane_deviations(robot, held, fit_planes(robot, planes, train))
    after = plane_deviations(result.robot, held, fit_planes(result.robot, planes, train))
    time = result.setup_time + result.solve_time
    return Fold(len(train), len(held), result.status.value, time, rms(before), rms(after)), before, after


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


def map_noise(calibration: Calibration) -> float | None:
    """The sigma the solved problem's prior was weighted with, where it is a MAP fit."""
    is_map = calibration.noise is not None and np.any(calibration.problem.ridge)
    return calibration.noise.sigma if is_map else None


def build(calibration: Calibration, folds: int = 0, refit: bool = True) -> Findings:
    """Compute the report's content; ``folds`` >= 2 adds k-fold cross-validation (k refits),
    ``refit`` re-judges the candidate false triggers against refits without them (see
    :func:`screen`; False: in-sample only, no refit)."""
    problem, result, robot = calibration.problem, calibration.result, calibration.robot
    cov, sigma, dof = covariance(problem, result.x, map_noise(calibration))
    # the tips of the analysis at nominal and of the solver's last evaluation, where they are at hand
    full, planes = calibration.problem_all, problem.judged_planes
    before = plane_residuals(robot, planes, calibration.touches, full.tips(full.x0))
    after = plane_residuals(result.robot, planes, calibration.touches, problem.tips(result.x))
    screened, flagged, sigma_kept = screen(calibration, after, refit)
    texts = calibration.identifiability.unidentifiable
    structural = structural_jacobian(calibration.problem_all)[0] if texts else None
    directions = [Direction(text, advise(text, calibration, structural)) for text in texts]
    return Findings(calibration, parameter_rows(calibration, cov), sigma, dof, directions, before, after,
                    cross_validate(calibration, folds) if folds else None, screened, flagged, sigma_kept, refit)
