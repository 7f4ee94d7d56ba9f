"""Gauss–Newton with truncated SVD at the numerical rank: the plain baseline.

Each outer iteration (the shared loop, :func:`solvers.base.relinearise`, halving a step that
raises the cost) solves the paper's eq. 8 as the stacked least-squares problem
``[J; sqrt(Lambda)] d = -[r; sqrt(Lambda) x]``, dropping singular values below
``rank_tolerance`` times the largest (the minimum-norm step on the identifiable subspace).
"""

from __future__ import annotations

import numpy as np

from planecal.models.identifiability import DEFAULT_RANK_TOLERANCE
from planecal.models.problem import Problem

from .base import LoopSolver, Outcome, Step, check_positive, register


def truncated_svd_step(J, r, x, ridge, rank_tolerance) -> tuple[np.ndarray, int]:
    """Minimum-norm step of the stacked eq. 8 system at the numerical rank, and that rank."""
    import scipy.linalg  # here only: the default back-end's calibrations never import it

    root_ridge = np.sqrt(ridge)
    stacked = np.vstack([J, np.diag(root_ridge)])
    rhs = -np.concatenate([r, root_ridge * x])
    Q, R = scipy.linalg.qr(
        stacked, mode="economic"
    )  # the SVD of R is that of the tall stack, cheaper
    U, s, Vt = np.linalg.svd(R)
    rank = int((s > rank_tolerance * s[0]).sum()) if s[0] > 0 else 0
    return Vt[:rank].T @ ((U[:, :rank].T @ (Q.T @ rhs)) / s[:rank]), rank


@register
class TruncatedGaussNewton(LoopSolver):
    name = "lstsq"
    supports_bounds = False
    failure_hint = (
        "lstsq takes undamped Gauss-Newton steps truncated at the numerical rank: "
        "`solver='lm'` damps them"
    )
    defaults = {
        "max_iterations": 50,
        "rank_tolerance": DEFAULT_RANK_TOLERANCE,
        "xtol": 1e-10,
        "ftol": 1e-12,
    }

    def __init__(self, **options):
        super().__init__(**options)
        check_positive(
            self, "max_iterations", "rank_tolerance", "xtol", "ftol", integer=("max_iterations",)
        )

    def _stepper(self, problem: Problem, state):
        ranks = []

        def step(x, r, J):
            d, rank = truncated_svd_step(J, r, x, problem.ridge, self.options["rank_tolerance"])
            ranks.append(rank)
            return Step(d)

        def end(outcome: Outcome) -> Outcome:
            outcome.info["ranks"] = ranks
            return outcome

        return step, end
