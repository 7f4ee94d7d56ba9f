"""Weighted point-to-plane (GLS): the noise model, its estimation from residuals, re-weighting,
the analytic efficiency of each estimator, and the calibrate command's noise flags."""

import re

import numpy as np
import pytest

from planecal import cli, solvers
from planecal.experiments import metrics
from planecal.models.build import build_problem
from planecal.models.data import TouchSet
from planecal.models.errors import InputError
from planecal.models.identifiability import identifiable_problem
from planecal.models.kinematics import joint_jacobian
from planecal.models.noise import NoiseModel, encoder_gain, estimate_noise
from planecal.models.simulate import SimulationSpec, paper_spec, simulate
from planecal.solvers import base

JOINT_NOISE = SimulationSpec(
    touches_per_plane=25,
    test_configurations=10,
    encoder_noise=5e-5,
    probe_repeatability=0.001,
    seed=2,
)  # the paper's protocol, joint noise


@pytest.fixture(scope="module")
def joint_noise_data():
    return simulate(JOINT_NOISE)


def true_normals(ds):
    return {k: n for k, (n, _) in ds.true_planes.items()}


def test_weights_are_one_over_the_noise_model_sigma(joint_noise_data):
    ds, noise = joint_noise_data, JOINT_NOISE.noise_model()
    plain = build_problem(ds.nominal, ds.planes, ds.touches, "point-to-plane", free="all")
    weighted = build_problem(
        ds.nominal, ds.planes, ds.touches, "weighted-point-to-plane", free="all", noise=noise
    )
    normals = np.array([grp.normal for grp in plain.groups])[
        plain.formulation_rule.layout.touch_group
    ]
    _, Jq = joint_jacobian(ds.nominal, ds.touches.q)
    sigma = np.sqrt(noise.encoder**2 * encoder_gain(Jq, normals) + 0.1**2 / 12 + 0.001**2)
    assert sigma.max() > 1.5 * sigma.min()  # the joint noise reaches the planes unequally
    np.testing.assert_allclose(
        weighted.residual(weighted.x0), plain.residual(plain.x0) / sigma, rtol=1e-12
    )
    np.testing.assert_allclose(
        weighted.jacobian(weighted.x0), plain.jacobian(plain.x0) / sigma[:, None], rtol=1e-12
    )


def test_the_chunked_factor_is_weighted_as_the_residual(joint_noise_data):
    """lm and the analysis read the problem through its chunked factor: it must carry the weights
    (a residual cached by the factor pass is what the shared checks judge afterwards)."""
    ds = joint_noise_data
    weighted = build_problem(
        ds.nominal,
        ds.planes,
        ds.touches,
        "weighted-point-to-plane",
        free="all",
        noise=JOINT_NOISE.noise_model(),
    )
    x = np.full(weighted.n_unknowns, 1e-3)
    r, J = weighted.residual_jacobian(x)
    factor = weighted.factor(x, triangular=True)
    fresh = build_problem(
        ds.nominal,
        ds.planes,
        ds.touches,
        "weighted-point-to-plane",
        free="all",
        noise=JOINT_NOISE.noise_model(),
    )
    fresh.factor(x, triangular=True)
    np.testing.assert_allclose(
        fresh.residual(x), r, rtol=1e-12
    )  # the factor pass's cached residual
    gram = J.T @ J
    np.testing.assert_allclose(factor.gram, gram, rtol=1e-9, atol=1e-12 * np.abs(gram).max())
    assert factor.rss == pytest.approx(float(r @ r), rel=1e-12)


def test_weighted_formulation_needs_a_noise_model(joint_noise_data):
    ds = joint_noise_data
    with pytest.raises(InputError, match="needs a noise model"):
        build_problem(ds.nominal, ds.planes, ds.touches, "weighted-point-to-plane")
    with pytest.raises(InputError, match="positive"):
        NoiseModel()


