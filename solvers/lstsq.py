"""Gauss–Newton with truncated SVD at the numerical rank: the plain baseline.

Each outer iteration re-linearises and solves the paper's eq. 8 as the stacked least-squares
problem ``[J; sqrt(Lambda)] d = -[r; sqrt(Lambda) x]``, dropping singular values below
``rank_tolerance`` times the largest (the minimum-norm step on the identifiable subspace).
:func:`gauss_newton` is the outer loop shared with the OSQP back-end.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.linalg

from planecal.models.identifiability import DEFAULT_RANK_TOLERANCE
from planecal.models.problem import Problem

from .base import Outcome, Solver, Status, check_positive, register

MAX_HALVINGS = 30


def gauss_newton(problem: Problem, step: Callable, max_iterations: int, xtol: float, ftol: float) -> Outcome:
    """Re-linearise and step until the step or the relative cost change is small.

    ``step(x, r, J)`` returns ``(d, stop)``: the step and None, or ``stop = (Status, message)``
    to end the loop.  A step that raises the cost is halved until it does not.  Outcome.info
    holds ``evaluations`` and ``halvings``; the caller adds its own entries.
    """
    ridge = problem.ridge

    def cost(r, x):
        return 0.5 * float(r @ r) + 0.5 * float(x @ (ridge * x)) if np.all(np.isfinite(r)) else np.inf

    x = problem.x0
    r, J = problem.residual_jacobian(x)
    F = cost(r, x)
    history, evaluations, halvings = [F], 1, 0
    status, message = Status.MAX_ITERATIONS, f"no convergence in {max_iterations} iterations"
    iterations = 0
    while iterations < max_iterations:
        d, stop = step(x, r, J)
        if stop is not None:
            status, message = stop
            break
        if np.linalg.norm(d) <= xtol * (np.linalg.norm(x) + xtol):
            status, message = Status.CONVERGED, "xtol: relative step below xtol"
            break
        iterations += 1
        for _ in range(MAX_HALVINGS + 1):
            r_new, J_new = problem.residual_jacobian(x + d)
            evaluations += 1
            F_new = cost(r_new, x + d)
            if F_new <= F or abs(F_new - F) <= ftol * F:
                break
            d, halvings = d / 2, halvings + 1
        else:
            history.append(F)
            status, message = Status.STALLED, f"the cost rises along the step even at 2^-{MAX_HALVINGS} of it"
            break
        change, F_before = abs(F - F_new), F
        if F_new <= F:
            x, r, J, F = x + d, r_new, J_new, F_new
        history.append(F)
        if change <= ftol * F_before:
            status, message = Status.CONVERGED, "ftol: relative cost change below ftol"
            break
    return Outcome(x, status, message, iterations, history, {"evaluations": evaluations, "halvings": halvings})


def truncated_svd_step(J, r, x, ridge, rank_tolerance) -> tuple[np.ndarray, int]:
    """Minimum-norm step of the stacked eq. 8 system at the numerical rank, and that rank."""
    root_ridge = np.sqrt(ridge)
    stacked = np.vstack([J, np.diag(root_ridge)])
    rhs = -np.concatenate([r, root_ridge * x])
    Q, R = scipy.linalg.qr(stacked, mode="economic")  # the SVD of R is that of the tall stack, cheaper
    U, s, Vt = np.linalg.svd(R)
    rank = int((s > rank_tolerance * s[0]).sum()) if s[0] > 0 else 0
    return Vt[:rank].T @ ((U[:, :rank].T @ (Q.T @ rhs)) / s[:rank]), rank


@register
class TruncatedGaussNewton(Solver):
    name = "lstsq"
    supports_bounds = False
    defaults = {"max_iterations": 50, "rank_tolerance": DEFAULT_RANK_TOLERANCE, "xtol": 1e-10, "ftol": 1e-12}

    def __init__(self, **options):
        super().__init__(**options)
        check_positive(self, "max_iterations", "rank_tolerance", "xtol", "ftol", integer=("max_iterations",))

    def _solve(self, problem: Problem, state) -> Outcome:
        o = self.options
        ranks = []

        def step(x, r, J):
            d, rank = truncated_svd_step(J, r, x, problem.ridge, o["rank_tolerance"])
            ranks.append(rank)
            return d, None

        outcome = gauss_newton(problem, step, o["max_iterations"], o["xtol"], o["ftol"])
        outcome.info["ranks"] = ranks
        return outcome
