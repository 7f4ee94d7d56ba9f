"""URDF in: the serial chain between two links of a URDF, converted exactly to standard or
modified DH.

The file is read by a hardened XML parser (lxml: no entities resolved, no DTD loaded, no
network, no recovery from malformed XML, at most :data:`MAX_DEPTH` levels of nesting) and checked
strictly before anything is computed from it: at most :data:`MAX_FILE_BYTES` bytes and
:data:`MAX_ELEMENTS` links and as many joints; no DTD declarations, entities or xacro elements;
unique link and joint names; every joint's parent and child an existing link, no link the child
of two joints, no cycle; every number finite and at most :data:`MAX_COORDINATE` in magnitude
(metres, radians); vectors of exactly three numbers; axes of nonzero length; limits not
inverted; a link's ``<inertial>`` one ``<mass value>`` (kg, at least 0, at most
:data:`MAX_MASS`) and at most one ``<origin>``.  A violation is one :class:`InputError` naming the
file, the line and the field (the joint or link and its attribute).  Only kinematics and the
links' masses and centres of mass (the inertial origin's xyz) are read: inertia tensors, meshes
and everything else stay untouched in the document, which the export edits in place
(:mod:`.urdf_export`).

Every joint of the chain becomes a line in the base link's frame at the zero configuration
(fixed joints fold into the link poses; a joint traversed child->parent, against the tree, keeps
its line with the direction negated, so the same reading turns the distal side the same way).
DH frames then follow from the common normals of consecutive lines, with a Hayati beta where
consecutive lines are parallel; the base link -> frame 0 transform becomes ``base`` and the
last frame -> probe transform (the tip link's orientation at the probe point) the full ``tool``
frame.  The conversion is checked against the URDF's own chain product before it is returned.
The imported robot records a digest of each chain joint's kinematic content
(:func:`kinematic_digests`), so an export can tell that it is given the same chain.  Where the
chain's moving links carry masses, the robot gets a :class:`~.compliance.MassModel`: each moving
joint's body (its distal link and those fixed to it) as one mass at its centre of mass, in the
joint's DH frame, with gravity along -z of the base link.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .compliance import MassModel
from .errors import InputError, PlanecalError
from .files import LENGTH_UNITS
from .kinematics import Robot, forward_kinematics, make_robot
from .transforms import axis_rotation, inverse, pose, pose_xyz_rpy, screw, xyz_rpy

PARALLEL = 1e-9  # |sin| of the angle between axes below which they count as parallel
NEARLY_PARALLEL = 1e-6  # |sin| between this and PARALLEL: the common normal is out of reach
ON_LINE = 1e-12  # metres: closer than this, points coincide
ROUNDING = 1e-12  # parameters smaller than this (mm or rad) are rounding noise, written as 0
CHECK_TOLERANCE = 1e-9  # metres per metre of chain: how well the model must reproduce the URDF
MOVING = {"revolute": "revolute", "continuous": "revolute", "prismatic": "prismatic"}
JOINT_KINDS = (*MOVING, "fixed", "floating", "planar")
MAX_FILE_BYTES = 16 * 2**20  # a URDF's kinematics and its visuals fit in far less
MAX_ELEMENTS = 10_000  # links, and joints: a humanoid has some tens of each
MAX_DEPTH = 256  # libxml2's bound on element nesting without its "huge" option
MAX_COORDINATE = 1e4  # metres or radians: a bound on every number read from the URDF
MAX_MASS = 1e5  # kg: a bound on a link's mass, a hundred tonnes
MIN_AXIS = 1e-6  # an axis shorter than this has no direction
NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
XACRO = ("http://www.ros.org/wiki/xacro", "http://ros.org/wiki/xacro")
DIGEST_LENGTH = 8  # hex digits of each part of a joint's kinematic digest
DIGEST_PARTS = ("type, links or traversal", "origin", "axis")  # what each part covers


@dataclass(frozen=True)
class UrdfJoint:
    """A joint's kinematics as read from its element (``origin`` 4x4 in metres, ``axis`` a unit
    vector, URDF's default x where the element gives none, None for a fixed joint)."""

    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray | None
    limit: tuple[float, float] | None  # (lower, upper) where both are given
    mimic: str | None
    line: int | None
    element: object  # its lxml element, for the export

    def digest(self, reversed_: bool = False) -> str:
        """Digest of what the chain takes from this joint, in three dot-separated parts (see
        :data:`DIGEST_PARTS`): its name, type, links and the direction the chain traverses it;
        its origin; its axis (exact floats, so any change of a number shows)."""
        axis = () if self.axis is None else self.axis
        parts = (
            "|".join([self.name, self.type, self.parent, self.child, str(reversed_)]),
            "|".join((float(v) + 0.0).hex() for v in self.origin[:3, :].ravel()),  # -0 is 0
            "|".join((float(v) + 0.0).hex() for v in axis),
        )
        return ".".join(hashlib.sha256(part.encode()).hexdigest()[:DIGEST_LENGTH] for part in parts)


