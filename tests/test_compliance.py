"""Joint compliance under gravity: the torques, the kinematics and Jacobian of a compliant robot,
its file, every back-end on it, and the calibration that models it (or chooses not to)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import planecal
from planecal import solvers
from planecal.calibration.evaluation import plane_residuals
from planecal.calibration.flow import ImplausibleResultError
from planecal.cli import main as cli_main
from planecal.models.build import build_problem
from planecal.models.compliance import MassModel, gravity_torques
from planecal.models.errors import InputError
from planecal.models.kinematics import forward_kinematics, tip_jacobian, tip_jacobian_along
from planecal.models.numerics import rms
from planecal.models.robots import load_robot, save_robot
from planecal.models.simulate import SimulatedPlane, SimulationSpec, simulate
from planecal.models.urdf import link_frames

URDF = Path(__file__).parent / "data" / "panda_like.urdf"
PLANES = (
    SimulatedPlane("X", (1.0, 0.0, 0.0), 550.0),
    SimulatedPlane("Y", (0.0, 1.0, 0.0), 350.0),
    SimulatedPlane("Z", (0.0, 0.0, 1.0), 150.0),
)
TRUE = ((2, 3e-4), (4, 1e-3))  # rad per N m


@pytest.fixture(scope="module")
def arm_file(tmp_path_factory) -> Path:
    """The 7-joint arm with its URDF's masses and a 1 kg payload, as a robot file."""
    robot = planecal.import_urdf(URDF, "panda_link0", "panda_link8", tool=(0.0, 0.0, 0.1034))
    robot = replace(robot, masses=replace(robot.masses, payload=1.0))
    path = tmp_path_factory.mktemp("arm") / "arm.yaml"
    save_robot(robot, path)
    return path


def cell(arm_file, compliance=TRUE, seed=0, **overrides):
    settings = dict(touches_per_plane=60, test_touches_per_plane=30, length_error=1.0)
    settings |= dict(angle_error=0.005, compliance=compliance, seed=seed) | overrides
    return simulate(SimulationSpec(robot=str(arm_file), planes=PLANES, **settings))


def synthetic_masses(robot, seed=0) -> MassModel:
    rng = np.random.default_rng(seed)
    n = robot.n_joints
    return MassModel(
        rng.uniform(0.5, 8.0, n),
        rng.uniform(-80.0, 80.0, (n, 3)),
        payload=1.5,
        gravity=np.array([0.5, -1.0, -9.7]),
    )


@pytest.mark.parametrize("name", ["puma560-paper", "puma560-craig", "ur5"])
def test_gravity_torque_is_minus_the_gradient_of_the_potential(name):
    """tau_i = -dV/dq_i, V = -sum m_j g . r_j (the payload at the tip), the centres placed by the
    4x4 frame products of :func:`link_frames` (not the compliance module's own)."""
    robot = planecal.load_robot(name)
    robot = replace(robot, masses=synthetic_masses(robot))
    masses, to_m = robot.masses, 1e-3

    def potential(q):
        frames = link_frames(robot, q)
        centres = [frames[i + 1] @ np.append(masses.com[i], 1.0) for i in range(robot.n_joints)]
        heights = sum(m * c[:3] @ masses.gravity for m, c in zip(masses.mass, centres))
        return -to_m * (heights + masses.payload * frames[-1][:3, 3] @ masses.gravity)

    rng = np.random.default_rng(1)
    q = rng.uniform(-np.pi, np.pi, (4, robot.n_joints))
    h = 1e-6
    expected = np.array(
        [
            [-(potential(row + h * e) - potential(row - h * e)) / (2 * h) for e in np.eye(len(row))]
            for row in q
        ]
    )
    np.testing.assert_allclose(gravity_torques(robot, q), expected, rtol=1e-6, atol=1e-7)


def compliant_puma():
    robot = planecal.load_robot("puma560-paper")
    robot = robot.with_compliance([2, 3, 5], synthetic_masses(robot))
    p = robot.parameters
    p[robot.compliance_index()] = [4e-4, 1e-3, 2e-3]
    return robot.with_parameters(p)


