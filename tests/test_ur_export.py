"""Universal Robots export: the written corrections applied to the written nominal DH table,
with the written Base and TCP poses, reproduce predict of the calibrated robot to 1e-6 mm on
random readings (an independent DH product) — for the built-in UR5 calibrated with
``--free dh`` and with Hayati's beta, and for a UR URDF imported and calibrated both ways; the
nominal table is UR's own (the URDF's numbers, not the import's DH form); what the format cannot
hold is refused in one line that names it and the fix, and nothing is written."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml
from lxml import etree
from scipy.spatial.transform import Rotation

import planecal
from planecal.cli import main as cli
from planecal.models.corrections import ur_calibration
from planecal.models.errors import InputError
from planecal.models.robots import load_robot, save_robot
from planecal.models.simulate import SimulatedPlane, SimulationSpec, simulate
from planecal.models.urdf_export import nominal_for

UR_URDF = Path(__file__).resolve().parent / "data" / "ur_like.urdf"
PLANES = """planes:
  X: {normal: [1, 0, 0], offset: 500.0}
  Y: {normal: [0, 1, 0], offset: 500.0}
  Z: {normal: [0, 0, 1], offset: 0.0}
  Z2: {normal: [0, 0, 1], offset: 200.0}
gauges:
  - {planes: [Z, Z2], distance: 200.0}
"""
UR_KEYS = ("dh_theta", "dh_a", "dh_d", "dh_alpha")  # a table: nominal, calibrated
DELTA_KEYS = ("delta_theta", "delta_a", "delta_d", "delta_alpha")  # its corrections
PROBE = (0.0, 0.0, 0.1)  # metres in tool0, UR's flange frame


def ur_pose(p) -> np.ndarray:
    """4x4 pose of UR's ``[x, y, z, rx, ry, rz]`` (metres, rotation vector)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(p[3:]).as_matrix()
    T[:3, 3] = p[:3]
    return T


def ur_tip(ur: dict, q: np.ndarray) -> np.ndarray:
    """Tip positions (m) of the UR model a written file describes: the calibrated Base, then per
    joint Rz(theta + q) Tz(d) Tx(a) Rx(alpha) with each of theta, d, a, alpha the nominal table's
    value plus the correction, then the calibrated TCP."""
    m = len(q)
    T = np.broadcast_to(ur_pose(ur["base"]["calibrated"]), (m, 4, 4))
    for k in range(6):
        theta, a, d, alpha = (
            ur["nominal"][key][k] + ur[delta][k] for key, delta in zip(UR_KEYS, DELTA_KEYS)
        )
        ct, st = np.cos(theta + q[:, k]), np.sin(theta + q[:, k])
        ca, sa = np.cos(alpha), np.sin(alpha)
        A = np.zeros((m, 4, 4))
        A[:, 0] = np.stack([ct, -st * ca, st * sa, a * ct], axis=1)
        A[:, 1] = np.stack([st, ct * ca, -ct * sa, a * st], axis=1)
        A[:, 2, 1:] = [sa, ca, d]
        A[:, 3, 3] = 1.0
        T = T @ A
    return (T @ ur_pose(ur["tcp"]["calibrated"]))[:, :3, 3]


def assert_reproduces(ur: dict, calibrated) -> None:
    """The file's UR model puts the tip where predict puts the calibrated robot's, to 1e-6 mm."""
    lo, hi = calibrated.joint_bounds
    q = np.random.default_rng(11).uniform(lo, hi, (200, 6))
    np.testing.assert_allclose(
        ur_tip(ur, q) * 1000.0, planecal.predict(calibrated, q), rtol=0, atol=1e-6
    )


def simulated(tmp_path, robot: str, *more) -> Path:
    """``planecal simulate`` of ``robot`` (0.5 mm and 2 mrad errors) and ``planecal calibrate``
    of its touches with ``more`` options: the calibrated robot.yaml."""
    tmp_path.mkdir(exist_ok=True)
    (tmp_path / "truth.yaml").write_text(PLANES)
    sim = tmp_path / "sim"
    assert (
        cli(
            ["simulate", robot, "--planes", str(tmp_path / "truth.yaml"), "--touches", "30"]
            + ["--errors", "0.5,0.002", "--seed", "3", "-o", str(sim)]
        )
        == 0
    )
    cal = tmp_path / "cal.yaml"
    assert (
        cli(
            ["calibrate", str(sim / "robot.yaml"), str(sim / "touches.csv")]
            + ["--planes", str(sim / "planes.yaml"), *more, "-o", str(cal)]
        )
        == 0
    )
    return cal


def export(tmp_path, cal, *source) -> dict:
    """``planecal export --format ur`` of ``cal``: the written file."""
    out = tmp_path / "ur.yaml"
    assert cli(["export", str(cal), *source, "--format", "ur", "-o", str(out)]) == 0
    return yaml.safe_load(out.read_text())


