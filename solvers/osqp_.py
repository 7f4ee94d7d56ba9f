"""The regularised QP of eq. 8 with box bounds, solved by OSQP at each re-linearisation.

Each outer iteration (the shared loop, :func:`solvers.base.relinearise`) solves for the step d
``min 0.5 d'(J'J + Lambda) d + (J'r + Lambda x)'d  s.t.  lower - x <= d <= upper - x``
in column-scaled variables (unit diagonal).  One OSQP object is built in ``_setup`` with a
dense upper-triangular pattern for P and A = I; each iteration updates P's values, q and the
bounds, and warm-starts from d = 0 (steps shrink fast) with the previous bound multipliers.
Polishing, which makes an active bound exact, runs where the problem has bounds.
"""

from __future__ import annotations

import contextlib
import functools
import io

import numpy as np

from planecal.models.problem import Problem

from .base import LoopSolver, Outcome, Status, Step, check_flags, check_positive, register

# OSQP's SolverStatus names (osqp 1.x) onto the shared enum; a step is used only when CONVERGED.
OSQP_STATUS = {
    "OSQP_SOLVED": Status.CONVERGED,
    "OSQP_SOLVED_INACCURATE": Status.CONVERGED,
    "OSQP_PRIMAL_INFEASIBLE": Status.INFEASIBLE,
    "OSQP_PRIMAL_INFEASIBLE_INACCURATE": Status.INFEASIBLE,
    "OSQP_DUAL_INFEASIBLE": Status.DIVERGED,
    "OSQP_DUAL_INFEASIBLE_INACCURATE": Status.DIVERGED,
    "OSQP_MAX_ITER_REACHED": Status.MAX_ITERATIONS,
    "OSQP_TIME_LIMIT_REACHED": Status.MAX_ITERATIONS,
    "OSQP_NON_CVX": Status.NUMERICAL_ERROR,
    "OSQP_SIGINT": Status.FAILED,
    "OSQP_UNSOLVED": Status.FAILED,
}


# q lies in the range of P (both come from [J; sqrt(Lambda)]), so the QP is never unbounded; OSQP's
# default 1e-4 flags the weakly identified directions (scaled eigenvalues ~1e-5) as unbounded.
DUAL_INFEASIBILITY_TOLERANCE = 1e-14


def osqp_status(status_val: int) -> tuple[Status, str]:
    """The shared status for an OSQP ``info.status_val``, and the OSQP status name."""
    import osqp

    try:
        name = osqp.SolverStatus(int(status_val)).name
    except ValueError:
        return Status.FAILED, f"unknown OSQP status {status_val}"
    return OSQP_STATUS.get(name, Status.FAILED), name


@functools.cache
def default_algebra() -> str:
    """OSQP's default linear-algebra back-end, found once: ``osqp.OSQP()`` looks for it on every
    construction by importing each candidate (cuda and mkl before builtin: two failed imports, a
    search of the path each, where only builtin is installed)."""
    import osqp

    return osqp.default_algebra()


@functools.cache
def qp_structure(n: int):
    """The QP's fixed structure in n unknowns, built once per size (a sixth of a paper-size
    setup): P's dense upper-triangle pattern (CSC, unit diagonal, as setup takes it), A = I, and
    the (row, col) of each of P's entries.  OSQP copies them at setup; they are never written."""
    import scipy.sparse as sp

    rows = np.concatenate([np.arange(j + 1) for j in range(n)])
    cols = np.repeat(np.arange(n), np.arange(1, n + 1))
    indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1))])
    P = sp.csc_matrix(((rows == cols).astype(float), rows, indptr), shape=(n, n))
    return P, sp.identity(n, format="csc"), rows, cols


@register
class RegularisedQP(LoopSolver):
    name = "osqp"
    requires = ("osqp",)
    supports_bounds = True
    failure_hint = (
        "osqp solves each linearisation as a QP, up to its max_inner_iterations option and within "
        "any "
        "bounds: compare with `solver='lm'`, which has neither"
    )
    defaults = {
        "max_iterations": 50,
        "xtol": 1e-10,
        "ftol": 1e-12,
        "eps_abs": 1e-10,
        "eps_rel": 1e-10,
        "max_inner_iterations": 20000,
        "polish": True,
    }

    def __init__(self, **options):
        super().__init__(**options)
        check_positive(
            self,
            "max_iterations",
            "xtol",
            "ftol",
            "eps_abs",
            "eps_rel",
            "max_inner_iterations",
            integer=("max_iterations", "max_inner_iterations"),
        )
        check_flags(self, "polish")

    def _setup(self, problem: Problem):
        import osqp

        n, o = problem.n_unknowns, self.options
        P, identity, rows, cols = qp_structure(n)
        infinite = np.full(n, np.inf)
        qp = osqp.OSQP(algebra=default_algebra())
        qp.setup(
            P,
            np.zeros(n),
            identity,
            -infinite,
            infinite,
            verbose=False,
            polishing=self.polishes(problem),
            warm_starting=True,
            eps_abs=o["eps_abs"],
            eps_rel=o["eps_rel"],
            max_iter=int(o["max_inner_iterations"]),
            eps_dual_inf=DUAL_INFEASIBILITY_TOLERANCE,
        )
        return qp, rows, cols

    def polishes(self, problem: Problem) -> bool:
        """Polish (re-solve on the active set) only where a bound can be active."""
        return self.options["polish"] and problem.bounds is not None

    def _stepper(self, problem: Problem, state):
        qp, rows, cols = state
        ridge, n = problem.ridge, problem.n_unknowns
        lower, upper = problem.bounds or (np.full(n, -np.inf), np.full(n, np.inf))
        quiet = (
            contextlib.redirect_stdout(io.StringIO())
            if self.polishes(problem)
            else contextlib.nullcontext()
        )
        inner = {"inner_iterations": [], "polished": 0, "inaccurate": 0}

        def step(x, r, J):
            H = J.T @ J
            H[np.diag_indices_from(H)] += ridge
            diag = H.diagonal()
            s = 1.0 / np.sqrt(np.where(diag > 0, diag, 1.0))
            qp.update(
                q=s * (J.T @ r + ridge * x),
                Px=(H * s[:, None] * s[None, :])[rows, cols],
                l=(lower - x) / s,
                u=(upper - x) / s,
            )
            qp.warm_start(x=np.zeros(n))
            with (
                quiet
            ):  # OSQP 1.1 prints "Polishing not needed ..." on sys.stdout whatever verbose says
                result = qp.solve(raise_error=False)
            status, name = osqp_status(result.info.status_val)
            inner["inner_iterations"].append(int(result.info.iter))
            inner["polished"] += int(result.info.status_polish == 1)
            inner["inaccurate"] += name == "OSQP_SOLVED_INACCURATE"
            if status is not Status.CONVERGED:
                outer = len(inner["inner_iterations"])
                return Step(stop=(status, f"OSQP: {result.info.status} at outer iteration {outer}"))
            return Step(s * result.x)

        def end(outcome: Outcome) -> Outcome:
            scale = np.maximum(1.0, np.abs(outcome.x))
            at_bound = (np.abs(outcome.x - lower) <= 1e-8 * scale) | (
                np.abs(outcome.x - upper) <= 1e-8 * scale
            )
            active = [problem.unknown_names[i] for i in np.flatnonzero(at_bound)]
            if active:
                outcome.message += f"; {len(active)} bound(s) active: {', '.join(active)}"
            outcome.info.update(inner, active_bounds=active)
            return outcome

        return step, end
