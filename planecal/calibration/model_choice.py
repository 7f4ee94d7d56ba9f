"""The default model for small data, chosen by cross-validation on held-out touches.

With few residuals per unknown a minimal identifiable set fits the noise and can predict new
touches worse than the nominal robot.  The candidates are the nominal model, the least-squares fit
of the minimal identifiable set and the MAP fit of every parameter (:mod:`.map_fit`; with fewer
residuals than unknowns it interpolates, depending on the prior's shape but not its strength, so
one strength is enough); each is refitted without each fold and scored by the held-out touches'
RMS distance from the planes fitted to the training touches.  The lowest wins, the nominal model
on a tie.  Few held-out touches estimate the gain loosely, so the choice also says whether the
gain over the nominal model is significant: a one-sided t test at GAIN_LEVEL, its variance
corrected for the folds' overlapping training sets (Nadeau & Bengio 2003).  It costs one solve per
fold and fitted candidate, each started from the candidate's fit on all touches
(:class:`.evaluation.Refits`), so it runs only for small data."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planecal.calibration.evaluation import Refits, assign_folds, default_folds, refits_together
from planecal.calibration.evidence import leverage
from planecal.calibration.map_fit import MIN_NOISE_DOF, NoiseLevel, map_problem, noise_level, on
from planecal.models.build import batch_tips
from planecal.models.data import MIN_TOUCHES_PER_PLANE
from planecal.models.distributions import chi2_isf, t_ppf
from planecal.models.errors import InputError
from planecal.models.formatting import format_number
from planecal.models.kinematics import forward_kinematics
from planecal.models.numerics import rms
from planecal.models.planes import fit_planes
from planecal.models.priors import PriorScales
from planecal.models.problem import Problem
from planecal.models.tips import plane_deviations
from planecal.solvers import Solver

SMALL_DATA_RATIO = 5  # fewer residuals than this per unknown: the model is large for the data
GAIN_LEVEL = 0.05  # one-sided level of the corrected t test of the chosen model's held-out gain
OVERFIT_FALSE_ALARM = 1e-3  # level of the held-out test of a sound fitted model (the gate's)


def small_data(problem: Problem) -> bool:
    return problem.n_residuals < SMALL_DATA_RATIO * problem.n_unknowns


@dataclass
class Selection:
    """The candidates' held-out RMS (NaN: a fold failed or could not be fitted), the chosen one
    (None: nothing could be held out), and on how many touches and by which scheme."""

    scheme: str
    names: list[str]
    held_rms: list[float]
    chosen: int | None
    n_held: int
    note: str
    gain: Gain | None = (
        None  # the chosen model's gain over the nominal one, where a fitted model won
    )
    failures: tuple[str, ...] = ()  # per candidate, why its held-out refits failed ('' if none)
    predictive: tuple[Predictive | None, ...] = ()  # per candidate its held-out test (None: none)
    scale: HeldOutScale | None = None  # the chosen MAP candidate's variance from held-out touches

    def overfitting(self, unit: str) -> list[str]:
        """What each candidate that overfits shows (its held-out residuals beyond its predictive
        variance), and the chosen one where it interpolates the touches (too few residual degrees
        of freedom for its in-sample residual to mean anything): in-sample RMS against held-out."""
        return [
            f"{name} {'overfits' if test.overfits else 'interpolates the touches'}: "
            + test.describe(unit)
            for k, (name, test) in enumerate(zip(self.names, self.predictive))
            if test is not None and (test.overfits or (k == self.chosen and test.interpolates))
        ]

    def describe(self, unit: str) -> str:
        if self.chosen is None:
            return (
                f"no held-out error could be measured ({self.note}); the minimal identifiable "
                "set is fitted"
            )
        scores = ", ".join(
            f"{name} {format_number(value)}" for name, value in zip(self.names, self.held_rms)
        )
        return (
            f"model chosen by {self.scheme} cross-validation ({self.n_held} touches held out): "
            f"held-out RMS {scores} {unit} -> {self.names[self.chosen]}"
            + (f" ({self.note})" if self.note else "")
            + (
                f"; {self.gain.describe()}"
                if self.gain is not None and not self.gain.significant
                else ""
            )
            + "".join(f"; {text}" for text in self.overfitting(unit))
        )


@dataclass(frozen=True)
class Predictive:
    """A fitted candidate's held-out residuals against its own predictive variance: with the
    noise sigma, touch i held out has variance sigma^2 / (1 - h_ii) (h_ii its leverage in the fit
    on all touches; exact for a linear model, first order here), so T = sum e_i^2 (1 - h_ii) /
    sigma^2 is about chi-square with one degree of freedom per held-out touch (approximately:
    the held-out residuals of leave-one-out share training touches).  T beyond the upper
    OVERFIT_FALSE_ALARM quantile: the fit predicts new touches worse than its noise and its
    uncertainty allow, it fitted the noise (or the model misses an error)."""

    in_sample: float  # RMS of the fit's residuals on all touches
    held_out: float  # RMS of the held-out residuals
    expected: float  # the held-out RMS the predictive variance expects (NaN: no noise known)
    statistic: float  # NaN where no noise is known
    limit: float
    dof: float  # residual degrees of freedom of the fit, N - trace of its hat matrix

    @property
    def overfits(self) -> bool:
        return bool(self.statistic > self.limit)

    @property
    def interpolates(self) -> bool:
        """Fewer than MIN_NOISE_DOF residual degrees of freedom left: the fit can pass through
        the touches whatever their noise, so its in-sample residual measures nothing."""
        return self.dof < MIN_NOISE_DOF

    def describe(self, unit: str) -> str:
        expected = (
            f", {format_number(self.expected)} {unit} expected from its predictive variance"
            if np.isfinite(self.expected)
            else ""
        )
        return (
            f"in-sample RMS {format_number(self.in_sample)} {unit} with "
            f"{format_number(self.dof, 3)} residual degrees of freedom, held-out "
            f"{format_number(self.held_out)} {unit}{expected}"
        )

    @classmethod
    def of(cls, problem: Problem, x, held: np.ndarray, sigma: float | None) -> Predictive | None:
        """From the fit at ``x`` on all touches, each touch's held-out residual ``held`` (NaN:
        not held out) and the touch noise ``sigma`` (None: unknown, no test); None where the
        residuals are not one per touch."""
        rows = ~np.isnan(held)
        if not (problem.formulation_rule.per_touch and problem.n_residuals == len(held)):
            return None
        if not rows.any():
            return None
        h = leverage(problem, x)
        keep = np.clip(1.0 - h[rows], 1e-12, 1.0)
        e2 = held[rows] ** 2
        known = sigma is not None and sigma > 0
        return cls(
            rms(problem.residual(x)),
            float(np.sqrt(np.mean(e2))),
            float(sigma * np.sqrt(np.mean(1.0 / keep))) if known else np.nan,
            float(np.sum(e2 * keep) / sigma**2) if known else np.nan,
            float(chi2_isf(int(rows.sum()), OVERFIT_FALSE_ALARM)),
            float(len(h) - np.sum(h)),
        )


@dataclass(frozen=True)
class HeldOutScale:
    """The factor on a MAP candidate's whole variance, touch noise and prior together, that its
    held-out residuals estimate.  The MAP fit depends on the noise and the prior scales only
    through their ratio, so where the touches fix neither (too few residual degrees of freedom)
    the common factor k^2 is what held-out touches measure: in a linear Gaussian model the
    residuals e_R of the touches R held out together have covariance k^2 sigma^2 (I - H)_RR^-1
    (H = J (J'J + L)^+ J' the fit's hat matrix on all touches; exact for a linear model, first
    order here), so ``factor`` = sum_R e_R' (I - H)_RR e_R / (sigma^2 m) over the m held-out
    touches, the cross-validation estimate of a Gaussian process's variance (Bachoc 2013).
    ``dof``: Satterthwaite's m^2 / tr((M B)^2) (M = (I - H) on the held-out touches, B its
    fold blocks' inverses), with which factor / k^2 is about chi-square over dof divided by dof:
    the held-out residuals share training touches, so dof is below m."""

    factor: float
    dof: float
    n_held: int

    @classmethod
    def of(
        cls, problem: Problem, x, held: np.ndarray, fold_of: np.ndarray, sigma: float
    ) -> HeldOutScale | None:
        """From the fit at ``x`` on all touches, each touch's held-out residual ``held`` (NaN:
        not held out), its fold and the noise ``sigma`` the candidate's prior was weighted with;
        None where the residuals are not one per touch or a fold's block is singular."""
        rows = np.flatnonzero((fold_of >= 0) & ~np.isnan(held))
        per_touch = problem.formulation_rule.per_touch and problem.n_residuals == len(held)
        if not per_touch or not len(rows) or not sigma > 0:
            return None
        _, J = problem.residual_jacobian(x)
        A = J.T @ J + np.diag(problem.ridge)
        M = np.eye(len(rows)) - J[rows] @ np.linalg.pinv(A, hermitian=True) @ J[rows].T
        return cls.from_hat(M, held[rows], fold_of[rows], sigma)

    @classmethod
    def from_hat(
        cls, M: np.ndarray, held: np.ndarray, fold_of: np.ndarray, sigma: float
    ) -> HeldOutScale | None:
        """From ``M`` = (I - H) on the held-out touches, their held-out residuals and folds."""
        inverses, statistic = np.zeros_like(M), 0.0
        for fold in sorted(set(fold_of.tolist())):
            together = np.flatnonzero(fold_of == fold)
            block, e = np.ix_(together, together), held[together]
            statistic += float(e @ M[block] @ e)
            try:
                inverses[block] = np.linalg.inv(M[block])
            except np.linalg.LinAlgError:
                return None
        C = M @ inverses
        m = len(held)
        return cls(statistic / (m * sigma**2), float(m**2 / np.sum(C * C.T)), m)

    def describe(self) -> str:
        return (
            f"times {format_number(np.sqrt(self.factor), 3)}, the factor its {self.n_held} "
            f"held-out touches estimate ({format_number(self.dof, 3)} effective degrees of "
            "freedom), the noise and the prior scales together"
        )


