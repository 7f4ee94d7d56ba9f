"""``huber``: outlier-robust identification (Huber loss), for false probe triggers.

Each outer iteration of the shared loop (:func:`solvers.base.relinearise`) re-linearises at ``x``
and solves the convex step problem ``min_d phi(d) = sum_i huber(r_i + J_i d, M) + 0.5 (x + d)'
Lambda (x + d)`` (within the box bounds) exactly, by the finite Newton method (:func:`huber_step`),
so touches whose probe triggered falsely enter linearly instead of quadratically, at a cost linear
in the touches.  The threshold ``M`` is fixed or, by default, 1.345 robust (MAD) sigmas of the
residuals, corrected for the fit's degrees of freedom (:func:`fit_deflation`: a fit's residuals
understate the noise); it is re-estimated every outer iteration, never raised, and held once an
update lowers it by less than 1 % (a freely re-estimated M can cycle or creep down).

``Result.cost`` is the problem's shared squared cost, not the Huber objective this back-end
minimises (that one is in ``info["robust_objective"]``).
"""

from __future__ import annotations

import numpy as np

from planecal.models.errors import InputError
from planecal.models.numerics import cholesky, cholesky_solve, lstsq_gelsy, mad_sigma
from planecal.models.problem import Problem

from .base import LoopSolver, Outcome, Status, Step, check_positive, installed, register

HUBER_TUNING = 1.345  # 95 % efficiency under Gaussian noise
SCALE_FLOOR = 1e-3  # the robust scale is at least this fraction of the residual RMS
THRESHOLD_SETTLED = 0.01  # the default M is held once an update lowers it by less than this
DEFAULT_CVXPY_SOLVERS = ("CLARABEL", "ECOS", "OSQP")
# phi is piecewise quadratic with finitely many pieces and every
# Newton iteration lowers it, so the method ends; on these problems it
# takes 2-6 iterations (each residual crossing +-M costs at most one)
MAX_NEWTON_ITERATIONS = 100
NEWTON_LIMIT = f"no exact step in {MAX_NEWTON_ITERATIONS} Newton iterations"
NEWTON_SINGULAR = (
    "no exact step: the inliers' Hessian is singular (fewer inliers than the unknowns need) and "
    "no outlier can be moved into the threshold along its null space"
)
SINGULAR = "singular"  # the status of a least-squares direction on a singular Hessian
# rows of J per block of the inliers' Gram matrix: a block stays in cache while it is folded
GRAM_ROWS = 4096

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


# the finite Newton method's own stops, before any cvxpy status
NEWTON_STATUS = {NEWTON_LIMIT: Status.MAX_ITERATIONS, NEWTON_SINGULAR: Status.NUMERICAL_ERROR}


def cvxpy_status(status: str) -> Status | None:
    """The shared Status for a cvxpy status string (None: a usable solution); unknown: FAILED."""
    return CVXPY_STATUS.get(status, Status.FAILED)


def huber_loss(r: np.ndarray, threshold: float) -> np.ndarray:
    """0.5 r^2 inside the threshold, linear beyond it (half of cvxpy's ``huber``)."""
    a = np.abs(r)
    return np.where(a <= threshold, 0.5 * a**2, threshold * (a - 0.5 * threshold))


def robust_scale(r: np.ndarray) -> float:
    """:func:`mad_sigma` of the residuals, floored at a fraction of their RMS (1.0 when every
    residual is zero): a scale to divide by."""
    return max(mad_sigma(r), SCALE_FLOOR * float(np.sqrt(np.mean(r**2)))) or 1.0