@dataclass
class UrdfDocument:
    """A parsed URDF: its bytes, the lxml tree (comments and order kept), its kinematics and
    its links' masses and centres of mass."""

    file: str
    data: bytes
    tree: object  # lxml ElementTree
    name: str
    links: dict[str, object]  # name -> <link> element
    joints: dict[str, UrdfJoint]  # in document order
    parent_joint: dict[str, UrdfJoint]  # child link -> the joint that carries it
    # link -> (mass kg, centre of mass (3,) m in the link's frame), for links with an <inertial>
    inertials: dict[str, tuple[float, np.ndarray]] = field(default_factory=dict)


def read_urdf(path) -> UrdfDocument:
    """Read and check a URDF file (see the module text for what is checked).

    Parameters
    ----------
    path : str or Path
        The URDF file.

    Returns
    -------
    UrdfDocument
        Its bytes, its lxml tree and its joints and links.

    Raises
    ------
    InputError
        The file is missing, unreadable, too large, not well-formed XML or not a valid URDF;
        the message names the file, the line and the field.
    """
    file = str(path)
    source = Path(file)
    if not source.is_file():
        raise InputError("no such URDF file", file=file, field="urdf")
    try:
        with source.open("rb") as handle:
            data = handle.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise InputError(f"cannot read the URDF: {exc.strerror}", file=file, field="urdf") from None
    return parse_urdf(data, file=file)


def parse_urdf(data: bytes, *, file: str) -> UrdfDocument:
    """Parse URDF text (bytes) strictly; ``file`` names it in messages.

    Parameters
    ----------
    data : bytes
        The URDF's text.
    file : str
        Its name in messages.

    Returns
    -------
    UrdfDocument

    Raises
    ------
    InputError
        As :func:`read_urdf`.
    """
    from lxml import etree

    if len(data) > MAX_FILE_BYTES:
        raise InputError(
            f"the file is larger than {MAX_FILE_BYTES // 2**20} MiB, the bound on a URDF",
            file=file,
            field="urdf",
        )
    parser = etree.XMLParser(
        resolve_entities=False,
        no_network=True,
        recover=False,
        huge_tree=False,
        remove_comments=False,
        remove_pis=False,
        strip_cdata=False,
        load_dtd=False,
        dtd_validation=False,
        attribute_defaults=False,
    )
    try:
        root = etree.fromstring(data, parser)
    except etree.XMLSyntaxError as exc:
        message = (
            f"elements nested deeper than {MAX_DEPTH} levels (the bound on a URDF)"
            if "Excessive depth" in str(exc.msg)
            else f"not well-formed XML: {exc.msg}"
        )
        raise InputError(message, file=file, line=exc.lineno or None, field="urdf") from None
    except (ValueError, TypeError) as exc:  # e.g. an encoding declaration lxml cannot take
        raise InputError(f"not readable as XML: {exc}", file=file, field="urdf") from None
    tree = root.getroottree()
    dtd = tree.docinfo.internalDTD
    if dtd is not None and (list(dtd.entities()) or list(dtd.elements())):
        raise InputError(
            "the file declares a DTD (entities or elements); a URDF needs none and planecal "
            "reads none",
            file=file,
            field="urdf",
        )
    if root.tag != "robot":
        raise InputError(
            f"the root element is <{_tag(root)}>, not <robot>: not a URDF",
            file=file,
            line=root.sourceline,
            field="robot",
        )
    for element in root.iter():
        if element.tag is etree.Entity:
            raise InputError(
                "the file uses an entity reference; a URDF needs none and planecal reads none",
                file=file,
                line=element.sourceline,
                field="urdf",
            )
        if isinstance(element.tag, str) and etree.QName(element).namespace in XACRO:
            raise InputError(
                "this is a xacro file, not a URDF: expand it first (xacro robot.urdf.xacro > "
                "robot.urdf)",
                file=file,
                line=element.sourceline,
                field=_tag(element),
            )
    links = _links(root, file)
    inertials = {}
    for link, element in links.items():
        inertial = _inertial(element, link, file)
        if inertial is not None:
            inertials[link] = inertial
    joints = _joints(root, links, file)
    parent_joint = _tree(joints, file)
    name = root.get("name") or Path(file).stem
    return UrdfDocument(file, data, tree, name, links, joints, parent_joint, inertials)


