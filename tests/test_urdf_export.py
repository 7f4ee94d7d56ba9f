"""URDF out: import -> calibrate (simulated errors) -> export -> pinocchio's FK of the exported URDF
equals predict to 1e-6 mm, for a 6R arm and a chain against the tree; UR and JSON corrections
round-trip; a nominal export changes no link frame."""

import json
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml
from lxml import etree
from urdf_cases import PinocchioChain, arm_6r, humanoid

from planecal.cli import main as cli
from planecal.models.corrections import ur_calibration
from planecal.models.errors import InputError
from planecal.models.kinematics import forward_kinematics, make_robot
from planecal.models.robots import load_robot, save_robot
from planecal.models.urdf import chain_to_robot, link_frames, read_chain
from planecal.models.urdf_export import calibrated_urdf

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
    """Import, simulate touches by the robot with induced errors, calibrate: (urdf path,
    cal.yaml)."""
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
    before = dict(zip(nominal.parameter_names, nominal.parameters, strict=True))
    change = max(
        abs(v - before.get(n, 0.0))
        for n, v in zip(robot.parameter_names, robot.parameters, strict=True)
    )
    assert (
        change > 0.1
    )  # a real correction is being exported (a beta calibrate added counts from 0)
    lo, hi = robot.joint_bounds
    q = np.random.default_rng(3).uniform(lo, hi, (10, robot.n_joints))
    text = (tmp_path / "cal.urdf").read_text()
    base, tip = robot.urdf["base_link"], robot.urdf["tip_link"]
    assert f'<link name="{tip}_probe"/>' in text  # the calibrated probe point is a link

    def points(urdf_text, link, offsets):
        """Pinocchio's positions (mm) of points of ``link`` for each row of q: (rows, points, 3)."""
        pin = PinocchioChain(urdf_text)
        return 1000 * np.array(
            [
                [
                    pin.tip(dict(zip(robot.columns, row, strict=True)), base, link, o)
                    for o in offsets
                ]
                for row in q
            ]
        )

    exported = points(text, f"{tip}_probe", [(0.0, 0.0, 0.0)])[:, 0]
    np.testing.assert_allclose(exported, forward_kinematics(robot, q), rtol=0, atol=1e-6)
    # the tip link rides on the last joint: in the last DH frame it sits where the nominal has it
    offsets = [(0.0, 0.0, 0.0), (0.1, 0.0, 0.0), (0.0, 0.1, 0.0), (0.0, 0.0, 0.1)]
    seen = {
        "calibrated": (robot, points(text, tip, offsets)),
        "nominal": (nominal, points(urdf.read_text(), tip, offsets)),
    }
    local = {}
    for key, (model, tips) in seen.items():
        frames = [link_frames(model, row)[-2] for row in q]
        local[key] = np.array(
            [
                (np.linalg.inv(F) @ np.c_[t, np.ones(4)].T)[:3].T
                for F, t in zip(frames, tips, strict=True)
            ]
        )
    assert np.abs(seen["calibrated"][1] - seen["nominal"][1]).max() > 0.1  # it did move
    np.testing.assert_allclose(local["calibrated"], local["nominal"], rtol=0, atol=1e-6)
    assert "calibrated by planecal" in text.splitlines()[1]  # provenance in the file


def test_nominal_export_keeps_every_joint_origin(tmp_path):
    """Exporting the uncalibrated import changes no link frame: the same joints, origins and
    axes."""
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
        list(read_chain(p, "world", "probe").urdf.joints.values())
        for p in (urdf, tmp_path / "out.urdf")
    )
    assert [j.name for j in after] == [j.name for j in before]
    for old, new in zip(before, after, strict=True):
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
    for field, key in (
        ("theta", "delta_theta"),
        ("a", "delta_a"),
        ("d", "delta_d"),
        ("alpha", "delta_alpha"),
    ):
        assert len(ur[key]) == 6
        for row, correction in zip(nominal.layout(), ur[key], strict=True):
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
    """No URDF section, no nominal model, a robot UR's format cannot hold: refused, nothing
    written."""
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
    with pytest.raises(InputError, match="six revolute joints; this robot is dh with 2 joints"):
        ur_calibration(two, two.with_parameters(two.parameters + 0.001))


DATA = Path(__file__).resolve().parent / "data"
PUBLIC = {  # fixture: (base link, tip link, probe in m; 0 where the tip link is the probe)
    "panda_like.urdf": ("panda_link0", "panda_link8", (0.0, 0.0, 0.1034)),
    "ur_like.urdf": ("world", "tool0", (0.0, 0.0, 0.0)),
    "humanoid_like.urdf": ("l_foot", "r_hand", (0.0, 0.0, -0.06)),
}


