"""URDF in: import -> predict equals pinocchio's FK of the URDF (an independent parser) to 1e-9 mm
on a 6R arm (DH and MDH), a chain with prismatic joints, and chains against the tree direction."""

import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from urdf_cases import PinocchioChain, arm_6r, gantry, humanoid

from planecal.cli import main as cli
from planecal.models.errors import InputError
from planecal.models.kinematics import forward_kinematics
from planecal.models.robots import load_robot
from planecal.models.urdf import chain_to_robot, kinematic_digests, read_chain

PROBE = (0.012, -0.007, 0.05)
CASES = {  # name: (urdf text, base link, tip link)
    "6r-arm": (arm_6r, "world", "probe"),
    "prismatic": (gantry, "base", "hand"),
    "foot-to-hand": (humanoid, "foot", "hand"),
    "hand-to-foot": (humanoid, "hand", "foot"),
}


def write_case(tmp_path, name):
    make, base, tip = CASES[name]
    path = tmp_path / f"{name}.urdf"
    path.write_text(make())
    return path, base, tip


def readings(robot, m, seed=0):
    lo, hi = robot.joint_bounds
    return np.random.default_rng(seed).uniform(lo, hi, (m, robot.n_joints))


def pinocchio_tips(path, robot, q, base, tip, probe=PROBE):
    """Tips in mm by pinocchio, for readings q (prismatic ones in mm, as the robot file has
    them)."""
    chain = PinocchioChain(path.read_text())
    metres = q / np.where(robot.is_prismatic, 1000.0, 1.0)
    return 1000.0 * np.array(
        [
            chain.tip(dict(zip(robot.joint_names, row, strict=True)), base, tip, probe)
            for row in metres
        ]
    )


@pytest.mark.parametrize("convention", ["dh", "mdh"])
@pytest.mark.parametrize("case", list(CASES))
def test_import_predicts_as_pinocchio(tmp_path, case, convention):
    path, base, tip = write_case(tmp_path, case)
    robot = chain_to_robot(read_chain(path, base, tip), convention=convention, probe=PROBE)
    q = readings(robot, 20)
    np.testing.assert_allclose(
        forward_kinematics(robot, q), pinocchio_tips(path, robot, q, base, tip), rtol=0, atol=1e-9
    )


def test_import_structure(tmp_path):
    """Joint names and kinds kept, fixed joints folded, Hayati beta on the parallel axes 2-3-4,
    reversed traversal keeps the readings' sign convention (limits unchanged)."""
    path, base, tip = write_case(tmp_path, "6r-arm")
    robot = chain_to_robot(read_chain(path, base, tip), probe=PROBE)
    assert robot.columns == [
        "shoulder_pan",
        "shoulder_lift",
        "elbow",
        "wrist_1",
        "wrist_2",
        "wrist_3",
    ]
    assert [n for n in robot.parameter_names if n.startswith("beta")] == ["beta2", "beta3"]
    assert robot.base is not None and len(robot.tool) == 6
    np.testing.assert_allclose(
        robot.joint_bounds[0][:4], [-3.0, -3.0, -np.pi, -3.0]
    )  # continuous elbow: full turn
    gantry_robot = chain_to_robot(read_chain(*write_case(tmp_path, "prismatic")), probe=PROBE)
    assert list(gantry_robot.is_prismatic) == [False, True, True, False]
    np.testing.assert_allclose(gantry_robot.joint_limits[1], [0.0, 400.0])  # metres -> mm
    path, base, tip = write_case(tmp_path, "hand-to-foot")
    chain = read_chain(path, base, tip)
    assert [(s.joint.name, s.reversed) for s in chain.moving] == [
        ("elbow", True),
        ("shoulder", True),
        ("waist", True),
        ("hip", False),
        ("knee", False),
        ("ankle", False),
    ]


def test_import_refuses_what_is_not_a_serial_chain(tmp_path):
    path, base, tip = write_case(tmp_path, "6r-arm")
    with pytest.raises(InputError, match="no link 'hand'"):
        read_chain(path, "world", "hand")
    with pytest.raises(InputError, match="no moving joint"):
        read_chain(path, "flange", "probe")
    text = path.read_text().replace(
        'name="elbow" type="continuous"', 'name="elbow" type="floating"'
    )
    (tmp_path / "bad.urdf").write_text(text)
    with pytest.raises(InputError, match="elbow.*floating"):
        read_chain(tmp_path / "bad.urdf", "world", "probe")


