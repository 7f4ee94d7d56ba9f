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
least-squares fit, and weighting needs the encoder part significant (a one-sided test at
ENCODER_LEVEL, :func:`planecal.models.noise.fit_components`): a residual that grows with the
encoder gain may also be an error the model lacks (joint compliance), which the summary says,
and one beyond any encoder's noise (PLAUSIBLE_ENCODER) is left unweighted as such.
Where, under the estimated variances, weighting would shrink no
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
from planecal.models.distributions import normal_quantile
from planecal.models.errors import InputError
from planecal.models.kinematics import Robot
from planecal.models.noise import NoiseModel
from planecal.solvers import SolverError

WEIGHTED_FORMULATION = "weighted-point-to-plane"
# rad: above this no joint encoder's noise (2 pi / 2^11 / sqrt 12 = 8.9e-4 rad is an 11-bit
# encoder's quantisation; robot joints carry 17 bits and more), so an error the model lacks
PLAUSIBLE_ENCODER = 1e-3
ENCODER_LEVEL = 0.01  # one-sided level of the test that the residuals carry an encoder component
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
            if problem.formulation_rule.per_touch
            and problem.n_residuals == len(problem.touches)
            and not problem.ridge.any()  # a MAP fit's residuals are shrunk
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
        model, t = sample.estimate()
    except (InputError, SolverError) as exc:
        return fit, settings, Weighting(False, str(exc))
    threshold = float(normal_quantile(1.0 - ENCODER_LEVEL))
    if not t > threshold:
        reason = (
            f"the residuals' variance does not grow with the encoder gain (t {t:.3g} <= "
            f"{threshold:.3g}, the one-sided {ENCODER_LEVEL:.0%} level): no encoder component "
            "to weight by"
        )
        return fit, settings, Weighting(False, reason, model)
    if model.encoder > PLAUSIBLE_ENCODER:
        reason = (
            f"the residuals' variance grows with the encoder gain (t {t:.3g}) as encoder noise of "
            f"{model.encoder:.3g} rad would make it, more than any joint encoder's (above "
            f"{PLAUSIBLE_ENCODER:g} rad, coarser than an 11-bit encoder's quantisation): an "
            "error the model lacks grows with the joints' lever arms (joint compliance, a gear "
            "ratio), which weighting would hide; the unweighted fit is kept"
            + compliance_hint(robot)
        )
        return fit, settings, Weighting(False, reason, model)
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
        f"the residuals' variance grows with the encoder gain (t {t:.3g}) as encoder noise of "
        f"{model.encoder:.3g} rad with a constant {model.repeatability:.3g} {robot.length_unit} "
        "would make it, or an error the model lacks that grows with the joints' lever arms; each "
        "touch is weighted by its standard deviation under that noise model"
        + compliance_hint(robot)
    )
    return refit, weighted, Weighting(True, reason, model)


def compliance_hint(robot: Robot) -> str:
    """Where the robot has masses but models no compliance: that ``compliance`` can test it."""
    if robot.masses is None or robot.compliance is not None:
        return ""
    return "; the links' masses are given: `compliance` tests whether joint compliance explains it"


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
