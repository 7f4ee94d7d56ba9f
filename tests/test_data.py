"""Loading and validating what users bring: each bad input names its file, line and field."""

import numpy as np
import pytest

from planecal.models.data import JointColumns, load_planes, load_touches
from planecal.models.errors import InputError
from planecal.models.robots import load_robot

PLANES = """planes:
  X: {normal: [1, 0, 0]}
  Z: {normal: [0, 0, 2], offset: -600.0}
  T: {}
gauges:
  - {planes: [X, X2], distance: 200.0}
"""

PLANES_WITH_X2 = PLANES.replace("  T: {}", "  T: {}\n  X2: {normal: [-1, 0, 0]}")


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.fixture
def planes_file(tmp_path):
    return write(tmp_path, "planes.yaml", PLANES_WITH_X2)


def touches_text(rows, header="plane,q1,q2,q3"):
    return header + "\n" + "\n".join(rows) + "\n"


GOOD_ROWS = [f"{p},0.{i},0.2,0.3" for p in "XZT" for i in range(1, 4)]


def test_planes_file_is_read_with_units_normalised(planes_file):
    planes = load_planes(planes_file)
    assert planes.labels == ["X", "Z", "T", "X2"]
    np.testing.assert_allclose(planes.planes["Z"].normal, [0, 0, 1])
    assert planes.planes["Z"].offset == pytest.approx(-300.0)
    assert planes.planes["T"].normal is None and planes.planes["T"].offset is None
    assert planes.gauges[0].distance == 200.0


def test_touches_are_read_in_radians_or_degrees(tmp_path, planes_file):
    planes = load_planes(planes_file)
    path = write(
        tmp_path, "t.csv", touches_text([r + ",extra" for r in GOOD_ROWS], "plane,q1,q2,q3,note")
    )
    rad = load_touches(path, n_joints=3, planes=planes)
    deg = load_touches(path, n_joints=3, planes=planes, angle_unit="deg")
    assert list(rad.labels[:3]) == ["X"] * 3 and rad.q.shape == (9, 3)
    np.testing.assert_allclose(deg.q, np.deg2rad(rad.q))
    assert list(rad.lines) == list(range(2, 11))


BAD_TOUCHES = {
    "nan reading": (
        GOOD_ROWS[:4] + ["Z,nan,0.2,0.3"] + GOOD_ROWS[5:],
        r"t\.csv:6, field 'q1': reading is nan",
    ),
    "non-numeric": (
        GOOD_ROWS[:2] + ["X,0.1,abc,0.3"] + GOOD_ROWS[3:],
        r"t\.csv:4, field 'q2': not a number",
    ),
    "wrong column count": (
        GOOD_ROWS[:6] + ["T,0.1,0.2"] + GOOD_ROWS[7:],
        r"t\.csv:8: expected 4 columns",
    ),
    "unknown plane": (
        GOOD_ROWS + ["Q,0.1,0.2,0.3"],
        r"t\.csv:11, field 'plane': plane 'Q' \(1 touch\(es\), first here\) is not defined in "
        r".*planes\.yaml",
    ),
    "too few touches": (GOOD_ROWS[:8], r"plane 'T' has 2 touch\(es\); at least 3"),
    "header only": ([], r"t\.csv: file has a header but no readings"),
}


@pytest.mark.parametrize("case", list(BAD_TOUCHES))
def test_bad_touches_name_file_line_and_field(tmp_path, planes_file, case):
    rows, message = BAD_TOUCHES[case]
    path = write(tmp_path, "t.csv", touches_text(rows))
    with pytest.raises(InputError, match=message):
        load_touches(path, n_joints=3, planes=load_planes(planes_file))


def test_empty_and_short_header_files(tmp_path):
    with pytest.raises(InputError, match=r"t\.csv: file is empty"):
        load_touches(write(tmp_path, "t.csv", "\n"), n_joints=3)
    with pytest.raises(InputError, match=r"t\.csv:1: header lacks column\(s\) q3"):
        load_touches(write(tmp_path, "t.csv", "plane,q1,q2\nX,1,2\n"), n_joints=3)
    with pytest.raises(InputError, match=r"robot has 3 joints but the header has q4"):
        load_touches(write(tmp_path, "t.csv", "plane,q1,q2,q3,q4\nX,1,2,3,4\n"), n_joints=3)


BAD_PLANES = {
    "not parallel": (
        PLANES_WITH_X2 + "  - {planes: [X, Z], distance: 5}\n",
        r"gauges\[1\]\.planes'.*not parallel",
    ),
    "undefined gauge plane": (
        PLANES,
        r"planes\.yaml:6, field 'gauges\[0\]\.planes': plane 'X2' is not defined",
    ),
    "unknown key": (
        PLANES_WITH_X2.replace("T: {}", "T: {norml: [1, 0, 0]}"),
        r"field 'planes\.T\.norml': unknown key",
    ),
    "zero normal": (PLANES_WITH_X2.replace("[1, 0, 0]", "[0, 0, 0]"), r"field 'planes\.X\.normal'"),
    "offset without normal": (
        PLANES_WITH_X2.replace("T: {}", "T: {offset: 3}"),
        r"field 'planes\.T\.offset': an offset needs",
    ),
    "empty": ("", r"planes\.yaml: file is empty"),
    "bad yaml": ("planes: [", r"planes\.yaml:1: not valid YAML"),
}


