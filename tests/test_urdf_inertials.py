"""URDF inertials in: import-urdf gives the robot the masses and centres of mass of the links its
joints move, and their gravity torques equal those summed link by link over the URDF's own chain
(and pinocchio's); malformed masses are refused with the link and line; a URDF without
inertials leaves the robot without masses; the masses survive robot.yaml."""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from lxml import etree
from urdf_cases import arm_6r, gantry, humanoid

import planecal
from planecal.models.compliance import STANDARD_GRAVITY, gravity_torques
from planecal.models.errors import InputError
from planecal.models.robots import load_robot, save_robot
from planecal.models.urdf import MAX_MASS, chain_to_robot, link_frames, read_chain

DATA = Path(__file__).resolve().parent / "data"
PANDA = DATA / "panda_like.urdf"
PANDA_LINKS = ("panda_link0", "panda_link8")
CASES = {  # name: (urdf text, base link, tip link)
    "6r-arm": (arm_6r, "world", "probe"),
    "prismatic": (gantry, "base", "hand"),
    "foot-to-hand": (humanoid, "foot", "hand"),
    "hand-to-foot": (humanoid, "hand", "foot"),
}
TILTED = np.array([1.3, -2.1, -9.4])  # m/s^2, a gravity off the base link's -z


def xml_inertials(text: bytes) -> dict[str, tuple[float, np.ndarray]]:
    """Link -> (mass kg, inertial origin xyz m), read straight from the XML."""
    root = etree.fromstring(text)
    out = {}
    for link in root.findall("link"):
        inertial = link.find("inertial")
        if inertial is not None:
            origin = inertial.find("origin")
            xyz = "0 0 0" if origin is None else origin.get("xyz", "0 0 0")
            out[link.get("name")] = (
                float(inertial.find("mass").get("value")),
                np.array(xyz.split(), dtype=float),
            )
    return out


def xml_moved_links(text: bytes, base: str, tip: str) -> list[str]:
    """The links after the first moving joint on the way down from ``base`` to ``tip``, from the
    XML's parent/child elements (``base`` an ancestor of ``tip``)."""
    root = etree.fromstring(text)
    carrier = {j.find("child").get("link"): j for j in root.findall("joint")}
    path, link = [], tip
    while link != base:
        joint = carrier[link]
        path.append((joint.get("type"), link))
        link = joint.find("parent").get("link")
    path.reverse()
    first = next(i for i, (kind, _) in enumerate(path) if kind != "fixed")
    return [link for _, link in path[first:]]


def rotation(axis, angle) -> np.ndarray:
    """Rodrigues' rotation about a unit axis."""
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def chain_torques(chain, inertials, q, gravity) -> np.ndarray:
    """Generalised gravity force on each moving joint of the URDF chain at URDF readings ``q``:
    every path link after joint i placed by the joint origins and axes, then
    tau_i = u_i . sum (r - p_i) x m g (u_i . sum m g for a prismatic joint), u_i the joint's
    direction (negated where the chain runs child -> parent)."""
    T, k = np.eye(4), -1
    axes, points, kinds, masses = [], [], [], []
    for step in chain.steps:
        j = step.joint
        motion = np.eye(4)
        if step.moving:
            k += 1
            if j.type == "prismatic":
                motion[:3, 3] = j.axis * q[k]
            else:
                motion[:3, :3] = rotation(j.axis, q[k])
            frame = T if step.reversed else T @ j.origin  # the joint frame is the child's
            direction = frame[:3, :3] @ j.axis
            axes.append(-direction if step.reversed else direction)
            points.append(frame[:3, 3])
            kinds.append(j.type)
        joint_T = j.origin @ motion
        T = T @ (np.linalg.inv(joint_T) if step.reversed else joint_T)
        if k >= 0 and step.distal in inertials:
            m, c = inertials[step.distal]
            masses.append((k, m, T[:3, :3] @ c + T[:3, 3]))
    tau = np.zeros(len(axes))
    for i, (u, p, kind) in enumerate(zip(axes, points, kinds, strict=True)):
        for owner, m, r in masses:
            if owner >= i:
                force = m * np.asarray(gravity)
                tau[i] += u @ (force if kind == "prismatic" else np.cross(r - p, force))
    return tau


def urdf_readings(robot, q) -> np.ndarray:
    """The robot's readings in URDF units (prismatic ones in metres)."""
    to_m = {"mm": 1e-3, "m": 1.0}[robot.length_unit]
    return q * np.where(robot.is_prismatic, to_m, 1.0)


def random_readings(robot, m, seed) -> np.ndarray:
    lo, hi = robot.joint_bounds
    return np.random.default_rng(seed).uniform(lo, hi, (m, robot.n_joints))