def test_ur5_free_dh_and_hayati(tmp_path, capsys):
    """The built-in UR5: with --free dh no beta is fitted and the corrections are small; with
    the default free set the fitted betas are held as large d corrections, said in a note; both
    reproduce the calibration, against UR5's own table and a zero Base."""
    ur5 = load_robot("ur5")
    cal = simulated(tmp_path / "dh", "ur5", "--free", "dh")
    robot = load_robot(cal)
    assert not robot.has_beta.any()
    capsys.readouterr()
    ur = export(tmp_path / "dh", cal, "--nominal", str(tmp_path / "dh" / "sim" / "robot.yaml"))
    assert (
        "notes" not in ur
        and capsys.readouterr().out == f"wrote {tmp_path / 'dh' / 'ur.yaml'} (ur)\n"
    )
    for key, delta, field in zip(UR_KEYS, DELTA_KEYS, ("theta", "a", "d", "alpha"), strict=True):
        scale = 1e-3 if field in ("a", "d") else 1.0  # UR5's table in mm -> m
        np.testing.assert_allclose(ur["nominal"][key], getattr(ur5, field) * scale, atol=1e-12)
        assert max(map(abs, ur[delta])) < 0.01  # metres or rad: corrections, not a new table
        # the calibrated table is the nominal one corrected
        np.testing.assert_allclose(
            ur["calibrated"][key],
            np.add(ur["nominal"][key], ur[delta]),
            rtol=0,
            atol=1e-12,
        )
    assert ur["base"]["nominal"] == [0.0] * 6
    np.testing.assert_allclose(ur["tcp"]["nominal"], [*ur5.tool * 1e-3, 0, 0, 0], atol=1e-12)
    assert_reproduces(ur, robot)

    cal = simulated(tmp_path / "beta", "ur5")
    robot = load_robot(cal)
    assert robot.has_beta[1:3].all() and (robot.beta[1:3] != 0).all()
    nominal = str(tmp_path / "beta" / "sim" / "robot.yaml")
    capsys.readouterr()
    ur = export(tmp_path / "beta", cal, "--nominal", nominal)
    out = capsys.readouterr().out
    assert "beta2 = " in out and "beta3 = " in out and "calibrate with --free dh" in out
    assert ur["notes"] == [out.splitlines()[1].removeprefix("note: ")]
    assert min(abs(ur["delta_d"][1]), abs(ur["delta_d"][2])) > 1.0  # the tilt, held as DH
    assert_reproduces(ur, robot)
    json_out = tmp_path / "c.json"  # the added betas are the nominal's zeros for JSON too
    assert (
        cli(["export", str(cal), "--nominal", nominal, "--format", "json", "-o", str(json_out)])
        == 0
    )
    assert yaml.safe_load(json_out.read_text())["parameters"]["beta2"]["nominal"] == 0.0


def urdf_numbers() -> dict:
    """UR's table and Base as the UR URDF states them (its joint origins, metres)."""
    root = etree.parse(str(UR_URDF)).getroot()
    xyz = {
        j.get("name"): [float(v) for v in j.find("origin").get("xyz").split()]
        for j in root.findall("joint")
    }
    return {
        "dh_d": [xyz["shoulder_pan_joint"][2], 0, 0, xyz["wrist_1_joint"][2]]
        + [-xyz["wrist_2_joint"][1], xyz["wrist_3_joint"][1]],
        "dh_a": [0, xyz["elbow_joint"][0], xyz["wrist_1_joint"][0], 0, 0, 0],
        "base": xyz["world_joint"],
    }


def imported(tmp_path) -> Path:
    out = tmp_path / "robot.yaml"
    tmp_path.mkdir(parents=True, exist_ok=True)
    assert (
        cli(
            ["import-urdf", str(UR_URDF), "--base", "world", "--tip", "tool0"]
            + ["--tool", ",".join(map(str, PROBE)), "-o", str(out)]
        )
        == 0
    )
    return out


