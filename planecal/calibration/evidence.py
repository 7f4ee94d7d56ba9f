"""The touch noise and the prior scale of each parameter class from the data: type-II maximum
likelihood (MacKay's evidence framework), restricted to the robot's parameters (REML).

Linearised at a point x, the residuals are r(x + h) = r + J h with J = [J_p | J_u]: J_p the
robot's scaled unknowns, J_u the planes'.  The model is Gaussian touches of standard deviation
sigma, robot errors x_p ~ N(0, S) with S diagonal, one scale s_c per parameter class
(:class:`planecal.models.priors.PriorScales`), and the planes' unknowns under a flat prior.
Integrating both out gives the evidence of (sigma, s); the flat prior on the planes makes it the
restricted likelihood of the robot's variance components (Harville 1977): the planes are
nuisance, estimated but not counted.  With A = J'J / sigma^2 + D, D = diag(S^-1, 0), and h* the
MAP step,

    log E = -1/2 [|r + J h*|^2 / sigma^2 + (x + h*)' D (x + h*)] - 1/2 log|A|
            - 1/2 sum log S - N log sigma        (+ a constant),

which needs only the n x n triangle R of [J | r] (:meth:`Problem.factor`): one kinematics pass
per linearisation, however many touches.  The MAP point and the components are found together:
maximise log E over log sigma and log s_c at the linearisation (Newton steps on numerical
derivatives: a handful of components), step to its MAP point, linearise
there again (MacKay 1992), until the components settle.  Intervals are Laplace's, from the
Hessian of log E in the log-components (an approximation: the profile can be skewed; measured in
``tests/test_evidence.py``).  A component whose optimum lies at the edge of its search range
(the evidence keeps rising as the scale goes to 0 or infinity) or whose interval spans more than
NOT_IDENTIFIED_SPAN is not identified: it keeps its declared or default value and gets no
interval."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from planecal.models.distributions import normal_quantile
from planecal.models.formatting import format_number
from planecal.models.numerics import cholesky, cholesky_solve, lapack
from planecal.models.priors import PriorScales, class_unit
from planecal.models.problem import Problem

INTERVAL = 0.95  # coverage of the reported intervals
NOT_IDENTIFIED_SPAN = 100.0  # an interval wider than this ratio (two decades) identifies nothing
SEARCH_DECADES = 4.0  # each component is searched within this many decades of its start
MAX_LINEARISATIONS = 8
SETTLED = 1e-3  # largest change of a log-component between linearisations that counts as settled
EDGE = 1.0  # an optimum within this of a search bound (in log units) is at the edge
MAX_STEP = 1.0  # largest change of a log-component in one Newton step


@dataclass(frozen=True)
class Component:
    """One variance component: ``name`` ("noise" or a prior class), its value and 95 % interval
    (``low``/``high``, NaN where not identified) in ``unit``, and whether the data identified it
    or it was declared (then neither estimated nor given an interval); ``chosen_by``: what chose
    a value the data did not estimate (the held-out touches, among a grid of noise levels)."""

    name: str
    value: float
    low: float
    high: float
    unit: str
    identified: bool
    declared: bool = False
    chosen_by: str = ""

    @property
    def estimated(self) -> bool:
        return self.identified and not self.declared

    def describe(self) -> str:
        what = "noise sigma" if self.name == "noise" else f"prior scale {self.name}"
        value = f"{what} {format_number(self.value)} {self.unit}"
        if self.declared or self.chosen_by:
            return f"{value} ({self.chosen_by or 'declared'})"
        if not self.identified and self.name == "noise":
            return f"{what} not identified by the touches (the parameter errors can absorb it)"
        if not self.identified:
            kept = f"{format_number(self.value)} {self.unit}"
            return f"{what} not identified by the data (kept at {kept})"
        return f"{value} [{format_number(self.low)}, {format_number(self.high)}]"


@dataclass(frozen=True)
class VarianceComponents:
    """The touch noise and the prior scales as the evidence estimates them.  ``dof``: the
    residual degrees of freedom N - gamma (gamma the effective number of unknowns the fit spends,
    trace of the hat matrix), the noise estimate's; ``x``: the MAP point at the estimate, in the
    problem's scaled unknowns; ``log_evidence`` at the estimate."""

    noise: Component
    scales: tuple[Component, ...]
    dof: float
    n_residuals: int
    log_evidence: float
    linearisations: int
    x: np.ndarray
    cross_validated: bool = False  # the noise from the held-out touches (leave-one-out)

    @property
    def sigma(self) -> float:
        return self.noise.value

    def without_noise(self) -> VarianceComponents:
        """These components with the touch noise marked not identified."""
        noise = replace(self.noise, low=np.nan, high=np.nan, identified=False)
        return replace(self, noise=noise, cross_validated=False)

    def prior_scales(self, fallback: PriorScales) -> PriorScales:
        """``fallback`` with the estimated classes replaced by their estimates."""
        return replace(fallback, **{c.name: c.value for c in self.scales if c.estimated})

    def to_dict(self) -> dict:
        """Plain data for the calibrated file and ``Calibration.to_dict``: per component its value,
        95 % interval (None where not identified or declared), unit and whether the data
        identified it or the user declared it; the degrees of freedom and how the noise was
        found."""

        def entry(c: Component) -> dict:
            interval = [float(c.low), float(c.high)] if c.estimated else None
            return {
                "value": float(c.value),
                "interval": interval,
                "unit": c.unit,
                "identified": bool(c.identified),
                "declared": bool(c.declared),
                "chosen_by": c.chosen_by or None,
            }

        return {
            "estimator": "restricted maximum likelihood (evidence), 95 % Laplace intervals",
            "noise": entry(self.noise),
            "scales": {c.name: entry(c) for c in self.scales},
            "dof": float(self.dof),
            "noise_cross_validated": bool(self.cross_validated),
        }

    def describe(self) -> str:
        how = (
            "noise from the leave-one-out predictive likelihood, the scales by restricted "
            "maximum likelihood (evidence)"
            if self.cross_validated
            else "restricted maximum likelihood (evidence)"
        )
        return (
            f"variance components by {how}, {format_number(self.dof, 3)} degrees of freedom, "
            "95 % Laplace intervals: " + "; ".join(c.describe() for c in (self.noise, *self.scales))
        )