def frame_torques(robot, q) -> np.ndarray:
    """The generalised gravity force on each joint from the robot's own mass model, each body
    placed by the robot's DH frames (:func:`link_frames`, which moves a prismatic joint's d):
    the mass model alone, without :func:`gravity_torques`."""
    to_m = {"mm": 1e-3, "m": 1.0}[robot.length_unit]
    masses, n = robot.masses, robot.n_joints
    tau = np.zeros((len(q), n))
    for row, readings in enumerate(q):
        frames = link_frames(robot, readings)  # the robot's length unit
        centres = [frames[k + 1] @ np.append(masses.com[k], 1.0) for k in range(n)]
        for i in range(n):
            joint = frames[i if robot.convention == "dh" else i + 1]
            u, p = joint[:3, 2], joint[:3, 3]
            for k in range(i, n):
                force = masses.mass[k] * masses.gravity
                arm = (centres[k][:3] - p) * to_m
                lever = force if robot.is_prismatic[i] else np.cross(arm, force)
                tau[row, i] += u @ lever
    return tau


def torques(path, base, tip, convention, length_unit, seed):
    """For the robot imported from ``path`` and random readings, under gravity along the base
    link's -z and a tilted one: (the robot with that gravity, its readings, the URDF chain's
    torques)."""
    chain = read_chain(path, base, tip)
    robot = chain_to_robot(chain, convention=convention, length_unit=length_unit)
    inertials = xml_inertials(path.read_bytes())
    q = random_readings(robot, 5, seed)
    for gravity in (robot.masses.gravity, TILTED):
        model = replace(robot, masses=replace(robot.masses, gravity=gravity))
        expected = np.array(
            [chain_torques(chain, inertials, row, gravity) for row in urdf_readings(robot, q)]
        )
        assert np.abs(expected[:, ~robot.is_prismatic]).max() > 0.1  # the check is not vacuous
        yield model, q, expected


def assert_close(actual, expected):
    np.testing.assert_allclose(actual, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())


def write_case(tmp_path, case) -> tuple[Path, str, str]:
    make, base, tip = CASES[case]
    path = tmp_path / f"{case}.urdf"
    path.write_text(make())
    return path, base, tip


@pytest.mark.parametrize("length_unit", ["mm", "m"])
@pytest.mark.parametrize("convention", ["dh", "mdh"])
def test_panda_gravity_torques_follow_the_urdf_chain(convention, length_unit):
    for robot, q, expected in torques(PANDA, *PANDA_LINKS, convention, length_unit, seed=3):
        assert_close(frame_torques(robot, q), expected)
        assert_close(gravity_torques(robot, q), expected)


@pytest.mark.parametrize("convention", ["dh", "mdh"])
@pytest.mark.parametrize("case", list(CASES))
def test_mass_model_follows_the_urdf_chain(tmp_path, case, convention):
    """Non-z axes, a base frame off the base link, fixed joints, prismatic joints and chains
    traversed against the tree (the link on a reversed joint's distal side moves with it)."""
    for robot, q, expected in torques(*write_case(tmp_path, case), convention, "mm", seed=5):
        assert_close(frame_torques(robot, q), expected)


@pytest.mark.parametrize("convention", ["dh", "mdh"])
@pytest.mark.parametrize("case", CASES)
def test_gravity_torques_follow_the_urdf_chain(tmp_path, case, convention):
    """:func:`gravity_torques` of the imported robot: the URDF chain's on revolute joints, 0 on
    prismatic ones (compliance does not model them)."""
    for robot, q, expected in torques(*write_case(tmp_path, case), convention, "mm", seed=5):
        actual, revolute = gravity_torques(robot, q), ~robot.is_prismatic
        assert_close(actual[:, revolute], expected[:, revolute])
        assert not actual[:, robot.is_prismatic].any()


def test_panda_gravity_torques_equal_pinocchio():
    """Pinocchio's generalised gravity from the whole URDF, with its own parser and dynamics
    (its g(q) is the torque that holds the arm up: gravity's own is -g(q))."""
    import pinocchio as pin

    robot = chain_to_robot(read_chain(PANDA, *PANDA_LINKS), convention="mdh")
    model = pin.buildModelFromXML(PANDA.read_text())
    model.gravity.linear = np.asarray(robot.masses.gravity)
    data = model.createData()
    q = random_readings(robot, 5, seed=11)
    expected = []
    for row in q:
        config = pin.neutral(model)
        for name, value in zip(robot.joint_names, row, strict=True):
            config[model.joints[model.getJointId(name)].idx_q] = value
        tau = pin.computeGeneralizedGravity(model, data, config)
        expected.append(
            [-tau[model.joints[model.getJointId(name)].idx_v] for name in robot.joint_names]
        )
    expected = np.array(expected)
    np.testing.assert_allclose(
        gravity_torques(robot, q), expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max()
    )