@pytest.mark.parametrize("case", list(BAD_PLANES))
def test_bad_planes_name_file_line_and_field(tmp_path, case):
    text, message = BAD_PLANES[case]
    with pytest.raises(InputError, match=message):
        load_planes(write(tmp_path, "planes.yaml", text))


BAD_ROBOTS = {
    "missing number": ("{a: 1, alpha: 0}", r"field 'links\[1\]\.d': missing required number"),
    "non-numeric": ("{a: x, d: 0, alpha: 0}", r"field 'links\[1\]\.a': expected a finite number"),
    "unknown key": (
        "{a: 1, d: 0, alpha: 0, offset: 2}",
        r"field 'links\[1\]\.offset': unknown key",
    ),
    "bad limits": ("{a: 1, d: 0, alpha: 0, limits: [2, 1]}", r"field 'links\[1\]\.limits'"),
    "bad joint type": (
        "{a: 1, d: 0, alpha: 0, type: spherical}",
        r"field 'links\[1\]\.type': must be one of",
    ),
    "prismatic without travel": (
        "{a: 1, d: 0, alpha: 0, type: prismatic}",
        r"links\[1\]\.limits'.*travel",
    ),
}


@pytest.mark.parametrize("case", list(BAD_ROBOTS))
def test_bad_robot_files_name_the_field(tmp_path, case):
    link, message = BAD_ROBOTS[case]
    text = f"name: r\nconvention: dh\nlinks:\n  - {{a: 1, d: 0, alpha: 0}}\n  - {link}\n"
    with pytest.raises(InputError, match=message):
        load_robot(write(tmp_path, "robot.yaml", text))


@pytest.mark.parametrize("field,value", [("length_unit", "cm"), ("angle_unit", "grad")])
def test_robot_units_are_validated(tmp_path, field, value):
    text = f"name: r\n{field}: {value}\nlinks:\n  - {{a: 1, d: 0, alpha: 0}}\n"
    with pytest.raises(InputError, match=f"field '{field}': must be one of"):
        load_robot(write(tmp_path, "robot.yaml", text))


def test_touches_declare_their_angle_unit(tmp_path, planes_file):
    """A '# angle_unit:' comment sets the unit (over the robot's default); --joint-unit must agree
    with it; prismatic readings are lengths, never converted."""
    planes = load_planes(planes_file)
    plain = write(tmp_path, "t.csv", touches_text(GOOD_ROWS))
    declared = write(tmp_path, "d.csv", "# angle_unit: deg\n" + touches_text(GOOD_ROWS))
    rad = load_touches(plain, n_joints=3, planes=planes).q
    np.testing.assert_allclose(load_touches(declared, n_joints=3, planes=planes).q, np.deg2rad(rad))
    override = JointColumns(3, "rad", override="deg")
    np.testing.assert_allclose(
        load_touches(plain, n_joints=3, planes=planes, columns=override).q, np.deg2rad(rad)
    )
    with pytest.raises(
        InputError,
        match=r"d\.csv:1, field 'angle_unit': the file declares its angles in deg but "
        "`joint_unit` says rad",
    ):
        load_touches(declared, n_joints=3, planes=planes, columns=JointColumns(3, override="rad"))
    with pytest.raises(InputError, match=r"field 'angle_unit': must be one of"):
        load_touches(
            write(tmp_path, "u.csv", "# angle_unit: gon\n" + touches_text(GOOD_ROWS)), n_joints=3
        )
    slider = JointColumns(3, "deg", prismatic=(False, True, False))
    q = load_touches(plain, n_joints=3, planes=planes, columns=slider).q
    np.testing.assert_allclose(q[:, 1], rad[:, 1])
    np.testing.assert_allclose(q[:, [0, 2]], np.deg2rad(rad[:, [0, 2]]))


def test_touches_by_joint_name(tmp_path, planes_file):
    named = JointColumns(3, names=("pan", "lift", "roll"))
    text = touches_text([r for r in GOOD_ROWS], "plane,lift,pan,roll")  # any order: matched by name
    q = load_touches(
        write(tmp_path, "n.csv", text), n_joints=3, planes=load_planes(planes_file), columns=named
    ).q
    np.testing.assert_allclose(q[0], [0.2, 0.1, 0.3])
    with pytest.raises(InputError, match="lacks column.*name them pan, lift, roll or q1..q3"):
        load_touches(
            write(tmp_path, "m.csv", touches_text(GOOD_ROWS, "plane,pan,lift,yaw")),
            n_joints=3,
            columns=named,
        )


def test_unknown_robot_lists_the_built_ins():
    with pytest.raises(InputError, match="built-in: planar3, puma560-craig, puma560-paper, ur5"):
        load_robot("no-such-robot")


def test_a_spreadsheet_byte_order_mark_is_not_a_column(tmp_path, planes_file):
    path = tmp_path / "t.csv"
    path.write_bytes(b"\xef\xbb\xbf" + touches_text(GOOD_ROWS).encode())
    assert load_touches(path, n_joints=3, planes=load_planes(planes_file)).q.shape == (9, 3)
    with pytest.raises(InputError, match=r"header lacks column\(s\) plane$"):
        load_touches(write(tmp_path, "u.csv", "q1,q2,q3\n1,2,3\n"), n_joints=3)