def test_imported_ur_maps_onto_urs_table(tmp_path, capsys):
    """A UR URDF imported (pi offsets, a2 > 0, the mounting height in d1, the flange in the tool)
    and calibrated with Hayati's beta (the simulated arm's parallel axes tilt): the file holds
    UR's own table (d1 without the mounting, a2 and a3 negative, d6 to the flange), the Base at
    the URDF's base_link_inertia, the probe as the TCP, and reproduces the calibration."""
    robot_file = imported(tmp_path)
    (tmp_path / "truth.yaml").write_text(PLANES)
    sim = tmp_path / "sim"
    assert (
        cli(
            ["simulate", str(robot_file), "--planes", str(tmp_path / "truth.yaml")]
            + ["--touches", "30", "--errors", "0.5,0.002", "--seed", "3", "-o", str(sim)]
        )
        == 0
    )
    cal = tmp_path / "cal.yaml"
    touches = [str(sim / "touches.csv"), "--planes", str(sim / "planes.yaml")]
    assert cli(["calibrate", str(sim / "robot.yaml"), *touches, "-o", str(cal)]) == 0
    ur = export(tmp_path, cal, "--urdf", str(UR_URDF))
    assert "beta3 = " in capsys.readouterr().out
    expected = urdf_numbers()
    for key in ("dh_d", "dh_a"):
        np.testing.assert_allclose(ur["nominal"][key], expected[key], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ur["nominal"]["dh_theta"], 0.0, atol=1e-12)
    np.testing.assert_allclose(
        ur["nominal"]["dh_alpha"],
        load_robot("ur5").alpha,
        atol=1e-9,  # the URDF's pi/2 rounds
    )
    np.testing.assert_allclose(
        ur["base"]["nominal"], [*expected["base"], 0, 0, np.pi], rtol=0, atol=1e-12
    )
    np.testing.assert_allclose(ur["tcp"]["nominal"], [*PROBE, 0, 0, 0], rtol=0, atol=1e-12)
    assert_reproduces(ur, load_robot(cal))


def test_imported_ur_free_dh(tmp_path):
    """free='dh' on the imported UR whose actual axes do not tilt (every error but beta): it
    converges and passes the gate, frees no beta but DH, base and tool parameters, and the UR
    file's corrections are small and reproduce it."""
    nominal = load_robot(imported(tmp_path))
    truth = yaml.safe_load(PLANES)["planes"]
    spec = SimulationSpec(
        robot=nominal,
        planes=tuple(SimulatedPlane(k, tuple(v["normal"]), v["offset"]) for k, v in truth.items()),
        touches_per_plane=30,
        length_error=0.5,
        angle_error=0.002,
        perturbed=tuple(n for n in nominal.parameter_names if not n.startswith("beta")),
        seed=3,
    )
    data = simulate(spec)
    calibration = planecal.calibrate(nominal, data.planes, data.touches, free="dh")
    free = calibration.problem.free_names
    assert not [n for n in free if n.startswith("beta")]
    assert [n for n in free if n.startswith("base")] and [n for n in free if n.startswith("tool")]
    assert (calibration.robot.beta[1:3] == 0).all()
    chain, urdf_nominal = nominal_for(calibration.robot, UR_URDF)
    ur = ur_calibration(urdf_nominal, calibration.robot, chain)
    assert "notes" not in ur and max(abs(v) for key in DELTA_KEYS for v in ur[key]) < 0.01
    assert_reproduces(ur, calibration.robot)


def test_what_ur_cannot_hold_is_refused(tmp_path, capsys):
    """One line naming what the format cannot hold and the fix, exit 2, nothing written: a
    modified-DH import, an imported robot given by its robot file instead of its URDF, a tilt
    too small for DH in double precision and too large to leave out; in the library, a robot
    that is not laid out as a UR and an imported nominal without its chain."""
    out = tmp_path / "ur.yaml"
    mdh = tmp_path / "mdh.yaml"
    assert (
        cli(
            ["import-urdf", str(UR_URDF), "--base", "world", "--tip", "tool0"]
            + ["--convention", "mdh", "-o", str(mdh)]
        )
        == 0
    )
    dh = imported(tmp_path / "dh")
    ur5 = replace(load_robot("ur5"), beta=np.array([np.nan, 0.0, 0.0, np.nan, np.nan, np.nan]))
    tilted = replace(ur5, beta=np.array([np.nan, 0.0, 1e-8, np.nan, np.nan, np.nan]))
    save_robot(ur5, tmp_path / "nominal.yaml")
    save_robot(tilted, tmp_path / "tilted.yaml")
    capsys.readouterr()
    cases = {
        "mdh": ([str(mdh), "--urdf", str(UR_URDF)], ["this robot is mdh", "convention 'dh'"]),
        "robot file of an import": (
            [str(dh), "--nominal", str(dh)],
            ["field '--urdf'", "needs --urdf ORIGINAL.urdf"],
        ),
        "tilt": (
            [str(tmp_path / "tilted.yaml"), "--nominal", str(tmp_path / "nominal.yaml")],
            ["beta3 = 1e-08 rad", "cannot be held", "calibrate with --free dh"],
        ),
    }
    for name, (args, expected) in cases.items():
        assert cli(["export", *args, "--format", "ur", "-o", str(out)]) == 2, name
        err = capsys.readouterr().err
        assert len(err.splitlines()) == 1 and all(e in err for e in expected), (name, err)
        assert not out.exists(), name
    puma = load_robot("puma560-paper")
    with pytest.raises(InputError, match="field 'nominal'.*does not lay out as Universal Robots"):
        ur_calibration(puma, puma)
    with pytest.raises(InputError, match="field 'chain'"):
        ur_calibration(load_robot(dh), load_robot(dh))