def test_a_compliant_robot_reaches_the_deflected_readings():
    robot = compliant_puma()
    q = np.random.default_rng(2).uniform(-1.5, 1.5, (9, robot.n_joints))
    rigid = replace(robot, compliance=None)
    deflected = q + np.nan_to_num(robot.compliance) * gravity_torques(robot, q)
    np.testing.assert_array_equal(
        forward_kinematics(robot, q), forward_kinematics(rigid, deflected)
    )


def test_compliance_columns_match_finite_differences():
    """The analytic columns of every parameter, the compliances among them, against central
    differences; the same through ``columns`` and along directions."""
    robot = compliant_puma()
    q = np.random.default_rng(3).uniform(-1.5, 1.5, (6, robot.n_joints))
    p = robot.parameters
    _, J = tip_jacobian(robot, q, p)
    for k in range(len(p)):
        h = 1e-6 * max(1.0, abs(p[k]))
        up, down = p.copy(), p.copy()
        up[k] += h
        down[k] -= h
        fd = (forward_kinematics(robot, q, up) - forward_kinematics(robot, q, down)) / (2 * h)
        np.testing.assert_allclose(J[:, :, k], fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max() + 1e-9)
    wanted = [int(robot.compliance_index()[1]), 0]
    wanted.sort()
    _, part = tip_jacobian(robot, q, p, columns=wanted)
    np.testing.assert_array_equal(part, J[:, :, wanted])
    directions = np.random.default_rng(4).normal(size=(len(q), 3))
    _, along = tip_jacobian_along(robot, q, directions, p)
    np.testing.assert_allclose(along, np.einsum("mkp,mk->pm", J, directions), rtol=1e-12, atol=1e-9)


def test_one_pass_over_robots_matches_each_robot_alone():
    robot = compliant_puma()
    q = np.random.default_rng(5).uniform(-1.5, 1.5, (8, robot.n_joints))
    other = robot.parameters
    other[robot.compliance_index()] *= 3.0
    columns = np.stack([robot.parameters, other], axis=1)
    owner = np.array([0, 1] * 4)
    tips = forward_kinematics(robot, q, columns, owner)
    for r, params in enumerate((robot.parameters, other)):
        np.testing.assert_allclose(
            tips[owner == r], forward_kinematics(robot, q[owner == r], params), atol=1e-12
        )


def test_the_robot_file_keeps_masses_and_compliance(tmp_path):
    robot = compliant_puma()
    path = tmp_path / "robot.yaml"
    save_robot(robot, path)
    loaded = load_robot(path)
    assert loaded.masses == robot.masses
    assert loaded.parameter_names == robot.parameter_names
    np.testing.assert_array_equal(loaded.parameters, robot.parameters)


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda d: [d["links"][1].pop(k) for k in ("mass", "com", "compliance")], "links[1].mass"),
        (lambda d: d["links"][2].update(mass=-1.0), "links[2].mass"),
        (lambda d: [link.pop("mass") for link in d["links"]], "links[0].com"),
        (lambda d: d.update(payload=-2.0), "payload"),
        (lambda d: d.update(gravity=[0.0, -9.8]), "gravity"),
        (lambda d: d["links"][2].update(compliance="stiff"), "links[2].compliance"),
        (lambda d: d["links"][3].pop("com"), "links[3].com"),
    ],
)
def test_a_bad_mass_model_names_its_field(tmp_path, edit, field):
    import yaml

    from planecal.models.robots import robot_to_dict

    data = robot_to_dict(compliant_puma())
    edit(data)
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    with pytest.raises(InputError) as info:
        load_robot(path)
    assert info.value.field == field
    assert str(path) in str(info.value)


@pytest.mark.parametrize("name", solvers.available())
def test_every_backend_identifies_the_compliance(arm_file, name):
    """Noise-free touches of the compliant arm: every back-end finds both compliances within the
    first-order model's own error (the torque evaluated on the nominal geometry: 0.1 %)."""
    data = cell(arm_file, probe_step=1e-9)
    robot = data.nominal.with_compliance([2, 4])
    problem = build_problem(robot, data.planes, data.touches, "point-to-plane", free="identifiable")
    result = solvers.get_solver(name).solve(problem)
    assert result.ok, result.message
    found = result.robot.compliance[[1, 3]]
    np.testing.assert_allclose(found, [c for _, c in TRUE], rtol=3e-3)


