"""Several samples per contact: the marker column, the contacts' mean readings and the noise their
scatter measures, checked against the scatter the simulated encoder noise must give."""

import dataclasses

import numpy as np
import pytest

import planecal
from planecal.calibration.flow import ImplausibleResultError
from planecal.models.contacts import combine_samples
from planecal.models.data import PlaneSet, TouchSet, load_touches
from planecal.models.errors import InputError
from planecal.models.kinematics import joint_jacobian
from planecal.models.robots import load_robot
from planecal.models.simulate import paper_spec, simulate

ENCODER_SIGMA = 2e-5  # rad


def sampled(samples: int, seed: int = 0):
    """The paper cell's touches, noise-free (no probe step), each recorded ``samples`` times with
    encoder noise."""
    data = simulate(paper_spec(gauge=True, seed=seed, touches_per_plane=60, probe_step=0.0))
    touches = data.touches
    rng = np.random.default_rng(seed)
    repeat = np.repeat(np.arange(len(touches)), samples)
    q = touches.q[repeat] + rng.normal(0.0, ENCODER_SIGMA, (len(repeat), touches.q.shape[1]))
    markers = np.array([f"c{k}" for k in repeat])
    order = rng.permutation(len(repeat))  # samples of a contact need not be consecutive
    return data, touches, TouchSet(touches.labels[repeat][order], q[order], markers=markers[order])


def test_scatter_measures_the_encoder_noise_along_the_normal():
    data, touches, samples = sampled(4)
    found = combine_samples(data.nominal, data.planes, samples)
    assert found.dof == len(samples) - len(touches) == 3 * len(touches)
    assert found.counts.tolist() == [4] * len(touches)
    # independently: a sample's distance along the normal moves by n . dP/dq eps
    tips, J = joint_jacobian(data.nominal, touches.q)
    normals = {p.label: np.array(p.normal, dtype=float) for p in paper_spec(gauge=True).planes}
    gain = np.einsum("mj,mjn->mn", np.array([normals[label] for label in touches.labels]), J)
    expected = ENCODER_SIGMA * np.sqrt(np.mean(np.sum(gain**2, axis=1)))
    assert found.sigma == pytest.approx(expected, rel=0.08)
    assert found.contact_sigma == pytest.approx(found.sigma / 2)


def test_contacts_are_the_samples_means_in_order_of_first_sample():
    data, touches, samples = sampled(3, seed=1)
    found = combine_samples(data.nominal, data.planes, samples)
    first_sample = [int(m[1:]) for m in dict.fromkeys(samples.markers.tolist())]
    assert found.contacts.labels.tolist() == touches.labels[first_sample].tolist()
    mean_error = found.contacts.q - touches.q[first_sample]
    assert np.abs(mean_error).max() < 5 * ENCODER_SIGMA / np.sqrt(3) + 1e-12
    assert np.abs(mean_error).max() > 0  # the noise averaged, not the first sample copied


def test_samples_either_side_of_a_wrap_average_to_one_angle():
    robot = load_robot("planar3")
    q = np.array(
        [[np.pi - 1e-3, 0.1, 0.2], [-np.pi + 1e-3, 0.1, 0.2], [0.3, 0.4, 0.5], [0.6, 0.7, 0.8]]
    )
    touches = TouchSet(np.array(["X"] * 4), q, markers=np.array(["a", "a", "b", "c"]))
    found = combine_samples(robot, PlaneSet.unposed(["X"]), touches)
    assert found.counts.tolist() == [2, 1, 1]
    assert abs(found.contacts.q[0, 0]) == pytest.approx(np.pi, abs=1e-12)  # not 0: the wrap
    assert found.contacts.q[0, 1:].tolist() == pytest.approx([0.1, 0.2])


def test_samples_of_one_contact_on_two_planes_are_refused_naming_the_marker():
    data, touches, samples = sampled(2)
    labels = samples.labels.copy()
    k = int(np.flatnonzero(samples.markers == "c0")[1])
    labels[k] = "Y" if labels[k] != "Y" else "X"
    mixed = TouchSet(labels, samples.q, markers=samples.markers)
    with pytest.raises(InputError, match=r"marker 'c0'.*on planes") as caught:
        combine_samples(data.nominal, data.planes, mixed)
    assert caught.value.field == "marker"