def _tag(element) -> str:
    tag = element.tag if isinstance(element.tag, str) else "?"
    return tag.rsplit("}", 1)[-1][:40]


def _count(found: list, kind: str, file: str) -> None:
    if len(found) > MAX_ELEMENTS:
        raise InputError(
            f"{len(found)} <{kind}> elements, more than {MAX_ELEMENTS} (the bound on a URDF)",
            file=file,
            field=kind,
        )


def _links(root, file: str) -> dict[str, object]:
    found = root.findall("link")
    _count(found, "link", file)
    links: dict[str, object] = {}
    for element in found:
        name = element.get("name")
        if not name:
            raise InputError(
                "a <link> has no name", file=file, line=element.sourceline, field="link name"
            )
        if name in links:
            raise InputError(
                f"link {name!r} is defined twice (lines {links[name].sourceline} and "
                f"{element.sourceline}): link names must be unique",
                file=file,
                line=element.sourceline,
                field=f"link {name!r}",
            )
        links[name] = element
    if not links:
        raise InputError("the URDF has no <link>", file=file, field="link")
    return links


def _joints(root, links: dict, file: str) -> dict[str, UrdfJoint]:
    found = root.findall("joint")
    _count(found, "joint", file)
    joints: dict[str, UrdfJoint] = {}
    for element in found:
        line = element.sourceline
        name = element.get("name")
        if not name:
            raise InputError("a <joint> has no name", file=file, line=line, field="joint name")
        where = f"joint {name!r}"
        if name in joints:
            raise InputError(
                f"joint {name!r} is defined twice (lines {joints[name].line} and {line}): joint "
                "names must be unique",
                file=file,
                line=line,
                field=where,
            )
        kind = element.get("type")
        if kind not in JOINT_KINDS:
            raise InputError(
                f"type {str(kind)[:40]!r} is not a URDF joint type ({', '.join(JOINT_KINDS)})",
                file=file,
                line=line,
                field=f"{where} type",
            )
        parent, child = (_link_of(element, tag, where, links, file) for tag in ("parent", "child"))
        if parent == child:
            raise InputError(
                f"its parent and child are the same link {parent!r} (a cycle)",
                file=file,
                line=line,
                field=where,
            )
        origin = _single(element, "origin", where, file)
        xyz = _vector(origin, "xyz", where, file, (0.0, 0.0, 0.0))
        rpy = _vector(origin, "rpy", where, file, (0.0, 0.0, 0.0))
        axis_element = _single(element, "axis", where, file)
        axis = _vector(axis_element, "xyz", where, file, (1.0, 0.0, 0.0))
        length = float(np.linalg.norm(axis))
        if kind != "fixed" and length < MIN_AXIS:
            raise InputError(
                f"{axis_element.get('xyz')!r} has no direction (its length is below {MIN_AXIS:g})",
                file=file,
                line=axis_element.sourceline,
                field=f"{where} axis xyz",
            )
        limit = _limit(_single(element, "limit", where, file), kind, where, file)
        mimic = _single(element, "mimic", where, file)
        joints[name] = UrdfJoint(
            name=name,
            type=kind,
            parent=parent,
            child=child,
            origin=pose_xyz_rpy(np.concatenate([xyz, rpy])),
            axis=None if kind == "fixed" else axis / length,
            limit=limit,
            mimic=None if mimic is None else str(mimic.get("joint")),
            line=line,
            element=element,
        )
    return joints


