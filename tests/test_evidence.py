"""The touch noise and the prior scales from the data (restricted maximum likelihood, the
evidence): estimates against the simulated truth, intervals that cover it, what the data cannot
identify kept and said, declared values kept, and what the calibration does with them."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import yaml
from test_small_data import held_out_rms, long_chain, table_case

import planecal
from planecal.calibration import evidence
from planecal.calibration.flow import ImplausibleResultError
from planecal.models.build import build_problem
from planecal.models.kinematics import forward_kinematics
from planecal.models.priors import PriorScales
from planecal.models.simulate import SimulatedPlane, SimulationSpec, paper_spec, simulate


def realised_noise(ds) -> float:
    """RMS distance of the calibration touches from the true planes with the actual robot, each
    plane's mean apart (the retract steps' mean shift is the plane offset's to absorb)."""
    tips = forward_kinematics(ds.actual, ds.touches.readings)
    normals = np.array([ds.true_planes[label][0] for label in ds.touches.labels])
    offsets = np.array([ds.true_planes[label][1] for label in ds.touches.labels])
    d = np.sum(normals * tips, axis=1) - offsets
    for label in ds.touches.plane_labels:
        d[ds.touches.labels == label] -= d[ds.touches.labels == label].mean()
    return float(np.sqrt(np.mean(d**2)))


def realised_scale(ds, cls: str) -> float:
    """RMS of the induced errors of one parameter class (mm or rad)."""
    classes = np.array(PriorScales().classes_of(ds.nominal))
    error = ds.actual.parameters - ds.nominal.parameters
    return float(np.sqrt(np.mean(error[classes == cls] ** 2)))


def every_parameter(ds):
    return build_problem(ds.nominal, ds.planes, ds.touches, free=ds.nominal.parameter_names)


def one_table(touches: int, seed: int, **options):
    """The 15-joint chain touching one table of unknown pose; ``options`` of the simulation."""
    table = SimulatedPlane("T", (0.0, 0.0, 1.0), -200.0, normal_known=False)
    spec = SimulationSpec(
        robot=long_chain(), planes=(table,), touches_per_plane=touches, seed=seed, **options
    )
    return simulate(spec)


def chain_case(touches: int, seed: int, repeatability: float = 0.3):
    return one_table(touches, seed, probe_repeatability=repeatability)


def test_the_noise_and_the_scales_of_a_long_chain_are_found_with_intervals_that_cover_them():
    """200 touches of a 15-joint chain: the noise, the length and the angle scales inside their
    95 % intervals and near the simulated truth; the tool's three parameters cannot fix a scale
    (its interval spans decades), so it keeps the default and says so."""
    ds = table_case(200, 3)
    found = evidence.estimate(every_parameter(ds), PriorScales())
    noise = realised_noise(ds)
    assert found.noise.estimated and found.noise.low < noise < found.noise.high
    assert 0.7 < found.sigma / noise < 1.3
    scales = {c.name: c for c in found.scales}
    for cls in ("length", "angle"):
        truth = realised_scale(ds, cls)
        assert scales[cls].estimated and scales[cls].low < truth < scales[cls].high, cls
        assert 0.5 < scales[cls].value / truth < 2.0, cls
    assert not scales["tool"].identified and scales["tool"].value == PriorScales().tool
    assert "prior scale tool not identified by the data (kept at 5 mm)" in found.describe()
    assert 0 < found.dof < found.n_residuals


def test_the_noise_interval_covers_the_realised_noise_over_seeds():
    """The Laplace interval is approximate: over 20 seeds of 120 touches it covers the realised
    noise at least 17 times (a 95 % interval that held would miss more than 3 with probability
    0.016)."""
    covered = 0
    for seed in range(20):
        ds = chain_case(120, 100 + seed)
        found = evidence.estimate(every_parameter(ds), PriorScales())
        covered += bool(found.noise.estimated and found.noise.low < realised_noise(ds))
        covered -= bool(found.noise.estimated and found.noise.high < realised_noise(ds))
    assert covered >= 17