def test_panda_masses_are_the_moving_links():
    text = PANDA.read_bytes()
    inertials = xml_inertials(text)
    moved = xml_moved_links(text, *PANDA_LINKS)
    robot = chain_to_robot(read_chain(PANDA, *PANDA_LINKS), convention="mdh")
    expected = sum(inertials[link][0] for link in moved if link in inertials)
    assert expected > 0 and len(set(inertials) - set(moved)) == 0  # every link inertial moves
    assert robot.masses.mass.shape == (robot.n_joints,)
    assert robot.masses.mass.sum() == pytest.approx(expected, rel=1e-12)
    assert (robot.masses.mass >= 0).all()
    np.testing.assert_array_equal(robot.masses.gravity, [0.0, 0.0, -STANDARD_GRAVITY])
    assert robot.masses.payload == 0.0


def test_links_before_the_first_moving_joint_do_not_count(tmp_path):
    """The 6R case hangs its arm from 'world' by a fixed joint: 'base_link' does not move."""
    path = tmp_path / "arm.urdf"
    path.write_text(arm_6r())
    inertials = xml_inertials(path.read_bytes())
    robot = chain_to_robot(read_chain(path, "world", "probe"))
    moved = xml_moved_links(path.read_bytes(), "world", "probe")
    assert "base_link" not in moved and "base_link" in inertials
    assert robot.masses.mass.sum() == pytest.approx(sum(inertials[k][0] for k in moved))
    assert robot.masses.mass.sum() < sum(m for m, _ in inertials.values())


def test_no_inertials_no_masses(tmp_path):
    path = tmp_path / "bare.urdf"
    path.write_text(re.sub(r"<inertial>.*?</inertial>", "", arm_6r()))
    assert "inertial" not in path.read_text()
    robot = chain_to_robot(read_chain(path, "world", "probe"))
    assert robot.masses is None


def test_massless_moving_links_give_no_masses(tmp_path):
    """Only the link before the first joint weighs (ur_like's base_link), or every mass is 0."""
    robot = chain_to_robot(read_chain(DATA / "ur_like.urdf", "base_link", "tool0"))
    assert robot.masses is None
    path = tmp_path / "zero.urdf"
    path.write_text(arm_6r().replace('<mass value="1"/>', '<mass value="0"/>'))
    assert chain_to_robot(read_chain(path, "world", "probe")).masses is None


def test_links_without_inertial_weigh_nothing(tmp_path):
    """One moving link keeps its inertial: its body holds all the mass, the others none."""
    text = arm_6r()
    kept = '<link name="forearm"><inertial>'
    assert kept in text
    text = re.sub(r'(<link name="(?!forearm")[^"]*">)<inertial>.*?</inertial>', r"\1", text)
    path = tmp_path / "one.urdf"
    path.write_text(text)
    robot = chain_to_robot(read_chain(path, "world", "probe"))
    mass, _ = xml_inertials(path.read_bytes())["forearm"]
    index = robot.joint_names.index("elbow")  # the joint that carries forearm
    np.testing.assert_array_equal(robot.masses.mass, np.eye(robot.n_joints)[index] * mass)
    assert not robot.masses.com[np.arange(robot.n_joints) != index].any()


MALFORMED = {  # mass value: a piece of the message
    "-1.5": "must not be negative, got -1.5",
    "abc": "must be a finite number, got 'abc'",
    "nan": "must be a finite number, got 'nan'",
    "1 2": "must be a finite number, got '1 2'",
    f"{MAX_MASS * 10:g}": "the bound on a URDF mass (kg)",
}


def panda_with(old: str, new: str, tmp_path) -> tuple[Path, int]:
    """panda_like with ``old`` replaced by ``new`` once; the line it is on."""
    text = PANDA.read_text()
    assert text.count(old) == 1
    text = text.replace(old, new)
    path = tmp_path / "bad.urdf"
    path.write_text(text)
    line = 1 + text[: text.index(new)].count("\n")
    return path, line


@pytest.mark.parametrize("value", list(MALFORMED))
def test_malformed_mass_is_refused(tmp_path, value):
    path, line = panda_with('<mass value="7.35522e-01"/>', f'<mass value="{value}"/>', tmp_path)
    with pytest.raises(InputError) as caught:
        read_chain(path, *PANDA_LINKS)
    error = caught.value
    assert (error.file, error.line, error.field) == (
        str(path),
        line,
        "link 'panda_link7' inertial mass",
    )
    assert MALFORMED[value] in str(error)
    assert f"{path}:{line}" in str(error) and "panda_link7" in str(error)


