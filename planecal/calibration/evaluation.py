"""A problem's fit measured and redone, for the report (:mod:`.findings`), the plausibility
gate and the model choice (:mod:`.model_choice`): the touches' residuals from their planes, the
covariance of the unknowns, folds of the touches for cross-validation, a refit on a subset, and
the model choice's refits started from the fit on all touches (:class:`Refits`)."""

from __future__ import annotations

import numpy as np

from planecal.models.build import build_problem
from planecal.models.data import MIN_TOUCHES_PER_PLANE, TouchSet
from planecal.models.errors import InputError
from planecal.models.identifiability import DEFAULT_RANK_TOLERANCE
from planecal.models.kinematics import Robot, forward_kinematics
from planecal.models.numerics import cholesky, cholesky_solve, condition_exceeds, numerical_rank
from planecal.models.planes import fit_planes
from planecal.models.problem import Problem
from planecal.models.tips import plane_deviations
from planecal.solvers import Result, Solver
from planecal.solvers.base import solve_each

CV_SEED = 0
LEAVE_ONE_OUT_BELOW = 60  # touches: below this, cross-validation leaves one out
DEFAULT_FOLDS = 5
SKIPPED = (
    "skipped"  # how a refit that was not attempted says why, e.g. "skipped: too few touches ..."
)
STATIONARY = 1e-6  # largest |cosine| of residual and column at a minimum of the shared cost
DOWNDATE_CONDITION_LIMIT = 1e10  # a downdated system worse conditioned than this: no step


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
    # the SVD of the small R factor (n x n): same
    # singular values and right vectors, never an N x N U
    R = np.linalg.qr(np.vstack([factor.R, np.diag(np.sqrt(problem.ridge))]), mode="r")
    _, s, Vt = np.linalg.svd(R)
    rank = numerical_rank(s, DEFAULT_RANK_TOLERANCE)
    V, Vnull = Vt[:rank].T, Vt[rank:].T
    inverse = (V / s[:rank] ** 2) @ V.T
    spread = (
        J @ inverse
    )  # (J'J+L)^+ J'J (J'J+L)^+ = spread' spread, positive semi-definite in rounding too
    dof = N - problem.n_unknowns
    if dof <= 0:
        dof = N - float(np.sum(spread * J))  # minus the trace of the hat matrix J (J'J+L)^+ J'
    if noise is not None:
        sigma2, cov = noise**2, noise**2 * inverse
    else:
        sigma2 = factor.rss / dof if dof > 0 else float("nan")
        cov = sigma2 * spread.T @ spread
    cov[np.linalg.norm(Vnull, axis=1) > 1e-6] = np.inf
    return cov, float(np.sqrt(sigma2)), dof


def default_folds(touches: TouchSet) -> tuple[int, str]:
    """The cross-validation scheme for these touches: leave-one-out (one touch of each plane per
    fold) below LEAVE_ONE_OUT_BELOW touches, else DEFAULT_FOLDS folds; (folds, its name)."""
    if len(touches) < LEAVE_ONE_OUT_BELOW:
        return max(
            len(touches.indices_of(label)) for label in touches.plane_labels
        ), "leave-one-out"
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


def refit(problem: Problem, solver: Solver, train: TouchSet):
    """``problem`` (its free set and Lambda) solved again on a subset of its touches: (Result,
    None), or (None, why not)."""
    subset_problem, skipped = _refit_problem(problem, train)
    return (None, skipped) if skipped else _answer(solver.solve(subset_problem))


def _refit_problem(problem: Problem, train: TouchSet) -> tuple[Problem | None, str | None]:
    """``problem``'s free set and Lambda on the touches ``train``, started from the nominal
    robot: (Problem, None), or (None, why it cannot be refitted)."""
    skipped = _skip_reason(problem, train)
    if skipped:
        return None, skipped
    try:
        subset_problem = build_problem(
            problem.robot,
            problem.planes,
            train,
            problem.formulation,
            free=problem.free_names,
            ridge=dict(zip(problem.free_names, problem.ridge[: problem.n_params])),
            noise=problem.noise,
        )
    except InputError as exc:
        return None, f"{SKIPPED}: {exc}"
    if subset_problem.n_equations <= subset_problem.n_unknowns:
        return None, f"{SKIPPED}: too few touches for the free parameters"
    return subset_problem, None


