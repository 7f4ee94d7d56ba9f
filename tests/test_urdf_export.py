"""URDF out: import -> calibrate (simulated errors) -> export -> pinocchio's FK of the exported URDF
equals predict to 1e-6 mm, for a 6R arm and a chain against the tree; UR and JSON corrections
round-trip; a nominal export changes no link frame."""

import json

import numpy as np
import pytest
import yaml
from urdf_cases import PinocchioChain, arm_6r, humanoid

from planecal.cli import main as cli
from planecal.models.corrections import ur_calibration
from planecal.models.errors import InputError
from planecal.models.kinematics import forward_kinematics, make_robot
from planecal.models.robots import load_robot, save_robot
from planecal.models.urdf import read_chain

PLANES = """planes:
  X: {{normal: [1, 0, 0], offset: {x}}}
  Y: {{normal: [0, 1, 0], offset: {y}}}
  Z: {{normal: [0, 0, 1], offset: {z}}}
  Z2: {{normal: [0, 0, 1], offset: {z2}}}
gauges:
  - {{planes: [Z, Z2], distance: {gap}}}
"""
CASES = {  # name: (urdf, base, tip, probe in m, plane offsets in mm)
    "6r-arm": (
        arm_6r,
        "world",
        "flange",
        "0,0,0.12",
        dict(x=500.0, y=100.0, z=0.0, z2=150.0, gap=150.0),
    ),
    "foot-to-hand": (
        humanoid,
        "foot",
        "hand",
        "0,0,-0.05",
        dict(x=300.0, y=-300.0, z=200.0, z2=350.0, gap=150.0),
    ),
}


def calibrated(tmp_path, case, convention="dh"):
    """Import, simulate touches by the robot with induced errors, calibrate: (urdf path, cal.yaml)."""
    make, base, tip, probe, offsets = CASES[case]
    urdf = tmp_path / "robot.urdf"
    urdf.write_text(make())
    (tmp_path / "truth.yaml").write_text(PLANES.format(**offsets))
    run = [
        [
            "import-urdf",
            urdf,
            "--base",
            base,
            "--tip",
            tip,
            "--tool",
            probe,
            "--convention",
            convention,
            "-o",
            tmp_path / "robot.yaml",
        ],
        [
            "simulate",
            tmp_path / "robot.yaml",
            "--planes",
            tmp_path / "truth.yaml",
            "--touches",
            "12",
            "--test-touches",
            "0",
            "-o",
            tmp_path / "sim",
        ],
        [
            "calibrate",
            tmp_path / "sim" / "robot.yaml",
            tmp_path / "sim" / "touches.csv",
            "--planes",
            tmp_path / "sim" / "planes.yaml",
            "-o",
            tmp_path / "cal.yaml",
        ],
    ]
    for args in run:
        assert cli([str(a) for a in args]) == 0
    return urdf, tmp_path / "cal.yaml"


@pytest.mark.parametrize("case,convention", [("6r-arm", "dh"), ("foot-to-hand", "mdh")])
def test_exported_urdf_reproduces_the_calibration(tmp_path, case, convention):
    urdf, cal = calibrated(tmp_path, case, convention)
    assert cli(["export", str(cal), "--urdf", str(urdf), "-o", str(tmp_path / "cal.urdf")]) == 0
    robot, nominal = load_robot(cal), load_robot(tmp_path / "robot.yaml")
    before = dict(zip(nominal.parameter_names, nominal.parameters))
    change = max(
        abs(v - before.get(n, 0.0)) for n, v in zip(robot.parameter_names, robot.parameters)
    )
    assert (
        change > 0.1
    )  # a real correction is being exported (a beta calibrate added counts from 0)
    lo, hi = robot.joint_bounds
    q = np.random.default_rng(3).uniform(lo, hi, (10, robot.n_joints))
    text = (tmp_path / "cal.urdf").read_text()
    chain = PinocchioChain(text)
    probe = robot.urdf["probe"]
    exported = 1000 * np.array(
        [
            chain.tip(
                dict(zip(robot.columns, row)),
                robot.urdf["base_link"],
                robot.urdf["tip_link"],
                probe,
            )
            for row in q
        ]
    )
    np.testing.assert_allclose(exported, forward_kinematics(robot, q), rtol=0, atol=1e-6)
    assert "calibrated by planecal" in text.splitlines()[1]  # provenance in the file