def fit_deflation(J: np.ndarray, ridge: np.ndarray) -> float:
    """sqrt(m / E(r'r / sigma^2)), the factor by which the m residuals of a fit understate their
    noise: r = (I - A) e with A = J (J'J + Lambda)^-1 J', so E r'r = sigma^2 trace((I - A)^2), m - n
    for the n unknowns of a fit without a ridge (more with one, which fits less of the noise).
    inf where that is 0: no residual is left to judge an outlier by."""
    m, n = J.shape
    if ridge.any():
        gram = J.T @ J
        B = np.linalg.solve(
            gram + np.diag(ridge), gram
        )  # A's nonzero spectrum, as (J'J + Lambda)^-1 J'J
        free = m - 2.0 * np.trace(B) + float(np.sum(B * B.T))
    else:
        free = float(m - n)
    return float(np.sqrt(m / free)) if free > 0 else np.inf


def line_minimum(u: np.ndarray, v: np.ndarray, threshold: float, c0: float, c1: float) -> float:
    """The t in [0, 1] minimising sum_i huber(u_i + t v_i) + c0 t + c1 t^2 / 2 (convex, piecewise
    quadratic): its derivative is piecewise linear in t, its slope changing by +-v_i^2 where
    u_i + t v_i enters or leaves [-M, M]; walk the sorted crossings to where it turns positive.
    The crossings in [0, 1] are few (none at the last Newton iteration), so after the vectorised
    search for them the walk is a Python loop: numpy calls on arrays of a few entries cost more
    than the arithmetic, which the loop does in the same order (sums as cumsum adds)."""
    derivative = float(v @ np.clip(u, -threshold, threshold)) + c0
    if derivative >= 0:
        return 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        to_upper, to_lower = (threshold - u) / v, (-threshold - u) / v
    rising = v > 0  # rising: enters at -M, leaves at +M; falling: the other way round
    enter, leave = np.where(rising, to_lower, to_upper), np.where(rising, to_upper, to_lower)
    # inliers on (0, t) just after 0: strictly inside, or on the boundary and entering
    entering, leaving = (enter >= 0) & (enter <= 1), (leave > 0) & (leave <= 1)
    crossings = enter[entering].tolist() + leave[leaving].tolist()
    changes = (v[entering] ** 2).tolist() + (-(v[leaving] ** 2)).tolist()
    order = sorted(
        range(len(crossings)), key=crossings.__getitem__
    )  # stable, as the crossings came
    times, changes = [crossings[i] for i in order] + [1.0], [changes[i] for i in order]
    inside = v[np.abs(u) < threshold]
    base = float(inside @ inside) + c1
    start, before, changed, elapsed = 0.0, derivative, 0.0, 0.0
    for k, end in enumerate(times):  # on (start, end) the slope is the base plus the changes so far
        slope = changed + base
        elapsed = slope * (end - start) if k == 0 else elapsed + slope * (end - start)
        at = derivative + elapsed  # the derivative at end
        if at >= 0 or k == len(changes):
            break
        changed = changes[k] if k == 0 else changed + changes[k]
        start, before = end, at
    if at < 0:
        return 1.0
    return float(min(start - np.float64(before) / slope, 1.0))


def sides(u: np.ndarray, threshold: float) -> np.ndarray:
    """Which piece of the Huber loss each residual is on: 0 inside [-M, M], else its sign."""
    return np.where(np.abs(u) <= threshold, 0, np.sign(u)).astype(np.int8)


