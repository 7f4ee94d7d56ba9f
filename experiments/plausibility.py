"""The plausibility gate every calibration result passes before it is written, whichever back-end
produced it.  A low residual proves nothing about sign and scale (a negated gauge gives a mirrored
robot with the same residual), so a converged result is also judged against the nominal robot,
the prior scales of parameter errors and the touch noise:

- **prior**: each identified error against its class's prior scale (:class:`PriorScales`),
  widened by the error's own standard deviation from the fit (a weakly identified parameter may
  move far; that is its uncertainty, not a mistake);
- **sign**: a nominal length that changed sign (a mirrored robot);
- **size**: the robot's overall length scale against 1;
- **residual**: the fit's plane residuals against the declared (or default) touch noise; touches
  beyond the outlier threshold (candidate false triggers, which a least-squares fit spreads
  over the others) are set apart and the rest judged on a refit without them;
- **no improvement**: the fit did not reduce the objective of an inconsistent start;
- **geometry**: touches that repeat one configuration, or a plane all of whose touches coincide.

Every threshold is a test at one false-alarm probability, FALSE_ALARM, on a correct input
(Gaussian prior errors and touch noise): k standard deviations with k Bonferroni-corrected over
the free parameters (and, for outliers, over the touches), a chi-square quantile for the residual
sum of squares.  On a sound fit the checks cost no kinematics pass beyond the back-end's own
(point-to-plane); the covariance and the refit without outliers run only when they are needed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2, norm

from planecal.models.data import TouchSet
from planecal.models.errors import InputError
from planecal.models.formatting import format_number
from planecal.models.kinematics import Robot
from planecal.models.numerics import mad_sigma
from planecal.models.planes import fit_planes
from planecal.models.priors import ASSUMED_NOISE_MM, MM_PER_UNIT, PriorScales
from planecal.models.problem import Problem
from planecal.solvers import Result, Solver

from .diagnostics import covariance
from .metrics import plane_deviations, rms

FALSE_ALARM = 1e-3  # probability that a correct calibration fails one of the tests
LENGTH_LIMIT_MM = 1e5  # a nominal link length beyond 100 m is a typo, not a robot
LENGTH_RATIO_LIMIT = 100.0  # nor is one 100 times the sum of all the others
MIN_IMPROVEMENT = 0.01  # a fit that lowers an inconsistent start's cost by less has not moved
SCREEN_ROUNDS = 5  # refits without the outliers at most, until the set of them settles


@dataclass(frozen=True)
class Finding:
    """One failed check: its kind (see the module docstring), the parameter, plane or data at
    fault, and a one-line explanation."""

    kind: str
    subject: str
    text: str


@dataclass
class Plausibility:
    """The gate's verdict on one result, with the numbers it judged."""

    findings: list[Finding]
    noise: float  # RMS touch noise used, in the robot's length unit
    noise_declared: bool
    largest_prior_ratio: float  # max |error| / prior scale over the free parameters
    prior_limit: float
    size: float  # length scale factor of the result against the nominal robot
    residual_rms: float  # over the residual degrees of freedom, outliers set apart
    residual_limit: float  # the RMS the chi-square test allows
    outliers: int  # touches set apart as candidate false triggers (judged on a refit without them)

    @property
    def passed(self) -> bool:
        return not self.findings

    @property
    def failed(self) -> list[str]:
        return [f.text for f in self.findings]


def touch_noise(robot: Robot, noise: float | None) -> tuple[float, bool]:
    """The RMS touch noise in the robot's length unit: ``noise`` (declared, ``--noise``) or the
    default; and whether it was declared."""
    if noise is None:
        return ASSUMED_NOISE_MM / MM_PER_UNIT[robot.length_unit], False
    return noise, True


def sigmas_limit(count: int) -> float:
    """How many standard deviations one of ``count`` normal variables may reach: the two-sided
    quantile at FALSE_ALARM shared among them (Bonferroni)."""
    return float(norm.isf(FALSE_ALARM / (2 * max(count, 1))))


def check_nominal(robot: Robot, *, file=None) -> None:
    """Refuse absurd nominal lengths (beyond LENGTH_LIMIT_MM, or LENGTH_RATIO_LIMIT times the sum
    of the robot's other lengths): no calibration can start from them."""
    lengths = np.abs(robot.parameters[robot.is_length])
    names = np.array(robot.parameter_names)[robot.is_length]
    unit, limit = robot.length_unit, LENGTH_LIMIT_MM / MM_PER_UNIT[robot.length_unit]
    others = lengths.sum() - lengths
    for name, value, rest in zip(names, lengths, others):
        if value > limit or (rest > 0 and value > LENGTH_RATIO_LIMIT * rest):
            why = (f"beyond {format_number(limit)} {unit}" if value > limit else
                   f"{format_number(value / rest)} times the sum of the robot's other lengths")
            raise InputError(f"nominal {name} = {format_number(float(robot.parameters[robot.parameter_names.index(name)]))}"
                             f" {unit} is {why}: a typo or a wrong unit in the robot file", file=file, field=name)