def test_declared_values_are_kept_and_not_estimated():
    ds = table_case(120, 4)
    found = evidence.estimate(
        every_parameter(ds), PriorScales(angle=0.05), noise=0.2, declared=("angle",)
    )
    assert found.noise.declared and found.sigma == 0.2 and not found.noise.estimated
    angle = next(c for c in found.scales if c.name == "angle")
    assert angle.declared and angle.value == pytest.approx(0.05) and np.isnan(angle.low)
    assert "noise sigma 0.2 mm (declared)" in found.describe()
    assert next(c for c in found.scales if c.name == "length").estimated


def test_few_touches_for_many_parameters_leave_the_noise_unidentified():
    """21 touches of a 63-parameter chain: the parameter errors can absorb any noise, so the
    calibration does not take the evidence's noise, says so, lets the held-out touches choose the
    noise level of the MAP fit and names that fit as passing through the touches (its in-sample
    residual against its held-out one).  The components shown are the chosen fit's: its noise
    level as the held-out touches chose it, the scales the evidence estimates at that level."""
    ds = chain_case(21, 0, repeatability=1.0)
    calibration = planecal.calibrate(ds.nominal, ds.planes, ds.touches)
    components = calibration.variance_components
    assert components is not None and not components.noise.identified
    assert components.sigma == calibration.noise.sigma
    text = " ".join(calibration.summary().split())
    assert re.search(r"noise sigma [0-9.]+ mm \(chosen by cross-validation among 4 levels", text)
    assert re.search(
        r"interpolates the touches: in-sample RMS [0-9.e-]+ mm with [0-9.e-]+ residual", text
    )
    # the held-out touches chose the noise the MAP weighs with, and the gate judges with it
    source = calibration.plausibility.noise_source
    assert source.startswith("chosen by cross-validation"), source
    assert calibration.noise.sigma == calibration.plausibility.noise


def test_the_calibration_weighs_and_judges_with_the_estimates_and_shows_them(tmp_path):
    """60 touches of the chain with 1 mm of touch noise, ten times planecal's default: written,
    the residual judged against the estimated noise with its degrees of freedom (an F test), and
    the summary and report show the noise and the scales with their intervals."""
    ds = chain_case(120, 7, repeatability=1.0)
    calibration = planecal.calibrate(ds.nominal, ds.planes, ds.touches, prior=True)
    components = calibration.variance_components
    p = calibration.plausibility
    assert components.noise.estimated and p.passed
    assert p.noise == pytest.approx(components.sigma) and np.isfinite(p.noise_dof)
    assert 0.5 < p.noise / realised_noise(ds) < 2.0
    assert calibration.noise.sigma == pytest.approx(components.sigma)  # the MAP's weight
    text = " ".join(calibration.summary().split())
    assert "variance components by restricted maximum likelihood" in text
    assert re.search(r"noise sigma [0-9.]+ mm \[[0-9.]+, [0-9.]+\]", text)
    assert re.search(r"prior scale length [0-9.]+ mm \[[0-9.]+, [0-9.]+\]", text)
    report = calibration.report(tmp_path / "report").read_text()
    assert "| component | estimate | 95 % interval |" in report and "| noise |" in report


def test_a_chosen_candidate_is_judged_by_the_scales_it_was_fitted_with():
    """21 touches of the chain whose lengths are up to 10 mm off (five times the default scale):
    the held-out touches choose a MAP fit at a noise level of the grid, with the length scale the
    evidence estimates there.  The gate judges the identified errors by that fit's scales (it was
    refused at the default 2 mm: "d4 moved -11.26 mm ... 5.63 standard deviations"), and the
    written robot predicts held-out touches better than the nominal one."""
    ds = one_table(
        21,
        0,
        test_touches_per_plane=100,
        length_error=10.0,
        encoder_noise=1e-4,
        probe_repeatability=0.5,
    )
    calibration = planecal.calibrate(ds.nominal, ds.planes, ds.touches)
    components = calibration.variance_components
    assert calibration.plausibility.passed
    assert components.sigma == calibration.noise.sigma  # the chosen candidate's components
    length = next(c for c in components.scales if c.name == "length")
    assert length.estimated and length.low > PriorScales().length
    assert held_out_rms(calibration.robot, ds) < held_out_rms(ds.nominal, ds) / 1.5