def _unit_scales(problem: Problem) -> tuple[np.ndarray, list[str]]:
    """Per free robot parameter the prior standard deviation of its scaled unknown at a class
    scale of 1 (mm or rad), and its class."""
    unit = PriorScales(**dict.fromkeys(PriorScales.CLASSES, 1.0))
    base = unit.per_parameter(problem.robot)[problem.free_index] / problem.param_scale
    classes = unit.classes_of(problem.robot)
    return base, [classes[j] for j in problem.free_index]


class _Linearisation:
    """log E at one linearisation (the triangle of [J | r] at x), for any components."""

    def __init__(self, problem: Problem, x: np.ndarray, member: np.ndarray, base: np.ndarray):
        factor = problem.factor(x, triangular=True)
        self.R, self.z = factor.R, factor.z
        self.G, self.g = self.R.T @ self.R, self.R.T @ self.z
        self.c0 = max(factor.rss - float(self.z @ self.z), 0.0)
        self.rss = factor.rss
        self.x, self.N, self.n_p = np.asarray(x, float), problem.n_residuals, problem.n_params
        self.member, self.base = member, base  # class index per robot unknown, its unit scale
        self._last = (None, None)  # theta's bytes and its solve: a search asks again where it is

    def prior_variance(self, log_scales: np.ndarray) -> np.ndarray:
        return (np.exp(log_scales)[self.member] * self.base) ** 2

    def solve(self, theta: np.ndarray):
        """(log E, the MAP step, (the Cholesky factor of A scaled to a unit diagonal, the
        scaling, D's diagonal)) at theta = (log sigma, log s); (-inf, None, None) where A is not
        positive definite.  A is scaled to a unit diagonal before it is factored, so its
        conditioning is its correlations', whatever the units and the ratio of sigma to s.  The
        last theta's is kept: a search's gradient is asked where its line search ended."""
        key = np.asarray(theta, dtype=float).tobytes()
        if self._last[0] != key:
            self._last = (key, self._solve(theta))
        return self._last[1]

    def _solve(self, theta: np.ndarray):
        sigma2 = np.exp(2 * theta[0])
        v = self.prior_variance(theta[1:])
        d = np.zeros(len(self.x))
        d[: self.n_p] = 1.0 / v
        A = self.G / sigma2 + np.diag(d)
        diagonal = np.diag(A)
        if not np.all(diagonal > 0):
            return -np.inf, None, None
        scale = 1.0 / np.sqrt(diagonal)
        U = cholesky(A * scale[:, None] * scale[None, :])
        if U is None:
            return -np.inf, None, None
        L = np.triu(U).T
        rhs = -(self.g / sigma2 + d * self.x) * scale
        h = scale * cholesky_solve(U, rhs)
        moved = self.x + h
        fit = self.R @ h + self.z
        misfit = (float(fit @ fit) + self.c0) / sigma2 + float(moved @ (d * moved))
        log_e = (
            -0.5 * misfit
            - float(np.sum(np.log(np.diag(L))))
            + float(np.sum(np.log(scale)))
            - 0.5 * float(np.sum(np.log(v)))
            - self.N * theta[0]
        )
        return log_e, h, (L, scale, d)

    def gradient(self, theta: np.ndarray) -> np.ndarray | None:
        """d log E / d theta (MacKay 1992, eqs. 4.9 and 4.10 in the log-components): for log sigma
        |e|^2 / sigma^2 - (N - gamma), for log s_c the sum over the class's unknowns of
        (m_j^2 + (A^-1)_jj) / v_j less their number (m the MAP point, e its residual, gamma the
        effective number of unknowns); None where A is not positive definite."""
        _, h, factors = self.solve(theta)
        if factors is None:
            return None
        L, scale, d = factors
        sigma2 = np.exp(2 * theta[0])
        inverse_diagonal = _inverse_diagonal(L, scale)
        fit = self.R @ h + self.z
        gamma = len(self.x) - float(np.sum(inverse_diagonal * d))
        moved = (self.x + h)[: self.n_p]
        per_unknown = (moved**2 + inverse_diagonal[: self.n_p]) * d[: self.n_p]
        classes = len(theta) - 1
        counts = np.bincount(self.member, minlength=classes)
        by_class = np.bincount(self.member, per_unknown, minlength=classes) - counts
        noise = (float(fit @ fit) + self.c0) / sigma2 - (self.N - gamma)
        return np.concatenate([[noise], by_class])

    def effective_unknowns(self, theta: np.ndarray) -> float:
        """gamma = n - trace(A^-1 D): how many unknowns the MAP fit at theta spends."""
        _, _, factors = self.solve(theta)
        L, scale, d = factors
        inverse_diagonal = _inverse_diagonal(L, scale)
        return len(self.x) - float(np.sum(inverse_diagonal * d))