def test_compliance_brings_held_out_error_to_the_noise_floor(arm_file):
    """With compliance the held-out touches sit at the actual robot's own noise; without it a
    configuration-dependent residual many times that remains."""
    data = cell(arm_file, seed=3)
    floor = rms(plane_residuals(data.actual, data.planes, data.test_touches))
    held = {}
    for option in (None, [2, 4]):
        calibration = planecal.calibrate(data.nominal, data.planes, data.touches, compliance=option)
        held[str(option)] = rms(plane_residuals(calibration.robot, data.planes, data.test_touches))
    assert held["[2, 4]"] < 1.3 * floor
    assert held["None"] > 10 * floor


@pytest.mark.parametrize(("compliance", "chosen"), [(TRUE, True), ((), False)])
@pytest.mark.parametrize("seed", [0, 1])
def test_auto_models_compliance_only_where_the_robot_has_it(arm_file, compliance, chosen, seed):
    data = cell(arm_file, compliance=compliance, seed=seed)
    calibration = planecal.calibrate(data.nominal, data.planes, data.touches, compliance="auto")
    choice = calibration.compliance_choice
    assert choice.chosen is chosen
    assert (calibration.robot.compliance is not None) is chosen
    assert 2 in choice.joints and 4 in choice.joints and 1 not in choice.joints  # joint 1 vertical
    assert "compliance of joints" in calibration.summary()
    assert calibration.to_dict()["compliance_choice"]["chosen"] is chosen


def test_a_compliance_the_planes_cannot_see_is_held(arm_file):
    """Joint 1 turns about the vertical: gravity never loads it, so its compliance is named among
    the unidentifiable parameters and held at nominal."""
    data = cell(arm_file)
    calibration = planecal.calibrate(
        data.nominal, data.planes, data.touches, compliance=["1", "2", "4"]
    )
    assert "c1" in calibration.identifiability.fixed
    assert calibration.robot.compliance[0] == 0.0


def test_compliance_without_masses_or_on_no_joint_names_the_option(arm_file):
    data = simulate(SimulationSpec(touches_per_plane=10, seed=0))
    with pytest.raises(InputError, match="masses") as info:
        planecal.calibrate(data.nominal, data.planes, data.touches, compliance="auto")
    assert info.value.field == "compliance"
    data = cell(arm_file)
    with pytest.raises(InputError, match="not a joint") as info:
        planecal.calibrate(data.nominal, data.planes, data.touches, compliance=[9])
    assert info.value.field == "compliance"


def test_the_command_line_calibrates_with_compliance(arm_file, tmp_path, capsys):
    files = cell(arm_file).write(tmp_path / "cell")
    out = tmp_path / "calibrated.yaml"
    inputs = [str(files["robot.yaml"]), str(files["touches.csv"]), "--planes"]
    inputs.append(str(files["planes.yaml"]))
    assert cli_main(["calibrate", *inputs, "--compliance", "auto", "-o", str(out)]) == 0
    assert "compliance of joints 2, 3, 4" in capsys.readouterr().out
    written = load_robot(out)
    np.testing.assert_allclose(written.compliance[[1, 3]], [c for _, c in TRUE], rtol=0.05)
    rigid = simulate(SimulationSpec(touches_per_plane=10, seed=0)).write(tmp_path / "rigid")
    inputs = [str(rigid["robot.yaml"]), str(rigid["touches.csv"]), "--planes"]
    inputs.append(str(rigid["planes.yaml"]))
    assert cli_main(["calibrate", *inputs, "--compliance", "2"]) != 0
    assert "--compliance" in capsys.readouterr().err


def test_simulate_makes_a_compliant_cell(arm_file, tmp_path):
    from planecal.models.data import PlaneSet, PlaneSpec, save_planes

    planes = tmp_path / "planes.yaml"
    save_planes(PlaneSet({p.label: PlaneSpec(p.label, p.normal, p.offset) for p in PLANES}), planes)
    out = tmp_path / "cell"
    command = ["simulate", str(arm_file), "--planes", str(planes), "--touches", "20"]
    assert cli_main([*command, "--compliance", "2:3e-4,4:1e-3", "-o", str(out)]) == 0
    truth = load_robot(arm_file)  # the nominal, to read the actual robot's mapping against
    import yaml

    actual = yaml.safe_load((out / "truth.yaml").read_text())["actual_robot"]
    assert [link.get("compliance") for link in actual["links"]][:4] == [None, 3e-4, None, 1e-3]
    assert truth.compliance is None
    assert cli_main([*command, "--compliance", "2=3e-4", "-o", str(tmp_path / "x")]) != 0