def perturbed(nominal, seed=5):
    """``nominal`` with every parameter moved: 0.5 mm and 2 mrad standard deviations."""
    rng = np.random.default_rng(seed)
    scale = np.where(nominal.is_length, 0.5, 0.002)
    return nominal.with_parameters(nominal.parameters + rng.normal(0, 1, scale.size) * scale)


def export_process(cal, urdf, out):
    """``planecal export`` run as a process: (exit code, stdout, stderr)."""
    run = subprocess.run(
        [sys.executable, "-m", "planecal.cli", "export", str(cal), "--urdf", str(urdf), "-o", out],
        capture_output=True,
        text=True,
    )
    return run.returncode, run.stdout, run.stderr


def restored(exported: str, original: str, chain_joints) -> tuple[bytes, bytes]:
    """The exported document with what the export added taken out and the chain joints'
    origin, axis and child put back as the original has them, and the original: equal where
    nothing else was touched."""
    out, before = (etree.fromstring(t.encode()) for t in (exported, original))
    names = {e.get("name") for e in before if e.tag in ("link", "joint")}
    comments = {c.text for c in before.iter(etree.Comment)}
    for element in list(out):
        added = element.tag in ("link", "joint") and element.get("name") not in names
        if added or (element.tag is etree.Comment and element.text not in comments):
            out.remove(element)
    for name in chain_joints:
        old, new = (d.find(f"joint[@name='{name}']") for d in (before, out))
        for tag in ("origin", "axis", "child"):
            o, n = old.find(tag), new.find(tag)
            if o is None:
                if n is not None:
                    new.remove(n)
            else:
                n.attrib.clear()
                n.attrib.update(o.attrib)
    return etree.tostring(out), etree.tostring(before)


@pytest.mark.parametrize("fixture", list(PUBLIC))
def test_export_into_public_urdfs_is_faithful(tmp_path, fixture):
    """A calibration exported into an arm with safety controllers, a UR and a humanoid: only
    the chain's origins and axes change (and links added for the calibrated axes and probe);
    every other element, attribute and comment stays, in order; nothing on stderr; pinocchio's
    FK of the written URDF is the calibrated robot's."""
    base, tip, probe = PUBLIC[fixture]
    urdf = tmp_path / fixture
    original = (DATA / fixture).read_text()
    urdf.write_text(original)
    chain = read_chain(urdf, base, tip)
    nominal = chain_to_robot(chain, probe=probe)
    robot = perturbed(nominal)
    save_robot(robot, tmp_path / "cal.yaml")
    out = tmp_path / "cal.urdf"
    code, stdout, stderr = export_process(tmp_path / "cal.yaml", urdf, out)
    assert (code, stderr) == (0, "") and stdout == f"wrote {out} (urdf)\n"
    text = out.read_text()
    assert urdf.read_text() == original
    lo, hi = robot.joint_bounds
    q = np.random.default_rng(2).uniform(lo, hi, (10, robot.n_joints))
    link, point = (f"{tip}_probe", (0.0, 0.0, 0.0)) if any(probe) else (tip, probe)
    pin = PinocchioChain(text)
    tips = 1000 * np.array(
        [pin.tip(dict(zip(robot.columns, row, strict=True)), base, link, point) for row in q]
    )
    np.testing.assert_allclose(tips, forward_kinematics(robot, q), rtol=0, atol=1e-6)
    old, new = (etree.fromstring(t.encode()) for t in (original, text))
    added = len(new.findall("link")) - len(old.findall("link"))
    assert added == len(new.findall("joint")) - len(old.findall("joint")) and added > 0
    for tag in ("safety_controller", "inertial", "visual", "collision", "mesh", "limit", "mimic"):
        assert len(new.findall(f".//{tag}")) == len(old.findall(f".//{tag}")), tag
    comments = [c.text for c in new.itersiblings(etree.Comment, preceding=True)]
    assert comments[-1].startswith(" calibrated by planecal")  # first after the declaration
    assert comments[:-1] == [c.text for c in old.itersiblings(etree.Comment, preceding=True)]
    inside = [c.text for c in new.iter(etree.Comment)]
    assert len(inside) == len(list(old.iter(etree.Comment))) + added
    assert [c for c in inside if not c.startswith(" the calibrated")] == [
        c.text for c in old.iter(etree.Comment)
    ]
    again, before = restored(text, original, [s.joint.name for s in chain.steps])
    assert again == before
    assert text.splitlines()[0] == original.splitlines()[0]  # the file's own declaration