def test_reweighting_evaluates_the_weights_at_the_estimate(joint_noise_data, monkeypatch):
    ds, noise = joint_noise_data, JOINT_NOISE.noise_model()
    problem = build_problem(
        ds.nominal, ds.planes, ds.touches, "weighted-point-to-plane", noise=noise
    )
    assert problem.reweighted(problem.x0)[1] == 0.0
    once = solvers.get_solver("lm").solve(problem)
    assert once.info["reweights"] == 0  # weights at nominal and at the estimate differ by a few %
    moved, change = problem.reweighted(once.x)
    at_estimate = build_problem(
        once.robot,
        ds.planes,
        ds.touches,
        "weighted-point-to-plane",
        free=problem.free_names,
        noise=noise,
    )
    # the estimate's robot with the planes at the estimate (the initial fits there are those planes
    # to 1e-6)
    np.testing.assert_allclose(
        moved.formulation_rule.sigma, at_estimate.formulation_rule.sigma, rtol=1e-4
    )
    assert 1e-4 < change < base.REWEIGHT_TOLERANCE
    monkeypatch.setattr(base, "REWEIGHT_TOLERANCE", 0.0)  # every change now asks for a re-solve
    passes, times, solve_once = [], [], base.Solver.solve_once

    def counted(self, problem):
        passes.append((problem, solve_once(self, problem)))
        times.append((passes[-1][1].setup_time, passes[-1][1].solve_time))  # its own, as returned
        return passes[-1][1]

    monkeypatch.setattr(base.Solver, "solve_once", counted)
    settled = solvers.get_solver("lm").solve(problem)
    assert (
        settled.ok and 1 <= settled.info["reweights"] <= base.MAX_REWEIGHTS
    )  # stops once no weight moves
    # one solve, then one per reweight, each from the result it reweights: a few steps, not a
    # climb from the start again; the result's times are those of every solve
    assert len(passes) == 1 + settled.info["reweights"] and passes[-1][1] is settled
    assert passes[0][1].iterations == once.iterations
    for (_, before), (resolved, after) in zip(passes, passes[1:]):
        np.testing.assert_array_equal(resolved.x0, before.x)
        assert 1 <= after.iterations < once.iterations
    assert (settled.setup_time, settled.solve_time) == pytest.approx(np.sum(times, axis=0))
    np.testing.assert_allclose(settled.x, once.x, atol=0.05 * np.abs(once.x).max())


def test_estimated_variance_components_recover_the_model():
    rng = np.random.default_rng(0)
    gain = rng.uniform(1e4, 4e5, 20000)  # |J_q' n|^2 in mm^2 / rad^2, as for the PUMA
    residuals = rng.normal(0.0, np.sqrt(5e-5**2 * gain + 0.03**2)) * np.sqrt(0.99)
    found = estimate_noise(gain, residuals, dof=int(0.99 * len(gain)))
    assert found.source == "estimated"
    assert found.encoder == pytest.approx(5e-5, rel=0.05)
    assert found.repeatability == pytest.approx(0.03, rel=0.05)


def test_analytic_efficiency_orders_the_estimators(joint_noise_data):
    """With joint noise, the predicted mean squared error of each estimator against the bound:
    weighting attains it (GLS is the BLUE), unweighted point-to-plane does not, differencing
    consecutive touches (eq. 7) loses the most."""
    ds, noise = joint_noise_data, JOINT_NOISE.noise_model()
    efficiency = {}
    for formulation in ("aligned-difference", "point-to-plane", "weighted-point-to-plane"):
        problem, full, _ = identifiable_problem(
            ds.nominal, ds.planes, ds.touches, formulation, noise=noise
        )
        crb = metrics.cramer_rao_trace(
            full, ds.actual, ds.touches, ds.planes, true_normals(ds), noise
        )
        efficiency[formulation] = crb / metrics.predicted_trace(
            problem, full, ds.actual, true_normals(ds), noise
        )
    assert 0.97 < efficiency["weighted-point-to-plane"] <= 1.0 + 1e-9
    assert (
        efficiency["aligned-difference"]
        < efficiency["point-to-plane"]
        < 0.95 * efficiency["weighted-point-to-plane"]
    )


def test_predicted_trace_matches_monte_carlo_for_correlated_differences():
    """Eq. 7 differences of consecutive touches are correlated: the predicted mean squared error
    (not the bound) is what repeated noisy data sets give."""
    base_ds = simulate(paper_spec(seed=0, touches_per_plane=12))
    free = build_problem(
        base_ds.nominal, base_ds.planes, base_ds.touches, "aligned-difference"
    ).free_names
    ds = simulate(paper_spec(seed=1, touches_per_plane=12, probe_step=1e-9, perturbed=tuple(free)))
    noise = NoiseModel(encoder=1e-4, retract_step=1e-10)
    problem, full, _ = identifiable_problem(
        ds.nominal, ds.planes, ds.touches, "aligned-difference", free=free
    )
    predicted = metrics.predicted_trace(problem, full, ds.actual, true_normals(ds), noise)
    rng, errors = np.random.default_rng(0), []
    for _ in range(200):
        noisy = TouchSet(
            ds.touches.labels, ds.touches.q + rng.normal(0, noise.encoder, ds.touches.q.shape)
        )
        result = solvers.get_solver("lstsq").solve(
            build_problem(ds.nominal, ds.planes, noisy, "aligned-difference", free=free)
        )
        errors.append(
            metrics.identifiable_parameter_error(full, result.robot, ds.actual)["param_error"]
        )
    assert 0.8 < np.mean(np.square(errors)) / predicted < 1.25


