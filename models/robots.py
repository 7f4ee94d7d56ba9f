"""Robot files (``robot.yaml``, DESIGN §5) and the built-in robots."""

from __future__ import annotations

import copy
import functools
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from .checks import expect_choice, expect_number, expect_text
from .compliance import DOWN, MassModel
from .errors import InputError
from .files import ANGLE_UNITS, LENGTH_UNITS, write_atomically
from .kinematics import CONVENTIONS, JOINT_TYPES, LINK_FIELDS, Robot, make_robot
from .priors import PriorScales, class_factor
from .yamlio import LINE_KEY, check_keys, line_of, number, read_yaml

BUILTIN_DIR = Path(__file__).parent / "robot_files"
TOP_KEYS = {
    "name",
    "convention",
    "length_unit",
    "angle_unit",
    "links",
    "tool",
    "base",
    "urdf",
    "prior",
    "payload",
    "gravity",
    "plausibility",
    "prediction",
    "provenance",
}
MASS_KEYS = ("mass", "com", "compliance")  # kg; the link frame, length unit; rad per N m
LINK_KEYS = {*LINK_FIELDS, "beta", "limits", "type", "joint", *MASS_KEYS}
FRAME_KEYS = ("x", "y", "z", "roll", "pitch", "yaw")
URDF_KEYS = {"file", "base_link", "tip_link", "probe", "kinematics"}


def builtin_robots() -> list[str]:
    return list(_builtin_names())


@functools.cache
def _builtin_names() -> tuple[str, ...]:
    return tuple(sorted(p.stem for p in BUILTIN_DIR.glob("*.yaml")))


@functools.cache
def _builtin_file(name: str) -> dict:
    """A built-in robot file as parsed (read once: they ship with planecal and do not change)."""
    return read_yaml(BUILTIN_DIR / f"{name}.yaml")


def builtin_units_text() -> str:
    """The built-in robots and their units, for command-line help: ``name (mm, deg), ...``."""
    robots = {name: load_robot(BUILTIN_DIR / f"{name}.yaml") for name in builtin_robots()}
    return ", ".join(f"{name} ({r.length_unit}, {r.angle_unit})" for name, r in robots.items())


def load_robot(source) -> Robot:
    """Load a robot from a ``robot.yaml`` path or a built-in name (see :func:`builtin_robots`); a
    file of that name takes precedence over the built-in, a folder does not.

    Parameters
    ----------
    source : str or Path
        A robot file, or a built-in robot's name (``"puma560-paper"``, ``"ur5"``, ...).

    Returns
    -------
    Robot
        Its links in its convention, lengths in its ``length_unit``, angles in radians (its
        ``angle_unit`` records how it is written back).

    Raises
    ------
    InputError
        No such file or built-in robot, or a malformed file; the message names the file, line
        and field.

    Examples
    --------
    >>> import planecal
    >>> robot = planecal.load_robot("ur5")
    >>> robot.n_joints, robot.convention, robot.length_unit, robot.angle_unit
    (6, 'dh', 'mm', 'deg')
    >>> planecal.load_robot("no-such-robot")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    planecal.models.errors.InputError: no-such-robot: no such robot file or built-in robot ...
    """
    path = Path(source)
    if not path.is_file() and str(source) in _builtin_names():
        data = copy.deepcopy(_builtin_file(str(source)))
        return parse_robot(data, file=str(BUILTIN_DIR / f"{source}.yaml"))
    if not path.exists():
        raise InputError(
            f"no such robot file or built-in robot (built-in: {', '.join(builtin_robots())})",
            file=str(source),
        )
    return parse_robot(read_yaml(path), file=str(path))


