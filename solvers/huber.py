"""``huber``: outlier-robust identification (Huber loss) through cvxpy, for false probe triggers.

Each outer iteration (the shared loop, :func:`solvers.base.relinearise`) re-linearises the
residuals at ``x`` and solves the convex problem

    min_d  sum_i huber(r_i + J_i d, M) + 0.5 (x + d)' Lambda (x + d)    (within the box bounds)

then sets ``x += d`` until the step is small.  The threshold ``M`` is fixed or, by default,
1.345 times a robust (MAD) scale of the current residuals, so touches whose probe triggered
falsely enter linearly instead of quadratically.  The default M is re-estimated every outer
iteration, never raised, and held once an update lowers it by less than 1 %: with a ridge a
freely re-estimated M locked the loop into a 2-cycle (M alternating 0.074 / 0.088 mm), and
without the hold M crept down by a factor 0.64 per iteration (34 iterations at 120 touches).
Up to DPP_MAX_RESIDUALS residuals the cvxpy problem is built and compiled once in setup, with
DPP parameters for J, r, x, M and the room to the bounds, and an outer iteration only sets
their values; larger problems are rebuilt from arrays each iteration.  The data are divided by
the residual scale s first (huber(s u, s M) = s^2 huber(u, M)), so the conic solver sees an
O(1) problem however far the fit has converged.

Note the reported ``Result.cost`` is the shared squared cost of the problem, not the Huber
objective this back-end minimises (that one is in ``info["robust_objective"]``).
"""

from __future__ import annotations

import numpy as np

from planecal.models.errors import InputError
from planecal.models.numerics import mad_sigma
from planecal.models.problem import Problem

from .base import Outcome, Solver, Status, Step, check_positive, installed, register, relinearise

HUBER_TUNING = 1.345  # 95 % efficiency under Gaussian noise
SCALE_FLOOR = 1e-3  # the robust scale is at least this fraction of the residual RMS
THRESHOLD_SETTLED = 0.01  # the default M is held once an update lowers it by less than this
DEFAULT_CVXPY_SOLVERS = ("CLARABEL", "ECOS", "OSQP")
# cvxpy 1.9 extracts a quadratic objective's coefficients as a dense (objective variables x
# parameter entries) array, ~(m x m n) here: harmless (mostly untouched memory) up to a few
# thousand residuals, an allocation failure (27 GB) at 12 000.  Above this the step problem is
# rebuilt from arrays each iteration (canonicalisation measured at ~10 % of Clarabel's time).
DPP_MAX_RESIDUALS = 2000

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


def huber_loss(r: np.ndarray, threshold: float) -> np.ndarray:
    """0.5 r^2 inside the threshold, linear beyond it (half of cvxpy's ``huber``)."""
    a = np.abs(r)
    return np.where(a <= threshold, 0.5 * a ** 2, threshold * (a - 0.5 * threshold))


def robust_scale(r: np.ndarray) -> float:
    """:func:`mad_sigma` of the residuals, floored at a fraction of their RMS (1.0 when every
    residual is zero): a scale to divide by."""
    return max(mad_sigma(r), SCALE_FLOOR * float(np.sqrt(np.mean(r ** 2)))) or 1.0


def step_program(cp, data: dict, ridge: np.ndarray, bounded: dict):
    """The scaled step problem over d' = d / s and its variable; ``data`` holds J, r / s, M / s,
    x / s and the room (bound - x) / s on the bounded unknowns, as cvxpy Parameters or arrays.
    The Huber loss is written as its split 0.5 huber(u) = min over u = w + v of 0.5 w^2 + M |v|
    (inlier part w, outlier part v), which keeps cvxpy's DPP compilation sparse."""
    m, n = data["J"].shape
    d, inlier, outlier = cp.Variable(n, name="d"), cp.Variable(m, name="w"), cp.Variable(m, name="v")
    objective = 0.5 * cp.sum_squares(inlier) + data["M"] * cp.norm1(outlier)
    if np.any(ridge > 0):
        objective = objective + 0.5 * cp.sum_squares(cp.multiply(np.sqrt(ridge), data["x"] + d))
    constraints = [data["J"] @ d + data["r"] == inlier + outlier]
    constraints += [d[idx] >= data[side] if side == "lower" else d[idx] <= data[side] for side, idx in bounded.items()]
    return cp.Problem(cp.Minimize(objective), constraints), d