@pytest.mark.parametrize(
    "formulation", ["aligned-difference", "point-to-plane", "weighted-point-to-plane"]
)
def test_touches_read_are_the_rows_a_touch_moves(formulation):
    """predicted_trace moves the touches of one unshared group together: that gives each touch's
    column only if moving a touch changes exactly the residual rows that read it."""
    ds = simulate(paper_spec(gauge=True, seed=4, touches_per_plane=5, encoder_noise=1e-4))
    problem = build_problem(
        ds.nominal, ds.planes, ds.touches, formulation, noise=ds.spec.noise_model()
    )
    tips = 100.0 * np.random.default_rng(0).normal(size=(len(ds.touches), 3))
    normals, offsets = problem.plane_state(problem.x0[problem.n_params :])
    base = problem.residual_from_tips(tips.T, normals, offsets)
    reads = problem.formulation_rule.touches_read()
    for i in range(len(tips)):
        moved = tips.copy()
        moved[i] += 0.5
        changed = problem.residual_from_tips(moved.T, normals, offsets) != base
        assert np.array_equal(np.flatnonzero(changed), np.flatnonzero((reads == i).any(axis=1)))
    groups = metrics._unshared(reads, len(tips))
    assert np.array_equal(np.sum(groups, axis=0), np.ones(len(tips)))  # every touch in one group
    assert all(np.sum(g[reads], axis=1).max() == 1 for g in groups)  # no row reads two of a group
    assert len(groups) == (1 if reads.shape[1] == 1 else 2)


def calibrate_cli(tmp_path, *flags):
    ds = simulate(paper_spec(gauge=True, seed=3, touches_per_plane=30, encoder_noise=5e-5))
    paths = ds.write(tmp_path)
    return cli.main(
        [
            "calibrate",
            str(paths["robot.yaml"]),
            str(paths["touches.csv"]),
            "--planes",
            str(paths["planes.yaml"]),
            *flags,
        ]
    )


def test_calibrate_weighs_by_the_noise_flags(tmp_path, capsys):
    encoder_deg = float(np.degrees(5e-5))  # the simulated robot file is in degrees
    assert calibrate_cli(tmp_path, "--encoder-noise", str(encoder_deg), "--probe-step", "0.1") == 0
    out = capsys.readouterr().out
    assert (
        "(weighted-point-to-plane)" in out and "given: encoder 5e-05 rad, retract step 0.1" in out
    )
    judged = re.search(  # in the summary's lines, which wrap at 100 columns
        r"weighted residual RMS (\S+) sigma \(limit (\S+) for the declared noise model",
        " ".join(out.split()),
    )
    assert judged and float(judged[1]) < float(judged[2]), (
        out
    )  # judged in sigma, not passed off as mm


def test_calibrate_estimates_the_noise_when_not_given(tmp_path, capsys):
    assert calibrate_cli(tmp_path, "--formulation", "weighted-point-to-plane") == 0
    out = capsys.readouterr().out
    assert "weighted by the noise model (estimated: encoder" in out


def test_calibrate_refuses_a_negative_noise_flag(tmp_path, capsys):
    assert calibrate_cli(tmp_path, "--repeatability", "-0.01") == 2
    assert "field '--repeatability'" in capsys.readouterr().err


def test_calibrate_weighted_map_fit_and_noise_flags_exclusive(tmp_path, capsys):
    """With a prior, the weighted residuals' unit variance sets Lambda; --noise (an unweighted
    fit's sigma in mm) does not mix with a noise model."""
    assert calibrate_cli(tmp_path, "--encoder-noise", str(float(np.degrees(5e-5))), "--prior") == 0
    out = capsys.readouterr().out
    assert "under the prior (MAP)" in out and "noise sigma 1 noise-model sigma" in out
    assert calibrate_cli(tmp_path, "--encoder-noise", "0.003", "--noise", "0.05") == 2
    assert "field '--noise'" in capsys.readouterr().err
