"""URDF in: import -> predict equals pinocchio's FK of the URDF (an independent parser) to 1e-9 mm
on a 6R arm (DH and MDH), a chain with prismatic joints, and chains against the tree direction."""

import numpy as np
import pytest
from urdf_cases import PinocchioChain, arm_6r, gantry, humanoid

from planecal.cli import main as cli
from planecal.models.errors import InputError
from planecal.models.kinematics import forward_kinematics
from planecal.models.robots import load_robot
from planecal.models.urdf import chain_to_robot, read_chain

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
    """Tips in mm by pinocchio, for readings q (prismatic ones in mm, as the robot file has them)."""
    chain = PinocchioChain(path.read_text())
    metres = q / np.where(robot.is_prismatic, 1000.0, 1.0)
    return 1000.0 * np.array(
        [chain.tip(dict(zip(robot.joint_names, row)), base, tip, probe) for row in metres]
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
    from planecal.models.data import Gauge
    from planecal.models.identifiability import analyze
    from planecal.models.problem import build_problem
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
