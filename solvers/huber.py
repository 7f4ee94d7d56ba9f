"""``huber``: outlier-robust identification (Huber loss) through cvxpy, for false probe triggers.

Each outer iteration re-linearises the residuals at ``x`` and solves the convex problem

    min_d  sum_i huber(r_i + J_i d, M) + 0.5 (x + d)' Lambda (x + d)    (within the box bounds)

then sets ``x += d`` until the step is small.  The threshold ``M`` is fixed or, by default,
1.345 times a robust (MAD) scale of the current residuals, so touches whose probe triggered
falsely enter linearly instead of quadratically.  The cvxpy problem is built once, with DPP
parameters for J, r, x, M and the room to the bounds; an outer iteration only sets their
values.  The data are divided by the residual scale s first (huber(s u, s M) = s^2 huber(u, M)),
so the conic solver sees an O(1) problem however far the fit has converged.

Note the reported ``Result.cost`` is the shared squared cost of the problem, not the Huber
objective this back-end minimises (that one is in ``info["robust_objective"]``).
"""

from __future__ import annotations

import numpy as np
import scipy.special

from models.errors import InputError
from models.problem import Problem

from .base import Outcome, Solver, Status, register

HUBER_TUNING = 1.345  # 95 % efficiency under Gaussian noise
MAD_TO_SIGMA = 1.4826  # MAD of a normal sample / its standard deviation
SCALE_FLOOR = 1e-3  # the robust scale is at least this fraction of the residual RMS
DEFAULT_CVXPY_SOLVERS = ("CLARABEL", "ECOS", "OSQP")

# cvxpy's problem.status -> the shared Status that ends the outer loop; None: the step is usable.
CVXPY_STATUS = {
    "optimal": None,
    "optimal_inaccurate": None,
    "infeasible": Status.INFEASIBLE,
    "infeasible_inaccurate": Status.INFEASIBLE,
    "unbounded": Status.DIVERGED,
    "unbounded_inaccurate": Status.DIVERGED,
    "infeasible_or_unbounded": Status.INFEASIBLE,
    "user_limit": Status.MAX_ITERATIONS,
    "solver_error": Status.NUMERICAL_ERROR,
}


def cvxpy_status(status: str) -> Status | None:
    """The shared Status for a cvxpy status string (None: a usable solution); unknown: FAILED."""
    return CVXPY_STATUS.get(status, Status.FAILED)


def robust_scale(r: np.ndarray) -> float:
    """MAD estimate of the residuals' standard deviation, floored at a fraction of their RMS
    (1.0 when every residual is zero)."""
    mad = MAD_TO_SIGMA * float(np.median(np.abs(r - np.median(r))))
    return max(mad, SCALE_FLOOR * float(np.sqrt(np.mean(r ** 2)))) or 1.0