def test_a_plane_needs_three_contacts_not_three_samples():
    robot = load_robot("planar3")
    q = np.random.default_rng(0).normal(size=(6, 3))
    touches = TouchSet(np.array(["X"] * 6), q, markers=np.array(list("aabbcc")))
    assert len(combine_samples(robot, PlaneSet.unposed(["X"]), touches).counts) == 3
    fewer = TouchSet(np.array(["X"] * 6), q, markers=np.array(list("aaabbb")))
    with pytest.raises(InputError, match="has 2 contact"):
        combine_samples(robot, PlaneSet.unposed(["X"]), fewer)


def test_the_marker_column_is_read_and_carried_by_subsets(tmp_path):
    robot = load_robot("planar3")
    path = tmp_path / "touches.csv"
    path.write_text("plane,q1,q2,q3,marker\n" + "".join(f"X,{k},1,2,m{k % 3}\n" for k in range(6)))
    touches = load_touches(path, robot)
    assert touches.markers.tolist() == ["m0", "m1", "m2"] * 2
    assert touches.subset(np.array([4, 0])).markers.tolist() == ["m1", "m0"]
    path.write_text("plane,q1,q2,q3,marker\n" + "X,0,1,2,a\nX,1,1,2, \nX,2,1,2,b\n")
    with pytest.raises(InputError, match="empty marker") as caught:
        load_touches(path, robot)
    assert (caught.value.line, caught.value.field) == (3, "marker")


def test_a_file_without_markers_has_none(tmp_path):
    path = tmp_path / "touches.csv"
    path.write_text("plane,q1,q2,q3\n" + "X,10,20,30\n" * 3)
    assert load_touches(path, load_robot("planar3")).markers is None


def test_calibrate_fits_the_contacts_and_judges_them_at_their_scatter():
    data, touches, samples = sampled(3, seed=2)
    found = combine_samples(data.nominal, data.planes, samples)
    calibration = planecal.calibrate(data.nominal, data.planes, samples)
    assert len(calibration.touches) == len(touches)  # one touch per contact
    check = calibration.plausibility
    assert check.passed and check.noise_dof == found.dof
    assert check.noise == pytest.approx(found.contact_sigma) and "contacts" in check.noise_source
    assert calibration.to_dict()["samples"]["contacts"] == len(touches)
    assert "sample 240 contacts (by marker)" in calibration.summary()


def test_a_model_error_beyond_the_samples_scatter_is_refused_though_a_fit_would_hide_it():
    data, touches, samples = sampled(3, seed=2)
    exact = planecal.calibrate(data.actual, data.planes, samples, free=["d1"])
    assert exact.plausibility.passed
    a = data.actual.a + np.array([0, 0.05, 0, 0, 0, 0])  # a2 0.05 mm off, not fitted
    wrong = dataclasses.replace(data.actual, a=a)
    with pytest.raises(ImplausibleResultError, match="residual RMS .* contacts"):
        planecal.calibrate(wrong, data.planes, samples, free=["d1"])
    # without the markers the noise is estimated from the fit's own residual, which then cannot
    # judge the fit: the summary says the residual was not judged and how to make it testable
    unmarked = planecal.calibrate(
        wrong, data.planes, TouchSet(samples.labels, samples.q), free=["d1"]
    )
    assert np.isnan(unmarked.plausibility.residual_limit)
    assert "not judged" in unmarked.summary() and "marker column" in unmarked.summary()


def test_identical_samples_measure_no_noise_and_leave_it_to_the_fit():
    data, touches, _ = sampled(1)
    repeat = np.repeat(np.arange(len(touches)), 2)  # every contact read twice, the same bits
    markers = np.array([f"c{k}" for k in repeat])
    twice = TouchSet(touches.labels[repeat], touches.q[repeat], markers=markers)
    found = combine_samples(data.nominal, data.planes, twice)
    assert found.sigma == 0 and "read the same" in found.describe("mm")
    calibration = planecal.calibrate(data.nominal, data.planes, twice)
    assert "contacts" not in calibration.plausibility.noise_source