@pytest.mark.parametrize(
    ("old", "new", "field", "message"),
    [
        ('<mass value="4.970684"/>', "<mass/>", "link 'panda_link1' inertial mass", "needs <mass"),
        (
            '<mass value="4.970684"/>',
            '<mass value="4.970684"/><mass value="1"/>',
            "link 'panda_link1' inertial mass",
            "2 <mass> elements",
        ),
        (
            '<origin xyz="3.875e-03 2.081e-03 -0.1750" rpy="0 0 0"/>',
            '<origin xyz="3.875e-03 inf -0.1750" rpy="0 0 0"/>',
            "link 'panda_link1' inertial origin xyz",
            "must be a finite number, got 'inf'",
        ),
        (
            '<origin xyz="3.875e-03 2.081e-03 -0.1750" rpy="0 0 0"/>',
            '<origin xyz="3.875e-03 2.081e-03 -0.1750" rpy="0 0"/>',
            "link 'panda_link1' inertial origin rpy",
            "must be three numbers",
        ),
    ],
)
def test_malformed_inertial_is_refused(tmp_path, old, new, field, message):
    path, line = panda_with(old, new, tmp_path)
    with pytest.raises(InputError) as caught:
        read_chain(path, *PANDA_LINKS)
    assert (caught.value.field, caught.value.line) == (field, line)
    assert message in str(caught.value)


def test_inertial_without_mass_names_the_inertial_line(tmp_path):
    path, _ = panda_with('<mass value="4.970684"/>', "<!-- no mass -->", tmp_path)
    text = path.read_text()
    inertial_line = 1 + text[: text.index("<inertial>")].count("\n")
    with pytest.raises(InputError) as caught:
        read_chain(path, *PANDA_LINKS)
    assert (caught.value.field, caught.value.line) == (
        "link 'panda_link1' inertial mass",
        inertial_line,
    )


@pytest.mark.parametrize("convention", ["dh", "mdh"])
def test_masses_survive_robot_yaml(tmp_path, convention):
    robot = chain_to_robot(read_chain(PANDA, *PANDA_LINKS), convention=convention)
    save_robot(robot, tmp_path / "robot.yaml")
    loaded = load_robot(tmp_path / "robot.yaml")
    assert loaded.masses == robot.masses  # exact: every float as written
    np.testing.assert_array_equal(loaded.masses.com, robot.masses.com)
    q = random_readings(robot, 3, seed=2)
    np.testing.assert_array_equal(gravity_torques(loaded, q), gravity_torques(robot, q))


def test_a_hand_hanging_off_the_tip_link_is_part_of_the_last_body(tmp_path):
    """A hand fixed to the tip link beside the path (and a finger on a prismatic joint below it)
    weighs on the joints as if rigid at the finger's zero: by hand, at q = 0 with gravity -z, a
    horizontal arm of two links (1 kg at 0.2 m, 1 kg at 0.5 m) with the hand (2 kg at 0.7 m) and
    the finger (0.5 kg at 1.15 m) has torques -g (0.2 + 0.5 + 1.4 + 0.575) N m on joint 1 (at
    0) and -g (0.1 + 0.6 + 0.375) on joint 2 (at 0.4 m), the axes -y turning the arm down."""
    urdf = tmp_path / "hand.urdf"
    urdf.write_text("""<robot name="hand">
  <link name="base"/>
  <link name="upper"><inertial><origin xyz="0.2 0 0"/><mass value="1"/></inertial></link>
  <link name="lower"><inertial><origin xyz="0.1 0 0"/><mass value="1"/></inertial></link>
  <link name="hand"><inertial><origin xyz="0.3 0 0"/><mass value="2"/></inertial></link>
  <link name="finger"><inertial><origin xyz="0.05 0 0"/><mass value="0.5"/></inertial></link>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/>
    <axis xyz="0 -1 0"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="elbow" type="revolute"><parent link="upper"/><child link="lower"/>
    <origin xyz="0.4 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="mount" type="fixed"><parent link="lower"/><child link="hand"/>
    <origin xyz="0 0 0"/></joint>
  <joint name="grip" type="prismatic"><parent link="hand"/><child link="finger"/>
    <origin xyz="0.7 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.05" effort="1" velocity="1"/></joint>
</robot>""")
    robot = planecal.import_urdf(urdf, "base", "lower", tool=(0.3, 0.0, 0.0))
    assert robot.masses.mass.sum() == pytest.approx(4.5)
    torque = gravity_torques(robot, np.zeros((1, 2)))[0]
    g = 9.80665
    expected = [-g * (0.2 + 0.5 + 1.4 + 0.575), -g * (0.1 + 0.6 + 0.375)]
    np.testing.assert_allclose(torque, expected, rtol=1e-9)