def parse_robot(data: dict, *, file: str) -> Robot:
    check_keys(data, TOP_KEYS, file=file, field_prefix="")
    convention = expect_choice(
        data.get("convention", "dh"), CONVENTIONS, field="convention", file=file, line=line_of(data)
    )
    angle_unit = expect_choice(
        data.get("angle_unit", "rad"), ANGLE_UNITS, field="angle_unit", file=file
    )
    length_unit = expect_choice(
        data.get("length_unit", "mm"), LENGTH_UNITS, field="length_unit", file=file
    )
    to_rad = ANGLE_UNITS[angle_unit]
    links = data.get("links")
    if not isinstance(links, list) or not links:
        raise InputError("expected a non-empty list of links", file=file, field="links")
    rows, limits, types, names = [], [], [], []
    for i, link in enumerate(links):
        where = f"links[{i}]."
        if not isinstance(link, dict):
            raise InputError("expected a mapping {a, d, alpha, theta}", file=file, field=where[:-1])
        check_keys(link, LINK_KEYS, file=file, field_prefix=where)
        types.append(
            expect_choice(
                link.get("type", "revolute"),
                JOINT_TYPES,
                field=where + "type",
                file=file,
                line=line_of(link),
            )
        )
        if link.get("joint") is not None:
            names.append(
                expect_text(link["joint"], field=where + "joint", file=file, line=line_of(link))
            )
        row = {
            f: number(link, f, file=file, field=where + f, default=0.0 if f == "theta" else None)
            for f in LINK_FIELDS
        }
        row["alpha"] *= to_rad
        row["theta"] *= to_rad
        if link.get("beta") is not None:
            row["beta"] = number(link, "beta", file=file, field=where + "beta") * to_rad
        rows.append(row)
        lim = link.get("limits")
        if lim is not None:
            if not isinstance(lim, list) or len(lim) != 2:
                raise InputError(
                    "limits must be [lower, upper] with lower < upper",
                    file=file,
                    line=line_of(link),
                    field=where + "limits",
                )
            lower, upper = (
                expect_number(v, field=f"{where}limits[{k}]", file=file, line=line_of(link))
                for k, v in enumerate(lim)
            )
            if lower >= upper:
                raise InputError(
                    f"limits must be [lower, upper] with lower < upper, got {lim!r}",
                    file=file,
                    line=line_of(link),
                    field=where + "limits",
                )
            scale = (
                1.0 if types[-1] == "prismatic" else to_rad
            )  # a prismatic joint travels in lengths
            limits.append([lower * scale, upper * scale])
        elif types[-1] == "prismatic":
            raise InputError(
                "a prismatic joint needs limits [lower, upper] (its travel)",
                file=file,
                line=line_of(link),
                field=where + "limits",
            )
    if limits and len(limits) != len(rows):
        raise InputError("give limits for every link or for none", file=file, field="links")
    if names and (len(names) != len(rows) or len(set(names)) != len(names)):
        raise InputError("give every link a distinct joint name or none", file=file, field="links")
    tool, base = _frame(data, "tool", 3, to_rad, file), _frame(data, "base", 6, to_rad, file)
    if not any(row[f] for row in rows for f in ("a", "d")) and not any((tool or [])[:3]):
        raise InputError(
            "every link length (a, d) and the tool offset are 0: the tip never leaves the base "
            "origin, so touches cannot constrain anything",
            file=file,
            field="links",
        )
    name = expect_text(
        data.get("name", Path(file).stem), field="name", file=file, line=line_of(data)
    )
    robot = make_robot(
        name,
        convention,
        rows,
        tool=tool,
        joint_limits=limits or None,
        length_unit=length_unit,
        angle_unit=angle_unit,
        joint_types=types,
        joint_names=names or None,
        base=base,
        urdf=_urdf_source(data.get("urdf"), file),
        prior=parse_prior(data.get("prior"), to_rad, file=file),
    )
    return _with_masses(robot, data, links, file)


def _with_masses(robot: Robot, data: dict, links: list, file: str) -> Robot:
    """The robot with its links' ``mass`` and ``com``, the ``payload`` and ``gravity`` and each
    link's ``compliance`` (:mod:`.compliance`), where the file gives them: masses on every link or
    on none, a compliance only with them and only on a revolute joint."""
    given = [link.get("mass") is not None for link in links]
    for i, link in enumerate(links):
        for key in ("com", "compliance"):
            if link.get(key) is not None and not given[i]:
                raise InputError(
                    f"a link's {key} needs its mass (kg)",
                    file=file,
                    line=line_of(link),
                    field=f"links[{i}].{key}",
                )
    if not any(given):
        for key in ("payload", "gravity"):
            if data.get(key) is not None:
                raise InputError(
                    f"{key} needs the links' masses (mass, com on every link)",
                    file=file,
                    line=line_of(data),
                    field=key,
                )
        return robot
    if not all(given):
        raise InputError(
            "give every link a mass (kg) or none",
            file=file,
            line=line_of(links[given.index(False)]),
            field=f"links[{given.index(False)}].mass",
        )
    mass = [
        number(link, "mass", file=file, field=f"links[{i}].mass") for i, link in enumerate(links)
    ]
    for i, value in enumerate(mass):
        if value < 0:
            raise InputError(
                f"a mass must not be negative, got {value:g}",
                file=file,
                line=line_of(links[i]),
                field=f"links[{i}].mass",
            )
    com = [_triple(link.get("com"), f"links[{i}].com", link, file) for i, link in enumerate(links)]
    payload = number(data, "payload", file=file, field="payload", default=0.0)
    if payload < 0:
        raise InputError(
            f"a mass must not be negative, got {payload:g}", file=file, field="payload"
        )
    gravity = _triple(data.get("gravity", list(DOWN)), "gravity", data, file)
    masses = MassModel(np.array(mass), np.array(com), payload, np.array(gravity))
    compliant = [i + 1 for i, link in enumerate(links) if link.get("compliance") is not None]
    if not compliant:
        return replace(robot, masses=masses)
    for j in compliant:
        if robot.is_prismatic[j - 1]:
            raise InputError(
                "compliance is modelled on revolute joints only",
                file=file,
                line=line_of(links[j - 1]),
                field=f"links[{j - 1}].compliance",
            )
    values = np.full(robot.n_joints, np.nan)
    for j in compliant:
        where = f"links[{j - 1}].compliance"
        values[j - 1] = expect_number(  # an estimate may lie a little below 0 (see the gate)
            links[j - 1]["compliance"], field=where, file=file, line=line_of(links[j - 1])
        )
    return replace(robot, masses=masses, compliance=values)