@register
class Huber(Solver):
    name = "huber"
    requires = ("cvxpy",)
    failure_hint = ("huber down-weights large residuals: when it fails, many residuals are large, so the data or the "
                    "planes file, not a few false triggers, are at fault")
    supports_bounds = True
    supports_unknown_planes = True
    defaults = {"threshold": None, "solver": None, "max_iterations": 50, "xtol": 1e-9}

    def __init__(self, **options):
        """Check the options; the cvxpy solver name only where cvxpy is installed (without it the
        back-end is listed as unavailable, and constructing it, as loading a config does, must
        not fail)."""
        super().__init__(**options)
        o = self.options
        check_positive(self, "max_iterations", "xtol", *(() if o["threshold"] is None else ("threshold",)),
                       integer=("max_iterations",))
        if installed(type(self)):
            o["solver"] = self._cvxpy_solver(o["solver"])

    @staticmethod
    def _cvxpy_solver(name: str | None) -> str:
        """The installed cvxpy solver ``name``, or the first installed of DEFAULT_CVXPY_SOLVERS."""
        import cvxpy as cp

        choices = cp.installed_solvers()
        if name is None:
            found = [s for s in DEFAULT_CVXPY_SOLVERS if s in choices]
            if not found:
                raise InputError(f"none of {', '.join(DEFAULT_CVXPY_SOLVERS)} is installed for cvxpy; "
                                 f"name one of {', '.join(choices)}", field="huber.solver")
            return found[0]
        if name not in choices:
            raise InputError(f"cvxpy solver {name!r} is not installed (installed: {', '.join(choices)})",
                             field="huber.solver")
        return name

    def _setup(self, problem: Problem) -> dict:
        """Up to DPP_MAX_RESIDUALS residuals: the step problem with cvxpy Parameters, built and
        compiled once; beyond, it is rebuilt from arrays each iteration (see DPP_MAX_RESIDUALS)."""
        import cvxpy as cp

        m, n = problem.n_residuals, problem.n_unknowns
        bounded = {side: np.flatnonzero(np.isfinite(bound)) for side, bound in
                   zip(("lower", "upper"), problem.bounds or ())}
        state = {"bounded": {side: idx for side, idx in bounded.items() if len(idx)}, "program": None}
        if m <= DPP_MAX_RESIDUALS:
            shapes = {"J": (m, n), "r": m, **({"x": n} if np.any(problem.ridge > 0) else {}),
                      **{side: len(idx) for side, idx in state["bounded"].items()}}
            params = {key: cp.Parameter(shape, name=key) for key, shape in shapes.items()}
            params["M"] = cp.Parameter(nonneg=True, name="M")
            state["params"] = params
            state["program"], state["d"] = step_program(cp, params, problem.ridge, state["bounded"])
            state["program"].get_problem_data(self.options["solver"], canon_backend="COO")  # compile once
        return state

    def _step(self, problem: Problem, state: dict, data: dict) -> tuple[str, np.ndarray | None]:
        """Solve the step problem for ``data``: cvxpy's status (with the error for a solver
        error) and d' = d / s."""
        import cvxpy as cp

        if state["program"] is not None:
            program, d = state["program"], state["d"]
            for key, param in state["params"].items():
                param.value = data[key]
        else:
            program, d = step_program(cp, data, problem.ridge, state["bounded"])
        try:
            program.solve(solver=self.options["solver"], canon_backend="COO" if state["program"] is not None else None)
        except cp.error.SolverError as err:
            return f"solver_error: {err}", None
        return program.status, d.value

    def _solve(self, problem: Problem, state: dict) -> Outcome:
        o = self.options
        threshold, settled, robust, inner = np.inf, False, [], []

        def step(x, r, J):
            nonlocal threshold, settled
            s = robust_scale(r)
            if o["threshold"] is not None:
                threshold = o["threshold"]
            elif not settled:
                estimate = min(threshold, HUBER_TUNING * s)
                settled, threshold = estimate >= (1 - THRESHOLD_SETTLED) * threshold, estimate
            robust.append(float(huber_loss(r, threshold).sum() + 0.5 * x @ (problem.ridge * x)))
            # every |r_i| / s <= sqrt(m) / SCALE_FLOOR: a larger scaled threshold changes nothing but
            # the conic solver's conditioning (a fixed 1e6 mm over s = 1e-11 mm broke Clarabel)
            scaled_threshold = min(threshold / s, 10 * np.sqrt(len(r)) / SCALE_FLOOR)
            bounds = dict(zip(("lower", "upper"), problem.bounds or ()))
            data = {"J": J, "r": r / s, "M": scaled_threshold, "x": x / s,
                    **{side: (bounds[side][idx] - x[idx]) / s for side, idx in state["bounded"].items()}}
            status, scaled_step = self._step(problem, state, data)
            inner.append(status)
            stop = cvxpy_status(status.split(":")[0])
            if stop is not None:
                return Step(stop=(stop, f"cvxpy/{o['solver']} returned {status!r} at iteration {len(inner)}"))
            return Step(s * scaled_step)

        outcome = relinearise(problem, step, max_iterations=o["max_iterations"], xtol=o["xtol"], ftol=0.0)
        if outcome.status is Status.CONVERGED:
            outcome.message += f" after {outcome.iterations} iterations (threshold {threshold:.3g})"
        outcome.info.update({"robust_objective": robust, "inner_status": inner, "threshold": threshold,
                             "cvxpy_solver": o["solver"], "dpp": state["program"] is not None})
        return outcome
