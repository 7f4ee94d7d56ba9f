"""URDF out: a calibrated robot written back into the URDF it was imported from.

Each link of the chain rides on one body of the model (the base link on body 0, a link after the
k-th moving joint on body k; the tip link on the tool frame where the probe is its origin).  The
calibrated link pose is the nominal one moved by that body's correction,
``T_cal = A_cal A_nom^-1 T_nom``; every joint origin on the chain is recomputed from the new poses
and every axis from the calibrated joint line, so each link frame (and with it meshes, inertias
and whatever else hangs on it) moves by the calibration's own correction and nothing else.  URDF
turns a joint about a line through its child's origin: where the calibrated line misses the
child's origin, a fixed link ``<child>_calibrated_axis`` on the line carries the child at its
exact place.  A probe that is a point of the tip link and moved goes into a fixed link
``<tip>_probe`` at its calibrated place.

The edits are made in the original document (its lxml tree): only the numbers that change are
rewritten (an origin's xyz component by component, its rpy and an axis as a whole), an element
is added only where a joint had none, and every other element, attribute, comment and their
order stay as they were.  Nothing but the XML is read: no mesh is loaded.

The URDF must be the one the robot was imported from: its chain's joints are checked against
the kinematic digests import-urdf recorded (the first joint that differs is named), and for a
robot file without digests the calibrated model is checked to be a correction of this URDF's
nominal model (every link's transform within :data:`FOREIGN_SCALES` prior scales).
"""

from __future__ import annotations

import re
from dataclasses import replace
from itertools import zip_longest

import numpy as np

from .compliance import check_rigid, modelled_joints
from .errors import InputError, PlanecalError
from .files import LENGTH_UNITS
from .kinematics import Robot, forward_kinematics
from .priors import PriorScales
from .transforms import inverse, matrix_rpy, pose
from .urdf import (
    CHECK_TOLERANCE,
    DIGEST_PARTS,
    ON_LINE,
    ROUNDING,
    UrdfChain,
    chain_of,
    chain_to_robot,
    kinematic_digests,
    link_frames,
    parse_urdf,
    read_chain,
)

AXIS_LINK_SUFFIX = "_calibrated_axis"
PROBE_LINK_SUFFIX = "_probe"
JOINT_SUFFIX = "_joint"  # the fixed joint that carries an added link
BOM = b"\xef\xbb\xbf"
DECLARATION = re.compile(rb"<\?xml[^>]*\?>")
# what may come before the root (declaration, comments, processing instructions, a doctype
# without an internal subset), then the root's start tag: attribute values hold no '<'
ROOT_TAG = re.compile(
    r"(?:\s|<\?.*?\?>|<!--.*?-->|<!DOCTYPE[^\[>]*>)*(<robot(?:\s[^<>]*)?/?>)", re.DOTALL
)
ENCODING = re.compile(r"encoding\s*=\s*([\"'])([^\"']*)\1")
KEEP = ROUNDING  # metres or rad: a change smaller than this leaves the original number as written
FOREIGN_SCALES = 20.0  # prior scales: a link moved further than this is not a correction of it


def nominal_for(robot: Robot, urdf_path) -> tuple[UrdfChain, Robot]:
    """The URDF's chain and its nominal model, checked to be the one ``robot`` was imported from.

    Parameters
    ----------
    robot : Robot
        A robot imported from a URDF (it has a ``urdf`` section), calibrated or not.
    urdf_path : str or Path
        The URDF it is to be written back into.

    Returns
    -------
    (UrdfChain, Robot)
        The chain between the robot's base and tip links and its nominal model, in the robot's
        convention and units.

    Raises
    ------
    InputError
        The robot was not imported from a URDF, or this URDF's chain is not the one it was
        imported from (the first joint that differs is named).
    """
    if robot.urdf is None:
        raise InputError(
            "this robot file was not imported from a URDF (it has no 'urdf:' section): export to "
            "URDF needs a robot written by planecal import-urdf, or calibrated from one",
            field="urdf",
        )
    file = str(urdf_path)
    chain = read_chain(file, robot.urdf["base_link"], robot.urdf["tip_link"])
    recorded = robot.urdf.get("kinematics")
    if recorded is not None:
        check_digests(recorded, chain)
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
    if robot.compliance is not None:  # a compliance the calibration modelled is 0 in the nominal
        nominal = nominal.with_compliance(modelled_joints(robot), robot.masses)
    if nominal.parameter_names != robot.parameter_names or nominal.columns != robot.columns:
        raise InputError(
            f"the chain {chain.base_link} -> {chain.tip_link} of this URDF has joints "
            f"{', '.join(nominal.columns)} and parameters {len(nominal.parameter_names)}, the "
            f"robot file {', '.join(robot.columns)} and {len(robot.parameter_names)}: not the "
            "URDF it was imported from",
            file=file,
            field="urdf",
        )
    if recorded is None:
        check_correction(nominal, robot, file)
    return chain, nominal