def _triple(value, field: str, node: dict, file: str) -> list[float]:
    """Three numbers ``[x, y, z]``."""
    if not isinstance(value, list) or len(value) != 3:
        what = "missing: a mass needs its centre of mass" if value is None else "expected"
        raise InputError(f"{what} [x, y, z]", file=file, line=line_of(node), field=field)
    return [
        expect_number(v, field=f"{field}[{k}]", file=file, line=line_of(node))
        for k, v in enumerate(value)
    ]


def parse_prior(node, to_rad: float, *, file: str) -> dict[str, float] | None:
    """The ``prior: {length, angle, tool}`` mapping (positive numbers in the file's units), angles
    in rad; None where absent.  The ``plausibility:`` note of a result written with
    --accept-implausible is read and ignored."""
    if node is None:
        return None
    check_keys(node, PriorScales.CLASSES, file=file, field_prefix="prior.")
    values = {k: v for k, v in node.items() if k in PriorScales.CLASSES}
    PriorScales().updated(values, file=file, line=line_of(node))
    return {k: float(v) * class_factor(k, to_mm=1.0, to_rad=to_rad) for k, v in values.items()}


def _frame(data: dict, key: str, least: int, to_rad: float, file: str) -> list[float] | None:
    """``tool`` ({x, y, z} or a full frame with roll, pitch, yaw) or ``base`` (always a full
    frame; keys left out are 0) as a flat list, angles in radians."""
    node = data.get(key)
    if node is None:
        return None
    if not isinstance(node, dict):
        raise InputError(f"expected a mapping {{{', '.join(FRAME_KEYS)}}}", file=file, field=key)
    check_keys(node, FRAME_KEYS, file=file, field_prefix=f"{key}.")
    size = 6 if any(k in node for k in FRAME_KEYS[3:]) else least
    return [
        number(node, k, file=file, field=f"{key}.{k}", default=0.0) * (to_rad if j >= 3 else 1.0)
        for j, k in enumerate(FRAME_KEYS[:size])
    ]


def _urdf_source(node, file: str) -> dict | None:
    """Where an imported robot came from (``planecal import-urdf`` writes it; export reads it)."""
    if node is None:
        return None
    check_keys(node, URDF_KEYS, file=file, field_prefix="urdf.")
    probe = node.get("probe", [0.0, 0.0, 0.0])
    if not isinstance(probe, list) or len(probe) != 3:
        raise InputError(
            "expected [x, y, z] in metres", file=file, line=line_of(node), field="urdf.probe"
        )
    source = {
        k: expect_text(node[k], field=f"urdf.{k}", file=file, line=line_of(node))
        for k in ("file", "base_link", "tip_link")
        if node.get(k) is not None
    }
    if set(source) != URDF_KEYS - {"probe", "kinematics"}:
        raise InputError(
            "needs file, base_link and tip_link", file=file, line=line_of(node), field="urdf"
        )
    source["probe"] = [
        number(dict(enumerate(probe)), k, file=file, field=f"urdf.probe[{k}]") for k in range(3)
    ]
    digests = node.get("kinematics")
    if digests is not None:
        source["kinematics"] = _kinematics(digests, file)
    return source


def _kinematics(node, file: str) -> dict[str, str]:
    """The chain's joint name -> kinematic digest mapping import-urdf recorded (an export checks
    the URDF it is given against it)."""
    items = {k: v for k, v in node.items() if k != LINE_KEY} if isinstance(node, dict) else None
    if not items or not all(isinstance(v, str) for v in items.values()):
        raise InputError(
            "expected a mapping of joint names to digests, as import-urdf writes it",
            file=file,
            line=line_of(node),
            field="urdf.kinematics",
        )
    return {str(k): v for k, v in items.items()}