@dataclass(frozen=True)
class Gain:
    """The corrected resampled t test (Nadeau & Bengio 2003) of the chosen model's held-out gain:
    per fold the mean of the held-out squared distances, nominal minus chosen, over ``folds``
    folds; ``t`` = their mean over sqrt((1/J + n_test/n_train) s^2) where s^2 is their variance
    (the plain test's 1/J alone treats the folds as independent, which refits on shared touches
    are not), against the one-sided GAIN_LEVEL ``threshold`` with J - 1 degrees of freedom."""

    n: int
    folds: int
    t: float
    threshold: float

    @classmethod
    def of(cls, nominal: np.ndarray, chosen: np.ndarray, fold_of: np.ndarray) -> Gain:
        """From each touch's held-out distance under both models and its fold (-1: never held
        out; NaN distances are left out)."""
        scored = (fold_of >= 0) & ~(np.isnan(nominal) | np.isnan(chosen))
        d, fold = nominal[scored] ** 2 - chosen[scored] ** 2, fold_of[scored]
        labels, held = np.unique(fold, return_inverse=True)
        sizes = np.bincount(held)
        J = len(labels)
        if J < 2:
            return cls(len(d), J, float("nan"), float("inf"))
        means = np.bincount(held, weights=d) / sizes
        overlap = float(np.mean(sizes / (len(fold_of) - sizes)))  # n_test / n_train of a fold
        spread = float(np.sqrt((1.0 / J + overlap) * np.var(means, ddof=1)))
        mean = float(np.mean(means))
        t = mean / spread if spread > 0 else (float("inf") if mean > 0 else 0.0)
        return cls(len(d), J, t, float(t_ppf(J - 1, 1 - GAIN_LEVEL)))

    @property
    def significant(self) -> bool:
        return self.t > self.threshold

    def describe(self) -> str:
        measured = (
            f"t {format_number(self.t, 3)} < {format_number(self.threshold, 3)} over {self.folds} "
            f"folds, the {GAIN_LEVEL:.0%} level"
            if self.folds >= 2
            else f"{self.folds} fold{'' if self.folds == 1 else 's'} cannot measure it"
        )
        return (
            f"its gain over the nominal model is not significant on {self.n} held-out touches "
            f"({measured}, corrected for the folds' shared training touches), so new "
            "configurations may not share it: record more touches to confirm it"
        )


