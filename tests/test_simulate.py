"""The probing simulator: touches lie on the true planes within the retract step, seeded; sizes
and options out of bounds refused before anything is drawn, and ``planecal simulate``'s output
directory checked against the inputs and written all together or not at all."""

import contextlib
import errno
import io

import numpy as np
import pytest

import planecal
from planecal import cli
from planecal.models import simulate as simulate_module
from planecal.models.approach import approach_direction, draw_starts
from planecal.models.data import PlaneSet, PlaneSpec, load_inputs, save_planes
from planecal.models.errors import InputError
from planecal.models.kinematics import forward_kinematics, joint_jacobian
from planecal.models.robots import load_robot
from planecal.models.simulate import (
    FILES,
    MAX_ENCODER_NOISE,
    MAX_TOUCHES_PER_PLANE,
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
    """simulate_many answers every spec's approaches in one batch per step: each data set must be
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
    for spec, together in zip(specs[:2] + specs[3:], batch[:2] + batch[3:], strict=True):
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
    J has rank 2): the pseudo-inverse's direction either way, at starts and at a wrist
    singularity."""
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


def test_sizes_are_refused_before_anything_is_drawn(monkeypatch):
    """A simulation past the bounds is refused before the first draw: the random generator is
    never made (a billion touches per plane once asked numpy for 358 GiB)."""
    monkeypatch.setattr(
        np.random, "default_rng", lambda *a: pytest.fail("drew before checking the size")
    )
    for overrides, message in (
        (
            {"touches_per_plane": 10**9},
            "field 'touches_per_plane': 1000000000 touches and 0 held-out touches per plane "
            "(with `test_touches_per_plane`) exceed the 100000 a plane's simulation takes",
        ),
        (
            {"touches_per_plane": 3, "test_touches_per_plane": MAX_TOUCHES_PER_PLANE},
            "field 'test_touches_per_plane': 3 touches and 100000 held-out touches per plane",
        ),
        (
            {
                "touches_per_plane": 90_000,
                "test_touches_per_plane": 10_000,
                "planes": tuple(
                    SimulatedPlane(f"P{i}", (0.0, 0.0, 1.0), 10.0 * i) for i in range(11)
                ),
            },
            "field 'touches_per_plane': 100000 touches (with `test_touches_per_plane`) on each "
            "of 11 planes exceed the 1000000 a simulation takes in all",
        ),
        (
            {"test_configurations": 10**9},
            "field 'test_configurations': must be at most 100000, got 1000000000",
        ),
    ):
        with pytest.raises(InputError) as refused:
            simulate(SimulationSpec(**overrides))
        assert str(refused.value).startswith(message)


def test_the_api_refuses_non_finite_negative_and_huge_options():
    robot = load_robot("puma560-paper")
    planes = truth_planes()
    for options, message in (
        ({"noise": float("nan")}, "field 'noise': expected a finite number"),
        ({"noise": -1.0}, "field 'noise': must be >= 0, got -1.0"),
        ({"noise": 0.2}, f"field 'noise': must be <= {MAX_ENCODER_NOISE:g}, got 0.2"),
        ({"seed": -1}, "field 'seed': must be >= 0, got -1"),
        ({"errors": (1e308, 1.0)}, "field 'errors': expected a finite number"),
        ({"errors": (2.0, 4.0)}, "field 'errors': must be <= 3.14159, got 4.0"),
        ({"touches": 10**9}, "field 'touches': 1000000000 touches and 10 held-out touches"),
        ({"test_touches": 10**9}, "field 'test_touches': 40 touches and 1000000000 held-out"),
    ):
        with pytest.raises(InputError) as refused:
            planecal.simulate(robot, planes, **{"touches": 40, "test_touches": 10, **options})
        assert str(refused.value).startswith(message), str(refused.value)


def truth_planes() -> PlaneSet:
    return PlaneSet(
        {
            k: PlaneSpec(k, np.array(n), c)
            for k, n, c in (
                ("X", (1.0, 0.0, 0.0), 500.0),
                ("Y", (0.0, 1.0, 0.0), 500.0),
                ("Z", (0.0, 0.0, 1.0), 0.0),
            )
        }
    )


@pytest.mark.parametrize(
    "output, message",
    [
        ("", "is empty: give a directory"),
        ("truth.yaml", "{folder}/truth.yaml exists and is not a directory"),
        ("truth.yaml/sim", "{folder}/truth.yaml exists and is not a directory"),
        (".", "is the planes file {folder}/truth.yaml: writing there would overwrite the input"),
        ("inputs", "is the planes file {folder}/inputs/planes.yaml: writing there would overwrite"),
        ("clash", "{folder}/clash/touches.csv is a directory: give a file name"),
    ],
)
def test_simulate_checks_its_output_directory_against_the_inputs(tmp_path, output, message):
    """``-o`` is checked before anything is simulated: never empty, a file, the planes file's own
    folder (its truth.yaml is an output) or a folder whose planes.yaml is the input."""
    save_planes(truth_planes(), tmp_path / "truth.yaml")
    (tmp_path / "inputs").mkdir()
    save_planes(truth_planes(), tmp_path / "inputs" / "planes.yaml")
    (tmp_path / "clash" / "touches.csv").mkdir(parents=True)
    planes = tmp_path / ("inputs/planes.yaml" if output == "inputs" else "truth.yaml")
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    target = "" if output == "" else str(tmp_path / output)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(
            ["simulate", "puma560-paper", "--planes", str(planes), "--touches", "5", "-o", target]
        )
    expected = message.format(folder=tmp_path).replace(f"{tmp_path}/.", str(tmp_path))
    assert code == 2 and out.getvalue() == ""
    assert err.getvalue().startswith("planecal simulate: error: field '--output': ")
    assert expected in err.getvalue() and err.getvalue().count("\n") == 1
    assert {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == before


def test_a_failed_write_leaves_none_of_the_files(tmp_path, monkeypatch):
    """The six files are written all together or not at all: a write that fails half-way (a full
    disk) leaves the output directory as it was, and the command says so in one line."""
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "notes.txt").write_text("kept\n")
    planes = tmp_path / "truth.yaml"
    save_planes(truth_planes(), planes)

    def full_disk(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(simulate_module, "save_joints", full_disk)  # after robot, planes, touches
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(
            [
                "simulate",
                "puma560-paper",
                "--planes",
                str(planes),
                "--touches",
                "5",
                "-o",
                str(tmp_path / "out"),
            ]
        )
    assert code == 2 and err.getvalue() == (
        f"planecal simulate: error: {tmp_path / 'out'}, field '--output': cannot write (No space "
        "left on device)\n"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "truth.yaml"]
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["notes.txt"]
    monkeypatch.undo()
    code = cli.main(
        [
            "simulate",
            "puma560-paper",
            "--planes",
            str(planes),
            "--touches",
            "5",
            "-o",
            str(tmp_path / "out"),
        ]
    )
    assert code == 0
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted([*FILES, "notes.txt"])
