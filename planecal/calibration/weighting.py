"""Weighting by default: where no noise is declared, the residuals of the unweighted fit say
whether a touch's noise depends on its configuration, and the fit is weighted by the noise model
they estimate where they can separate its two variance components.

Only a fit that passed the gate unweighted is weighted (a weighted residual is not judged, so a
refusal must stand), and not for small data, where the evidence estimates the touch noise with
the prior scales of every class (:mod:`.evidence`), which it does for one noise level only.
Encoder noise puts variance s_q^2 |J_q' n|^2 on a touch's plane distance (the encoder gain g_i
of :func:`planecal.models.noise.encoder_gain`), the probe a constant variance; with enough
residual degrees of freedom and gains that differ enough between touches (their coefficient of
variation at least MIN_GAIN_SPREAD; else the two components are confounded)
:func:`planecal.models.noise.estimate_noise` fits both to the squared residuals of a
least-squares fit.  Where, under the estimated variances, weighting would shrink no
combination's variance by more than 1 % (:func:`variance_gain`: the unweighted fit's covariance
against the weighted one's, on the fit's own Jacobian), the unweighted fit stands; otherwise the
weighted fit follows, through the same model choice, priors and gate.  Its
residual is not judged against a model estimated from nearly the same residuals (it would pass
by construction).  Where the weighted refit fails to converge or fails the gate, the unweighted
fit is kept; the summary says which and why.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from planecal.calibration.fit import Attempt, Settings, attempt, fit_residuals, noise_residuals
from planecal.calibration.map_fit import WEIGHTED_NOISE
from planecal.calibration.model_choice import SMALL_DATA_RATIO, small_data
from planecal.models.data import PlaneSet, TouchSet
from planecal.models.errors import InputError
from planecal.models.kinematics import Robot
from planecal.models.noise import NoiseModel
from planecal.solvers import SolverError

WEIGHTED_FORMULATION = "weighted-point-to-plane"
MIN_GAIN_SPREAD = 0.1  # coefficient of variation of the encoder gains below which a, b confound
# the least efficiency of the unweighted fit relative to the weighted one, in its worst direction,
# at which weighting is not worth a refit
MIN_GAIN_EFFICIENCY = 0.99


@dataclass(frozen=True)
class Weighting:
    """Whether the default fit was weighted, why, and the noise model the unweighted fit's
    residuals estimate (None where they cannot)."""

    weighted: bool
    reason: str
    model: NoiseModel | None = None

    def describe(self) -> str:
        return f"{'weighted by default' if self.weighted else 'not weighted'}: {self.reason}"

    def to_dict(self) -> dict:
        return {
            "weighted": self.weighted,
            "reason": self.reason,
            "encoder": None if self.model is None else self.model.encoder,
            "repeatability": None if self.model is None else self.model.repeatability,
        }


def default_weighting(
    robot: Robot, planes: PlaneSet, touches: TouchSet, settings: Settings, fit: Attempt
) -> tuple[Attempt, Settings, Weighting]:
    """The fit to keep, its settings and the :class:`Weighting` that says which (see the module
    text); ``fit`` is the unweighted one on ``settings``.  The components are fitted to the
    residuals of ``fit`` where they are one distance per touch, else to those of the
    least-squares point-to-plane fit of the minimal identifiable set."""
    if not fit.result.ok:
        return fit, settings, Weighting(False, "the unweighted fit did not converge")
    if not fit.plausibility.passed:
        reason = "the unweighted fit failed the plausibility gate, which a weighted fit cannot pass"
        return fit, settings, Weighting(False, reason)
    problem = fit.problem
    if small_data(problem):
        reason = (
            f"{problem.n_residuals} residuals for {problem.n_unknowns} unknowns, fewer than "
            f"{SMALL_DATA_RATIO} per unknown: the evidence estimates one touch noise with the "
            "prior scales instead of two noise components"
        )
        return fit, settings, Weighting(False, reason)
    try:
        sample = (
            fit_residuals(problem, fit.result)
            if problem.formulation_rule.per_touch and problem.n_residuals == len(problem.touches)
            else noise_residuals(settings.solver, robot, planes, touches, "identifiable", None)
        )
        gain = sample.gain
        spread = float(np.std(gain) / np.mean(gain)) if np.mean(gain) > 0 else 0.0
        if spread < MIN_GAIN_SPREAD:
            reason = (
                f"the touches' encoder gains vary by {spread:.2g} of their mean (less than "
                f"{MIN_GAIN_SPREAD:g}): encoder and constant noise cannot be told apart"
            )
            return fit, settings, Weighting(False, reason)
        model = sample.estimate()
    except (InputError, SolverError) as exc:
        return fit, settings, Weighting(False, str(exc))
    gain_factor = variance_gain(sample.jacobian, model.encoder**2 * gain + model.constant_variance)
    if gain_factor <= 1.0 / MIN_GAIN_EFFICIENCY:
        reason = (
            f"under the noise model the residuals estimate (encoder {model.encoder:.3g} rad, "
            f"constant {model.repeatability:.3g} {robot.length_unit}) weighting would shrink no "
            f"direction's variance by more than {1 - 1 / gain_factor:.1%}"
        )
        return fit, settings, Weighting(False, reason, model)
    weighted = replace(
        settings, formulation=WEIGHTED_FORMULATION, noise_model=model, declared=WEIGHTED_NOISE
    )
    refit = attempt(robot, planes, touches, weighted)
    if not refit.result.ok:
        reason = (
            f"the fit weighted by the estimated noise model ended {refit.result.status.value}; "
            "the unweighted fit is kept"
        )
        return fit, settings, Weighting(False, reason, model)
    if not refit.plausibility.passed:
        reason = (
            "the fit weighted by the estimated noise model failed the plausibility gate ("
            + "; ".join(refit.plausibility.failed)
            + "); the unweighted fit, which passed, is kept"
        )
        return fit, settings, Weighting(False, reason, model)
    reason = (
        "the unweighted fit's residuals estimate the noise model (encoder "
        f"{model.encoder:.3g} rad, constant {model.repeatability:.3g} {robot.length_unit}), and "
        "each touch is weighted by its standard deviation under it"
    )
    return refit, weighted, Weighting(True, reason, model)


def variance_gain(jacobian: np.ndarray, variance: np.ndarray) -> float:
    """The largest factor by which weighting shrinks the variance of a combination of the
    unknowns: the top eigenvalue of C_gls^-1 C_ols, C_ols = (J'J)^-1 J'VJ (J'J)^-1 the unweighted
    fit's covariance under the variances V and C_gls = (J'V^-1 J)^-1 the weighted one's (at least
    1: generalised least squares is the best linear unbiased estimator)."""
    J = jacobian / np.linalg.norm(jacobian, axis=0).clip(min=1e-300)
    gram = J.T @ J
    inverse = np.linalg.pinv(gram)
    ols = inverse @ (J.T * variance) @ J @ inverse
    gls_information = (J.T / variance) @ J
    eigenvalues = np.linalg.eigvals(gls_information @ ols)
    return float(max(np.max(eigenvalues.real), 1.0))