def inlier_gram(J: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """J_A' J_A for the rows A where ``inside``, folded GRAM_ROWS rows at a time: no copy of the
    inliers' rows is made, and each block is gathered and multiplied while it is in cache (a copy
    of a tall J's inlier rows, and a product over it, would run out of cache)."""
    gram = np.zeros((J.shape[1], J.shape[1]))
    for lo in range(0, len(J), GRAM_ROWS):
        block = J[lo : lo + GRAM_ROWS][inside[lo : lo + GRAM_ROWS]]
        gram += block.T @ block
    return gram


def in_range(
    H: np.ndarray, g: np.ndarray, delta: np.ndarray, J: np.ndarray, threshold: float
) -> bool:
    """Whether g lies in the range of a singular H, given delta = -H^+ g: H delta + g (g's part in
    H's null space) is zero to the rounding of g's sums (N eps M sum_i |J_ij|, a length-N dot
    product's error bound) and of H delta."""
    eps = np.finfo(float).eps
    rounding = len(J) * eps * threshold * np.abs(J).sum(axis=0) + len(g) * eps * (
        np.abs(H) @ np.abs(delta)
    )
    return bool(np.all(np.abs(H @ delta + g) <= rounding))


def to_the_band(
    J: np.ndarray, u: np.ndarray, side: np.ndarray, threshold: float, descent: np.ndarray
):
    """``descent`` (a direction in the null space of the inliers' Hessian, along which phi falls
    linearly on the current piece) scaled so that every outlier it moves towards [-M, M] has reached
    it at t = 1, with J times it; None where it moves none (phi cannot then fall along it)."""
    v = J @ descent
    inward = (side != 0) & (side * v < 0)
    if not inward.any():
        return None
    scale = float(np.max((np.abs(u[inward]) - threshold) / np.abs(v[inward])))
    return descent * scale, v * scale


def huber_step(
    J: np.ndarray, r: np.ndarray, threshold: float, ridge: np.ndarray, x: np.ndarray, direction
) -> tuple[np.ndarray | None, int, str]:
    """The exact minimiser d of sum_i huber(r_i + J_i d, M) + 0.5 (x + d)' Lambda (x + d) by the
    finite Newton method for Huber regression: phi is piecewise quadratic, one piece per split of
    the residuals into inliers A (|u_i| <= M) and outliers of either sign; on the current piece the
    minimiser solves ``(J_A' J_A + Lambda) Delta = -grad phi``, an exact line search along Delta
    finds phi's minimum on the segment, and once a step crosses no piece boundary it is the solution
    (each iteration: a product with J and an update of J_A' J_A by the residuals that changed sides;
    with box bounds Delta is the piece's bounded minimiser, a small QP in the n unknowns that cvxpy
    solves).  Returns d, the Newton iterations taken and the status of the last direction
    ("optimal", SINGULAR) or why it stopped.  ``direction(H, g, d)`` returns the minimiser of the
    piece's quadratic 0.5 D' H D + g' D (within the bounds, given the step d so far) and a
    cvxpy-style status, or SINGULAR for a least-squares direction on a singular H.  That direction
    minimises the piece's quadratic only where g lies in H's range.  Where g has a part in H's null
    space (fewer inliers than the unknowns need, as with few touches per unknown: outliers pull
    along a direction no inlier constrains) phi falls linearly along that part, -(H Delta + g),
    until outliers reach the band: the iteration moves there (:func:`to_the_band`, an exact line
    search along it), each such move adds inliers, and the Newton iterations go on from the new
    piece; NEWTON_SINGULAR only where that part moves no outlier inwards."""
    d, u = np.zeros(len(x)), r.copy()
    side = sides(u, threshold)
    H = inlier_gram(J, side == 0) + np.diag(ridge)
    for iteration in range(1, MAX_NEWTON_ITERATIONS + 1):
        prior = ridge * (x + d)
        g = J.T @ np.clip(u, -threshold, threshold) + prior
        delta, status = direction(H, g, d)
        if delta is None:
            return None, iteration, status
        exact = status != SINGULAR or in_range(H, g, delta, J, threshold)
        if exact:
            v = J @ delta
        else:
            move = to_the_band(J, u, side, threshold, -(H @ delta + g))
            if move is None:
                return None, iteration, NEWTON_SINGULAR
            delta, v = move
        t = line_minimum(u, v, threshold, float(delta @ prior), float(delta @ (ridge * delta)))
        d, u = d + t * delta, u + t * v
        new_side = sides(u, threshold)
        changed = np.flatnonzero(new_side != side)
        if exact and (
            not len(changed) or t == 0.0
        ):  # no piece boundary crossed: the piece's minimiser is phi's
            return d, iteration, status
        if not len(
            changed
        ):  # a move to the band that lowered phi by nothing crosses no boundary either
            return None, iteration, NEWTON_SINGULAR
        rows = J[changed]
        moved = rows * np.where(new_side[changed] == 0, 1.0, 0.0)[:, None]
        gone = rows * np.where(side[changed] == 0, 1.0, 0.0)[:, None]
        H += moved.T @ moved - gone.T @ gone
        side = new_side
    return None, MAX_NEWTON_ITERATIONS, NEWTON_LIMIT


def unbounded_direction(H: np.ndarray, g: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, str]:
    """-H^-1 g by Cholesky; where H is singular (too few inliers for the
    unknowns, no ridge), the least-squares solution, with the status
    SINGULAR (:func:`huber_step` judges whether it is a step)."""
    factor = cholesky(H)
    if factor is None:
        return lstsq_gelsy(H, -g), SINGULAR
    return cholesky_solve(factor, -g), "optimal"


def box_program(cp, n: int, bounded: dict):
    """The piece's quadratic over the box as a cvxpy problem with Parameters: ``root`` (R with
    H = R'R), ``g`` and, per bounded side, the room from the step so far to the bound."""
    delta = cp.Variable(n, name="delta")
    params = {
        "root": cp.Parameter((n, n), name="root"),
        "g": cp.Parameter(n, name="g"),
        **{side: cp.Parameter(len(idx), name=side) for side, idx in bounded.items()},
    }
    constraints = [
        delta[idx] >= params[side] if side == "lower" else delta[idx] <= params[side]
        for side, idx in bounded.items()
    ]
    objective = 0.5 * cp.sum_squares(params["root"] @ delta) + params["g"] @ delta
    return cp.Problem(cp.Minimize(objective), constraints), delta, params


@register
class Huber(LoopSolver):
    name = "huber"
    requires = ("cvxpy",)
    failure_hint = (
        "huber down-weights large residuals: when it fails, many residuals are large, so the data "
        "or the planes file, not a few false triggers, are at fault"
    )
    supports_bounds = True
    supports_unknown_planes = True
    defaults = {"threshold": None, "solver": None, "max_iterations": 50, "xtol": 1e-9}

    def __init__(self, **options):
        """Check the options; a named cvxpy solver only where cvxpy is installed (without it the
        back-end is listed as unavailable, and constructing it, as loading a config does, must
        not fail). The default cvxpy solver is chosen when a bounded problem first needs one, so
        an unbounded fit never imports cvxpy."""
        super().__init__(**options)
        o = self.options
        check_positive(
            self,
            "max_iterations",
            "xtol",
            *(() if o["threshold"] is None else ("threshold",)),
            integer=("max_iterations",),
        )
        if o["solver"] is not None and installed(type(self)):
            o["solver"] = self._cvxpy_solver(o["solver"])

    @staticmethod
    def _cvxpy_solver(name: str | None) -> str:
        """The installed cvxpy solver ``name``, or the first installed of DEFAULT_CVXPY_SOLVERS."""
        import cvxpy as cp

        choices = cp.installed_solvers()
        if name is None:
            found = [s for s in DEFAULT_CVXPY_SOLVERS if s in choices]
            if not found:
                raise InputError(
                    f"none of {', '.join(DEFAULT_CVXPY_SOLVERS)} is installed for cvxpy; "
                    f"name one of {', '.join(choices)}",
                    field="huber.solver",
                )
            return found[0]
        if name not in choices:
            raise InputError(
                f"cvxpy solver {name!r} is not installed (installed: {', '.join(choices)})",
                field="huber.solver",
            )
        return name

    def _setup(self, problem: Problem) -> dict:
        """For a bounded problem, the box-constrained Newton direction's QP in the n unknowns,
        built and compiled once (cvxpy Parameters); nothing to prepare without bounds."""
        bounded = {
            side: np.flatnonzero(np.isfinite(bound))
            for side, bound in zip(("lower", "upper"), problem.bounds or ())
        }
        state = {
            "bounded": {side: idx for side, idx in bounded.items() if len(idx)},
            "program": None,
        }
        if state["bounded"]:
            import cvxpy as cp

            state["solver"] = self._cvxpy_solver(self.options["solver"])
            state["program"], state["delta"], state["params"] = box_program(
                cp, problem.n_unknowns, state["bounded"]
            )
            state["program"].get_problem_data(state["solver"])  # compile once
        return state

    def _direction(self, problem: Problem, state: dict, x: np.ndarray, threshold: float):
        """The Newton direction of :func:`huber_step` at x: unbounded, or the box QP's solution.
        The QP is posed in units of the threshold M (a residual scale): D = M D', its objective
        divided by M^2 (0.5 D'' H D' + (g / M)' D'), so its numbers are of order one whatever
        the data's scale and the conic solver's absolute tolerances mean the same on every problem
        (unscaled, in mm, a noise-free fit's steps of 1e-7 would lie within them)."""
        if state["program"] is None:
            return unbounded_direction
        import cvxpy as cp

        bounds = dict(zip(("lower", "upper"), problem.bounds))

        def bounded_direction(H, g, d):
            w, V = np.linalg.eigh(H)
            params = state["params"]
            params["root"].value = np.sqrt(np.clip(w, 0.0, None))[:, None] * V.T
            params["g"].value = g / threshold
            for side, idx in state["bounded"].items():
                params[side].value = (bounds[side][idx] - x[idx] - d[idx]) / threshold
            try:
                state["program"].solve(solver=state["solver"])
            except cp.error.SolverError as err:
                return None, f"solver_error: {err}"
            status = state["program"].status
            return (
                threshold * state["delta"].value if cvxpy_status(status) is None else None
            ), status

        return bounded_direction

    def _loop_options(self) -> dict:
        return {
            "max_iterations": self.options["max_iterations"],
            "xtol": self.options["xtol"],
            "ftol": 0.0,
        }

    def _stepper(self, problem: Problem, state: dict):
        o = self.options
        threshold, settled, deflation, robust, inner, newton = np.inf, False, None, [], [], []

        def step(x, r, J):
            nonlocal threshold, settled, deflation
            if o["threshold"] is not None:
                threshold = o["threshold"]
            elif not settled:
                if deflation is None:
                    deflation = fit_deflation(J, problem.ridge)
                estimate = min(threshold, HUBER_TUNING * robust_scale(r) * deflation)
                settled, threshold = estimate >= (1 - THRESHOLD_SETTLED) * threshold, estimate
            robust.append(float(huber_loss(r, threshold).sum() + 0.5 * x @ (problem.ridge * x)))
            direction = self._direction(problem, state, x, threshold)
            d, iterations, status = huber_step(J, r, threshold, problem.ridge, x, direction)
            inner.append(status)
            newton.append(iterations)
            if d is None:
                stop = NEWTON_STATUS.get(status) or cvxpy_status(status.split(":")[0])
                by_newton = status in NEWTON_STATUS or state["program"] is None
                solver = "the Newton step" if by_newton else f"cvxpy/{state['solver']}"
                return Step(stop=(stop, f"{solver} returned {status!r} at iteration {len(inner)}"))
            return Step(d)

        def end(outcome: Outcome) -> Outcome:
            if outcome.status is Status.CONVERGED:
                outcome.message += (
                    f" after {outcome.iterations} iterations (threshold {threshold:.3g})"
                )

            def objective(x, r):  # at the final threshold, which the loop minimised last
                return float(huber_loss(r, threshold).sum() + 0.5 * x @ (problem.ridge * x))

            outcome.objective = (
                objective(outcome.x, outcome.residual),
                objective(problem.x0, problem.residual(problem.x0)),
            )
            outcome.info.update(
                {
                    "robust_objective": robust,
                    "inner_status": inner,
                    "newton_iterations": newton,
                    "threshold": threshold,
                    "cvxpy_solver": state.get("solver"),
                }
            )
            return outcome

        return step, end