def _inertial(element, name: str, file: str) -> tuple[float, np.ndarray] | None:
    """A link's mass (kg) and centre of mass (3,) (metres, in the link's frame: its
    ``<inertial>``'s origin xyz; the rpy, checked too, only orients the inertia tensor), or None
    where the link has no ``<inertial>``."""
    node = _single(element, "inertial", f"link {name!r}", file)
    if node is None:
        return None
    where = f"link {name!r} inertial"
    mass = _single(node, "mass", where, file)
    text = None if mass is None else mass.get("value")
    if text is None:
        raise InputError(
            'needs <mass value="..."/> (kg)',
            file=file,
            line=(node if mass is None else mass).sourceline,
            field=f"{where} mass",
        )
    line = mass.sourceline
    value = _number(text.strip(), f"{where} mass", file, line, MAX_MASS, "mass (kg)")
    if value < 0:
        raise InputError(
            f"must not be negative, got {text.strip()[:40]}",
            file=file,
            line=line,
            field=f"{where} mass",
        )
    origin = _single(node, "origin", where, file)
    _vector(origin, "rpy", where, file, (0.0, 0.0, 0.0))
    return value + 0.0, _vector(origin, "xyz", where, file, (0.0, 0.0, 0.0))


def _single(element, tag: str, where: str, file: str):
    """The element's one child element ``tag``, or None; two of them are refused."""
    found = element.findall(tag)
    if len(found) > 1:
        raise InputError(
            f"{len(found)} <{tag}> elements; URDF takes one",
            file=file,
            line=found[1].sourceline,
            field=f"{where} {tag}",
        )
    return found[0] if found else None


def _link_of(element, tag: str, where: str, links: dict, file: str) -> str:
    node = _single(element, tag, where, file)
    name = None if node is None else node.get("link")
    if not name:
        raise InputError(
            f'needs <{tag} link="..."/>', file=file, line=element.sourceline, field=f"{where} {tag}"
        )
    if name not in links:
        raise InputError(
            f"{name[:80]!r} is not a <link> of the URDF",
            file=file,
            line=node.sourceline,
            field=f"{where} {tag} link",
        )
    return name


def _number(
    text: str,
    field: str,
    file: str,
    line,
    bound: float = MAX_COORDINATE,
    what: str = "number (metres, radians)",
) -> float:
    """One finite number of at most ``bound`` in magnitude (Python's float() would also take
    'nan', 'inf' and '1_0'); ``what`` names the bound in the message."""
    if not NUMBER.fullmatch(text):
        raise InputError(
            f"must be a finite number, got {text[:40]!r}", file=file, line=line, field=field
        )
    value = float(text)
    if not abs(value) <= bound:
        raise InputError(
            f"{text[:40]} is beyond {bound:g}, the bound on a URDF {what}",
            file=file,
            line=line,
            field=field,
        )
    return value


def _vector(node, attribute: str, where: str, file: str, default) -> np.ndarray:
    """Three numbers of ``node``'s ``attribute`` (URDF's default where either is absent)."""
    text = None if node is None else node.get(attribute)
    if text is None:
        return np.array(default, dtype=float)
    field = f"{where} {node.tag} {attribute}"
    parts = text.split()
    if len(parts) != 3:
        raise InputError(
            f"must be three numbers, got {len(parts)} ({text[:60]!r})",
            file=file,
            line=node.sourceline,
            field=field,
        )
    return np.array([_number(p, field, file, node.sourceline) for p in parts])


def _limit(node, kind: str, where: str, file: str) -> tuple[float, float] | None:
    """(lower, upper) of a joint's <limit>, where both are given; a revolute or prismatic
    joint's must not be inverted (a continuous joint's are ignored, as URDF does)."""
    if node is None:
        return None
    values = {}
    for key in ("lower", "upper"):
        text = node.get(key)
        if text is not None:
            values[key] = _number(text.strip(), f"{where} limit {key}", file, node.sourceline)
    if len(values) < 2 or kind not in ("revolute", "prismatic"):
        return None
    if values["lower"] > values["upper"]:
        raise InputError(
            f"lower {values['lower']:g} is above upper {values['upper']:g}",
            file=file,
            line=node.sourceline,
            field=f"{where} limit",
        )
    return values["lower"], values["upper"]