def held_out(
    problems: list[Problem], solver: Solver, fold_of: np.ndarray, refits=None
) -> tuple[np.ndarray, list[str]]:
    """Per candidate and touch, its distance from the training planes when held out (NaN where
    not held out or its refit failed), and per candidate why a fold failed ('' if none).
    ``refits``: per candidate its :class:`.evaluation.Refits` (made here where not given), whose
    refits start from the candidate's fit on all touches.  Every candidate's refits are solved
    together (:func:`.evaluation.refits_together`) and the tips of every touch under a
    candidate's refit robots come from one kinematics pass (the nominal robot's from one for all
    folds)."""
    touches, planes = problems[0].touches, problems[0].judged_planes
    refits = refits or [Refits(problem, solver) for problem in problems]
    held = np.full((len(problems), len(touches)), np.nan)
    why = [""] * len(problems)
    folds = [
        (np.flatnonzero(fold_of != k), np.flatnonzero(fold_of == k))
        for k in sorted(set(fold_of[fold_of >= 0].tolist()))
    ]
    if not folds:
        return held, why
    trains = [touches.subset(kept) for kept, _ in folds]
    refitted = [c for c, problem in enumerate(problems) if problem.n_params]
    held_rows = [rows for _, rows in folds]
    answers_of = dict(
        zip(refitted, refits_together([(refits[c], held_rows) for c in refitted], solver))
    )
    for c, problem in enumerate(problems):
        if problem.n_params:
            answers = answers_of[c]
            for result, failure in answers:
                if result is None:
                    why[c] = why[c] or failure
            robots = [None if result is None else result.robot for result, _ in answers]
            done = [i for i, robot in enumerate(robots) if robot is not None]
            tips = dict(zip(done, batch_tips([robots[i] for i in done], touches.readings)))
        else:  # the nominal robot: one pass serves every fold
            robots = [problem.robot] * len(folds)
            tips = dict.fromkeys(
                range(len(folds)), forward_kinematics(problem.robot, touches.readings)
            )
        for i, robot in enumerate(robots):
            if robot is None:
                continue
            (kept, rows), at = folds[i], tips[i]
            fitted = fit_planes(robot, planes, trains[i], at[kept])
            held[c, rows] = plane_deviations(robot, touches.subset(rows), fitted, at[rows])
    return held, why