def robot_to_dict(robot: Robot) -> dict:
    """The robot.yaml mapping."""
    from_rad = 1.0 / ANGLE_UNITS[robot.angle_unit]
    links = []
    for i in range(robot.n_joints):
        row = {"joint": robot.joint_names[i]} if robot.joint_names else {}
        if robot.is_prismatic[i]:
            row["type"] = "prismatic"
        row |= {
            "a": float(robot.a[i]),
            "d": float(robot.d[i]),
            "alpha": float(robot.alpha[i] * from_rad),
            "theta": float(robot.theta[i] * from_rad),
        }
        if robot.has_beta[i]:
            row["beta"] = float(robot.beta[i] * from_rad)
        if robot.joint_limits is not None:
            scale = 1.0 if robot.is_prismatic[i] else from_rad
            row["limits"] = [float(v * scale) for v in robot.joint_limits[i]]
        if robot.masses is not None:
            row["mass"] = float(robot.masses.mass[i])
            row["com"] = [float(v) for v in robot.masses.com[i]]
            if robot.is_compliant[i]:
                row["compliance"] = float(robot.compliance[i])
        links.append(row)
    data = {
        "name": robot.name,
        "convention": robot.convention,
        "length_unit": robot.length_unit,
        "angle_unit": robot.angle_unit,
    }
    if robot.base is not None:
        data["base"] = _frame_dict(robot.base, from_rad)
    data["links"] = links
    if robot.tool is not None:
        data["tool"] = _frame_dict(robot.tool, from_rad)
    if robot.masses is not None:
        if robot.masses.payload:
            data["payload"] = float(robot.masses.payload)
        if not np.array_equal(robot.masses.gravity, DOWN):
            data["gravity"] = [float(v) for v in robot.masses.gravity]
    if robot.urdf is not None:
        data["urdf"] = dict(robot.urdf)
    if robot.prior:
        data["prior"] = {
            k: v * class_factor(k, to_mm=1.0, to_rad=from_rad) for k, v in robot.prior.items()
        }
    return data


def _frame_dict(values, from_rad: float) -> dict:
    return {
        k: float(v * (from_rad if j >= 3 else 1.0))
        for j, (k, v) in enumerate(zip(FRAME_KEYS, values))
    }


class _FlowLinksRepresenter:
    """Writes each link (and limits) on one line, like the files users write by hand."""

    def represent_dict(self, data):
        flow = "a" in data or set(data) <= set(FRAME_KEYS) or set(data) <= set(PriorScales.CLASSES)
        return self.represent_mapping("tag:yaml.org,2002:map", data.items(), flow_style=flow)

    def represent_list(self, data):
        flow = all(isinstance(v, (int, float)) for v in data)
        return self.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


def _flow_links_dumper(base: type) -> type:
    """The robot file's dumper on ``base``: libyaml's emitter (``yaml.CSafeDumper``) writes the
    same YAML as the pure-Python one several times faster (it may fold a long escaped string at
    another place)."""
    dumper = type(f"FlowLinks{base.__name__}", (_FlowLinksRepresenter, base), {})
    dumper.add_representer(dict, _FlowLinksRepresenter.represent_dict)
    dumper.add_representer(list, _FlowLinksRepresenter.represent_list)
    return dumper


_FlowLinks = _flow_links_dumper(getattr(yaml, "CSafeDumper", yaml.SafeDumper))


def save_robot(
    robot: Robot,
    path,
    plausibility: list[str] | None = None,
    provenance: dict | None = None,
    prediction: dict | None = None,
) -> None:
    """Write ``robot.yaml`` in the robot's own convention and units (floats are kept exactly),
    atomically: the file appears complete or not at all.

    Parameters
    ----------
    robot : Robot
        The robot to write.
    path : str or Path
        The file.
    plausibility : list of str, optional
        The checks a result written anyway failed, noted at the top level.
    provenance : dict, optional
        Version, date, command line, input hashes and fit summary, written last.
    prediction : dict, optional
        What predicts new touches (a calibration's noise, planes and covariance), written
        before the provenance; :func:`load_robot` ignores it.

    Returns
    -------
    None

    Raises
    ------
    OSError
        The file cannot be written.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> import numpy as np
    >>> import planecal
    >>> robot = planecal.load_robot("puma560-paper")
    >>> path = Path(tempfile.mkdtemp()) / "robot.yaml"
    >>> planecal.save_robot(robot, path)
    >>> bool(np.array_equal(planecal.load_robot(path).parameters, robot.parameters))
    True
    """
    data = robot_to_dict(robot)
    if plausibility:
        data["plausibility"] = {
            "status": "implausible: written although it failed these plausibility checks",
            "failed": plausibility,
        }
    if prediction:
        data["prediction"] = prediction
    if provenance:
        data["provenance"] = {k: v for k, v in provenance.items() if k != LINE_KEY}
    write_atomically(path, yaml.dump(data, Dumper=_FlowLinks, sort_keys=False, width=200))
