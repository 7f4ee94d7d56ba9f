"""Levenberg–Marquardt on the nonlinear residuals: the default back-end for users.

The fast path (``method="normal-equations"``) is an LM loop on column-scaled normal equations
``(J'J + Lambda + mu D) h = -(J'r + Lambda x)`` with ``D = diag(J'J + Lambda)``, solved by
Cholesky, with Nielsen's gain-ratio damping update, falling back to a least-squares solve of the
stacked system where the scaled system is too ill-conditioned.  Both come from the problem's
chunked factor (:meth:`Problem.factor`), so a linearisation costs one Jacobian pass and holds no
tall Jacobian.  The damped trial loop is this back-end's own (a rejected trial re-solves from the
same linearisation with more damping); its stops come from the shared table.
``method="minpack"`` runs SciPy's MINPACK ``lmder`` on ``[r; sqrt(Lambda) x]`` for comparison.
"""

from __future__ import annotations

import time

import numpy as np

from planecal.models.build import batch_pass, fits_batch_pass
from planecal.models.numerics import cholesky, cholesky_solve, condition_exceeds, lstsq_gelsy
from planecal.models.problem import Problem

from .base import (
    Outcome,
    Result,
    Solver,
    Status,
    UnsupportedProblemError,
    check_choice,
    check_positive,
    finish_batch,
    register,
    termination,
)

METHODS = ("normal-equations", "minpack")
CHOLESKY_CONDITION_LIMIT = 1e10  # above this, normal equations lose too many digits: use lstsq

# scipy.optimize.least_squares(method="lm") reports MINPACK lmder's info translated to its
# ``status`` (lmder info in brackets); one table maps it onto the shared enum.
MINPACK_STATUS = {
    -2: (Status.FAILED, "stopped by a callback"),
    -1: (Status.FAILED, "improper input parameters (lmder info 0)"),
    0: (Status.MAX_ITERATIONS, "function evaluation limit reached (lmder info 5)"),
    1: termination("gtol", "lmder info 4"),
    2: termination("ftol", "lmder info 1"),
    3: termination("xtol", "lmder info 2"),
    4: (Status.CONVERGED, "ftol and xtol both satisfied (lmder info 3)"),
}


def minpack_status(code: int) -> tuple[Status, str]:
    """The shared status and message for a least_squares(method="lm") status code."""
    return MINPACK_STATUS.get(int(code), (Status.FAILED, f"unknown MINPACK status {code}"))


class Linearisation:
    """The scaled normal equations at one point (one pass over the touches serves every trial
    step from it); the R factor there is asked of the problem only for the lstsq fallback."""

    def __init__(self, problem: Problem, x, ridge):
        self.problem, self.x, self.ridge = problem, x, ridge
        self.factor = problem.factor(x)
        self.A = self.factor.gram.copy()
        self.A[np.diag_indices_from(self.A)] += ridge
        self.g = self.factor.gradient + ridge * x
        # the cost's rounding: each tip, hence residual, carries about
        # n_joints eps reach of it, so F = |r|^2 / 2 is known to n_joints
        # eps reach sum|r|; a smaller predicted reduction is noise
        r = problem.residual(x)
        self.rounding = float(
            problem.robot.n_joints * np.finfo(float).eps * problem.reach * np.abs(r).sum()
        )
        diag = self.A.diagonal()
        self.s = 1.0 / np.sqrt(np.where(diag > 0, diag, 1.0))
        self.scaled = self.A * self.s[:, None] * self.s[None, :]

    def gradient_cosine(self) -> float:
        """Largest |cosine| between the augmented residual and an augmented Jacobian column."""
        norm_r = np.sqrt(self.factor.rss + self.x @ (self.ridge * self.x))
        return float(np.max(np.abs(self.g) * self.s) / norm_r) if norm_r > 0 else 0.0

    def step(self, mu) -> tuple[np.ndarray, float, bool]:
        """LM step h, its predicted cost reduction, and whether the lstsq fallback solved it."""
        s, n = self.s, len(self.x)
        M = self.scaled.copy()
        M[np.diag_indices_from(M)] += mu
        factor = cholesky(M)
        fallback = factor is None or condition_exceeds(M, factor, CHOLESKY_CONDITION_LIMIT)
        if not fallback:
            z = cholesky_solve(factor, -s * self.g)
        else:  # |J h + r| = |R h + z| up to a constant: the small triangle stands for J
            root_ridge, factor = np.sqrt(self.ridge), self.problem.factor(self.x, triangular=True)
            stacked = np.vstack([factor.R * s, np.diag(root_ridge * s), np.sqrt(mu) * np.eye(n)])
            rhs = -np.concatenate([factor.z, root_ridge * self.x, np.zeros(n)])
            z = lstsq_gelsy(stacked, rhs)
        return s * z, 0.5 * float(z @ (mu * z - s * self.g)), fallback