def test_nominal_export_keeps_every_joint_origin(tmp_path):
    """Exporting the uncalibrated import changes no link frame: the same joints, origins and axes."""
    make, base, tip, probe, _ = CASES["6r-arm"]
    urdf = tmp_path / "robot.urdf"
    urdf.write_text(make())
    assert (
        cli(
            [
                "import-urdf",
                str(urdf),
                "--base",
                base,
                "--tip",
                tip,
                "--tool",
                probe,
                "-o",
                str(tmp_path / "robot.yaml"),
            ]
        )
        == 0
    )
    assert (
        cli(
            [
                "export",
                str(tmp_path / "robot.yaml"),
                "--urdf",
                str(urdf),
                "-o",
                str(tmp_path / "out.urdf"),
            ]
        )
        == 0
    )
    before, after = (
        read_chain(p, "world", "probe").urdf.robot for p in (urdf, tmp_path / "out.urdf")
    )
    assert [j.name for j in after.joints] == [j.name for j in before.joints]
    for old, new in zip(before.joints, after.joints):
        np.testing.assert_allclose(new.origin, old.origin, rtol=0, atol=1e-12, err_msg=old.name)
        if old.axis is not None and old.type != "fixed":
            np.testing.assert_allclose(new.axis, old.axis, rtol=0, atol=1e-12, err_msg=old.name)


def test_ur_and_json_corrections_round_trip(tmp_path):
    nominal = load_robot("ur5")
    rng = np.random.default_rng(4)
    actual = nominal.with_parameters(
        nominal.parameters
        + rng.uniform(-1, 1, len(nominal.parameters))
        * np.where(nominal.is_length, 0.5, 0.002)
        * np.isin(
            nominal.parameter_names,
            [n for n in nominal.parameter_names if not n.startswith("tool")],
        )
    )
    save_robot(nominal, tmp_path / "nominal.yaml")
    save_robot(actual, tmp_path / "cal.yaml")
    base = ["export", str(tmp_path / "cal.yaml"), "--nominal", str(tmp_path / "nominal.yaml")]
    assert cli(base + ["--format", "ur", "-o", str(tmp_path / "ur.yaml")]) == 0
    ur = yaml.safe_load((tmp_path / "ur.yaml").read_text())
    values = nominal.parameters.copy()
    for field, key in (("theta", "dh_theta"), ("a", "dh_a"), ("d", "dh_d"), ("alpha", "dh_alpha")):
        assert len(ur[key]) == 6
        for row, correction in zip(nominal.layout(), ur[key]):
            values[row[field]] += correction * (
                1000.0 if field in ("a", "d") else 1.0
            )  # metres -> mm
    np.testing.assert_allclose(values, actual.parameters, rtol=0, atol=1e-12)
    assert ur["provenance"]["inputs"]["calibrated"]["hash"].startswith("sha256:")
    assert cli(base + ["--format", "json", "-o", str(tmp_path / "c.json")]) == 0
    parameters = json.loads((tmp_path / "c.json").read_text())["parameters"]
    np.testing.assert_allclose(
        [parameters[n]["calibrated"] for n in actual.parameter_names],
        actual.parameters,
        rtol=0,
        atol=1e-12,
    )


def test_export_refusals(tmp_path, capsys):
    """No URDF section, no nominal model, a correction UR's format cannot hold: refused, nothing written."""
    save_robot(load_robot("ur5"), tmp_path / "cal.yaml")
    (tmp_path / "arm.urdf").write_text(arm_6r())
    assert (
        cli(
            [
                "export",
                str(tmp_path / "cal.yaml"),
                "--urdf",
                str(tmp_path / "arm.urdf"),
                "-o",
                str(tmp_path / "x.urdf"),
            ]
        )
        == 2
    )
    assert "not imported from a URDF" in capsys.readouterr().err
    assert (
        cli(
            ["export", str(tmp_path / "cal.yaml"), "--format", "ur", "-o", str(tmp_path / "x.yaml")]
        )
        == 2
    )
    assert "needs the nominal model" in capsys.readouterr().err
    assert not (tmp_path / "x.urdf").exists() and not (tmp_path / "x.yaml").exists()
    two = make_robot(
        "two", "dh", [dict(a=0, d=89, alpha=np.pi / 2), dict(a=-425, d=0, alpha=0, beta=0.0)]
    )
    with pytest.raises(InputError, match="beta2.*cannot hold"):
        ur_calibration(two, two.with_parameters(two.parameters + 0.001))