def _tree(joints: dict[str, UrdfJoint], file: str) -> dict[str, UrdfJoint]:
    """Child link -> its joint; refuses a link carried by two joints and a cycle of joints
    (each link is walked up to the root once: linear in the number of joints)."""
    parent_joint: dict[str, UrdfJoint] = {}
    for joint in joints.values():
        other = parent_joint.get(joint.child)
        if other is not None:
            raise InputError(
                f"link {joint.child!r} is the child of joints {other.name!r} and {joint.name!r}: "
                "a URDF is a tree, each link has at most one parent joint",
                file=file,
                line=joint.line,
                field=f"joint {joint.name!r} child link",
            )
        parent_joint[joint.child] = joint
    done: set[str] = set()
    for start in parent_joint:
        path, seen, link = [], set(), start
        while link in parent_joint and link not in done:
            if link in seen:
                names = [parent_joint[k].name for k in path[path.index(link) :]]
                raise InputError(
                    f"the joints {', '.join(map(repr, reversed(names)))} form a cycle: a URDF is "
                    "a tree",
                    file=file,
                    line=parent_joint[link].line,
                    field=f"joint {parent_joint[link].name!r}",
                )
            path.append(link)
            seen.add(link)
            link = parent_joint[link].parent
        done.update(path)
    return parent_joint


@dataclass(frozen=True)
class ChainJoint:
    """One joint on the path from the base link to the tip link."""

    joint: UrdfJoint
    reversed: bool  # traversed child -> parent
    proximal: str  # the path link before it
    distal: str  # the path link after it

    @property
    def moving(self) -> bool:
        return self.joint.type in MOVING


@dataclass
class UrdfChain:
    """The path between two links of a URDF and its poses at the zero configuration (metres)."""

    urdf: UrdfDocument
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
        direction = T[:3, :3] @ step.joint.axis
        return T[:3, 3].copy(), -direction if step.reversed else direction

    def transform(self, q) -> np.ndarray:
        """Base link -> tip link for readings ``q`` of the moving joints, by the URDF's own
        chain."""
        T, k = np.eye(4), 0
        for step in self.steps:
            j = step.joint
            motion = np.eye(4)
            if step.moving:
                motion = (
                    pose(j.axis * q[k])
                    if j.type == "prismatic"
                    else pose(R=axis_rotation(j.axis, q[k]))
                )
                k += 1
            joint_T = j.origin @ motion
            T = T @ (inverse(joint_T) if step.reversed else joint_T)
        return T

    @property
    def extent(self) -> float:
        """Metres: the chain's length summed over its joint origins (a scale for tolerances)."""
        return float(sum(np.linalg.norm(s.joint.origin[:3, 3]) for s in self.steps))


def kinematic_digests(chain: UrdfChain) -> dict[str, str]:
    """Joint name -> hex digest of its kinematic content, for every joint of the chain in order
    (:meth:`UrdfJoint.digest`): what an export checks it is given the same chain with."""
    return {s.joint.name: s.joint.digest(s.reversed) for s in chain.steps}


def read_chain(path, base_link: str, tip_link: str) -> UrdfChain:
    """Parse a URDF and find the path from ``base_link`` to ``tip_link`` through the tree."""
    return chain_of(read_urdf(path), base_link, tip_link)


