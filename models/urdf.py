"""URDF in: the serial chain between two links of a URDF (parsed by yourdfpy), converted exactly
to standard or modified DH.

Every joint of the chain becomes a line in the base link's frame at the zero configuration
(fixed joints fold into the link poses; a joint traversed child->parent, against the tree, keeps
its line with the direction negated, so the same reading turns the distal side the same way).
DH frames then follow from the common normals of consecutive lines, with a Hayati beta where
consecutive lines are parallel; the base link -> frame 0 transform becomes ``base`` and the
last frame -> probe transform (the tip link's orientation at the probe point) the full ``tool``
frame.  The conversion is checked against the URDF's own chain product before it is returned.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError, PlanecalError
from .files import LENGTH_UNITS
from .kinematics import Robot, forward_kinematics, make_robot
from .transforms import axis_rotation, inverse, pose, pose_xyz_rpy, screw, xyz_rpy

PARALLEL = 1e-9  # |sin| of the angle between axes below which they count as parallel
ON_LINE = 1e-12  # metres: closer than this, points coincide
ROUNDING = 1e-12  # parameters smaller than this (mm or rad) are rounding noise, written as 0
CHECK_TOLERANCE = 1e-9  # metres: the converted model must reproduce the URDF's chain this well
MOVING = {"revolute": "revolute", "continuous": "revolute", "prismatic": "prismatic"}


@dataclass(frozen=True)
class ChainJoint:
    """One joint on the path from the base link to the tip link."""

    joint: object  # the yourdfpy Joint
    reversed: bool  # traversed child -> parent
    proximal: str  # the path link before it
    distal: str  # the path link after it

    @property
    def moving(self) -> bool:
        return self.joint.type in MOVING


@dataclass
class UrdfChain:
    """The path between two links of a URDF and its poses at the zero configuration (metres)."""

    urdf: object  # yourdfpy.URDF
    file: str
    base_link: str
    tip_link: str
    steps: list[ChainJoint]
    poses: dict[str, np.ndarray]  # path link -> pose in the base link's frame

    @property
    def moving(self) -> list[ChainJoint]:
        return [s for s in self.steps if s.moving]

    def line(self, step: ChainJoint) -> tuple[np.ndarray, np.ndarray]:
        """(point, unit direction) of a joint's axis in the base link's frame at zero; negated for
        a joint traversed against the tree."""
        T = self.poses[step.joint.child]  # at zero the joint frame is the child's frame
        axis = np.asarray(
            step.joint.axis if step.joint.axis is not None else (1.0, 0.0, 0.0), dtype=float
        )
        direction = T[:3, :3] @ (axis / np.linalg.norm(axis))
        return T[:3, 3].copy(), -direction if step.reversed else direction

    def transform(self, q) -> np.ndarray:
        """Base link -> tip link for readings ``q`` of the moving joints, by the URDF's own chain."""
        T, k = np.eye(4), 0
        for step in self.steps:
            j = step.joint
            origin = np.eye(4) if j.origin is None else j.origin
            motion = np.eye(4)
            if step.moving:
                axis = np.asarray(j.axis, dtype=float) / np.linalg.norm(j.axis)
                motion = (
                    pose(axis * q[k])
                    if j.type == "prismatic"
                    else pose(R=axis_rotation(axis, q[k]))
                )
                k += 1
            joint_T = origin @ motion
            T = T @ (inverse(joint_T) if step.reversed else joint_T)
        return T


def read_chain(path, base_link: str, tip_link: str) -> UrdfChain:
    """Parse a URDF and find the path from ``base_link`` to ``tip_link`` through the tree."""
    import yourdfpy

    file = str(path)
    if not Path(file).is_file():
        raise InputError("no such URDF file", file=file)
    try:
        urdf = yourdfpy.URDF.load(file, build_scene_graph=False, load_meshes=False)
    except Exception as exc:  # the parser's own errors (lxml, malformed elements)
        raise InputError(f"cannot parse URDF ({exc})", file=file) from None
    links = {link.name for link in urdf.robot.links}
    for name, option in ((base_link, "--base"), (tip_link, "--tip")):
        if name not in links:
            raise InputError(
                f"no link {name!r} in the URDF (links: {', '.join(sorted(links))})",
                file=file,
                field=option,
            )
    if base_link == tip_link:
        raise InputError("--base and --tip name the same link", file=file, field="--tip")
    parent_joint = {j.child: j for j in urdf.robot.joints}

    def to_root(link):
        chain = [link]
        while chain[-1] in parent_joint:
            chain.append(parent_joint[chain[-1]].parent)
        return chain

    up, down = to_root(base_link), to_root(tip_link)
    common = next(link for link in up if link in down)
    steps = [
        ChainJoint(parent_joint[a], True, a, parent_joint[a].parent) for a in up[: up.index(common)]
    ]
    steps += [
        ChainJoint(parent_joint[b], False, parent_joint[b].parent, b)
        for b in reversed(down[: down.index(common)])
    ]
    poses = {base_link: np.eye(4)}
    for step in steps:
        j = step.joint
        if j.type not in MOVING and j.type != "fixed":
            raise InputError(
                f"joint {j.name!r} is {j.type}: only revolute, continuous, prismatic and fixed "
                "joints can be on the chain",
                file=file,
            )
        if j.mimic is not None and step.moving:
            raise InputError(
                f"joint {j.name!r} mimics {j.mimic.joint!r}: a chain with mimic joints is not "
                "a serial chain of independent readings",
                file=file,
            )
        origin = np.eye(4) if j.origin is None else j.origin
        poses[step.distal] = poses[step.proximal] @ (inverse(origin) if step.reversed else origin)
    chain = UrdfChain(urdf, file, base_link, tip_link, steps, poses)
    if not chain.moving:
        raise InputError(f"no moving joint between {base_link!r} and {tip_link!r}", file=file)
    return chain