def choose_model(
    minimal: Problem,
    solver: Solver,
    declared: NoiseLevel | None,
    scales: PriorScales,
    held=(),
    judge: float | None = None,
    extra: tuple = (),
) -> tuple[Problem, Selection, NoiseLevel | None]:
    """The problem to fit on all touches, the selection that chose it, and the noise level of
    its MAP candidate (``declared`` (or estimated from the evidence), else estimated from the
    minimal set's fit, else assumed; None where there is none) with prior ``scales``.  ``held``:
    parameters the parameterisation holds at nominal (Hayati's d), never in a candidate.
    ``judge``: the touch noise the fitted candidates' held-out residuals are tested against
    (:class:`Predictive`), which the selection reports.  ``extra``: more MAP candidates, each
    (name, problem, its noise level): priors whose scales (and noise) the evidence chose on the
    same touches, so the held-out touches judge them too; the noise level returned is the chosen
    one's."""
    fitted = minimal.n_equations > minimal.n_unknowns
    p = minimal
    candidates = [("nominal model", on(p, []))] + (
        [("minimal identifiable set", minimal)] if fitted else []
    )
    every = [name for name in p.robot.parameter_names if name not in held]
    least_squares = Refits(minimal, solver)  # its fit serves the noise estimate and the refits
    try:
        noise = noise_level(minimal, solver, declared, solve=lambda _: least_squares.fit)
        candidates.append(("MAP fit of every parameter", map_problem(p, every, noise, scales)))
        unweighted = ""
    except (
        InputError
    ) as exc:  # residuals that are not lengths, with too few to estimate their noise
        noise, unweighted = None, f"no MAP candidate: {exc}"
    levels = [noise] * len(candidates)
    for name, problem, level in extra:
        candidates.append((name, problem))
        levels.append(level)
    folds, scheme = default_folds(p.touches)
    fold_of = assign_folds(p.touches, folds)
    names = [name for name, _ in candidates]
    if not (fold_of >= 0).any():
        note = f"every plane has too few touches to hold one out and keep {MIN_TOUCHES_PER_PLANE}"
        return minimal, Selection(scheme, names, [np.nan] * len(names), None, 0, note), noise
    refits = [
        least_squares if problem is minimal else Refits(problem, solver)
        for _, problem in candidates
    ]
    held, why = held_out([problem for _, problem in candidates], solver, fold_of, refits)
    rows = fold_of >= 0
    scores = [rms(h[rows]) if not np.isnan(h[rows]).any() else np.nan for h in held]
    predictive = tuple(
        Predictive.of(problem, refits[c].fit.x, held[c], judge)
        if problem.n_params and not np.isnan(scores[c])
        else None
        for c, (_, problem) in enumerate(candidates)
    )
    chosen = int(np.nanargmin(scores))  # the first of equals: the nominal model on a tie
    dropped = [f"{names[c]} not scored: {why[c]}" for c in range(len(names)) if np.isnan(scores[c])]
    dropped += [unweighted] if unweighted else []
    if not fitted:
        dropped.insert(
            0,
            f"minimal identifiable set not a candidate: {minimal.n_residuals} residuals for "
            f"{minimal.n_unknowns} unknowns",
        )
    gain = Gain.of(held[0], held[chosen], fold_of) if chosen else None
    level = levels[chosen] if chosen >= len(candidates) - len(extra) else noise
    problem = candidates[chosen][1]
    scale = (
        HeldOutScale.of(problem, refits[chosen].fit.x, held[chosen], fold_of, level.sigma)
        if level is not None and np.any(problem.ridge)
        else None
    )
    return (
        problem,
        Selection(
            scheme,
            names,
            scores,
            chosen,
            int(rows.sum()),
            "; ".join(dropped),
            gain,
            tuple(why),
            predictive,
            scale,
        ),
        level,
    )