def _inverse_diagonal(L: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """The diagonal of A^-1 from the Cholesky factor L of A scaled to a unit diagonal
    (A = S^-1 L L' S^-1, S = diag(scale)): the column sums of squares of L^-1, times scale^2."""
    inverse, info = lapack.dtrtri(L, lower=1)
    if info:
        raise np.linalg.LinAlgError("singular Cholesky factor")
    return np.sum(np.tril(inverse) ** 2, axis=0) * scale**2


def estimate(
    problem: Problem,
    scales: PriorScales,
    *,
    noise: float | None = None,
    declared: tuple[str, ...] = (),
    x=None,
) -> VarianceComponents | None:
    """The variance components of ``problem`` (unweighted, lengths as residuals; its robot
    unknowns get the prior, its planes none): the touch noise unless ``noise`` declares it (the
    robot's length unit), and the scale of each class of its free parameters except those in
    ``declared``, which keep their value in ``scales`` (as do classes the data do not identify).

    Parameters
    ----------
    problem : Problem
        The free set to estimate on (every parameter: the scales are properties of the classes).
    scales : PriorScales
        The declared or default scales: the start, and the value of what is not estimated.
    noise : float, optional
        The declared touch noise.
    declared : tuple of str
        Prior classes the user declared.
    x : array, optional
        Where to linearise first (default the nominal robot).

    Returns
    -------
    VarianceComponents or None
        None where the posterior is not proper at the estimate (planes the touches do not fix).
    """
    base, classes = _unit_scales(problem)
    present = [c for c in PriorScales.CLASSES if c in classes]
    member = np.array([present.index(c) for c in classes], dtype=int)
    start = np.log([getattr(scales, c) for c in present])
    x = problem.x0 if x is None else np.asarray(x, float)
    lin = _Linearisation(problem, x, member, base)
    sigma0 = noise if noise is not None else np.sqrt(max(lin.rss, 1e-30) / max(lin.N, 1))
    theta = np.concatenate([[np.log(sigma0)], start])
    free = np.array([noise is None] + [c not in declared for c in present])
    width = SEARCH_DECADES * np.log(10.0)
    bounds = np.column_stack([theta - width, theta + width])
    count = 0
    while count < MAX_LINEARISATIONS:
        count += 1
        theta_new = _maximise(lin, theta, free, bounds)
        log_e, h, _ = lin.solve(theta_new)
        settled = np.max(np.abs(theta_new - theta)) < SETTLED
        theta = theta_new
        if h is None:
            break
        moved = _step(problem, lin, theta, h, member, base)
        if moved is None or settled:
            break
        lin = moved
    identified = free & (theta > bounds[:, 0] + EDGE) & (theta < bounds[:, 1] - EDGE)
    z = float(normal_quantile(0.5 + INTERVAL / 2))
    for _ in range(len(theta)):
        # a class the data do not identify keeps its declared or default value, the rest are
        # estimated again without it
        lost = free & ~identified
        lost[0] = False
        if lost.any() and not np.all(theta[lost] == start[lost[1:]]):
            theta[lost] = start[lost[1:]]
            theta = _maximise(lin, theta, free & identified, bounds)
        sd = _laplace_sd(lin, theta, free & identified)
        with np.errstate(over="ignore", invalid="ignore"):
            span = np.exp(2 * z * sd)
        narrow = identified & np.isfinite(sd) & (span < NOT_IDENTIFIED_SPAN)
        if np.array_equal(narrow, identified):
            break
        identified = narrow
    log_e, h, factors = lin.solve(theta)
    if factors is None:  # the touches do not determine the planes: nothing to estimate
        return None
    gamma = lin.effective_unknowns(theta)
    unit = problem.robot.length_unit
    cross_validated = False

    def component(k: int, name: str, shown_unit: str) -> Component:
        value = float(np.exp(theta[k]))
        if k and not identified[k]:  # the declared or default scale, as given
            value = float(getattr(scales, name))
        if not identified[k]:
            return Component(name, value, np.nan, np.nan, shown_unit, False, not free[k])
        low, high = np.exp(theta[k] - z * sd[k]), np.exp(theta[k] + z * sd[k])
        return Component(name, value, float(low), float(high), shown_unit, True)

    noise_component = component(0, "noise", unit)
    if noise is not None:
        noise_component = Component("noise", noise, np.nan, np.nan, unit, False, True)
    elif not identified[0] and problem.formulation_rule.per_touch:
        # the evidence lets the parameter errors absorb the touches (far fewer touches than
        # parameters): the noise from the touches held out instead
        found = _held_out_noise(problem, lin, theta, bounds[0], z)
        if found is not None:
            theta[0], noise_component = found
            log_e, h, _ = lin.solve(theta)
            gamma = lin.effective_unknowns(theta)
            cross_validated = True
    scale_components = tuple(component(k + 1, c, class_unit(c)) for k, c in enumerate(present))
    return VarianceComponents(
        noise_component,
        scale_components,
        float(lin.N) if cross_validated else lin.N - gamma,
        lin.N,
        float(log_e),
        count,
        lin.x + h,
        cross_validated,
    )


def _held_out_noise(problem: Problem, lin: _Linearisation, theta, bound, z):
    """(log sigma, its Component) maximising the leave-one-out predictive log likelihood of the
    touches (Geisser 1975; Sundararajan & Keerthi 2001) at the scales in ``theta``: in the
    linear model the MAP fit without touch i predicts it with residual e_i = r_i / (1 - H_ii)
    and variance sigma^2 / (1 - H_ii), H the hat matrix of the fit on all touches (no refits).
    The interval is Laplace's on that pseudo-likelihood (approximate); None where its optimum is
    at the edge of the search range."""
    r, J = problem.residual_jacobian(lin.x)

    def loo(log_sigma: float) -> float:
        t = theta.copy()
        t[0] = log_sigma
        _, h, factors = lin.solve(t)
        if h is None:
            return 1e300
        L, scale, _ = factors
        sigma2 = np.exp(2 * log_sigma)
        W = np.linalg.solve(L, scale[:, None] * J.T)
        keep = np.clip(1.0 - np.sum(W**2, axis=0) / sigma2, 1e-12, 1.0)
        e = (r + J @ h) / keep
        v = sigma2 / keep
        return float(0.5 * np.sum(np.log(v) + e**2 / v))

    log_sigma = float(_golden(loo, float(bound[0]), float(bound[1])))
    if not (bound[0] + EDGE < log_sigma < bound[1] - EDGE):
        return None
    step = 1e-2
    curvature = (loo(log_sigma + step) - 2 * loo(log_sigma) + loo(log_sigma - step)) / step**2
    if not curvature > 0:
        return None
    sd = 1.0 / np.sqrt(curvature)
    sigma = float(np.exp(log_sigma))
    unit = problem.robot.length_unit
    low, high = sigma * np.exp(-z * sd), sigma * np.exp(z * sd)
    return log_sigma, Component("noise", sigma, float(low), float(high), unit, True)


def _derivatives(lin: _Linearisation, theta, index, step: float = 1e-4):
    """The gradient of log E at ``theta`` over the entries ``index`` (analytic) and its Hessian
    there (central differences of the gradient, symmetrised); None, None where A is singular."""
    g = lin.gradient(theta)
    if g is None:
        return None, None
    H = np.empty((len(index), len(index)))
    for a, i in enumerate(index):
        shift = np.zeros(len(theta))
        shift[i] = step
        up, down = lin.gradient(theta + shift), lin.gradient(theta - shift)
        if up is None or down is None:
            return None, None
        H[:, a] = (up - down)[index] / (2 * step)
    return g[index], (H + H.T) / 2


def _maximise(lin: _Linearisation, theta, free, bounds, iterations: int = 60) -> np.ndarray:
    """theta with its ``free`` entries maximising log E at ``lin`` within ``bounds``: Newton
    steps on the Hessian's absolute eigenvalues (an ascent direction also where log E is not
    concave), at most MAX_STEP in each log-component, clipped to the bounds and halved until
    log E rises."""
    index = np.flatnonzero(free)
    t = np.array(theta, dtype=float)
    if not len(index):
        return t

    def f(u):
        return lin.solve(u)[0]

    lo, hi, ft = bounds[index, 0], bounds[index, 1], f(t)
    for _ in range(iterations):
        g, H = _derivatives(lin, t, index)
        if g is None or not (np.all(np.isfinite(g)) and np.all(np.isfinite(H))):
            break
        w, V = np.linalg.eigh(-H)
        w = np.maximum(np.abs(w), 1e-9 + 1e-9 * np.abs(w).max())
        p = V @ ((V.T @ g) / w)
        largest = float(np.max(np.abs(p)))
        if not largest > 0:
            break
        length = min(1.0, MAX_STEP / largest)  # log E is far from quadratic
        for _ in range(30):
            candidate = t.copy()
            candidate[index] = np.clip(t[index] + length * p, lo, hi)
            value = f(candidate)
            if value > ft:
                break
            length /= 2
        else:
            break
        moved = float(np.max(np.abs(candidate - t)))
        t, ft = candidate, value
        if moved < SETTLED / 10:
            break
    return t


def _golden(f, lo: float, hi: float, tol: float = 1e-5) -> float:
    """The minimiser of a one-dimensional ``f`` on [lo, hi] by golden-section search."""
    ratio = (np.sqrt(5.0) - 1) / 2
    a, b = lo, hi
    c, d = b - ratio * (b - a), a + ratio * (b - a)
    fc, fd = f(c), f(d)
    while b - a > tol:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - ratio * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + ratio * (b - a)
            fd = f(d)
    return (a + b) / 2


def _step(problem, lin, theta, h, member, base) -> _Linearisation | None:
    """The linearisation at the MAP point x + h (halved until the nonlinear MAP objective does not
    rise), or None where no step lowers it."""
    sigma2 = np.exp(2 * theta[0])
    v = lin.prior_variance(theta[1:])

    def objective(x, rss):
        return rss / sigma2 + float(np.sum(x[: lin.n_p] ** 2 / v))

    here = objective(lin.x, lin.rss)
    for _ in range(6):
        moved = _Linearisation(problem, lin.x + h, member, base)
        if objective(moved.x, moved.rss) <= here * (1 + 1e-12) + 1e-12:
            return moved
        h = h / 2
    return None


def _laplace_sd(lin: _Linearisation, theta, free) -> np.ndarray:
    """Standard deviations of the ``free`` log-components from the inverse Hessian of -log E
    (:func:`_derivatives`); NaN where it is not positive definite, inf for the others."""
    sd = np.full(len(theta), np.nan)
    index = np.flatnonzero(free)
    if not len(index):
        return sd
    _, H = _derivatives(lin, theta, index)
    if H is None:
        return sd
    try:
        np.linalg.cholesky(-H)
    except np.linalg.LinAlgError:
        return sd
    sd[index] = np.sqrt(np.diag(np.linalg.inv(-H)))
    return sd


def geometric_deviation(problem: Problem, scales: PriorScales, x=None) -> float:
    """The RMS deviation of the touches from their planes that parameter errors of ``scales``
    cause, per residual degree of freedom the planes leave: sqrt(trace(S B) / (N - n_u)), B the
    robot block of J'J with the plane unknowns eliminated (the prior predictive spread of the
    nominal robot's residuals, noise apart)."""
    base, classes = _unit_scales(problem)
    size = np.array([getattr(scales, c) for c in classes]) * base
    G = problem.factor(problem.x0 if x is None else x).gram
    n_p = problem.n_params
    B = G[:n_p, :n_p]
    if problem.n_unknowns > n_p:
        pu, uu = G[:n_p, n_p:], G[n_p:, n_p:]
        B = B - pu @ np.linalg.lstsq(uu, pu.T, rcond=None)[0]
    dof = max(problem.n_residuals - (problem.n_unknowns - n_p), 1)
    return float(np.sqrt(max(float(np.sum(np.diag(B) * size**2)), 0.0) / dof))


def leverage(problem: Problem, x) -> np.ndarray:
    """Per residual its leverage h_ii, the diagonal of J (J'J + Lambda)^+ J' at ``x``: in a
    linear model with Gaussian touches of sigma the residual with touch i held out has variance
    sigma^2 / (1 - h_ii), the fit's predictive variance of a new touch there."""
    r, J = problem.residual_jacobian(x)
    A = J.T @ J + np.diag(problem.ridge)
    return np.einsum("ij,ji->i", J, np.linalg.pinv(A, hermitian=True) @ J.T)