@pytest.mark.parametrize("fixture", list(PUBLIC))
def test_nominal_export_into_public_urdfs_changes_nothing(tmp_path, fixture):
    """The uncalibrated robot exported: the file as it was, the provenance comment added."""
    base, tip, probe = PUBLIC[fixture]
    robot = chain_to_robot(read_chain(DATA / fixture, base, tip), convention="mdh", probe=probe)
    text = calibrated_urdf(robot, DATA / fixture, comment="calibrated -- by hand")
    first, *rest = (DATA / fixture).read_text().splitlines(keepends=True)
    assert text == first + "<!-- calibrated - - by hand -->\n" + "".join(rest)


DIFFERENT = {  # what changes in ur_like.urdf -> (the joint named, what of it)
    "elbow origin": (
        ('xyz="-0.425 0 0"', 'xyz="-0.4251 0 0"'),
        "joint 'elbow_joint' differs in its origin",
    ),
    "wrist axis": (
        (
            '<origin rpy="0 0 0" xyz="-0.3922 0 0.1333"/>\n    <axis xyz="0 0 1"/>',
            '<origin rpy="0 0 0" xyz="-0.3922 0 0.1333"/>\n    <axis xyz="0 0.01 1"/>',
        ),
        "joint 'wrist_1_joint' differs in its axis",
    ),
    "mounting": (('xyz="0.4 -0.3 0.02"', 'xyz="0.4 -0.3 0.03"'), "joint 'world_joint' differs"),
    "tool frame": (
        (
            '<origin rpy="1.5707963267948966 0 1.5707963267948966" xyz="0 0 0"/>',
            '<origin rpy="1.5707963267948966 0 1.5707963267948966" xyz="0 0 0.001"/>',
        ),
        "joint 'flange-tool0' differs in its origin",
    ),
    "fixed joint inserted": (
        ('<child link="tool0"/>', '<child link="tool_mount"/>'),
        "joint 'flange-tool0' differs in its type, links or traversal",
    ),
}


@pytest.mark.parametrize("case", list(DIFFERENT))
def test_export_refuses_a_urdf_with_other_geometry(tmp_path, case, capsys):
    """Same joint names, other geometry: refused naming the first joint that differs, one line,
    nothing written; the same geometry spelled otherwise is accepted."""
    (old, new), named = DIFFERENT[case]
    original = (DATA / "ur_like.urdf").read_text()
    urdf = tmp_path / "ur.urdf"
    urdf.write_text(original)
    robot_file = tmp_path / "robot.yaml"
    args = ["import-urdf", str(urdf), "--base", "world", "--tip", "tool0", "-o", robot_file]
    assert cli(args) == 0
    save_robot(perturbed(load_robot(robot_file)), tmp_path / "cal.yaml")
    other = tmp_path / "other.urdf"
    changed = original.replace(old, new, 1)
    if case == "fixed joint inserted":
        changed = changed.replace(
            "</robot>",
            '<link name="tool_mount"/>\n<joint name="mount-tool0" type="fixed"><parent '
            'link="tool_mount"/><child link="tool0"/></joint>\n</robot>',
        )
    assert changed != original
    other.write_text(changed)
    out = tmp_path / "cal.urdf"
    capsys.readouterr()
    assert cli(["export", str(tmp_path / "cal.yaml"), "--urdf", str(other), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and named in err and "not the URDF the robot was imported" in err
    assert not out.exists() and other.read_text() == changed
    respelled = tmp_path / "respelled.urdf"
    respelled.write_text(original.replace('xyz="-0.425 0 0"', "xyz='-4.25e-1  0.0 -0'"))
    assert cli(["export", str(tmp_path / "cal.yaml"), "--urdf", str(respelled), "-o", out]) == 0


def test_export_without_digests_checks_the_geometry(tmp_path, capsys):
    """A robot file with no recorded digests: a URDF far from its nominal geometry is refused
    naming the link, its own URDF is accepted."""
    urdf = tmp_path / "ur.urdf"
    original = (DATA / "ur_like.urdf").read_text()
    urdf.write_text(original)
    robot = chain_to_robot(read_chain(urdf, "world", "tool0"))
    robot = replace(
        perturbed(robot), urdf={k: v for k, v in robot.urdf.items() if k != "kinematics"}
    )
    save_robot(robot, tmp_path / "cal.yaml")
    assert "kinematics" not in (tmp_path / "cal.yaml").read_text()
    other = tmp_path / "other.urdf"
    other.write_text(original.replace('xyz="-0.425 0 0"', 'xyz="-0.625 0 0"'))
    out = tmp_path / "cal.urdf"
    assert cli(["export", str(tmp_path / "cal.yaml"), "--urdf", str(other), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "after joint 'shoulder_lift_joint'" in err
    shift = float(re.search(r"is ([0-9.]+) mm", err).group(1))
    assert abs(shift - 200.0) < 5.0 and not out.exists()  # the 0.2 m longer upper arm
    assert cli(["export", str(tmp_path / "cal.yaml"), "--urdf", str(urdf), "-o", str(out)]) == 0
