"""Joint compliance under gravity: the links' masses, the torque gravity puts on each joint, and
the joint deflection ``dq_i = c_i tau_i(q)`` a compliant joint (``c_i`` in rad per N m) adds to
its reading.

A robot with a :class:`MassModel` and compliance parameters ``c1..cN`` (one per modelled joint,
see :attr:`.kinematics.Robot.compliance`) reaches the tip of the readings ``q + c * tau(q)``.  The
torque is evaluated on the geometry of the robot given (in a fit, the nominal one) while ``c``
comes from the parameters: the deflection is then linear in ``c`` with the joint's own column
times ``tau`` as its Jacobian, and the torque's change with the identified geometry, a product of
two small errors, is left out (``docs/method.md``, *Joint compliance under gravity*).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import InputError
from .files import LENGTH_UNITS

STANDARD_GRAVITY = 9.80665  # m/s^2
DOWN = (0.0, 0.0, -STANDARD_GRAVITY)  # gravity in the reference frame where none is given
COMPLIANCE_UNIT = "rad/(N m)"
TORQUE_CHUNK = 65536  # configurations per pass of the frame products


@dataclass(frozen=True)
class MassModel:
    """The mass each joint moves and where it sits: ``mass`` (n,) in kg, link i's the body joint
    i turns with (everything up to the next joint), ``com`` (n, 3) its centre of mass in link i's
    frame (the DH frame i, the robot's length unit), ``payload`` kg at the probe tip, ``gravity``
    (3,) m/s^2 in the reference frame (the frame the base places frame 0 in)."""

    mass: np.ndarray
    com: np.ndarray
    payload: float = 0.0
    gravity: np.ndarray = field(default_factory=lambda: np.array(DOWN))

    def __post_init__(self):
        for name, value in (("mass", self.mass), ("com", self.com), ("gravity", self.gravity)):
            array = np.array(value, dtype=float)
            array.flags.writeable = False
            object.__setattr__(self, name, array)

    def __eq__(self, other) -> bool:
        return isinstance(other, MassModel) and all(
            np.array_equal(getattr(self, k), getattr(other, k))
            for k in ("mass", "com", "payload", "gravity")
        )

    __hash__ = None

    def distal_mass(self) -> np.ndarray:
        """(n,) kg: the mass each joint carries, its own link's and every later one's with the
        payload."""
        return np.cumsum(self.mass[::-1])[::-1] + self.payload


def _link_rotations(robot, q) -> tuple[list, list]:
    """Rotations (m, 3, 3) and origins (m, 3) of frames 0..n in the reference frame, lengths in
    metres, for readings ``q`` (m, n)."""
    from .transforms import pose_xyz_rpy

    to_m = LENGTH_UNITS[robot.length_unit] / 1000.0
    m = len(q)
    base = np.eye(4) if robot.base is None else pose_xyz_rpy(robot.base)
    R = np.broadcast_to(base[:3, :3], (m, 3, 3))
    o = np.broadcast_to(base[:3, 3] * to_m, (m, 3))
    rotations, origins = [R], [o]
    for i in range(robot.n_joints):
        slides = robot.is_prismatic[i]  # a prismatic reading adds to d, a revolute one to theta
        theta = robot.theta[i] + (0.0 if slides else q[:, i])
        d = (robot.d[i] + (q[:, i] if slides else np.zeros(m)))[:, None] * to_m
        beta = robot.beta[i] if robot.has_beta[i] else 0.0
        if robot.convention == "dh":  # Rz(theta) Tz(d) Tx(a) Rx(alpha) Ry(beta)
            Rz = _rot(2, theta)
            o = o + R[:, :, 2] * d
            R = R @ Rz
            o = o + R[:, :, 0] * robot.a[i] * to_m
            R = R @ _rot(0, robot.alpha[i]) @ _rot(1, beta)
        else:  # Rx(alpha) Tx(a) Ry(beta) Rz(theta) Tz(d)
            R = R @ _rot(0, robot.alpha[i])
            o = o + R[:, :, 0] * robot.a[i] * to_m
            R = R @ _rot(1, beta) @ _rot(2, theta)
            o = o + R[:, :, 2] * d
        rotations.append(R)
        origins.append(o)
    return rotations, origins


def _rot(axis: int, angle) -> np.ndarray:
    """Rotations about a coordinate axis: (m, 3, 3) for an array of angles, (3, 3) for a number."""
    angle = np.asarray(angle, dtype=float)
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(angle.shape + (3, 3))
    i, j = ((1, 2), (2, 0), (0, 1))[axis]
    R[..., axis, axis] = 1.0
    R[..., i, i], R[..., i, j], R[..., j, i], R[..., j, j] = c, -s, s, c
    return R


def gravity_torques(robot, q) -> np.ndarray:
    """(m, n) N m: the torque gravity puts on each revolute joint about its axis, positive where it
    turns the joint's reading up, for readings ``q`` (m, n) of ``robot`` (which carries
    :attr:`~.kinematics.Robot.masses`); 0 on a prismatic joint, which compliance does not model."""
    masses = robot.masses
    q = np.atleast_2d(np.asarray(q, dtype=float))
    out = np.empty(q.shape)
    to_m = LENGTH_UNITS[robot.length_unit] / 1000.0
    tool = np.zeros(3) if robot.tool is None else np.asarray(robot.tool[:3], dtype=float)
    for lo in range(0, len(q), TORQUE_CHUNK):
        part = q[lo : lo + TORQUE_CHUNK]
        rotations, origins = _link_rotations(robot, part)
        # mass-weighted positions m_j r_j of each body, then summed from the tip down
        moments = [
            masses.mass[i] * (origins[i + 1] + rotations[i + 1] @ (masses.com[i] * to_m))
            for i in range(robot.n_joints)
        ]
        tip = origins[-1] + rotations[-1] @ (tool * to_m)
        carried = masses.payload * tip
        for i in range(robot.n_joints - 1, -1, -1):
            carried = carried + moments[i]
            axis_frame = i if robot.convention == "dh" else i + 1
            z, o = rotations[axis_frame][:, :, 2], origins[axis_frame]
            lever = carried - masses.distal_mass()[i] * o  # sum_j m_j (r_j - o)
            out[lo : lo + len(part), i] = np.einsum("mk,mk->m", z, np.cross(lever, masses.gravity))
    out[:, robot.is_prismatic] = 0.0
    return out


def reference_torque(robot) -> np.ndarray:
    """(n,) N m: a bound on each joint's gravity torque, |g| times the mass it carries times the
    robot's reach, the scale that makes one unit of a compliance unknown about one length unit of
    tip motion (1 N m for a joint that carries nothing)."""
    to_m = LENGTH_UNITS[robot.length_unit] / 1000.0
    bound = np.linalg.norm(robot.masses.gravity) * robot.masses.distal_mass() * robot.reach * to_m
    return np.where(bound > 0, bound, 1.0)


def check_rigid(robot, target: str) -> None:
    """An InputError naming ``robot`` where it models a nonzero joint compliance, which ``target``
    (a URDF, UR's calibration) cannot hold: its geometry alone would miss the gravity
    deflection."""
    if robot.compliance is None or not np.any(robot.compliance[robot.is_compliant]):
        return  # every compliance 0: the geometry is the whole model

    names = [n for n, c in zip(robot.parameter_names, robot.is_compliance) if c]
    raise InputError(
        f"the robot models joint compliance ({', '.join(names)}), which {target} cannot hold: "
        "its geometry alone would miss the gravity deflection; predict with the robot file, "
        "export the JSON corrections (which carry the compliances), or calibrate without "
        "compliance to export",
        field="robot",
    )


def modelled_joints(robot) -> set[int]:
    """The joints (from 1) whose compliance ``robot`` models."""
    return {int(j) + 1 for j in np.flatnonzero(robot.is_compliant)}


def compliant_joints(robot, joints) -> list[int]:
    """The 1-based joints ``joints`` names (numbers or the robot's joint names, a list or a comma
    separated text), each revolute; an InputError naming ``compliance`` otherwise."""
    items = joints.split(",") if isinstance(joints, str) else list(joints)
    found = []
    for item in items:
        text = str(item).strip()
        if text in robot.columns:
            joint = robot.columns.index(text) + 1
        elif text.isdigit() and 1 <= int(text) <= robot.n_joints:
            joint = int(text)
        else:
            raise InputError(
                f"{text!r} is not a joint of the robot (1 to {robot.n_joints}, or "
                f"{', '.join(robot.columns)})",
                field="compliance",
            )
        if robot.is_prismatic[joint - 1]:
            raise InputError(
                f"joint {joint} is prismatic: compliance is modelled on revolute joints only",
                field="compliance",
            )
        found.append(joint)
    if not found:
        raise InputError("names no joint", field="compliance")
    return sorted(set(found))


def check_masses(robot) -> None:
    """An InputError naming ``compliance`` where the robot has no mass model."""
    if robot.masses is None:
        raise InputError(
            "joint compliance needs the links' masses: give mass and com on every link of the "
            "robot file, or import a URDF with inertials",
            field="compliance",
        )