@register
class Huber(Solver):
    name = "huber"
    requires = ("cvxpy",)
    supports_bounds = True
    supports_unknown_planes = True
    defaults = {"threshold": None, "solver": None, "max_iterations": 50, "xtol": 1e-9}

    def __init__(self, **options):
        super().__init__(**options)
        import cvxpy as cp

        o = self.options
        installed = cp.installed_solvers()
        if o["solver"] is None:
            choices = [s for s in DEFAULT_CVXPY_SOLVERS if s in installed]
            if not choices:
                raise InputError(f"none of {', '.join(DEFAULT_CVXPY_SOLVERS)} is installed for cvxpy; "
                                 f"name one of {', '.join(installed)}", field="solver")
            o["solver"] = choices[0]
        elif o["solver"] not in installed:
            raise InputError(f"cvxpy solver {o['solver']!r} is not installed (installed: "
                             f"{', '.join(installed)})", field="solver")
        if o["threshold"] is not None and not (np.isfinite(o["threshold"]) and o["threshold"] > 0):
            raise InputError(f"threshold must be a positive number or None, got {o['threshold']!r}",
                             field="threshold")
        if not (isinstance(o["max_iterations"], int) and o["max_iterations"] >= 1):
            raise InputError(f"max_iterations must be a positive integer, got {o['max_iterations']!r}",
                             field="max_iterations")
        if not (np.isfinite(o["xtol"]) and o["xtol"] > 0):
            raise InputError(f"xtol must be positive, got {o['xtol']!r}", field="xtol")

    def _setup(self, problem: Problem) -> dict:
        """The scaled DPP problem: variable d' = d / s; parameters J, r / s, x / s, M / s and the
        room (bound - x) / s on the unknowns with a finite bound."""
        import cvxpy as cp

        m, n = problem.n_residuals, problem.n_unknowns
        p = {"J": cp.Parameter((m, n), name="J"), "r": cp.Parameter(m, name="r"),
             "M": cp.Parameter(nonneg=True, name="M")}
        d = cp.Variable(n, name="d")
        objective = 0.5 * cp.sum(cp.huber(p["J"] @ d + p["r"], p["M"]))
        if np.any(problem.ridge > 0):
            p["x"] = cp.Parameter(n, name="x")
            objective = objective + 0.5 * cp.sum_squares(cp.multiply(np.sqrt(problem.ridge), p["x"] + d))
        constraints, bounded = [], {}
        for side, bound in (("lower", problem.lower), ("upper", problem.upper)):
            idx = np.flatnonzero(np.isfinite(bound)) if bound is not None else np.zeros(0, int)
            if len(idx):
                bounded[side] = idx
                p[side] = cp.Parameter(len(idx), name=f"room_{side}")
                constraints.append(d[idx] >= p[side] if side == "lower" else d[idx] <= p[side])
        program = cp.Problem(cp.Minimize(objective), constraints)
        program.get_problem_data(self.options["solver"])  # compile the DPP map once, here
        return {"program": program, "d": d, "params": p, "bounded": bounded}

    def _solve(self, problem: Problem, state: dict) -> Outcome:
        import cvxpy as cp

        o, p, program = self.options, state["params"], state["program"]
        x = problem.x0.copy()
        history, robust, inner = [problem.cost(x)], [], []

        def outcome(status, message, iterations, threshold=np.nan):
            return Outcome(x, status, message, iterations, history,
                           {"robust_objective": robust, "inner_status": inner, "threshold": threshold,
                            "cvxpy_solver": o["solver"]})

        for iteration in range(1, o["max_iterations"] + 1):
            r, J = problem.residual_jacobian(x)
            if not (np.all(np.isfinite(r)) and np.all(np.isfinite(J))):
                return outcome(Status.NUMERICAL_ERROR, f"non-finite residuals at iteration {iteration}",
                               iteration - 1)
            s = robust_scale(r)
            threshold = o["threshold"] if o["threshold"] is not None else HUBER_TUNING * s
            robust.append(float(scipy.special.huber(threshold, r).sum() + 0.5 * x @ (problem.ridge * x)))
            p["J"].value, p["r"].value, p["M"].value = J, r / s, threshold / s
            if "x" in p:
                p["x"].value = x / s
            for side, idx in state["bounded"].items():
                p[side].value = (getattr(problem, side)[idx] - x[idx]) / s
            try:
                program.solve(solver=o["solver"])
                status = program.status
            except cp.error.SolverError as err:
                status = "solver_error"
                inner.append(f"{status}: {err}")
            else:
                inner.append(status)
            stop = cvxpy_status(status)
            if stop is not None:
                return outcome(stop, f"cvxpy/{o['solver']} returned {status!r} at iteration {iteration}",
                               iteration - 1, threshold)
            step = s * state["d"].value
            x = x + step
            history.append(problem.cost(x))
            if np.linalg.norm(step) <= o["xtol"] * (o["xtol"] + np.linalg.norm(x)):
                return outcome(Status.CONVERGED, f"step below xtol after {iteration} iterations "
                               f"(threshold {threshold:.3g})", iteration, threshold)
        return outcome(Status.MAX_ITERATIONS, f"no convergence in {o['max_iterations']} iterations",
                       o["max_iterations"], threshold)
