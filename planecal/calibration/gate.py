"""The plausibility gate every calibration result passes before it is written, whichever back-end
produced it.  A low residual proves nothing about sign and scale (a negated gauge gives a mirrored
robot with the same residual), so a converged result is also judged against the nominal robot,
the prior scales of parameter errors and the touch noise: each identified error against its
prior (widened by its own standard deviation from the fit), the sign of the nominal lengths, the
robot's overall size, the residual against the touch noise (candidate false triggers set apart and
the rest judged on a refit without them), the improvement on an inconsistent start, and the
touches' geometry.  Every threshold is a test at one false-alarm probability, FALSE_ALARM, on a
correct input: k standard deviations, Bonferroni-corrected, or a chi-square quantile.  The
covariance and the refit without outliers run only where they are needed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planecal.calibration.evaluation import covariance, plane_residuals
from planecal.models.compliance import COMPLIANCE_UNIT
from planecal.models.data import TouchSet
from planecal.models.distributions import chi2_isf, f_ppf, normal_quantile
from planecal.models.errors import InputError
from planecal.models.formatting import format_number
from planecal.models.kinematics import Robot, forward_kinematics, tip_jacobian
from planecal.models.numerics import mad_sigma, rms
from planecal.models.planes import fit_planes
from planecal.models.priors import PriorScales
from planecal.models.problem import Problem
from planecal.models.tips import plane_deviations
from planecal.solvers import Result, Solver

FALSE_ALARM = 1e-3  # probability that a correct calibration fails one of the tests
MIN_IMPROVEMENT = 0.01  # a fit that lowers an inconsistent start's cost by less has not moved
SIZE_SAMPLE = 4096  # touches the size statistic and its spread are computed on, at most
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
    residual_rms: float  # the touches' RMS (weighted: over the degrees of freedom), outliers apart
    residual_limit: float  # the RMS the chi-square test allows
    outliers: int  # touches set apart as candidate false triggers (judged on a refit without them)
    whitened: bool = False  # residuals in units of each touch's standard deviation (a weighted fit)
    noise_dof: float = np.inf  # degrees of freedom of the noise estimate (inf: declared or assumed)
    noise_source: str = ""  # where the noise came from
    geometric: float | None = None  # the RMS scatter parameter errors of the prior scales cause

    @property
    def passed(self) -> bool:
        return not self.findings

    @property
    def failed(self) -> list[str]:
        return [f.text for f in self.findings]


def sigmas_limit(count: int) -> float:
    """How many standard deviations one of ``count`` normal variables may reach: the two-sided
    quantile at FALSE_ALARM shared among them (Bonferroni)."""
    return float(-normal_quantile(FALSE_ALARM / (2 * max(count, 1))))


def check_geometry(robot: Robot, touches: TouchSet, noise: float) -> list[Finding]:
    """Touches that carry no geometry: every touch at one joint configuration, or all touches of
    a plane at one point.  The tip spread is bounded by reach x the RMS spread of the joint
    readings (no kinematics pass); below the touch noise the touches are one point."""
    reach, unit, q, rows = robot.reach, robot.length_unit, touches.q, touches.rows_of
    labels = sorted(rows)
    counts = np.array([len(rows[label]) for label in labels])
    # per plane, the sums and square sums of its readings less its first touch's (exactly zero
    # where every reading repeats it), and of all readings less the first touch's
    sums, squares = np.zeros((len(labels), q.shape[1])), np.zeros((len(labels), q.shape[1]))
    total, total_square = np.zeros(q.shape[1]), np.zeros(q.shape[1])
    for k, label in enumerate(labels):
        first = q[rows[label][0]]
        d, shift = q[rows[label]] - first, first - q[0]
        sums[k], squares[k] = d.sum(axis=0), np.einsum("ij,ij->j", d, d)
        total += sums[k] + counts[k] * shift
        total_square += squares[k] + 2.0 * shift * sums[k] + counts[k] * shift**2

    def spread(total, square, count):
        return reach * np.sqrt(np.maximum(square / count - (total / count) ** 2, 0.0).sum(axis=-1))

    everything = spread(total, total_square, len(touches))
    if len(touches) > 1 and everything < noise:
        return [
            Finding(
                "geometry",
                "touches",
                f"all {len(touches)} touches repeat one joint configuration (they move the tip by "
                f"at most {format_number(everything)} {unit}): record each touch from its own "
                "configuration",
            )
        ]
    return [
        Finding(
            "geometry",
            f"plane {label}",
            f"the {count} touches of plane {label} are one point (spread at "
            f"most {format_number(s)} {unit}): spread them over the plane",
        )
        for label, count, s in zip(labels, counts, spread(sums, squares, counts[:, None]))
        if s < noise
    ]


def result_residuals(problem: Problem, result: Result) -> np.ndarray:
    """The touches' residuals at the result: the formulation's own where it estimates the planes
    (signed distances; for a whitened formulation divided by each touch's standard deviation; no
    kinematics pass), else distances from planes fitted with the calibrated robot to what the
    formulation knows of them (:attr:`Problem.judged_planes`)."""
    if problem.formulation_rule.estimates_planes:
        return problem.residual(result.x)
    return plane_residuals(result.robot, problem.judged_planes, problem.touches)


def n_plane_unknowns(problem: Problem) -> int:
    """Plane parameters a fit of the judged planes estimates: 2 per unknown normal, 1 per unknown
    offset (3 per touched plane where the formulation uses no plane pose)."""
    if not problem.formulation_rule.uses_plane_poses:
        return 3 * len(problem.touches.plane_labels)
    return sum(2 * (not g.normal_known) + (not g.offset_known) for g in problem.groups)


def fitted_unknowns(problem: Problem, x) -> float:
    """How many unknowns the fit at ``x`` spent on the plane residuals: their count, or under a
    ridge or prior the effective number, the trace of the hat matrix J (J'J + Lambda)^-1 J' (its
    own Jacobian pass, so only for regularised problems)."""
    planes = 0 if problem.formulation_rule.estimates_planes else n_plane_unknowns(problem)
    if not problem.ridge.any():
        return problem.n_unknowns + planes
    J = problem.residual_jacobian(x)[1]
    R = np.linalg.qr(np.vstack([J, np.diag(np.sqrt(problem.ridge))]), mode="r")
    return float(np.sum(np.linalg.lstsq(R.T, J.T, rcond=None)[0] ** 2)) + planes


def outliers(r: np.ndarray) -> np.ndarray:
    """Residuals beyond :func:`sigmas_limit` (over all of them)
    robust sigmas: candidate false triggers."""
    robust = mad_sigma(r)
    return np.abs(r) > sigmas_limit(len(r)) * robust if robust > 0 else np.zeros(len(r), bool)


def refit_without_outliers(problem: Problem, solver: Solver, x, r: np.ndarray, downdate=True):
    """The fit redone without its outliers, re-flagged against each refit until they settle (a
    least-squares fit spreads a false trigger over its neighbours and can hide a second one; at
    most SCREEN_ROUNDS refits), with the same free set and ridge.  Returns (the last problem, its
    plane residuals, their touches' plane labels, the outlier mask over ``problem``'s touches, its
    x); the kept touches of the fit itself (at ``x``, residuals ``r``) where a refit cannot be done
    or does not converge.  ``downdate``: each refit starts from the normal equations of the fit
    it starts at, less the rows of the touches set apart since (:func:`seed_downdated`), so its
    first linearisation costs a kinematics pass over those few touches only; else it linearises
    afresh.  The back-end's own stops (xtol, ftol, gtol) end it either way."""
    touches, flagged = problem.touches, outliers(r)
    judged = (problem, r[~flagged], touches.labels[~flagged], flagged, x)
    nothing_apart = np.zeros(len(touches), bool)
    origin = (problem, nothing_apart)  # what the start was fitted on: a problem, its touches apart
    for _ in range(SCREEN_ROUNDS):
        if flagged.all():  # nothing left to refit
            break
        try:
            # the last refit's x where it kept problem's plane groups (x means the same planes),
            # else the fit's
            start = judged[4] if judged[0].groups is problem.groups else x
            sub = warm_subproblem(problem, touches.subset(np.flatnonzero(~flagged)), start)
        except InputError:
            break
        if downdate:
            seed_downdated(problem, sub, *origin, ~flagged, start)
        result = solver.solve(sub)
        if not result.ok or sub.n_equations <= sub.n_unknowns:
            break
        judged = (sub, result_residuals(sub, result), sub.touches.labels, flagged, result.x)
        origin = (sub, flagged) if sub.groups is problem.groups else (problem, nothing_apart)
        # every touch against the planes the refit's robot fits to the kept ones: the kept tips
        # as the refit last evaluated them, a kinematics pass over the set-apart ones alone
        kept_tips, tips = sub.tips(result.x), np.empty((len(touches), 3))
        tips[~flagged] = kept_tips
        if flagged.any():
            apart = touches.readings[np.flatnonzero(flagged)]
            tips[flagged] = forward_kinematics(result.robot, apart)
        fitted = fit_planes(result.robot, problem.judged_planes, sub.touches, kept_tips)
        every = plane_deviations(result.robot, touches, fitted, tips)
        if (
            problem.formulation_rule.whitened
        ):  # in each touch's own sigma (the subset's x may lay out other planes)
            every = every / problem.formulation_rule.sigma
        again = np.abs(every) > sigmas_limit(len(every)) * mad_sigma(judged[1])
        if np.array_equal(again, flagged):
            break
        flagged = again
    return judged


def seed_downdated(problem: Problem, sub: Problem, origin: Problem, origin_apart, kept, x) -> bool:
    """Give ``sub`` (``problem`` on its touches ``kept``, starting at ``x``) its normal equations
    and residuals at ``x`` from those ``origin`` (``problem`` without its touches
    ``origin_apart``) kept there: the rows of the touches that left taken out, those of the
    touches that came back folded in, from a kinematics pass over those touches alone.  Only
    where ``x`` means the same unknowns in both (shared plane groups), the weights are the same
    (unweighted) and each touch has rows of its own, and where the change is a minority of the
    touches.  Returns whether ``sub`` was seeded (else it linearises itself)."""
    if (
        sub.groups is not problem.groups
        or problem.is_weighted
        or not problem.formulation_rule.per_touch
    ):
        return False
    known = origin.kept_linearisation(x)
    if known is None:
        return False
    factor, residual = known
    left = np.flatnonzero(~origin_apart & ~kept)
    back = np.flatnonzero(origin_apart & kept)
    if len(left) + len(back) >= np.count_nonzero(kept) / 2:  # a pass of sub's own is cheaper
        return False
    removed, _ = problem.touch_factor(x, left)
    added, r_back = problem.touch_factor(x, back)
    every = np.empty(len(kept))
    every[~origin_apart], every[back] = residual, r_back
    r = every[kept]
    sub.seed_start(factor.updated([added], [removed], float(r @ r)), r)
    return True


def warm_subproblem(problem: Problem, kept: TouchSet, x) -> Problem:
    """``problem`` on the touches ``kept``, same free set and ridge, its back-ends starting from
    ``x`` (a fit of ``problem`` or of an earlier subset: the minimum moves only by what the
    removed touches pulled, so a few iterations reach it instead of a climb from nominal), with
    a weighted formulation's weights evaluated there.  The planes keep ``problem``'s groups, so
    ``x`` means the same planes, where ``kept`` touches every one of them; else the subset's
    own groups and the nominal start."""
    # the labels each set finds once (the problem on kept asks too)
    shared = set(kept.plane_labels) == set(problem.touches.plane_labels)
    sub = problem.on_touches(kept, share_groups=shared)
    if not shared:
        return sub
    return sub.started_at(x).reweighted(x)[0]


def check_result(
    problem: Problem,
    result: Result,
    priors: PriorScales,
    noise: float,
    solver: Solver,
    *,
    noise_declared: bool = False,
    geometry: list[Finding] = (),
    noise_dof: float = np.inf,
    noise_source: str = "",
    geometric: float | None = None,
    scale_findings: list[Finding] = (),
    noise_independent: bool = True,
) -> Plausibility:
    """Judge a converged ``result`` of ``problem`` by ``solver`` (which refits without outliers; see
    the module docstring); ``geometry``: the findings of :func:`check_geometry` on its touches.
    ``noise``: the touch noise, declared, assumed, or estimated from the data with ``noise_dof``
    degrees of freedom (``noise_source`` says how); ``geometric``: the scatter parameter errors
    of the prior scales cause (:func:`.evidence.geometric_deviation`), which an estimated noise
    must not exceed; ``scale_findings``: the estimated prior scales' own findings.
    ``noise_independent``: whether an estimated noise was measured apart from the residual judged
    (repeated samples of the contacts); one estimated from that residual cannot judge it."""
    robot = problem.robot
    error = result.robot.parameters - problem.p0
    angles = robot.is_angle
    error[angles] = (error[angles] + np.pi) % (2 * np.pi) - np.pi  # an angle is known modulo a turn
    scale = priors.per_parameter(robot)
    k = sigmas_limit(len(problem.free_index))
    findings, size = _sign_and_size(problem, result, scale, k)
    shown = (
        1 if findings else 3
    )  # beside a mirrored or rescaled robot, the worst parameter is example enough
    prior_findings, largest = _prior(problem, result, error, scale, k, shown)
    findings += _stiffening(problem, result, k)
    residual_findings, residual, limit, set_apart = _residual(
        problem,
        result,
        solver,
        noise,
        noise_declared,
        noise_dof,
        noise_source,
        geometric,
        noise_independent,
    )
    return Plausibility(
        list(geometry) + findings + list(scale_findings) + prior_findings + residual_findings,
        noise,
        noise_declared,
        largest,
        k,
        size,
        residual,
        limit,
        set_apart,
        problem.formulation_rule.whitened,
        noise_dof,
        noise_source,
        geometric,
    )


def _stiffening(problem: Problem, result: Result, k: float) -> list[Finding]:
    """Compliances identified below 0 by more than ``k`` of their standard deviations: a joint
    does not yield against its load, so the torques' sign is wrong (the gravity vector, the
    masses or the centres of mass of the robot file) or the compliance stands in for another
    error."""
    robot, free = problem.robot, problem.free_index
    compliant = [i for i, j in enumerate(free) if robot.is_compliance[j]]
    values = result.robot.parameters[free]
    if not any(values[i] < 0 for i in compliant):
        return []
    sd = np.sqrt(np.diag(covariance(problem, result.x)[0])[: problem.n_params])
    sd = sd * problem.param_scale
    gravity = ", ".join(format_number(g) for g in robot.masses.gravity)
    return [
        Finding(
            "sign",
            problem.parameter_names[free[i]],
            f"{problem.parameter_names[free[i]]} is {format_number(values[i])} {COMPLIANCE_UNIT}, "
            f"{format_number(-values[i] / sd[i], 3)} standard deviations below 0 (limit "
            f"{format_number(k, 2)}): a joint does not yield against its load, so the gravity "
            f"torques have the wrong sign (gravity [{gravity}] m/s^2 in the reference frame, "
            "the links' masses and centres of mass) or the compliance stands in for another error",
        )
        for i in compliant
        if values[i] < -k * sd[i]
    ]


def noise_lower_bound(noise: float, dof: float) -> float:
    """The one-sided lower confidence bound at FALSE_ALARM of a noise level estimated with ``dof``
    degrees of freedom (chi-square); the level itself where it is known (``dof`` infinite)."""
    if not np.isfinite(dof):
        return noise
    return noise * float(np.sqrt(dof / chi2_isf(dof, FALSE_ALARM)))


def _sets_scale(problem: Problem) -> bool:
    """Whether the planes file gives the fit a length: a gauge or a known offset it uses."""
    return problem.formulation_rule.uses_plane_poses and problem.planes.sets_scale


def _sign_and_size(
    problem: Problem, result: Result, scale: np.ndarray, k: float
) -> tuple[list[Finding], float]:
    """Nominal lengths (beyond ``k`` prior scales) that changed sign, and the robot's length scale
    factor against 1 +- the spread the priors of the free parameters allow."""
    p0, p, is_length = problem.p0, result.robot.parameters, problem.robot.is_length
    names, unit = problem.parameter_names, problem.robot.length_unit
    significant = is_length & (np.abs(p0) > k * scale)
    flipped = significant & (np.sign(p) == -np.sign(p0))
    if flipped.sum() > significant.sum() / 2:
        findings = [
            Finding(
                "sign",
                "robot",
                f"{int(flipped.sum())} of {int(significant.sum())} nominal lengths "
                "changed sign (a mirrored robot)"
                + (
                    ": a gauge distance or known offset with the wrong sign?"
                    if _sets_scale(problem)
                    else ""
                ),
            )
        ]
    else:
        findings = [
            Finding(
                "sign",
                names[j],
                f"{names[j]} changed sign ({format_number(p0[j])} -> {format_number(p[j])} {unit})",
            )
            for j in np.flatnonzero(flipped)
        ]
    # measured on the tips (scaling every length scales every tip exactly), so a parameterisation
    # that holds one length and lets a parallel one carry its share (Hayati's d) measures the same
    # size; the statistic is an average over touches, so a strided subset of them suffices
    q = problem.touches.q[:: max(1, len(problem.touches) // SIZE_SAMPLE)]
    tips0, J = tip_jacobian(problem.robot, q)
    norm2 = float(np.sum(tips0 * tips0))
    size = float(np.sum(forward_kinematics(result.robot, q) * tips0) / norm2)
    # the spread the priors of the free parameters allow, to first order: every length moves the
    # size, and so does an angle with a long lever (a DH twist between near-parallel axes)
    gradient = np.einsum("mc,mcn->n", tips0, J[:, :, problem.free_index]) / norm2
    size_limit = sigmas_limit(1) * float(np.linalg.norm(gradient * scale[problem.free_index]))
    if size > 0 and abs(size - 1) > size_limit:  # a negative size is the mirrored robot above
        findings.append(
            Finding(
                "size",
                "robot",
                f"the robot {'grew' if size > 1 else 'shrank'} to "
                f"{format_number(size)} times its nominal size (limit 1 +- "
                f"{format_number(size_limit, 2)})"
                + (
                    ": a gauge distance or known offset in the wrong unit?"
                    if _sets_scale(problem)
                    else ""
                ),
            )
        )
    return findings, size


def _prior(
    problem: Problem, result: Result, error: np.ndarray, scale: np.ndarray, k: float, shown: int
) -> tuple[list[Finding], float]:
    """The free parameters whose error exceeds ``k`` prior scales, each widened by its own standard
    deviation from the fit (the covariance, computed only when the prior alone is exceeded); at
    most ``shown`` named, worst first; and the largest ratio."""
    free, unit = problem.free_index, problem.robot.length_unit
    spread = scale[free].copy()
    beyond = np.abs(error[free]) > k * spread
    if beyond.any():
        cov = covariance(problem, result.x)[0]
        estimate_sd = np.sqrt(np.diag(cov)[: problem.n_params]) * problem.param_scale
        spread[beyond] = np.hypot(spread, estimate_sd)[beyond]
    ratio = np.abs(error[free]) / spread
    findings = []
    for i in np.argsort(-ratio)[:shown]:
        j, name = free[i], problem.parameter_names[free[i]]
        if ratio[i] > k:
            where = (
                unit
                if problem.robot.is_length[j]
                else COMPLIANCE_UNIT
                if problem.robot.is_compliance[j]
                else "rad"
            )
            widened = (
                f", {format_number(spread[i])} with its fit uncertainty"
                if spread[i] > scale[j]
                else ""
            )
            findings.append(
                Finding(
                    "prior",
                    name,
                    f"{name} moved {format_number(error[j])} {where} from nominal "
                    f"{format_number(problem.p0[j])}, {format_number(ratio[i], 3)} standard "
                    f"deviations (prior {format_number(scale[j])} {where}{widened}; limit "
                    f"{format_number(k, 2)})",
                )
            )
    return findings, float(ratio.max()) if len(ratio) else 0.0


def _residual(
    problem: Problem,
    result: Result,
    solver: Solver,
    noise: float,
    declared: bool,
    noise_dof: float = np.inf,
    noise_source: str = "",
    geometric: float | None = None,
    independent: bool = True,
):
    """The plane residuals' sum of squares against the chi-square quantile at its degrees of
    freedom for ``noise`` (for a noise estimated apart from these residuals with ``noise_dof``
    degrees of freedom, the F quantile of the ratio of the two mean squares: a lack-of-fit test),
    outliers set apart (see :func:`refit_without_outliers`); an estimated noise whose lower bound
    exceeds the ``geometric`` scatter; and no improvement over the start where either fails.  A
    noise estimated from these residuals (not ``independent``) makes the mean squares' ratio 1
    by construction, so the residual is then not judged (its limit NaN), nor a weighted one
    against a noise model estimated from an unweighted fit's residuals.  Returns (findings, RMS,
    its limit, outliers): the touches' RMS and the RMS the test allows (for a weighted fit, over
    the degrees of freedom, so that 1 is the noise model's own level)."""
    whitened = problem.formulation_rule.whitened
    if whitened:  # residuals in units of each touch's standard deviation under the noise model
        noise, unit, noise_dof, geometric = 1.0, "sigma", np.inf, None
    else:
        unit = problem.robot.length_unit
    judged, r, x = problem, result_residuals(problem, result), result.x
    labels, set_apart = problem.touches.labels, outliers(r)
    if set_apart.any():
        judged, r, labels, set_apart, x = refit_without_outliers(problem, solver, x, r)
    dof = max(len(r) - fitted_unknowns(judged, x), 1.0)
    if np.isfinite(noise_dof):  # both mean squares estimated: their ratio is F(dof, noise_dof)
        quantile = dof * float(f_ppf(dof, noise_dof, 1 - FALSE_ALARM))
    else:
        quantile = float(chi2_isf(dof, FALSE_ALARM))  # of the sum of squares over noise**2
    if whitened:  # each residual has unit variance: the sum of squares over its degrees of freedom
        residual, limit = float(np.sqrt(np.sum(r**2) / dof)), float(np.sqrt(quantile / dof))
    else:  # a touch-space RMS the user can check, per touch as per plane: the same test
        residual, limit = rms(r), noise * float(np.sqrt(quantile / len(r)))
    if (np.isfinite(noise_dof) and not independent) or (
        whitened and problem.noise is not None and problem.noise.source == "estimated"
    ):
        limit = float("nan")  # no test of a residual against the noise estimated from it
    findings = []
    low = noise_lower_bound(noise, noise_dof)
    too_noisy = np.isfinite(noise_dof) and geometric is not None and low > geometric
    if too_noisy:
        worst = max(dict.fromkeys(labels.tolist()), key=lambda label: rms(r[labels == label]))
        findings.append(
            Finding(
                "residual",
                f"plane {worst}",
                f"the touches scatter {format_number(noise)} {unit} about their planes (touch "
                f"noise {noise_source}; at least {format_number(low)} {unit}), more than the "
                f"{format_number(geometric)} {unit} that parameter errors of the prior scales "
                "would cause: these touches do not fit this robot on these planes; worst on "
                f"plane {worst} ({format_number(rms(r[labels == worst]))} {unit})"
                + (f", {int(set_apart.sum())} outliers set apart" if set_apart.any() else ""),
            )
        )
    if residual > limit:
        worst = max(dict.fromkeys(labels.tolist()), key=lambda label: rms(r[labels == label]))
        if whitened:
            what = (
                f"weighted residual RMS {format_number(residual)} (each touch divided by its "
                "standard deviation under the noise model) is above 1: the noise model "
                f"understates the touch noise (limit {format_number(limit)})"
            )
        else:
            source = (
                "declared with `noise`"
                if declared
                else f"{noise_source}: the fit leaves more than the noise"
                if np.isfinite(noise_dof)
                else (
                    "planecal's default for a touch probe, as the touches do not determine it; "
                    "declare the real noise: `noise` for an unweighted fit, or `noise_model` for "
                    "the weighted one"
                )
            )
            what = (
                f"plane residual RMS {format_number(residual)} {unit} is above the "
                f"{format_number(noise)} {unit} touch noise ({source}; limit "
                f"{format_number(limit)} {unit})"
            )
        findings.append(
            Finding(
                "residual",
                f"plane {worst}",
                f"{what}, worst on plane {worst} "
                f"({format_number(rms(r[labels == worst]))} {unit})"
                + (f", {int(set_apart.sum())} outliers set apart" if set_apart.any() else ""),
            )
        )
    if residual > limit or too_noisy:
        if result.cost > (1 - MIN_IMPROVEMENT) * problem.start_cost:
            findings.append(
                Finding(
                    "no improvement",
                    "fit",
                    f"the fit lowered the cost by only "
                    f"{format_number(100 * (1 - result.cost / problem.start_cost), 2)} % from the "
                    "nominal start: the model cannot explain these touches",
                )
            )
    return findings, residual, limit, int(set_apart.sum())