def check_geometry(robot: Robot, touches: TouchSet, noise: float) -> list[Finding]:
    """Touches that carry no geometry: every touch at one joint configuration, or all touches of
    a plane at one point.  The tip spread is bounded by reach x the RMS spread of the joint
    readings (no kinematics pass); below the touch noise the touches are one point."""
    def spread(q):
        return robot.reach * float(np.sqrt(np.sum(q.var(axis=0))))

    unit = robot.length_unit
    if len(touches) > 1 and spread(touches.q) < noise:
        return [Finding("geometry", "touches", f"all {len(touches)} touches repeat one joint configuration (they "
                        f"move the tip by at most {format_number(spread(touches.q))} {unit}): record each touch "
                        "from its own configuration")]
    findings = []
    for label in dict.fromkeys(touches.labels):
        q = touches.q[touches.indices_of(label)]
        if spread(q) < noise:
            findings.append(Finding("geometry", f"plane {label}", f"the {len(q)} touches of plane {label} are one "
                                    f"point (spread at most {format_number(spread(q))} {unit}): spread them over "
                                    "the plane"))
    return findings


def plane_residuals(problem: Problem, result: Result) -> np.ndarray:
    """Signed distances of the touches from their planes at the result: point-to-plane's own
    residuals (no kinematics pass), else those of planes fitted with the calibrated robot."""
    if problem.formulation == "point-to-plane":
        return problem.residual(result.x)
    return plane_deviations(result.robot, problem.touches, fit_planes(result.robot, problem.planes, problem.touches))


def n_plane_unknowns(problem: Problem) -> int:
    """Plane parameters a point-to-plane fit estimates: 2 per unknown normal, 1 per unknown offset."""
    return sum(2 * (not g.normal_known) + (not g.offset_known) for g in problem.groups)


def fitted_unknowns(problem: Problem, x) -> float:
    """How many unknowns the fit at ``x`` spent on the plane residuals: their count, or under a
    ridge or prior the effective number, the trace of the hat matrix J (J'J + Lambda)^-1 J' (its
    own Jacobian pass, so only for regularised problems)."""
    planes = 0 if problem.formulation == "point-to-plane" else n_plane_unknowns(problem)
    if not problem.ridge.any():
        return problem.n_unknowns + planes
    J = problem.residual_jacobian(x)[1]
    R = np.linalg.qr(np.vstack([J, np.diag(np.sqrt(problem.ridge))]), mode="r")
    return float(np.sum(np.linalg.lstsq(R.T, J.T, rcond=None)[0] ** 2)) + planes


def outliers(r: np.ndarray) -> np.ndarray:
    """Residuals beyond :func:`sigmas_limit` (over all of them) robust sigmas: candidate false triggers."""
    robust = mad_sigma(r)
    return np.abs(r) > sigmas_limit(len(r)) * robust if robust > 0 else np.zeros(len(r), bool)


def refit_without_outliers(problem: Problem, solver: Solver, x, r: np.ndarray):
    """The fit redone without its outliers, re-flagged against each refit until they settle (a
    least-squares fit spreads a false trigger over its neighbours and can hide a second one; at
    most SCREEN_ROUNDS refits), with the same free set and ridge.  Returns (the last problem, its
    plane residuals, the outlier mask over ``problem``'s touches, its x); the kept touches of the
    fit itself (at ``x``, residuals ``r``) where a refit cannot be done or does not converge."""
    touches, flagged = problem.touches, outliers(r)
    judged = (problem, r[~flagged], flagged, x)
    for _ in range(SCREEN_ROUNDS):
        try:
            sub = Problem(problem.robot, problem.planes, touches.subset(np.flatnonzero(~flagged)), problem.formulation,
                          problem.free_names, dict(zip(problem.free_names, problem.ridge[:problem.n_params])), None)
        except InputError:
            break
        result = solver.solve(sub)
        if not result.ok or sub.n_equations <= sub.n_unknowns:
            break
        judged = (sub, plane_residuals(sub, result), flagged, result.x)
        every = plane_deviations(result.robot, touches, fit_planes(result.robot, problem.planes, sub.touches))
        again = np.abs(every) > sigmas_limit(len(every)) * mad_sigma(judged[1])
        if np.array_equal(again, flagged):
            break
        flagged = again
    return judged