def _common_normal(p1, u1, p2, u2, anchor):
    """Feet (on line 1, on line 2) of the common normal from line 1 to line 2 and whether the
    lines are parallel; for parallel lines the normal through ``anchor`` (a point on line 1)."""
    w = np.cross(u1, u2)
    if np.linalg.norm(w) < PARALLEL:
        c1 = anchor
        return c1, p2 + u2 * np.dot(c1 - p2, u2), True
    d = p2 - p1
    b, nw = np.dot(u1, u2), np.dot(w, w)
    t1 = (np.dot(d, u1) - b * np.dot(d, u2)) / nw
    t2 = (b * np.dot(d, u1) - np.dot(d, u2)) / nw
    return p1 + t1 * u1, p2 + t2 * u2, False


def _normal_axis(c1, c2, u1, u2, fallback):
    """Unit x along the common normal c1 -> c2; for intersecting lines u1 x u2; for coincident
    lines ``fallback``."""
    if np.linalg.norm(c2 - c1) > ON_LINE:
        return (c2 - c1) / np.linalg.norm(c2 - c1)
    w = np.cross(u1, u2)
    return w / np.linalg.norm(w) if np.linalg.norm(w) >= PARALLEL else fallback


def _angle(v1, v2, axis) -> float:
    """Angle from v1 to v2 about ``axis`` (all unit, v1 and v2 perpendicular to it)."""
    return float(np.arctan2(np.dot(np.cross(v1, v2), axis), np.dot(v1, v2)))


def _frame0(point, direction):
    """Frame 0 on the first joint's line: at the foot of the base origin, x the base x (or y)
    made perpendicular, so a first axis along the base z gives the identity."""
    o = point - direction * np.dot(point, direction)
    for seed in np.eye(3)[:2]:
        x = seed - direction * np.dot(seed, direction)
        if np.linalg.norm(x) > 1e-6:
            return o, x / np.linalg.norm(x)


def _dh_links(lines):
    """Standard DH rows (metres, radians) and frame 0 for the joint lines; frame i-1 sits on
    line i, the last frame is the one before it turned by the last joint."""
    o, x = _frame0(*lines[0])
    frame0 = (o, x, lines[0][1])
    rows = []
    z = lines[0][1]
    for p_next, u_next in lines[1:]:
        c1, c2, parallel = _common_normal(o, z, p_next, u_next, anchor=o)
        x_next = _normal_axis(c1, c2, z, u_next, x)
        row = {
            "a": float(np.dot(c2 - c1, x_next)),
            "d": float(np.dot(c1 - o, z)),
            "alpha": _angle(z, u_next, x_next),
            "theta": _angle(x, x_next, z),
        }
        if parallel:
            row["beta"] = 0.0
        rows.append(row)
        o, x, z = c2, x_next, u_next
    rows.append({"a": 0.0, "d": 0.0, "alpha": 0.0, "theta": 0.0})
    return rows, frame0


def _mdh_links(lines):
    """Modified DH rows (metres, radians) and frame 0: frame i sits on line i at the foot of the
    normal to line i+1; frame 0 lies on line 1."""
    o, x = _frame0(*lines[0])
    frame0 = (o, x, lines[0][1])
    rows, z, foot = [], lines[0][1], o  # foot: where the previous normal meets the current line
    for i, (p, u) in enumerate(lines):
        row = {"alpha": _angle(z, u, x), "a": float(np.dot(foot - o, x))}
        if i and np.linalg.norm(np.cross(z, u)) < PARALLEL:
            row["beta"] = 0.0
        if i + 1 < len(lines):
            c1, c2, _ = _common_normal(p, u, *lines[i + 1], anchor=foot)
            x_next = _normal_axis(c1, c2, u, lines[i + 1][1], x)
        else:
            c1, c2, x_next = foot, foot, x
        row |= {"theta": _angle(x, x_next, u), "d": float(np.dot(c1 - foot, u))}
        rows.append(row)
        o, x, z, foot = c1, x_next, u, c2
    return rows, frame0


