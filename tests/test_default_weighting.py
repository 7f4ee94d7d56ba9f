"""Weighting by default: the variance components' design, when the default fit is weighted by
the noise model its residuals estimate, and when it says why not."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import planecal
from planecal.experiments.metrics import identifiable_position_rms
from planecal.models.noise import estimate_noise, variance_design
from planecal.models.simulate import SimulatedPlane, paper_spec, simulate


def test_the_design_is_the_expected_squared_residual_of_a_linear_fit():
    """E r^2 = (M o M)(a g + b) for r = M e, M = I - H: the design's closed form against the
    explicit N x N matrix."""
    rng = np.random.default_rng(0)
    J = rng.normal(size=(60, 7))
    gain = rng.uniform(0.5, 20.0, 60)
    H = J @ np.linalg.pinv(J)
    M2 = (np.eye(60) - H) ** 2
    a, b = 0.3, 1.7
    np.testing.assert_allclose(variance_design(gain, J) @ [a, b], M2 @ (a * gain + b), rtol=1e-10)


def test_the_leverages_remove_the_bias_of_the_components():
    """Residuals of a linear least-squares fit whose high-gain rows carry high leverage: the
    leverage-blind estimate puts encoder variance into the constant, the design does not."""
    rng = np.random.default_rng(1)
    N, n = 200, 60
    gain = rng.uniform(1.0, 100.0, N)
    J = rng.normal(size=(N, n)) * gain[:, None] ** 1.5  # leverage grows with the gain
    a, b = 1e-4, 1e-3
    blind, exact = [], []
    for _ in range(40):
        e = rng.normal(0.0, np.sqrt(a * gain + b))
        r = e - J @ np.linalg.lstsq(J, e, rcond=None)[0]
        blind.append(estimate_noise(gain, r, N - n).encoder ** 2)
        exact.append(estimate_noise(gain, r, N - n, variance_design(gain, J)).encoder ** 2)
    assert abs(np.mean(exact) / a - 1) < 0.1
    assert np.mean(blind) / a < 0.8


@pytest.fixture(scope="module")
def encoder_cells():
    """Five PUMA cells with encoder noise, each calibrated by default, at the true noise model
    and unweighted."""
    cells = []
    for seed in range(5):
        data = simulate(paper_spec(gauge=True, encoder_noise=5e-5, seed=seed))
        fits = {
            "default": planecal.calibrate(data.nominal, data.planes, data.touches),
            "truth": planecal.calibrate(
                data.nominal, data.planes, data.touches, noise_model=data.spec.noise_model()
            ),
            "unweighted": planecal.calibrate(
                data.nominal, data.planes, data.touches, formulation="point-to-plane"
            ),
        }
        cells.append((data, fits))
    return cells


def test_encoder_noise_weights_the_default_fit(encoder_cells):
    """Each default fit is weighted by an estimate near the true encoder noise; over the seeds
    its identifiable position error is that of the fit at the true noise model, within 15 %, and
    below the unweighted fit's."""
    errors = {"default": [], "truth": [], "unweighted": []}
    for data, fits in encoder_cells:
        calibration = fits["default"]
        assert calibration.problem.formulation == "weighted-point-to-plane"
        weighting = calibration.weighting
        assert weighting.weighted and weighting.model.source == "estimated"
        assert weighting.model.encoder == pytest.approx(5e-5, rel=0.3)
        assert fits["truth"].weighting is None and fits["unweighted"].weighting is None
        for name, c in fits.items():
            errors[name].append(
                identifiable_position_rms(c.problem_all, c.robot, data.actual, data.test_q)
            )
    summary = " ".join(encoder_cells[0][1]["default"].summary().split())
    assert "weighted by default" in summary
    assert "not judged: the noise model is estimated" in summary
    assert encoder_cells[0][1]["default"].to_dict()["weighting"]["weighted"] is True
    median = {name: np.median(values) for name, values in errors.items()}
    assert median["default"] < 1.15 * median["truth"]
    assert median["default"] < median["unweighted"]


def test_a_declared_noise_is_not_second_guessed(encoder_cells):
    data = encoder_cells[0][0]
    calibration = planecal.calibrate(data.nominal, data.planes, data.touches, noise=0.05)
    assert calibration.weighting is None
    assert calibration.problem.formulation == "point-to-plane"


def test_small_data_stays_with_the_evidence_and_says_so():
    tilted = (
        SimulatedPlane("A", (1.0, 0.35, 0.2), 550.0, normal_known=False),
        SimulatedPlane("B", (0.3, 1.0, -0.25), 500.0, normal_known=False),
        SimulatedPlane("C", (0.25, -0.3, 1.0), 50.0, normal_known=False),
    )
    spec = paper_spec(robot="ur5", planes=tilted, touches_per_plane=15, encoder_noise=5e-5)
    data = simulate(replace(spec, test_touches_per_plane=0))
    calibration = planecal.calibrate(data.nominal, data.planes, data.touches)
    assert not calibration.weighting.weighted
    assert "fewer than 5 per unknown" in calibration.weighting.reason
    assert calibration.variance_components is not None
    assert "not weighted:" in calibration.summary()
    assert calibration.problem.formulation == "point-to-plane"


def test_the_two_component_fit_is_scipys_nonnegative_least_squares():
    from scipy.optimize import nnls

    from planecal.models.noise import nonnegative_pair

    rng = np.random.default_rng(2)
    for _ in range(300):
        A, y = rng.normal(size=(25, 2)), rng.normal(size=25)
        np.testing.assert_allclose(nonnegative_pair(A, y), nnls(A, y)[0], atol=1e-10)


@pytest.mark.parametrize(
    ("encoder", "why"),
    [
        (0.0, "does not grow with the encoder gain"),
        (1e-5, "would shrink no direction's variance by more than"),
    ],
)
def test_a_weighting_that_cannot_gain_is_not_made(encoder, why):
    """Touches enough to estimate the components closely: without encoder noise the residuals
    show no encoder component (seed 5: t below the 1 % level); with 1e-5 rad under the probe's
    0.1 mm steps they show one, but weighting by it would shrink no direction's variance by 1 %.
    Either way no weighted refit is made and the summary says why."""
    spec = paper_spec(gauge=True, touches_per_plane=3000, encoder_noise=encoder, seed=5)
    data = simulate(replace(spec, test_touches_per_plane=0))
    calibration = planecal.calibrate(data.nominal, data.planes, data.touches)
    assert calibration.problem.formulation == "point-to-plane"
    assert not calibration.weighting.weighted
    assert why in calibration.weighting.reason


def test_the_variance_gain_is_the_covariances_ratio():
    """Against the covariances computed directly: the largest ratio of a direction's variance,
    unweighted over weighted, and 1 for uniform variances."""
    from planecal.calibration.weighting import variance_gain

    rng = np.random.default_rng(3)
    J = rng.normal(size=(80, 4))
    v = rng.uniform(0.2, 5.0, 80)
    ols = np.linalg.inv(J.T @ J) @ (J.T * v) @ J @ np.linalg.inv(J.T @ J)
    gls = np.linalg.inv((J.T / v) @ J)
    L = np.linalg.cholesky(gls)
    expected = np.linalg.eigvalsh(np.linalg.inv(L) @ ols @ np.linalg.inv(L).T).max()
    assert variance_gain(J, v) == pytest.approx(expected, rel=1e-9)
    assert variance_gain(J, np.full(80, 2.0)) == pytest.approx(1.0, abs=1e-12)