def check_result(problem: Problem, result: Result, priors: PriorScales, noise: float, solver: Solver, *,
                 noise_declared: bool = False, geometry: list[Finding] = ()) -> Plausibility:
    """Judge a converged ``result`` of ``problem`` by ``solver`` (which refits without outliers;
    see the module docstring); ``geometry``: the findings of :func:`check_geometry` on its touches."""
    robot, unit = problem.robot, problem.robot.length_unit
    p0, p = problem.p0, result.robot.parameters
    names, is_length = np.array(problem.parameter_names), robot.is_length
    error = p - p0
    error[~is_length] = (error[~is_length] + np.pi) % (2 * np.pi) - np.pi  # an angle is known modulo a turn
    scale = priors.per_parameter(robot)
    free = problem.free_index
    k = sigmas_limit(len(free))
    findings = []

    significant = is_length & (np.abs(p0) > k * scale)
    flipped = significant & (np.sign(p) == -np.sign(p0))
    if flipped.sum() > significant.sum() / 2:
        findings.append(Finding("sign", "robot", f"{int(flipped.sum())} of {int(significant.sum())} nominal lengths "
                                "changed sign (a mirrored robot): a gauge distance or known offset with the wrong "
                                "sign?"))
    else:
        findings += [Finding("sign", str(names[j]), f"{names[j]} changed sign ({format_number(p0[j])} -> "
                             f"{format_number(p[j])} {unit})") for j in np.flatnonzero(flipped)]

    lengths = is_length
    size = float(p[lengths] @ p0[lengths] / (p0[lengths] @ p0[lengths]))
    free_mask = np.zeros(len(p0), bool)
    free_mask[free] = True
    size_sd = float(np.linalg.norm((p0 * scale)[lengths & free_mask]) / (p0[lengths] @ p0[lengths]))
    size_limit = float(norm.isf(FALSE_ALARM / 2)) * size_sd
    if size > 0 and abs(size - 1) > size_limit:  # a negative size is the mirrored robot above
        grew = "grew" if size > 1 else "shrank"
        findings.append(Finding("size", "robot", f"the robot {grew} to {format_number(size)} times its nominal size "
                                f"(limit 1 +- {format_number(size_limit, 2)}): a gauge distance or known offset in "
                                "the wrong unit?"))

    spread = scale[free].copy()  # prior sd, widened by the estimate's own sd where the prior alone is exceeded
    beyond = np.abs(error[free]) > k * spread
    if beyond.any():
        cov = covariance(problem, result.x)[0]
        estimate_sd = np.sqrt(np.diag(cov)[:problem.n_params]) * problem.param_scale
        spread[beyond] = np.hypot(spread, estimate_sd)[beyond]
    ratio = np.abs(error[free]) / spread
    shown = 1 if findings else 3  # beside a mirrored or rescaled robot, the worst parameter is example enough
    for i in np.argsort(-ratio)[:shown]:
        j = free[i]
        if ratio[i] > k:
            where = unit if is_length[j] else "rad"
            widened = f", {format_number(spread[i])} with its fit uncertainty" if spread[i] > scale[j] else ""
            findings.append(Finding("prior", str(names[j]), f"{names[j]} moved {format_number(error[j])} {where} from "
                                    f"nominal {format_number(p0[j])}, {format_number(ratio[i], 3)} standard deviations "
                                    f"(prior {format_number(scale[j])} {where}{widened}; limit {format_number(k, 2)})"))

    judged, r, x = problem, plane_residuals(problem, result), result.x
    set_apart = outliers(r)
    if set_apart.any():
        judged, r, set_apart, x = refit_without_outliers(problem, solver, x, r)
    dof = max(len(r) - fitted_unknowns(judged, x), 1.0)
    residual_limit = noise * float(np.sqrt(chi2.isf(FALSE_ALARM, dof) / dof))
    # the test is on the sum of squares over dof; what is shown is its RMS over the same dof
    residual = float(np.sqrt(np.sum(r ** 2) / dof))
    if residual > residual_limit:
        labels = judged.touches.labels
        worst = max(dict.fromkeys(labels), key=lambda label: rms(r[labels == label]))
        source = "declared with --noise" if noise_declared else "planecal's default for a touch probe; --noise sets it"
        findings.append(Finding("residual", f"plane {worst}", f"plane residual RMS {format_number(residual)} {unit} is "
                                f"above the {format_number(noise)} {unit} touch noise ({source}; limit "
                                f"{format_number(residual_limit)} {unit}), worst on plane {worst} "
                                f"({format_number(rms(r[labels == worst]))} {unit})"
                                + (f", {int(set_apart.sum())} outliers set apart" if set_apart.any() else "")))
        if result.cost > (1 - MIN_IMPROVEMENT) * problem.start_cost:
            findings.append(Finding("no improvement", "fit", f"the fit lowered the cost by only "
                                    f"{format_number(100 * (1 - result.cost / problem.start_cost), 2)} % from the "
                                    "nominal start: the model cannot explain these touches"))
    largest = float(ratio.max()) if len(ratio) else 0.0
    return Plausibility(list(geometry) + findings, noise, noise_declared, largest, k, size, residual,
                        residual_limit, int(set_apart.sum()))


def refusal(plausibility: Plausibility, causes: list[str]) -> str:
    """The one-line message of a result the gate refuses: what failed, then the evidence found."""
    failed = "; ".join(plausibility.failed)
    cause = (" Cause: " + " ".join(causes)) if causes else ""
    return (f"implausible result: {failed}.{cause} No calibrated robot written (--accept-implausible writes it, "
            "marked).")