def test_a_compliant_robot_exports_its_compliances_to_json_and_refuses_urdf(arm_file, tmp_path):
    data = cell(arm_file)
    calibration = planecal.calibrate(data.nominal, data.planes, data.touches, compliance=[2, 4])
    path = calibration.save(tmp_path / "calibrated.yaml")
    for fmt in ("urdf", "ur"):
        out = tmp_path / f"out.{fmt}"
        assert cli_main(["export", str(path), "--format", fmt, "--urdf", str(URDF), "-o", str(out)])
        assert not out.exists()
    with pytest.raises(InputError, match="cannot hold") as info:
        planecal.export_urdf(calibration.robot, URDF)
    assert info.value.field == "robot"
    out = tmp_path / "out.json"
    assert (
        cli_main(["export", str(path), "--format", "json", "--urdf", str(URDF), "-o", str(out)])
        == 0
    )
    import json

    written = json.loads(out.read_text())["parameters"]
    assert written["c4"]["nominal"] == 0.0
    assert written["c4"]["calibrated"] == pytest.approx(1e-3, rel=0.05)


def test_small_data_estimates_the_compliance_prior_scale_in_its_unit(arm_file):
    """Few touches: the evidence estimates each class's prior scale, the compliance's in rad per
    N m (its unit scale 1, as every class's)."""
    data = cell(arm_file, seed=2, touches_per_plane=12)
    calibration = planecal.calibrate(data.nominal, data.planes, data.touches, compliance=[2, 4])
    scales = {c.name: c for c in calibration.variance_components.scales}
    assert scales["compliance"].unit == "rad/(N m)"
    assert scales["compliance"].estimated  # the simulated compliances' RMS is 7.4e-4
    assert 2.5e-4 < scales["compliance"].value < 2.5e-3
    assert "rad/(N m)" in calibration.summary()


def test_gravity_the_wrong_way_up_is_refused_naming_it(arm_file):
    """Gravity along +z in the robot file: every compliance comes out negative, which no joint
    does, and the refusal names the gravity vector."""
    data = cell(arm_file, seed=1)
    upside_down = replace(
        data.nominal, masses=replace(data.nominal.masses, gravity=np.array([0.0, 0.0, 9.80665]))
    )
    with pytest.raises(ImplausibleResultError, match="below 0") as info:
        planecal.calibrate(upside_down, data.planes, data.touches, compliance=[2, 4])
    assert "gravity [0, 0, 9.807]" in str(info.value)
    calibration = planecal.calibrate(data.nominal, data.planes, data.touches, compliance=[2, 4])
    assert calibration.plausibility.passed


def test_named_joints_add_to_the_files_compliances(arm_file, tmp_path):
    """A robot file that models joint 2's compliance, calibrated with ``compliance=[4]``: both
    are fitted (the file's is not dropped, so joint 4 does not absorb it), and the JSON export
    counts each from the nominal file's value."""
    data = cell(arm_file)
    nominal = data.nominal.with_compliance([2])
    calibration = planecal.calibrate(nominal, data.planes, data.touches, compliance=[4])
    np.testing.assert_allclose(
        calibration.robot.compliance[[1, 3]], [c for _, c in TRUE], rtol=0.02
    )
    from planecal.models.corrections import corrections

    written = corrections(nominal, calibration.robot)["parameters"]
    assert {"c2", "c4"} <= set(written)


def test_a_geometric_fit_of_a_compliant_arm_is_not_weighted_into_noise(arm_file):
    """Calibrated without compliance, the arm's residual grows with the lever arms far beyond any
    encoder's noise: the default does not weight it away as encoder noise, and says that an
    error the model lacks, perhaps compliance, is the likelier cause."""
    data = cell(arm_file)
    calibration = planecal.calibrate(data.nominal, data.planes, data.touches)
    assert not calibration.weighting.weighted
    reason = calibration.weighting.reason
    assert "more than any joint encoder's" in reason and "`compliance` tests" in reason