def check_digests(recorded: dict[str, str], chain: UrdfChain) -> None:
    """The chain's joints, in order, have the kinematic digests import-urdf recorded; else an
    InputError naming the first joint that differs and what of it differs."""
    found = kinematic_digests(chain)
    steps = {s.joint.name: s for s in chain.steps}
    for old, new in zip_longest(recorded.items(), found.items()):
        if old == new:
            continue
        name = (new or old)[0]
        line = steps[name].joint.line if name in steps else None
        if old is None or new is None or old[0] != new[0]:
            what = (
                f"has joint {new[0]!r} where the robot's has {old[0]!r}"
                if old is not None and new is not None
                else f"ends before joint {old[0]!r}"
                if new is None
                else f"has joint {new[0]!r} beyond the robot's last one"
            )
            message = f"the chain {chain.base_link} -> {chain.tip_link} of this URDF {what}"
        else:
            parts = [
                part
                for part, a, b in zip_longest(DIGEST_PARTS, old[1].split("."), new[1].split("."))
                if a != b
            ]
            named = ", ".join(p for p in parts if p) or "digest"
            message = f"joint {name!r} differs in its {named}"
        raise InputError(
            f"{message}: not the URDF the robot was imported from, so the corrections would land "
            "on another nominal geometry; export into that URDF (or import this one and "
            "calibrate again)",
            file=chain.file,
            line=line,
            field="urdf",
        )


def check_correction(nominal: Robot, robot: Robot, file: str) -> None:
    """Each link transform of ``robot`` at zero readings lies within :data:`FOREIGN_SCALES`
    prior scales of ``nominal``'s (a calibration corrects a geometry, it does not replace it);
    else an InputError naming the first link beyond."""
    scales = PriorScales.for_robot(robot)
    to_mm = LENGTH_UNITS[robot.length_unit]
    reach = FOREIGN_SCALES * max(scales.length, scales.tool)  # mm
    turn = FOREIGN_SCALES * scales.angle  # rad
    zero = np.zeros(robot.n_joints)
    old, new = link_frames(nominal, zero), link_frames(robot, zero)
    names = ["the base", *(f"joint {c!r}" for c in robot.columns), "the tool"]
    previous_old, previous_new = np.eye(4), np.eye(4)
    for name, a, b in zip(names, old, new, strict=True):
        step_old, step_new = inverse(previous_old) @ a, inverse(previous_new) @ b
        shift = float(np.linalg.norm(step_old[:3, 3] - step_new[:3, 3])) * to_mm
        cosine = (np.trace(step_old[:3, :3].T @ step_new[:3, :3]) - 1.0) / 2.0
        angle = float(np.arccos(np.clip(cosine, -1.0, 1.0)))
        if not (shift <= reach and angle <= turn):
            raise InputError(
                f"the calibrated link after {name} is {shift:.4g} mm and {angle:.3g} rad from "
                f"this URDF's nominal one, more than {FOREIGN_SCALES:g} prior scales: not the URDF "
                "the robot was imported from",
                file=file,
                field="urdf",
            )
        previous_old, previous_new = a, b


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
    """The URDF text with the chain's joints corrected to ``robot``.

    Where the robot's probe is a point of the tip link (a nonzero ``urdf.probe``), the tip link
    rides on the last joint's body and a calibrated probe that moved from its nominal place
    gets a fixed link of its own, ``<tip>_probe`` (so the tip link's meshes do not move by the
    probe's own error); where the probe is the tip link's origin, the tip link is the probe.

    Parameters
    ----------
    robot : Robot
        The calibrated robot, calibrated from the nominal model of this URDF.
    urdf_path : str or Path
        The URDF it was imported from.
    comment : str
        An XML comment written after the declaration (none where empty).

    Returns
    -------
    str
        The corrected URDF, checked (parsed again) to put the probe where ``robot`` predicts.

    Raises
    ------
    InputError
        As :func:`nominal_for`.
    """
    check_rigid(robot, "a URDF")
    chain, nominal = nominal_for(robot, urdf_path)
    document = chain.urdf
    body_nom, body_cal = _body_frames(nominal), _body_frames(robot)
    probe = np.asarray(robot.urdf["probe"], dtype=float)
    body, k = {chain.base_link: 0}, 0
    for step in chain.steps:
        k += step.moving
        body[step.distal] = k
    if not probe.any():
        body[chain.tip_link] = len(body_cal) - 1
    poses = {
        link: body_cal[b] @ inverse(body_nom[b]) @ chain.poses[link] for link, b in body.items()
    }
    taken = set(document.links) | set(document.joints)
    lines = dict(zip((s.joint.name for s in chain.moving), _joint_lines(robot), strict=True))
    for step in chain.steps:
        j = step.joint
        child = poses[j.child]
        origin = inverse(poses[j.parent]) @ child
        if step.moving:
            point, direction = lines[j.name]
            axis = child[:3, :3].T @ (-direction if step.reversed else direction)
            offset = child[:3, 3] - point
            miss = offset - direction * np.dot(offset, direction)
            if j.type != "prismatic" and np.linalg.norm(miss) > ON_LINE:
                carrier = pose(child[:3, 3] - miss, child[:3, :3])
                name = _free_name(j.child + AXIS_LINK_SUFFIX, taken)
                _add_fixed(
                    j.element,
                    name,
                    _free_name(name + JOINT_SUFFIX, taken),
                    (name, j.child),
                    inverse(carrier) @ child,
                    f"the calibrated axis of joint {j.name} misses the origin of link {j.child}: "
                    f"link {name} on the axis carries it at its calibrated place",
                )
                j.element.find("child").set("link", name)
                origin = inverse(poses[j.parent]) @ carrier
            _set_axis(j, axis)
        _set_origin(j, origin)
    tip = chain.tip_link
    at_probe = inverse(poses[tip]) @ body_cal[-1]
    probe_link = None
    if probe.any() and not _same(at_probe, pose(probe)):
        probe_link = _free_name(tip + PROBE_LINK_SUFFIX, taken)
        _add_fixed(
            document.links[tip],
            probe_link,
            _free_name(probe_link + JOINT_SUFFIX, taken),
            (tip, probe_link),
            at_probe,
            f"the calibrated probe point of link {tip} (nominal xyz "
            f"{' '.join(_number_text(v) for v in probe)})",
        )
    text = _serialise(document, comment)
    _check_export(text, robot, chain, probe_link)
    return text


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Two poses equal to :data:`KEEP` in every element (metres, rotation entries)."""
    return bool(np.abs(a - b).max() <= KEEP)


def _number_text(value: float) -> str:
    """A number as written into the URDF: the shortest text that reads back as the same float,
    rounding noise below :data:`KEEP` as 0."""
    return "0" if abs(value) < KEEP else repr(float(value))


def _child(element, tag: str, after: tuple[str, ...]):
    """``element``'s child ``tag``, added (after the last of the tags ``after`` it has, with that
    one's indentation) where it has none."""
    from lxml import etree

    found = element.find(tag)
    if found is not None:
        return found
    new = etree.Element(tag)
    anchors = [c for c in element if isinstance(c.tag, str) and c.tag in after]
    if anchors:
        new.tail = anchors[-1].tail
        anchors[-1].addnext(new)
    else:
        element.insert(0, new)
    return new