@register
class LevenbergMarquardt(Solver):
    """Levenberg-Marquardt.  ``max_iterations`` counts accepted and rejected trial steps of the
    own loop; with ``method="minpack"`` it caps MINPACK's Jacobian evaluations (``max_nfev``)."""

    name = "lm"
    supports_bounds = False
    supports_batch = batch_is_lone = True
    defaults = {
        "max_iterations": 100,
        "ftol": 1e-12,
        "xtol": 1e-10,
        "gtol": 1e-10,
        "method": "normal-equations",
        "initial_damping": 1e-9,
    }

    def __init__(self, **options):
        super().__init__(**options)
        check_positive(
            self,
            "max_iterations",
            "ftol",
            "xtol",
            "gtol",
            "initial_damping",
            integer=("max_iterations",),
        )
        check_choice(self, "method", METHODS)

    def _solve(self, problem: Problem, state) -> Outcome:
        if self.options["method"] == "minpack":
            return self._solve_minpack(problem)
        loop = self._normal_equations(problem)
        try:
            x, jacobian = next(loop)
            while True:
                if jacobian:
                    problem.factor(x)
                else:
                    problem.residual(x)
                x, jacobian = loop.send(None)
        except StopIteration as end:
            return end.value

    def solve_batch(self, problems: list[Problem]) -> list[Result]:
        """Solve ``problems`` in lockstep: each round one kinematics pass evaluates the next point
        of every problem that the pass takes (:func:`~planecal.models.build.batch_pass`; the
        others are solved alone), and each problem's loop runs as it does alone, so every Result
        is bit for bit its lone solve's, with an equal share of the batch's time."""
        lockstep = self.options["method"] == "normal-equations"
        together = [
            b for b, p in enumerate(problems) if lockstep and fits_batch_pass(p, problems[0].robot)
        ]
        if len(together) < 2:
            return [self.solve(problem) for problem in problems]
        results = {b: self.solve(p) for b, p in enumerate(problems) if b not in together}
        batch = [problems[b] for b in together]
        for problem in batch:
            reason = self.unsupported_reason(problem)
            if reason:
                raise UnsupportedProblemError(reason)
        start = time.perf_counter()
        loops = [self._normal_equations(problem) for problem in batch]
        due, outcomes = {b: next(loop) for b, loop in enumerate(loops)}, [None] * len(batch)
        while due:
            for jacobian in (True, False):
                pending = [
                    b for b, (x, j) in due.items() if j == jacobian and not batch[b].evaluated(x, j)
                ]
                if pending:
                    batch_pass([batch[b] for b in pending], [due[b][0] for b in pending], jacobian)
            for b in list(due):
                try:
                    due[b] = loops[b].send(None)
                except StopIteration as end:
                    outcomes[b] = end.value
                    del due[b]
        solved = finish_batch(self, batch, outcomes, 0.0, time.perf_counter() - start)
        results.update(zip(together, solved))
        return [results[b] for b in range(len(problems))]

    def _normal_equations(self, problem: Problem):
        """The LM loop, as a generator that yields each point ``(x, jacobian)`` where it needs the
        factor (``jacobian``) or the residual before it asks the problem for them, and returns
        the Outcome.  A trial point's Jacobian is evaluated with its residual (and reused once
        the step is accepted) unless the trial follows a rejection or the model predicts a
        negligible reduction; then the residual alone decides.  ``history``: the start cost and
        the current cost after every iteration (rejected trials repeat it)."""
        o, ridge = self.options, problem.ridge
        x = problem.x0
        yield x, True
        here = Linearisation(problem, x, ridge)
        F = problem.cost(x, residual=problem.residual(x))
        history, iterations, jacobians, fallbacks = [F], 0, 1, 0
        mu, nu = o["initial_damping"], 2.0
        status, message = termination("max_iterations", iterations=o["max_iterations"])
        accepted = True
        while iterations < o["max_iterations"]:
            if F == 0.0 or here.gradient_cosine() <= o["gtol"]:
                status, message = termination("gtol")
                break
            h, predicted, fallback = here.step(mu)
            fallbacks += fallback
            if np.linalg.norm(h) <= o["xtol"] * (np.linalg.norm(x) + o["xtol"]):
                if accepted or mu <= 1.0:  # a tiny step that the damping does not dominate
                    status, message = termination("xtol")
                else:
                    status, message = termination("damping", damping=mu)
                break
            x_new = x + h
            # the Jacobian comes with the residual unless this trial is likely rejected or the last
            negligible = max(o["ftol"] * F, here.rounding)
            with_jacobian = accepted and predicted > negligible
            yield x_new, with_jacobian  # then kept by the problem, the factor with its residual
            r_new = problem.residual(x_new)
            iterations += 1
            jacobians += with_jacobian
            F_new = problem.cost(x_new, residual=r_new) if np.all(np.isfinite(r_new)) else np.inf
            # the model predicts under ftol or under the cost's rounding: x is optimal to that, and
            # a rise of the cost there is the rounding of F (above ftol F at the noise floor)
            if predicted <= negligible and (
                abs(F - F_new) <= negligible or (accepted and F_new >= F)
            ):
                x, F = (x_new, F_new) if F_new < F else (x, F)
                history.append(F)
                status, message = termination(
                    "ftol",
                    "the cost is at its rounding level" if here.rounding > o["ftol"] * F else None,
                )
                break
            rho = (F - F_new) / predicted if predicted > 0 else -np.inf
            accepted = rho > 0
            if accepted:
                jacobians += not with_jacobian
                x, F = x_new, F_new
                here = Linearisation(problem, x, ridge)
                mu *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
            else:
                mu *= nu
                nu *= 2.0
            history.append(F)
        info = {
            "evaluations": iterations + 1,
            "jacobians": jacobians,
            "lstsq_fallbacks": int(fallbacks),
            "damping": mu,
        }
        return Outcome(x, status, message, iterations, history, info)

    def _solve_minpack(self, problem: Problem) -> Outcome:
        from scipy.optimize import least_squares

        o = self.options
        root_ridge = np.sqrt(problem.ridge)
        history = []

        def residual(x):
            return np.concatenate([problem.residual(x), root_ridge * x])

        def jacobian(x):
            r, J = problem.residual_jacobian(x)
            history.append(problem.cost(x, residual=r))
            return np.vstack([J, np.diag(root_ridge)])

        result = least_squares(
            residual,
            problem.x0,
            jac=jacobian,
            method="lm",
            x_scale="jac",
            ftol=o["ftol"],
            xtol=o["xtol"],
            gtol=o["gtol"],
            max_nfev=o["max_iterations"] + 1,
        )
        status, message = minpack_status(result.status)
        # history: the cost at each MINPACK iteration's Jacobian, then at the returned point
        return Outcome(
            result.x,
            status,
            message,
            int(result.njev),
            history,
            {"evaluations": int(result.nfev), "minpack_status": int(result.status)},
        )