def chain_of(urdf: UrdfDocument, base_link: str, tip_link: str) -> UrdfChain:
    """The path from ``base_link`` to ``tip_link`` through a parsed URDF's tree."""
    file = urdf.file
    for name, option in ((base_link, "base_link"), (tip_link, "tip_link")):
        if name not in urdf.links:
            raise InputError(
                f"no link {name!r} in the URDF (links: {', '.join(sorted(urdf.links))})",
                file=file,
                field=option,
            )
    if base_link == tip_link:
        raise InputError(
            "`base_link` and `tip_link` name the same link", file=file, field="tip_link"
        )
    parent_joint = urdf.parent_joint

    def to_root(link):  # terminates: the tree was checked for cycles
        chain = [link]
        while chain[-1] in parent_joint:
            chain.append(parent_joint[chain[-1]].parent)
        return chain

    up, down = to_root(base_link), to_root(tip_link)
    common = next((link for link in up if link in set(down)), None)
    if common is None:
        raise InputError(
            f"links {base_link!r} and {tip_link!r} are not connected: {base_link!r} hangs from "
            f"the root link {up[-1]!r}, {tip_link!r} from {down[-1]!r}",
            file=file,
            field="tip_link",
        )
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
                line=j.line,
                field=f"joint {j.name!r} type",
            )
        if j.mimic is not None and step.moving:
            raise InputError(
                f"joint {j.name!r} mimics {j.mimic!r}: a chain with mimic joints is not "
                "a serial chain of independent readings",
                file=file,
                line=j.line,
                field=f"joint {j.name!r} mimic",
            )
        poses[step.distal] = poses[step.proximal] @ (
            inverse(j.origin) if step.reversed else j.origin
        )
    chain = UrdfChain(urdf, file, base_link, tip_link, steps, poses)
    if not chain.moving:
        raise InputError(
            f"no moving joint between {base_link!r} and {tip_link!r}", file=file, field="tip_link"
        )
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
    """The chain as a :class:`Robot` whose tip is ``probe``, positions in the base link's frame.

    The robot's ``urdf`` section records the file, the links, the probe and the chain's
    :func:`kinematic_digests`.  Where the links the chain's joints move carry ``<inertial>``
    masses, the robot's ``masses`` is their :class:`~.compliance.MassModel` (see
    :func:`_mass_model`; gravity is standard gravity along -z of the base link, the robot's
    reference frame; no payload); else it is None.

    Parameters
    ----------
    chain : UrdfChain
        The path from the base link to the tip link (:func:`chain_of`).
    convention : {"dh", "mdh"}
        Standard or modified (Craig's) DH.
    probe : (float, float, float)
        The probe tip in the tip link's frame, metres.
    length_unit, angle_unit : str
        The robot's units (prismatic readings are in its length unit).
    name : str, optional
        The robot's name (default the URDF's).

    Returns
    -------
    Robot

    Raises
    ------
    InputError
        The probe is invalid, consecutive axes are nearly but not exactly parallel, a
        prismatic chain lacks limits, or a joint's limits leave it no travel.
    PlanecalError
        The converted model does not reproduce the URDF's own chain (a bug).
    """
    probe = _probe(probe)
    moving = chain.moving
    lines = [chain.line(s) for s in moving]
    _check_parallel(moving, lines, chain.file)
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
            "missing on "
            + ", ".join(s.joint.name for s, lim in zip(moving, limits, strict=True) if lim is None),
            file=chain.file,
            field="limit",
        )
    for step, limit in zip(moving, limits, strict=True):
        if limit is not None and not limit[0] < limit[1]:
            raise InputError(
                f"lower and upper are both {step.joint.limit[0]:g}: a joint of the chain that "
                "cannot move",
                file=chain.file,
                line=step.joint.line,
                field=f"joint {step.joint.name!r} limit",
            )
    zero_frame0 = np.allclose(frame0, np.eye(4), rtol=0, atol=1e-15)
    robot = make_robot(
        name or chain.urdf.name,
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
            "kinematics": kinematic_digests(chain),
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
    masses = _mass_model(chain, robot, scale)
    return robot if masses is None else replace(robot, masses=masses)


def _mass_model(chain: UrdfChain, robot: Robot, scale: float) -> MassModel | None:
    """The bodies the chain's moving joints turn, as one mass each at its centre of mass in the
    joint's DH frame (frame k for joint k, in the robot's length unit at ``scale`` per metre).

    Joint k's body is every path link after it up to the next moving joint (links joined by
    fixed joints fold into it), in path order whichever way the chain traverses a joint, with
    everything that hangs off those links beside the path (a hand and its fingers on the tip
    link, the rest of a humanoid on a stance leg), placed as at its own zero configuration
    where its joints move; links before the first moving joint do not move.  A link without an
    ``<inertial>`` weighs 0 kg, as in URDF; a massless body's centre is its frame's origin.
    None where the moving links have no mass at all (no inertial, or only 0 kg).
    """
    n, k = robot.n_joints, -1
    owner, mass, centre = [], [], []
    for step in chain.steps:
        k += step.moving
        if k < 0:
            continue
        for link, T in [(step.distal, chain.poses[step.distal]), *_hanging(chain, step.distal)]:
            inertial = chain.urdf.inertials.get(link)
            if inertial is not None:
                owner.append(k)
                mass.append(inertial[0])
                centre.append((T[:3, :3] @ inertial[1] + T[:3, 3]) * scale)
    if not sum(mass) > 0:
        return None
    owner, mass, centre = np.array(owner), np.array(mass), np.array(centre)
    body = np.bincount(owner, weights=mass, minlength=n)
    moment = np.zeros((n, 3))
    np.add.at(moment, owner, mass[:, None] * centre)
    centre = moment / np.where(body > 0, body, 1.0)[:, None]
    frames = np.array(link_frames(robot, np.zeros(n))[1 : n + 1])
    com = np.einsum("kji,kj->ki", frames[:, :3, :3], centre - frames[:, :3, 3])  # R^T (c - o)
    com[body == 0] = 0.0
    com[np.abs(com) < ROUNDING] = 0.0
    return MassModel(body, com)


def _hanging(chain: UrdfChain, link: str, pose: np.ndarray | None = None):
    """(link, pose in the base link's frame at zero) of every link below ``link`` in the URDF's
    tree that is not on the chain's path: the subtrees that hang off it beside the path."""
    pose = chain.poses[link] if pose is None else pose
    for joint in chain.urdf.joints.values():
        if joint.parent == link and joint.child not in chain.poses:
            below = pose @ joint.origin
            yield joint.child, below
            yield from _hanging(chain, joint.child, below)


def _limits(step: ChainJoint, scale: float):
    """The joint's travel in the robot's units: a continuous joint's a full turn (the bounds
    simulated readings are drawn from), None where the URDF gives none."""
    limit = step.joint.limit
    if step.joint.type == "continuous":
        return [-np.pi, np.pi]
    if limit is None:
        return None
    factor = scale if step.joint.type == "prismatic" else 1.0
    return [limit[0] * factor, limit[1] * factor]


def _probe(probe) -> list[float]:
    """The probe point as three finite numbers within :data:`MAX_COORDINATE` metres."""
    try:
        values = [float(v) for v in probe]
    except (TypeError, ValueError):
        values = []
    if len(values) != 3 or not all(abs(v) <= MAX_COORDINATE for v in values):
        raise InputError(
            f"the probe point must be three finite numbers of at most {MAX_COORDINATE:g} m, "
            f"got {probe!r}",
            field="probe",
        )
    return values


def _check_parallel(moving: list[ChainJoint], lines, file: str) -> None:
    """Consecutive axes are parallel (a Hayati beta) or clearly not: in between, their common
    normal lies kilometres away and no DH model of the chain is accurate."""
    for k in range(1, len(moving)):
        a, b, u1, u2 = moving[k - 1], moving[k], lines[k - 1][1], lines[k][1]
        sin = float(np.linalg.norm(np.cross(u1, u2)))
        if PARALLEL <= sin < NEARLY_PARALLEL:
            raise InputError(
                f"the axes of joints {a.joint.name!r} and {b.joint.name!r} are {sin:.2g} rad "
                "from parallel: make them exactly parallel or set them clearly apart (DH puts "
                "their common normal out of reach)",
                file=file,
                line=b.joint.line,
                field=f"joint {b.joint.name!r} axis",
            )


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
    if not error <= CHECK_TOLERANCE * max(1.0, chain.extent + float(np.linalg.norm(probe))):
        raise PlanecalError(
            f"the {robot.convention} model of the chain {chain.base_link} -> {chain.tip_link} "
            f"misses the URDF's own tip by {error:.3g} m; this is a bug in the conversion"
        )