def _set_origin(joint, origin: np.ndarray) -> None:
    """Rewrite the joint's origin to ``origin`` where it changes: each xyz component that moves
    by more than :data:`KEEP`, the rpy where the rotation turns by more than it."""
    old = joint.origin
    moved = np.abs(origin[:3, 3] - old[:3, 3]) > KEEP
    turned = np.abs(origin[:3, :3] - old[:3, :3]).max() > KEEP
    if not (moved.any() or turned):
        return
    element = _child(joint.element, "origin", ("parent", "child"))
    if moved.any():
        written = (element.get("xyz") or "0 0 0").split()
        element.set(
            "xyz",
            " ".join(
                _number_text(v) if change else text
                for v, change, text in zip(origin[:3, 3], moved, written, strict=True)
            ),
        )
    if turned:
        element.set("rpy", " ".join(_number_text(v) for v in matrix_rpy(origin[:3, :3])))


def _set_axis(joint, axis: np.ndarray) -> None:
    """Rewrite the joint's axis (a unit vector) where it turns by more than :data:`KEEP`."""
    if np.abs(axis - joint.axis).max() <= KEEP:
        return
    element = _child(joint.element, "axis", ("parent", "child", "origin"))
    element.set("xyz", " ".join(_number_text(v) for v in axis / np.linalg.norm(axis)))


def _free_name(name: str, taken: set[str]) -> str:
    """``name``, or with a number appended where a link or joint of the URDF has it already."""
    candidate, k = name, 1
    while candidate in taken:
        k += 1
        candidate = f"{name}_{k}"
    taken.add(candidate)
    return candidate


