"""URDF out: a calibrated robot written back into the URDF it was imported from.

Each link of the chain rides on one body of the model (the base link on body 0, a link after the
k-th moving joint on body k, the tip link on the tool frame).  The calibrated link pose is the
nominal one moved by that body's correction, ``T_cal = A_cal A_nom^-1 T_nom``; every joint origin
on the chain is rewritten from the new poses and every axis from the calibrated joint line, so
each link frame (and with it meshes, inertias and whatever else hangs on it) moves by the
calibration's own correction and nothing else.  URDF turns a joint about a line through its
child's origin: where the calibrated line misses the child's origin, a fixed link
``<child>_calibrated_axis`` on the line carries the child at its exact place.
"""

from __future__ import annotations

import copy
import tempfile
from dataclasses import replace

import numpy as np

from .errors import InputError, PlanecalError
from .files import LENGTH_UNITS
from .kinematics import Robot, forward_kinematics
from .transforms import inverse, pose
from .urdf import CHECK_TOLERANCE, ON_LINE, UrdfChain, chain_to_robot, link_frames, read_chain

AXIS_LINK_SUFFIX = "_calibrated_axis"


def nominal_for(robot: Robot, urdf_path) -> tuple[UrdfChain, Robot]:
    """The URDF's chain and its nominal model, checked to be the one ``robot`` was imported from."""
    if robot.urdf is None:
        raise InputError(
            "this robot file was not imported from a URDF (it has no 'urdf:' section): export to "
            "URDF needs a robot written by planecal import-urdf, or calibrated from one",
            field="urdf",
        )
    chain = read_chain(urdf_path, robot.urdf["base_link"], robot.urdf["tip_link"])
    nominal = chain_to_robot(
        chain,
        convention=robot.convention,
        probe=robot.urdf["probe"],
        length_unit=robot.length_unit,
        angle_unit=robot.angle_unit,
        name=robot.name,
    )
    # a Hayati beta the calibration added (near-parallel axes) is 0 in the nominal model
    added = robot.has_beta & ~nominal.has_beta if robot.n_joints == nominal.n_joints else False
    nominal = replace(nominal, beta=np.where(added, 0.0, nominal.beta))
    if nominal.parameter_names != robot.parameter_names or nominal.columns != robot.columns:
        raise InputError(
            f"the chain {chain.base_link} -> {chain.tip_link} of this URDF has joints "
            f"{', '.join(nominal.columns)} and parameters {len(nominal.parameter_names)}, the robot "
            f"file {', '.join(robot.columns)} and {len(robot.parameter_names)}: not the URDF it was "
            "imported from",
            file=str(urdf_path),
        )
    return chain, nominal


def _body_frames(robot: Robot) -> list[np.ndarray]:
    """Zero-configuration frame of each body in metres: the base link (identity), bodies
    1..n (DH frames 1..n), the tool frame."""
    scale = LENGTH_UNITS[robot.length_unit] / 1000.0
    frames = link_frames(robot, np.zeros(robot.n_joints))
    frames[0] = np.eye(4)
    for T in frames:
        T[:3, 3] *= scale
    return frames


def _joint_lines(robot: Robot) -> list[tuple[np.ndarray, np.ndarray]]:
    """(point, direction) of each joint's line at zero in metres: z of frame i-1 (standard DH)
    or of frame i (modified DH)."""
    scale = LENGTH_UNITS[robot.length_unit] / 1000.0
    frames = link_frames(robot, np.zeros(robot.n_joints))
    shift = 0 if robot.convention == "dh" else 1
    return [
        (frames[i + shift][:3, 3] * scale, frames[i + shift][:3, 2]) for i in range(robot.n_joints)
    ]


def calibrated_urdf(robot: Robot, urdf_path, comment: str = "") -> str:
    """The URDF text with the chain's joints corrected to ``robot`` (calibrated from the nominal
    model of this URDF); checked to reproduce ``robot``'s tips before it is returned."""
    import yourdfpy

    chain, nominal = nominal_for(robot, urdf_path)
    body_nom, body_cal = _body_frames(nominal), _body_frames(robot)
    body, k = {chain.base_link: 0}, 0
    for step in chain.steps:
        k += step.moving
        body[step.distal] = k
    body[chain.tip_link] = len(body_cal) - 1
    poses = {
        link: body_cal[b] @ inverse(body_nom[b]) @ chain.poses[link] for link, b in body.items()
    }
    urdf = copy.deepcopy(chain.urdf.robot)
    joints = {j.name: j for j in urdf.joints}
    lines = _joint_lines(robot)
    for step in chain.steps:
        j = joints[step.joint.name]
        j.origin = inverse(poses[j.parent]) @ poses[j.child]
    for (point, direction), step in zip(lines, chain.moving):
        j = joints[step.joint.name]
        child = poses[j.child]
        j.axis = child[:3, :3].T @ (-direction if step.reversed else direction)
        offset = child[:3, 3] - point
        miss = offset - direction * np.dot(offset, direction)
        if j.type != "prismatic" and np.linalg.norm(miss) > ON_LINE:
            carrier = pose(child[:3, 3] - miss, child[:3, :3])
            name = j.child + AXIS_LINK_SUFFIX
            urdf.links.append(yourdfpy.Link(name=name))
            urdf.joints.append(
                yourdfpy.Joint(
                    name=name,
                    type="fixed",
                    parent=name,
                    child=j.child,
                    origin=inverse(carrier) @ child,
                )
            )
            j.origin = inverse(poses[j.parent]) @ carrier
            j.child = name
    from lxml import etree

    xml = yourdfpy.URDF(robot=urdf, build_scene_graph=False, load_meshes=False).write_xml()
    text = etree.tostring(xml, xml_declaration=True, pretty_print=True, encoding="UTF-8").decode()
    if comment:
        text = text.replace("?>", f"?>\n<!-- {comment.replace('--', '- -')} -->", 1)
    _check_export(text, robot)
    return text


def _check_export(text: str, robot: Robot, configurations: int = 8, seed: int = 1) -> None:
    """The written URDF's chain (parsed again) puts the probe where ``robot`` predicts."""
    with tempfile.NamedTemporaryFile("w", suffix=".urdf") as handle:
        handle.write(text)
        handle.flush()
        chain = read_chain(handle.name, robot.urdf["base_link"], robot.urdf["tip_link"])
    scale = LENGTH_UNITS[robot.length_unit] / 1000.0
    lo, hi = robot.joint_bounds
    q = np.random.default_rng(seed).uniform(lo, hi, (configurations, robot.n_joints))
    urdf_q = q * np.where(robot.is_prismatic, scale, 1.0)
    tips = np.array(
        [(chain.transform(row) @ np.append(robot.urdf["probe"], 1.0))[:3] for row in urdf_q]
    )
    error = np.abs(tips - forward_kinematics(robot, q) * scale).max()
    if error > CHECK_TOLERANCE:
        raise PlanecalError(
            f"the exported URDF misses the calibrated tips by {error:.3g} m; this is a bug in the "
            "export, no file written"
        )