def test_import_urdf_command_and_named_columns(tmp_path, capsys):
    """The command writes a robot file whose joint names are the CSV columns (positional q1..qN
    still accepted), and predict keeps the input's other columns."""
    path, base, tip = write_case(tmp_path, "foot-to-hand")
    out = tmp_path / "robot.yaml"
    assert (
        cli(
            [
                "import-urdf",
                str(path),
                "--base",
                base,
                "--tip",
                tip,
                "--tool",
                ",".join(map(str, PROBE)),
                "--convention",
                "mdh",
                "-o",
                str(out),
            ]
        )
        == 0
    )
    robot = load_robot(out)
    assert robot.convention == "mdh" and robot.urdf["base_link"] == "foot"
    q = readings(robot, 4, seed=1)
    names = ",".join(robot.columns)
    (tmp_path / "named.csv").write_text(
        f"marker,{names}\n"
        + "".join(
            f"m{i}," + ",".join(repr(float(v)) for v in row) + "\n" for i, row in enumerate(q)
        )
    )
    positional = ",".join(f"q{j + 1}" for j in range(robot.n_joints))
    (tmp_path / "positional.csv").write_text(
        f"{positional}\n" + "".join(",".join(repr(float(v)) for v in row) + "\n" for row in q)
    )
    expected = pinocchio_tips(path, robot, q, base, tip)
    for name, first in (("named.csv", 1), ("positional.csv", 0)):
        capsys.readouterr()
        assert cli(["predict", str(out), str(tmp_path / name)]) == 0
        lines = capsys.readouterr().out.splitlines()
        assert lines[0].endswith("x_mm,y_mm,z_mm") and lines[0].startswith("marker") == bool(first)
        tips = np.array([[float(v) for v in line.split(",")[first:]] for line in lines[1:]])
        np.testing.assert_allclose(tips, expected, rtol=0, atol=1e-9)


def test_identifiability_says_which_base_and_tool_directions_planes_fix(tmp_path):
    """Aligned planes with unknown offsets and a gauge: the base's translations go into the plane
    offsets and the tool frame's rotations are invisible to a point probe (unidentifiable), while
    the base's tilts are fixed by the known normals."""
    from planecal.models.build import build_problem
    from planecal.models.data import Gauge
    from planecal.models.identifiability import analyze
    from planecal.models.simulate import SimulatedPlane, SimulationSpec, simulate

    path, base, tip = write_case(tmp_path, "6r-arm")
    robot = chain_to_robot(read_chain(path, base, "flange"), probe=(0.0, 0.0, 0.12))
    planes = (
        SimulatedPlane("X", (1, 0, 0), 500.0),
        SimulatedPlane("Y", (0, 1, 0), 100.0),
        SimulatedPlane("Z", (0, 0, 1), 0.0),
        SimulatedPlane("Z2", (0, 0, 1), 150.0),
    )
    data = simulate(
        SimulationSpec(
            robot=robot,
            planes=planes,
            gauges=(Gauge("Z", "Z2", 150.0),),
            touches_per_plane=12,
            seed=1,
        )
    )
    report = analyze(build_problem(robot, data.planes, data.touches, "point-to-plane", free="all"))
    assert {"tool_roll", "tool_pitch", "tool_yaw", "base_x + X offset", "base_y + Y offset"} <= set(
        report.unidentifiable
    )
    assert {"base_roll", "base_pitch"} <= set(report.minimal_set)
    assert not {"tool_roll", "base_x", "base_y", "base_z"} & set(report.minimal_set)


