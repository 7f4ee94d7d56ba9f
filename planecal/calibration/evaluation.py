"""A problem's fit measured and redone, for the report (:mod:`.diagnostics`), the plausibility
gate and the model choice (:mod:`.selection`): the touches' residuals from their planes, the
covariance of the unknowns, folds of the touches for cross-validation and a refit on a subset."""

from __future__ import annotations

import numpy as np

from planecal.models.data import MIN_TOUCHES_PER_PLANE, TouchSet
from planecal.models.errors import InputError
from planecal.models.identifiability import DEFAULT_RANK_TOLERANCE
from planecal.models.kinematics import Robot, forward_kinematics
from planecal.models.numerics import numerical_rank
from planecal.models.planes import fit_planes
from planecal.models.problem import Problem, build_problem
from planecal.models.tips import plane_deviations
from planecal.solvers import Solver

CV_SEED = 0
LEAVE_ONE_OUT_BELOW = 60  # touches: below this, cross-validation leaves one out
DEFAULT_FOLDS = 5
SKIPPED = (
    "skipped"  # how a refit that was not attempted says why, e.g. "skipped: too few touches ..."
)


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
    counts = [int((train.labels == label).sum()) for label in problem.touches.plane_labels]
    if min(counts) < MIN_TOUCHES_PER_PLANE:
        return None, f"{SKIPPED}: a plane keeps fewer than {MIN_TOUCHES_PER_PLANE} touches"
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
    result = solver.solve(subset_problem)
    return (result, None) if result.ok else (None, result.status.value)