def chain_to_robot(
    chain: UrdfChain,
    *,
    convention: str = "dh",
    probe=(0.0, 0.0, 0.0),
    length_unit: str = "mm",
    angle_unit: str = "rad",
    name: str | None = None,
) -> Robot:
    """The chain as a :class:`Robot` whose tip is ``probe`` (metres, in the tip link's frame),
    positions in the base link's frame; raises if it does not reproduce the URDF."""
    moving = chain.moving
    lines = [chain.line(s) for s in moving]
    rows, (o0, x0, z0) = (_dh_links if convention == "dh" else _mdh_links)(lines)
    scale = 1000.0 / LENGTH_UNITS[length_unit]  # metres -> the robot's length unit
    for row in rows:
        row["a"] *= scale
        row["d"] *= scale
    frame0 = pose(o0, np.column_stack([x0, np.cross(z0, x0), z0]))
    base = xyz_rpy(frame0)
    base[:3] *= scale
    types = [MOVING[s.joint.type] for s in moving]
    limits = [_limits(s, scale) for s in moving]
    if "prismatic" in types and any(lim is None for lim in limits):
        raise InputError(
            "a prismatic joint needs URDF limits (its travel) on every joint of the chain; "
            f"missing on {', '.join(s.joint.name for s, lim in zip(moving, limits) if lim is None)}",
            file=chain.file,
        )
    zero_frame0 = np.allclose(frame0, np.eye(4), rtol=0, atol=1e-15)
    robot = make_robot(
        name or chain.urdf.robot.name,
        convention,
        rows,
        tool=np.zeros(6),
        length_unit=length_unit,
        angle_unit=angle_unit,
        joint_types=types,
        joint_names=[s.joint.name for s in moving],
        base=None if zero_frame0 else base,
        joint_limits=limits if all(lim is not None for lim in limits) else None,
        urdf={
            "file": chain.file,
            "base_link": chain.base_link,
            "tip_link": chain.tip_link,
            "probe": [float(v) for v in probe],
        },
    )
    last = link_frames(robot, np.zeros(robot.n_joints))[-1]
    tip = chain.poses[chain.tip_link] @ pose(np.asarray(probe, dtype=float))
    last[:3, 3] /= scale
    tool = xyz_rpy(inverse(last) @ tip)
    tool[:3] *= scale
    values = np.concatenate(
        [robot.parameters[: robot.tool_index()], tool, robot.parameters[robot.base_index() :]]
    )
    robot = robot.with_parameters(np.where(np.abs(values) < ROUNDING, 0.0, values))
    check_conversion(chain, robot, probe)
    return robot


def _limits(step: ChainJoint, scale: float):
    """The joint's travel in the robot's units: a continuous joint's a full turn (the bounds
    simulated readings are drawn from), None where the URDF gives none."""
    limit = step.joint.limit
    if step.joint.type == "continuous":
        return [-np.pi, np.pi]
    if limit is None or limit.lower is None or limit.upper is None:
        return None
    factor = scale if step.joint.type == "prismatic" else 1.0
    return [limit.lower * factor, limit.upper * factor]


def link_frames(robot: Robot, q) -> list[np.ndarray]:
    """Frames 0..n and the tool frame (4x4, the robot's length unit) for one configuration."""
    T = np.eye(4) if robot.base is None else pose_xyz_rpy(robot.base)
    frames = [T]
    for i in range(robot.n_joints):
        theta, d = robot.theta[i], robot.d[i]
        if robot.is_prismatic[i]:
            d = d + q[i]
        else:
            theta = theta + q[i]
        beta = screw(1, robot.beta[i]) if robot.has_beta[i] else np.eye(4)
        if robot.convention == "dh":
            A = screw(2, theta, d) @ screw(0, robot.alpha[i], robot.a[i]) @ beta
        else:
            A = screw(0, robot.alpha[i], robot.a[i]) @ beta @ screw(2, theta, d)
        T = T @ A
        frames.append(T)
    tool = np.zeros(6) if robot.tool is None else np.pad(robot.tool, (0, 6 - len(robot.tool)))
    frames.append(T @ pose_xyz_rpy(tool))
    return frames


def check_conversion(
    chain: UrdfChain, robot: Robot, probe, configurations: int = 8, seed: int = 0
) -> None:
    """The model's tip equals the URDF chain's probe point on random readings, or PlanecalError."""
    scale = 1000.0 / LENGTH_UNITS[robot.length_unit]
    lo, hi = robot.joint_bounds
    q = np.random.default_rng(seed).uniform(lo, hi, (configurations, robot.n_joints))
    urdf_q = q / np.where(robot.is_prismatic, scale, 1.0)
    expected = np.array([(chain.transform(row) @ np.append(probe, 1.0))[:3] for row in urdf_q])
    error = np.abs(forward_kinematics(robot, q) / scale - expected).max()
    if error > CHECK_TOLERANCE:
        raise PlanecalError(
            f"the {robot.convention} model of the chain {chain.base_link} -> {chain.tip_link} "
            f"misses the URDF's own tip by {error:.3g} m; this is a bug in the conversion"
        )