DATA = Path(__file__).resolve().parent / "data"
UR = (DATA / "ur_like.urdf").read_text()
ELBOW = '<origin rpy="0 0 0" xyz="-0.425 0 0"/>'  # the elbow joint's origin in ur_like.urdf
ELBOW_AXIS = '<axis xyz="0 0 1"/>\n    <limit effort="150.0" lower="-3.141592653589793"'
ISLAND = '<link name="island"/>\n</robot>'
CYCLE = (
    '<joint name="loop" type="fixed"><parent link="tool0"/><child link="world"/></joint>\n</robot>'
)
HOSTILE = {  # name: (the URDF text, the marker on the line named or None, message, field)
    "truncated": (UR[: len(UR) // 2], None, "not well-formed XML", "urdf"),
    "unclosed tag": (UR.replace("</joint>", "</joint", 1), None, "not well-formed XML", "urdf"),
    "entity declared": (
        UR.replace("<robot ", '<!DOCTYPE robot [<!ENTITY x "0.1">]>\n<robot ', 1),
        None,
        "declares a DTD",
        "urdf",
    ),
    "external entity": (
        UR.replace(
            "<robot ", '<!DOCTYPE robot [<!ENTITY x SYSTEM "file:///etc/passwd">]>\n<robot '
        ).replace('xyz="-0.425 0 0"', 'xyz="&x; 0 0"'),
        None,
        "references external entity 'x'",
        "urdf",
    ),
    "entity used": (UR.replace("-0.425 0 0", "&x; 0 0"), None, "Entity 'x' not defined", "urdf"),
    "too deep": (
        UR.replace("</robot>", "<a>" * 300 + "</a>" * 300 + "</robot>"),
        None,
        "nested deeper than 256",
        "urdf",
    ),
    "xacro": (
        UR.replace("<robot ", '<robot xmlns:xacro="http://www.ros.org/wiki/xacro" ', 1).replace(
            "</robot>", '<xacro:include filename="x"/>\n</robot>'
        ),
        "xacro:include",
        "xacro file",
        "include",
    ),
    "not a robot": (
        '<?xml version="1.0"?>\n<sdf version="1.6"/>\n',
        "<sdf",
        "not <robot>",
        "robot",
    ),
    "cycle": (
        UR.replace("</robot>", CYCLE),
        '<joint name="world_joint"',
        "'loop', 'world_joint' form a cycle",
        "joint 'world_joint'",
    ),
    "two parents": (
        UR.replace("</robot>", CYCLE.replace("world", "shoulder_link")),
        "loop",
        "is the child of joints 'shoulder_pan_joint' and 'loop'",
        "joint 'loop' child link",
    ),
    "duplicate link": (
        UR.replace('<link name="tool0"/>', '<link name="tool0"/>\n  <link name="forearm_link"/>'),
        '<link name="forearm_link"/>\n  <joint name="flange-tool0"',
        "'forearm_link' is defined twice",
        "link 'forearm_link'",
    ),
    "duplicate joint": (
        UR.replace('name="wrist_1_joint"', 'name="elbow_joint"'),
        'name="elbow_joint" type="revolute">\n    <parent link="forearm',
        "joint 'elbow_joint' is defined twice",
        "joint 'elbow_joint'",
    ),
    "zero axis": (
        UR.replace(ELBOW_AXIS, ELBOW_AXIS.replace("0 0 1", "0 0 0")),
        ELBOW_AXIS.replace("0 0 1", "0 0 0"),
        "has no direction",
        "joint 'elbow_joint' axis xyz",
    ),
    "nan axis": (
        UR.replace(ELBOW_AXIS, ELBOW_AXIS.replace("0 0 1", "nan 0 1")),
        ELBOW_AXIS.replace("0 0 1", "nan 0 1"),
        "must be a finite number, got 'nan'",
        "joint 'elbow_joint' axis xyz",
    ),
    "two-number axis": (
        UR.replace(ELBOW_AXIS, ELBOW_AXIS.replace("0 0 1", "0 1")),
        ELBOW_AXIS.replace("0 0 1", "0 1"),
        "must be three numbers, got 2",
        "joint 'elbow_joint' axis xyz",
    ),
    "four-number axis": (
        UR.replace(ELBOW_AXIS, ELBOW_AXIS.replace("0 0 1", "0 0 1 0")),
        ELBOW_AXIS.replace("0 0 1", "0 0 1 0"),
        "must be three numbers, got 4",
        "joint 'elbow_joint' axis xyz",
    ),
    "inf origin": (
        UR.replace(ELBOW, ELBOW.replace("-0.425", "inf")),
        ELBOW.replace("-0.425", "inf"),
        "must be a finite number, got 'inf'",
        "joint 'elbow_joint' origin xyz",
    ),
    "huge origin": (
        UR.replace(ELBOW, ELBOW.replace("-0.425", "1e300")),
        ELBOW.replace("-0.425", "1e300"),
        "1e300 is beyond 10000",
        "joint 'elbow_joint' origin xyz",
    ),
    "nan rpy": (
        UR.replace(ELBOW, ELBOW.replace('rpy="0 0 0"', 'rpy="0 NaN 0"')),
        ELBOW.replace('rpy="0 0 0"', 'rpy="0 NaN 0"'),
        "must be a finite number, got 'NaN'",
        "joint 'elbow_joint' origin rpy",
    ),
    "nan limit": (
        UR.replace('lower="-3.141592653589793"', 'lower="nan"'),
        'lower="nan"',
        "must be a finite number, got 'nan'",
        "joint 'elbow_joint' limit lower",
    ),
    "infinite limit": (
        UR.replace('upper="3.141592653589793"', 'upper="-inf"'),
        'upper="-inf"',
        "must be a finite number, got '-inf'",
        "joint 'elbow_joint' limit upper",
    ),
    "inverted limits": (
        UR.replace(
            'lower="-3.141592653589793" upper="3.141592653589793"', 'lower="1.0" upper="-1.0"'
        ),
        'lower="1.0" upper="-1.0"',
        "lower 1 is above upper -1",
        "joint 'elbow_joint' limit",
    ),
    "unknown type": (
        UR.replace('name="elbow_joint" type="revolute"', 'name="elbow_joint" type="ball"'),
        'type="ball"',
        "'ball' is not a URDF joint type",
        "joint 'elbow_joint' type",
    ),
    "missing parent link": (
        UR.replace('<parent link="upper_arm_link"/>', '<parent link="upper_arm"/>'),
        '<parent link="upper_arm"/>',
        "'upper_arm' is not a <link> of the URDF",
        "joint 'elbow_joint' parent link",
    ),
    "two origins": (
        UR.replace(ELBOW, ELBOW + "\n    " + ELBOW),
        ELBOW + "\n    <axis",
        "2 <origin> elements",
        "joint 'elbow_joint' origin",
    ),
    "too large": (
        UR.replace("</robot>", "<!--" + "x" * (16 * 2**20) + "-->\n</robot>"),
        None,
        "larger than 16 MiB",
        "urdf",
    ),
    "too many links": (
        UR.replace("</robot>", "".join(f'<link name="l{k}"/>' for k in range(10_000)) + "</robot>"),
        None,
        "more than 10000",
        "link",
    ),
}


def line_of(text: str, marker: str) -> int:
    return text[: text.index(marker)].count("\n") + 1


@pytest.mark.parametrize("case", list(HOSTILE))
def test_hostile_urdfs_are_refused_naming_file_line_and_field(tmp_path, case, capsys):
    """Each hostile URDF is one InputError naming the file, the line and the field; through the
    command it is one stderr line, exit 2, nothing written and the URDF untouched."""
    text, marker, message, field = HOSTILE[case]
    path = tmp_path / "robot.urdf"
    path.write_text(text)
    with pytest.raises(InputError) as refused:
        read_chain(path, "world", "tool0")
    error = refused.value
    assert message in str(error) and error.file == str(path)
    assert error.field == field
    if marker is not None:
        assert error.line == line_of(text, marker)
    out = tmp_path / "robot.yaml"
    args = ["import-urdf", str(path), "--base", "world", "--tip", "tool0", "-o", str(out)]
    assert cli(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("planecal import-urdf: error: ")
    assert message in err and f"{path}" in err
    assert not out.exists() and path.read_text() == text


def test_chain_refusals_name_the_links(tmp_path, capsys):
    """Base and tip in two trees, the same link twice, a link that is not there: named."""
    path = tmp_path / "robot.urdf"
    path.write_text(UR.replace("</robot>", ISLAND))
    with pytest.raises(InputError, match="'world' and 'island' are not connected") as refused:
        read_chain(path, "world", "island")
    assert refused.value.field == "tip_link"
    out = tmp_path / "robot.yaml"
    assert cli(["import-urdf", str(path), "--base", "world", "--tip", "island", "-o", out]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "field '--tip'" in err and not out.exists()
    assert cli(["import-urdf", str(path), "--base", "tool0", "--tip", "tool0", "-o", out]) == 2
    assert "--base and --tip name the same link" in capsys.readouterr().err
    for tool in ("1e300,0,0", "1e5,0,0", "nan,0,0", "0,0"):
        assert (
            cli(
                [
                    "import-urdf",
                    str(path),
                    "--base",
                    "world",
                    "--tip",
                    "tool0",
                    "--tool",
                    tool,
                    "-o",
                    out,
                ]
            )
            == 2
        )
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--tool" in err and not out.exists()


def test_hostile_urdf_through_the_process_prints_one_line(tmp_path):
    """Run as a process: libxml2 prints nothing of its own on stderr, the refusal is one line."""
    for name, key in (
        ("truncated", "truncated"),
        ("entity", "external entity"),
        ("cycle", "cycle"),
    ):
        path = tmp_path / f"{name}.urdf"
        path.write_text(HOSTILE[key][0])
        run = subprocess.run(
            [
                sys.executable,
                "-m",
                "planecal.cli",
                "import-urdf",
                str(path),
                "--base",
                "world",
                "--tip",
                "tool0",
                "-o",
                str(tmp_path / "robot.yaml"),
            ],
            capture_output=True,
            text=True,
        )
        assert run.returncode == 2 and run.stdout == ""
        assert run.stderr.count("\n") == 1 and HOSTILE[key][2] in run.stderr
    assert not (tmp_path / "robot.yaml").exists()


def test_import_records_provenance_and_the_chain_digests(tmp_path):
    """The robot file carries its provenance (command, the URDF's hash) and no plausibility
    verdict, and a digest of each chain joint; a change of one number changes one digest."""
    path = tmp_path / "ur.urdf"
    path.write_text(UR)
    out = tmp_path / "robot.yaml"
    assert cli(["import-urdf", str(path), "--base", "world", "--tip", "tool0", "-o", out]) == 0
    written = yaml.safe_load(out.read_text())
    assert "plausibility" not in written
    assert written["provenance"]["command"].startswith("planecal import-urdf ")
    digest = hashlib.sha256(UR.encode()).hexdigest()
    assert written["provenance"]["inputs"]["urdf"]["hash"] == f"sha256:{digest}"
    digests = written["urdf"]["kinematics"]
    assert list(digests) == [
        "world_joint",
        "base_link-base_link_inertia",
        "shoulder_pan_joint",
        "shoulder_lift_joint",
        "elbow_joint",
        "wrist_1_joint",
        "wrist_2_joint",
        "wrist_3_joint",
        "wrist_3-flange",
        "flange-tool0",
    ]
    assert load_robot(out).urdf["kinematics"] == digests
    path.write_text(UR.replace(ELBOW, ELBOW.replace("-0.425", "-0.4251")))
    changed = kinematic_digests(read_chain(path, "world", "tool0"))
    differ = [k for k in digests if digests[k] != changed[k]]
    assert differ == ["elbow_joint"]
    assert [
        a == b
        for a, b in zip(
            digests["elbow_joint"].split("."), changed["elbow_joint"].split("."), strict=True
        )
    ] == [True, False, True]


def test_robot_file_kinematics_must_be_digests(tmp_path):
    """The recorded digests are a mapping of joint names to strings, or the robot file is
    refused naming the field."""
    path = tmp_path / "ur.urdf"
    path.write_text(UR)
    out = tmp_path / "robot.yaml"
    assert cli(["import-urdf", str(path), "--base", "world", "--tip", "tool0", "-o", out]) == 0
    data = yaml.safe_load(out.read_text())
    for bad in ([1, 2], {"elbow_joint": 3}, {}):
        data["urdf"]["kinematics"] = bad
        out.write_text(yaml.safe_dump(data))
        with pytest.raises(InputError, match="mapping of joint names to digests") as refused:
            load_robot(out)
        assert refused.value.field == "urdf.kinematics"