def _add_fixed(
    anchor, name: str, joint: str, links: tuple[str, str], origin: np.ndarray, note: str
) -> None:
    """A new link ``name`` and a fixed joint ``joint`` from ``links[0]`` to ``links[1]`` at
    ``origin``, with a comment saying why, right after the element ``anchor`` (in its
    indentation)."""
    from lxml import etree

    tail = anchor.tail
    inner = None if tail is None else tail + "  "
    comment = etree.Comment(f" {note} ")
    link = etree.Element("link", name=name)
    fixed = etree.Element("joint", name=joint, type="fixed")
    fixed.text = inner
    children = [
        etree.SubElement(fixed, "parent", link=links[0]),
        etree.SubElement(fixed, "child", link=links[1]),
        etree.SubElement(
            fixed,
            "origin",
            xyz=" ".join(_number_text(v) for v in origin[:3, 3]),
            rpy=" ".join(_number_text(v) for v in matrix_rpy(origin[:3, :3])),
        ),
    ]
    for child in children:
        child.tail = inner
    children[-1].tail = tail
    for new in (fixed, link, comment):  # each goes right after the anchor: the comment first
        new.tail = tail
        anchor.addnext(new)


def _comment_text(comment: str) -> str:
    """``comment`` as XML comment text: characters XML cannot hold as '?', no '--', no '-' at
    the end."""
    text = "".join(
        c
        if c in "\t\n\r" or ("\x20" <= c <= "\ud7ff" or "\ue000" <= c <= "\ufffd" or c > "\uffff")
        else "?"
        for c in comment
    )
    while "--" in text:
        text = text.replace("--", "- -")
    return f" {text} "


def _serialise(document, comment: str) -> str:
    """The document as UTF-8 text: its own XML declaration (a UTF-8 one where it declared
    another encoding), ``comment``, then the document as it was read: its doctype, the comments
    and processing instructions around the root on lines of their own, the root's start tag as
    written (:func:`_root_tag`)."""
    from lxml import etree

    root = document.tree.getroot()
    before = [etree.tostring(n, encoding="unicode") for n in root.itersiblings(preceding=True)]
    after = [etree.tostring(n, encoding="unicode") for n in root.itersiblings()]
    body = etree.tostring(root, encoding="unicode", with_tail=False)
    original = _root_tag(document.data, root)
    if original is not None:
        body = original + body[body.index(">") + 1 :]
    head = []
    found = DECLARATION.match(document.data.removeprefix(BOM))
    if found:
        declared = found.group(0).decode("ascii", "replace")
        encoding = ENCODING.search(declared)
        utf8 = encoding is None or encoding.group(2).lower().replace("_", "-") in ("utf-8", "utf8")
        head.append(declared if utf8 else '<?xml version="1.0" encoding="utf-8"?>')
    if comment:
        head.append(f"<!--{_comment_text(comment)}-->")
    if document.tree.docinfo.doctype:
        head.append(document.tree.docinfo.doctype)
    return "\n".join([*head, *reversed(before), body, *after]) + "\n"


def _root_tag(data: bytes, root) -> str | None:
    """The root's start tag as the file writes it (lxml writes namespace declarations before the
    attributes), where the file is UTF-8 and that text reads back as the same tag; else None."""
    from lxml import etree

    try:
        text = data.removeprefix(BOM).decode("utf-8")
    except UnicodeDecodeError:
        return None
    found = ROOT_TAG.match(text)
    if found is None:
        return None
    tag = found.group(1)
    if tag.endswith("/>"):  # a root without links: refused before it gets here
        return None
    try:
        again = etree.fromstring((tag[:-1] + "/>").encode())
    except etree.XMLSyntaxError:
        return None
    if again.tag != root.tag or dict(again.attrib) != dict(root.attrib):
        return None
    return tag if again.nsmap == root.nsmap else None


def _check_export(
    text: str,
    robot: Robot,
    chain: UrdfChain,
    probe_link: str | None,
    configurations: int = 8,
    seed: int = 1,
) -> None:
    """The written URDF's chain (parsed again) puts the probe (the point of the tip link, or the
    added probe link's origin) where ``robot`` predicts."""
    written = chain_of(
        parse_urdf(text.encode(), file=chain.file), chain.base_link, probe_link or chain.tip_link
    )
    scale = LENGTH_UNITS[robot.length_unit] / 1000.0
    lo, hi = robot.joint_bounds
    q = np.random.default_rng(seed).uniform(lo, hi, (configurations, robot.n_joints))
    urdf_q = q * np.where(robot.is_prismatic, scale, 1.0)
    probe = np.append(np.zeros(3) if probe_link else robot.urdf["probe"], 1.0)
    tips = np.array([(written.transform(row) @ probe)[:3] for row in urdf_q])
    error = np.abs(tips - forward_kinematics(robot, q) * scale).max()
    if not error <= CHECK_TOLERANCE * max(1.0, written.extent + float(np.linalg.norm(probe[:3]))):
        raise PlanecalError(
            f"the exported URDF misses the calibrated tips by {error:.3g} m; this is a bug in the "
            "export, no file written"
        )
