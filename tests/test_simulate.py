"""The probing simulator: touches lie on the true planes within the retract step, seeded."""

import numpy as np
import pytest

from planecal.models.approach import approach_direction, draw_starts
from planecal.models.data import load_inputs
from planecal.models.errors import InputError
from planecal.models.kinematics import forward_kinematics, joint_jacobian
from planecal.models.robots import load_robot
from planecal.models.simulate import (
    SimulatedPlane,
    SimulationSpec,
    paper_spec,
    simulate,
    simulate_many,
)


def signed_distances(ds, touches):
    tips = forward_kinematics(ds.actual, touches.q)
    return np.array(
        [
            tips[i] @ ds.true_planes[label][0] - ds.true_planes[label][1]
            for i, label in enumerate(touches.labels)
        ]
    )


def test_touches_sit_one_retract_step_above_the_true_plane(paper_data):
    """Probing in 1 mm steps and retracting in 0.1 mm steps leaves each touch 0-0.1 mm off the
    plane on the approach side (up to the nominal/actual speed mismatch of the approach)."""
    d = signed_distances(paper_data, paper_data.touches)
    assert d.min() > 0 and d.max() < 0.15 and 0.03 < d.mean() < 0.08
    assert [int((paper_data.touches.labels == p).sum()) for p in "XYZ"] == [40, 40, 40]


def test_induced_errors_follow_the_spec(paper_data):
    errors = np.array(list(paper_data.induced_errors.values()))
    lengths = paper_data.nominal.is_length
    assert np.abs(errors[lengths]).max() <= 2.0 and np.abs(errors[~lengths]).max() <= 0.02
    assert np.abs(errors[lengths]).max() > 1.0


def test_seeded_and_split():
    spec = paper_spec(seed=7, touches_per_plane=10, test_touches_per_plane=5)
    a, b = simulate(spec), simulate(spec)
    np.testing.assert_array_equal(a.touches.q, b.touches.q)
    assert len(a.touches) == 30 and len(a.test_touches) == 15
    assert not np.array_equal(
        simulate(paper_spec(seed=8, touches_per_plane=10)).touches.q[:10], a.touches.q[:10]
    )


def test_noise_sources():
    base = dict(seed=3, touches_per_plane=30, probe_step=1e-9)
    clean = simulate(paper_spec(**base))
    assert np.abs(signed_distances(clean, clean.touches)).max() < 1e-6
    noisy = simulate(paper_spec(**base, encoder_noise=1e-4))
    assert 0.01 < np.std(signed_distances(noisy, noisy.touches)) < 0.2
    false = simulate(paper_spec(**base, false_trigger_rate=0.2))
    d = signed_distances(false, false.touches)
    assert false.false_trigger.sum() > 5
    assert np.all(d[false.false_trigger] >= 1.0 - 1e-6) and np.all(d[~false.false_trigger] < 1e-6)


def test_only_named_parameters_are_perturbed():
    ds = simulate(paper_spec(seed=1, touches_per_plane=5, perturbed=("a2", "theta3")))
    changed = {k for k, v in ds.induced_errors.items() if v != 0}
    assert changed == {"a2", "theta3"}


def test_unreachable_plane_is_reported():
    spec = SimulationSpec(
        planes=(SimulatedPlane("far", (1.0, 0.0, 0.0), 5000.0),), touches_per_plane=3
    )
    with pytest.raises(InputError, match="could only place 0 of 3"):
        simulate(spec)


def test_written_files_load_back(tmp_path, paper_data_gauge):
    ds = paper_data_gauge
    paths = ds.write(tmp_path)
    robot, planes, touches = load_inputs(
        paths["robot.yaml"], paths["touches.csv"], paths["planes.yaml"]
    )
    np.testing.assert_array_equal(robot.parameters, ds.nominal.parameters)
    np.testing.assert_allclose(touches.q, ds.touches.q, rtol=0, atol=1e-14)  # written in degrees
    assert planes.gauges == ds.planes.gauges and planes.planes["X"].offset is None
    assert load_robot(paths["robot.yaml"]).name == "puma560-paper"
    assert "induced_errors" in paths["truth.yaml"].read_text()


def test_a_batch_of_simulations_is_each_simulation_alone():
    """simulate_many answers every spec's approaches in one batch per round: each data set must be
    the one simulating it alone gives, bit for bit, and a spec that fails fails alone."""
    specs = [
        paper_spec(
            seed=1,
            touches_per_plane=6,
            test_touches_per_plane=2,
            encoder_noise=1e-4,
            probe_repeatability=0.01,
            false_trigger_rate=0.2,
        ),
        paper_spec(gauge=True, seed=2, touches_per_plane=4),
        SimulationSpec(planes=(SimulatedPlane("far", (0.0, 0.0, 1.0), 1e5),), touches_per_plane=3),
        paper_spec(seed=3, touches_per_plane=5, length_error=0.5),
    ]
    batch = simulate_many(specs)
    assert isinstance(batch[2], InputError) and "could only place 0 of 3" in str(batch[2])
    for spec, together in zip(specs[:2] + specs[3:], batch[:2] + batch[3:]):
        alone = simulate(spec)
        for name in ("touches", "test_touches"):
            assert np.array_equal(getattr(alone, name).q, getattr(together, name).q)
            assert list(getattr(alone, name).labels) == list(getattr(together, name).labels)
        for name in ("test_q", "align_q", "false_trigger"):
            assert np.array_equal(getattr(alone, name), getattr(together, name))
        assert np.array_equal(alone.actual.parameters, together.actual.parameters)
    assert batch[0].false_trigger.any()


@pytest.mark.parametrize("robot", ["puma560-paper", "ur5", "planar3"])
def test_the_approach_direction_is_the_least_norm_one(robot):
    """The closed form J' (J J')^-1 where J J' is well conditioned, the SVD elsewhere (planar3's
    J has rank 2): the pseudo-inverse's direction either way, at starts and at a wrist singularity."""
    nominal = load_robot(robot)
    rng = np.random.default_rng(3)
    q = draw_starts(nominal, 500, rng)
    if nominal.n_joints == 6:
        q[:50, 4] = 0.0  # joint 5 straight: the wrist's axes 4 and 6 align
    normal = rng.normal(size=(len(q), 3))
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    _, Jq = joint_jacobian(nominal, q)
    expected = np.einsum("mjc,mc->mj", np.linalg.pinv(Jq), -normal)
    found = approach_direction(nominal, q, normal)
    assert np.all(np.isfinite(found))
    assert (
        np.linalg.norm(found - expected, axis=1).max()
        <= 1e-9 * np.linalg.norm(expected, axis=1).max()
    )