def _answer(result: Result) -> tuple[Result | None, str | None]:
    return (result, None) if result.ok else (None, result.status.value)


def _skip_reason(problem: Problem, train: TouchSet) -> str | None:
    counts = [int((train.labels == label).sum()) for label in problem.touches.plane_labels]
    if min(counts) < MIN_TOUCHES_PER_PLANE:
        return f"{SKIPPED}: a plane keeps fewer than {MIN_TOUCHES_PER_PLANE} touches"
    return None


class Refits:
    """Refits of ``problem`` without some of its touches (cross-validation's folds), each started
    from the fit of ``problem`` on all its touches rather than from the nominal robot: the minimum
    moves only by what the held-out touches pulled.

    Where the residuals are one per touch, the start is the fit moved by the refit's Gauss-Newton
    step there, which needs no kinematics: the normal equations at the fit less the held-out
    touches' rows (a rank-k downdate, k the touches held out), where the downdated system is
    positive definite and not too ill-conditioned; else the fit itself.  The model is not linear
    enough for that step alone to be the refit, so the back-end solves on from it with its own
    stops.  The refit keeps ``problem``'s plane groups, so x means the same planes.

    A refit is the cold one (:func:`refit`, from the nominal robot) where the fit failed or is no
    minimum of the shared cost (a robust back-end's, which its thresholds shape), where
    ``problem`` is weighted (its weights would be evaluated on other planes), and where the warm
    refit failed or ended above the refit's cost at the fit (not the minimum a descent from the
    fit reaches): a warm start never decides a failure or another minimum.

    Parameters
    ----------
    problem : Problem
        The candidate, on all touches.
    solver : Solver
        The back-end of its fit and of every refit.
    solve : callable, optional
        What fits ``problem`` on all touches (``solver.solve``; a fit shared with another use).
    warm : bool
        False: every refit cold (for comparison).

    ``counts`` says how many refits started warm, from a downdated step among them, were done
    cold, and among those were tried warm first."""

    def __init__(self, problem: Problem, solver: Solver, solve=None, warm: bool = True):
        self.problem, self.solver, self.warm = problem, solver, warm
        self._solve = solve or solver.solve
        self._fit, self._warm, self._rows = None, None, None
        self.counts = {"warm": 0, "downdated": 0, "cold": 0, "retried": 0}

    @property
    def fit(self) -> Result:
        """The fit of ``problem`` on all its touches (solved on first use)."""
        if self._fit is None:
            self._fit = self._solve(self.problem)
        return self._fit

    def without(self, held: np.ndarray) -> tuple[Result | None, str | None]:
        """The refit without the touches ``held`` (indices): (Result, None) or (None, why not)."""
        return self.without_each([held])[0]

    def without_each(self, folds: list[np.ndarray]) -> list[tuple[Result | None, str | None]]:
        """:meth:`without` of each of ``folds``, the refits solved together
        (:func:`refits_together`)."""
        return refits_together([(self, folds)], self.solver)[0]

    def _refitting(self, folds: list[np.ndarray]):
        """:meth:`without_each` as a generator: it yields the warm refits' problems, then the
        cold ones', is sent each list's Results, and returns the answers."""
        p, answers, warm = self.problem, [None] * len(folds), []
        trains = [p.touches.subset(np.delete(np.arange(len(p.touches)), h)) for h in folds]
        for i, (held, train) in enumerate(zip(folds, trains)):
            skipped = _skip_reason(p, train)
            if skipped:
                answers[i] = None, skipped
                continue
            sub = self._subproblem(train) if self._warm_start() else None
            if sub is None:
                continue  # refitted cold below
            if sub.n_equations <= sub.n_unknowns:
                answers[i] = None, f"{SKIPPED}: too few touches for the free parameters"
            else:
                start, ceiling, downdated = self._start(held)
                warm.append((i, sub.started_at(start), ceiling, downdated))
        solved = yield [started for _, started, _, _ in warm]
        for (i, _, ceiling, downdated), result in zip(warm, solved):
            if result.ok and result.cost <= ceiling:
                self.counts["warm"] += 1
                self.counts["downdated"] += downdated
                answers[i] = result, None
            else:
                self.counts["retried"] += 1
        cold = []  # the refits from the nominal robot
        for i, train in enumerate(trains):
            if answers[i] is None:
                self.counts["cold"] += 1
                subset_problem, skipped = _refit_problem(p, train)
                if skipped:
                    answers[i] = None, skipped
                else:
                    cold.append((i, subset_problem))
        solved = yield [subset_problem for _, subset_problem in cold]
        for (i, _), result in zip(cold, solved):
            answers[i] = _answer(result)
        return answers

    def _subproblem(self, train: TouchSet) -> Problem | None:
        """``problem`` on the touches ``train`` with its plane groups (None where it cannot be
        built so: the cold refit says why)."""
        try:
            return self.problem.on_touches(train)
        except InputError:
            return None

    def _warm_start(self) -> bool:
        """Whether refits start from the fit (see the class), decided once; keeps the per-touch
        Jacobian rows and residuals at the fit and its normal equations for the downdate."""
        if self._warm is None:
            p = self.problem
            self._warm = self.warm and not p.is_weighted and p.n_unknowns > 0 and self.fit.ok
            if self._warm:
                x = self.fit.x
                if p.formulation_rule.per_touch and p.n_residuals == len(p.touches):
                    r, J = p.residual_jacobian(x)
                    gram, gradient, rss = J.T @ J, J.T @ r, float(r @ r)
                else:
                    factor = p.factor(x)
                    gram, gradient, rss, J = factor.gram.copy(), factor.gradient, factor.rss, None
                gram[np.diag_indices_from(gram)] += p.ridge
                g, d = gradient + p.ridge * x, gram.diagonal()
                norm = np.sqrt(rss + float(x @ (p.ridge * x)))
                cosine = np.max(np.abs(g) / np.sqrt(np.where(d > 0, d, 1.0))) / norm if norm else 0
                self._warm = bool(cosine <= STATIONARY)
                self._rows = (J, r, gram, g) if self._warm and J is not None else None
        return self._warm

    def _start(self, held: np.ndarray) -> tuple[np.ndarray, float, bool]:
        """Where the refit without ``held`` starts, the most it may end at (the refit's cost at
        the fit, which a descent from there does not exceed; inf where unknown here, and the
        back-end's own check holds it to its start), and whether the start is a downdated step."""
        x = self.fit.x
        if self._rows is None:
            return x, np.inf, False
        J, r, A, g = self._rows
        keep = np.ones(len(r), dtype=bool)
        keep[held] = False
        at_fit = 0.5 * float(r[keep] @ r[keep]) + 0.5 * float(x @ (self.problem.ridge * x))
        ceiling = at_fit * (1.0 + 1e-9)  # the back-ends' shared divergence check allows as much
        Jk = J[held]
        A_sub, g_sub = A - Jk.T @ Jk, g - Jk.T @ r[held]
        d = A_sub.diagonal()
        if not np.all(d > 0):
            return x, ceiling, False
        s = 1.0 / np.sqrt(d)
        scaled = A_sub * s[:, None] * s[None, :]
        factor = cholesky(scaled)
        if factor is None or condition_exceeds(scaled, factor, DOWNDATE_CONDITION_LIMIT):
            return x, ceiling, False
        return x - s * cholesky_solve(factor, s * g_sub), ceiling, True


def refits_together(
    requests: list[tuple[Refits, list[np.ndarray]]], solver: Solver
) -> list[list[tuple[Result | None, str | None]]]:
    """:meth:`Refits.without_each` of each ``(refits, folds)`` request (several candidates of one
    model choice), every request's warm refits solved in one :func:`solve_each` and then every
    request's cold ones in another: one kinematics pass per round for all of them where the
    back-end's batch is its lone solves to the bit, each answer the same as alone."""
    runs = [refits._refitting(folds) for refits, folds in requests]
    asked, answers = [next(run) for run in runs], [None] * len(runs)
    while any(problems is not None for problems in asked):
        solved = iter(solve_each(solver, [p for problems in asked if problems for p in problems]))
        for k, run in enumerate(runs):
            if asked[k] is None:
                continue
            try:
                asked[k] = run.send([next(solved) for _ in asked[k]])
            except StopIteration as end:
                answers[k], asked[k] = end.value, None
    return answers
