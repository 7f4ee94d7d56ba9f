"""The residual figures a refusal and the summary print are touch-space numbers the user can check:
the touches' RMS distance from their planes, per plane as overall, with no degrees-of-freedom
correction folded in (the chi-square test moves into the limit instead)."""

from __future__ import annotations

import re

import numpy as np
import pytest
from test_small_data import calibrated_table_case, table_case

import planecal
from planecal.calibration.flow import ImplausibleResultError
from planecal.calibration.gate import FALSE_ALARM
from planecal.models.numerics import rms
from planecal.models.planes import fit_planes
from planecal.models.tips import plane_deviations

NUMBER = r"([-+0-9.e]+)"


def test_a_one_plane_refusal_gives_one_rms_overall_and_for_its_plane():
    """One table, the minimal identifiable set of a 15-joint chain: refused on its residual, and
    the overall RMS is the one plane's RMS (it was the sum of squares over the few degrees of
    freedom left, 1.3 times the plane's figure)."""
    ds = table_case(25, 2)
    with pytest.raises(ImplausibleResultError) as refused:
        planecal.calibrate(ds.nominal, ds.planes, ds.touches, free="identifiable")
    message = str(refused.value)
    overall = re.search(rf"plane residual RMS {NUMBER} mm is above", message)
    worst = re.search(rf"worst on plane T \({NUMBER} mm\)", message)
    assert overall and worst, message
    assert overall.group(1) == worst.group(1)


def test_the_summary_residual_is_the_touches_rms_and_its_limit_the_chi_square_test():
    """The plausibility line's RMS is the RMS of the calibrated robot's touches from the planes
    fitted with it, and its limit the touch noise scaled by the chi-square quantile at the fit's
    degrees of freedom over the touch count: the same decision as the sum-of-squares test."""
    from scipy.special import chdtri

    ds, calibration = calibrated_table_case(25, 2)
    p = calibration.plausibility
    deviations = plane_deviations(
        calibration.robot, ds.touches, fit_planes(calibration.robot, ds.planes, ds.touches)
    )
    assert p.passed and not p.whitened and p.outliers == 0
    np.testing.assert_allclose(p.residual_rms, rms(deviations), rtol=1e-6)
    n = len(ds.touches)
    # the limit is noise * sqrt(q(dof) / n) for some dof between 1 and n: recover dof and check it
    ratio = (p.residual_limit / p.noise) ** 2 * n
    dofs = np.arange(1, n + 1)
    assert np.min(np.abs(chdtri(dofs, FALSE_ALARM) - ratio)) < 1e-9 * ratio
    summary = calibration.summary()
    shown = re.search(rf"residual RMS {NUMBER} mm \(limit {NUMBER} mm", " ".join(summary.split()))
    assert shown, summary
    np.testing.assert_allclose(float(shown.group(1)), rms(deviations), rtol=1e-3)