def test_a_kept_nominal_model_is_refused_for_what_the_touches_do_not_identify():
    """25 touches of the chain where every fitted model predicts the held-out touches worse than
    the nominal robot (seed 1196 of the prediction-interval benchmark): no model was fitted, so the
    refusal is not "the model cannot explain these touches" against the default noise but that
    the touches identify none of the robot's errors, with both held-out figures."""
    ds = one_table(25, 1196, test_touches_per_plane=25, encoder_noise=1e-4)
    with pytest.raises(ImplausibleResultError) as refused:
        planecal.calibrate(ds.nominal, ds.planes, ds.touches)
    message = " ".join(str(refused.value).split())
    assert "the touches do not identify the robot's errors" in message, message
    assert re.search(r"held-out RMS [0-9.]+ mm nominal, [0-9.]+ mm the best fitted", message)
    assert "the model cannot explain these touches" not in message


def test_an_estimated_scale_far_above_the_prior_is_refused():
    """A robot file whose lengths are up to 40 mm off (another robot's): the evidence finds length
    errors far beyond the default prior, and the gate refuses them naming the class."""
    ds = one_table(120, 8, length_error=40.0, angle_error=0.0, probe_repeatability=0.1)
    with pytest.raises(ImplausibleResultError) as refused:
        planecal.calibrate(ds.nominal, ds.planes, ds.touches)
    message = str(refused.value)
    found = re.search(r"the length errors have scale [0-9.]+ mm \(95 % interval ([0-9.]+)", message)
    assert found, message
    assert float(found.group(1)) > 3 * PriorScales().length


def test_touches_that_scatter_more_than_any_plausible_robot_error_are_refused():
    """Degrees read as radians on the paper's PUMA: the noise the touches themselves show is far
    above what errors of the prior's size could make them deviate, so the estimate refuses them
    rather than excusing the residual (the cause, degrees, is named as before)."""
    from planecal.models.data import TouchSet
    from planecal.models.simulate import paper_spec

    ds = simulate(paper_spec(gauge=True, encoder_noise=1e-5, touches_per_plane=20, seed=4))
    wrong = TouchSet(ds.touches.labels, np.degrees(ds.touches.q), ds.touches.source)
    with pytest.raises(ImplausibleResultError) as refused:
        planecal.calibrate(ds.nominal, ds.planes, wrong)
    message = " ".join(str(refused.value).split())
    found = re.search(
        r"the touches scatter ([0-9.]+) mm about their planes \(touch noise estimated[^;]*; at "
        r"least ([0-9.]+) mm\), more than the ([0-9.]+) mm that parameter errors of the prior",
        message,
    )
    assert found, message
    assert float(found.group(2)) > float(found.group(3))
    assert "read as radians" in message
    sound = planecal.calibrate(ds.nominal, ds.planes, ds.touches)
    assert sound.plausibility.geometric is not None
    assert sound.plausibility.noise < sound.plausibility.geometric


def test_the_variance_components_are_in_the_calibrated_file_and_the_record(tmp_path):
    """Goal: each estimate with its interval in the summary, the report and the calibrated file
    alike: the file's provenance and to_dict carry what the summary line says."""
    data = simulate(paper_spec(gauge=True, touches_per_plane=15, encoder_noise=5e-5, seed=0))
    calibration = planecal.calibrate(data.nominal, data.planes, data.touches)
    found = calibration.variance_components
    assert found is not None and found.noise.estimated
    path = calibration.save(tmp_path / "calibrated.yaml")
    written = yaml.safe_load(path.read_text())["provenance"]["fit"]["variance_components"]
    record = calibration.to_dict()["variance_components"]
    json.dumps(record, allow_nan=False)
    for block in (written, record):
        assert block["noise"]["value"] == pytest.approx(found.sigma)
        assert block["noise"]["interval"] == pytest.approx([found.noise.low, found.noise.high])
        assert set(block["scales"]) == {c.name for c in found.scales}
        for c in found.scales:
            assert (block["scales"][c.name]["interval"] is None) == (not c.estimated)
