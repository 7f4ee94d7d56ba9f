"""Robot files (``robot.yaml``, DESIGN §5) and the built-in robots."""

from __future__ import annotations

from pathlib import Path

import yaml

from .checks import expect_choice, expect_number, expect_text
from .errors import InputError
from .files import ANGLE_UNITS, write_atomically
from .kinematics import CONVENTIONS, LINK_FIELDS, Robot, make_robot
from .priors import PriorScales
from .yamlio import check_keys, line_of, number, read_yaml

BUILTIN_DIR = Path(__file__).parent / "robot_files"
TOP_KEYS = {"name", "convention", "length_unit", "angle_unit", "links", "tool", "prior", "plausibility"}
LINK_KEYS = {*LINK_FIELDS, "beta", "limits"}


def builtin_robots() -> list[str]:
    return sorted(p.stem for p in BUILTIN_DIR.glob("*.yaml"))


def load_robot(source) -> Robot:
    """Load a robot from a ``robot.yaml`` path or a built-in name (see :func:`builtin_robots`)."""
    path = Path(source)
    if not path.exists() and str(source) in builtin_robots():
        path = BUILTIN_DIR / f"{source}.yaml"
    if not path.exists():
        raise InputError(f"no such robot file or built-in robot (built-in: {', '.join(builtin_robots())})",
                         file=str(source))
    return parse_robot(read_yaml(path), file=str(path))


def parse_robot(data: dict, *, file: str) -> Robot:
    check_keys(data, TOP_KEYS, file=file, field_prefix="")
    convention = expect_choice(data.get("convention", "dh"), CONVENTIONS, field="convention", file=file,
                               line=line_of(data))
    angle_unit = expect_choice(data.get("angle_unit", "rad"), ANGLE_UNITS, field="angle_unit", file=file)
    to_rad = ANGLE_UNITS[angle_unit]
    links = data.get("links")
    if not isinstance(links, list) or not links:
        raise InputError("expected a non-empty list of links", file=file, field="links")
    rows, limits = [], []
    for i, link in enumerate(links):
        where = f"links[{i}]."
        if not isinstance(link, dict):
            raise InputError("expected a mapping {a, d, alpha, theta}", file=file, field=where[:-1])
        check_keys(link, LINK_KEYS, file=file, field_prefix=where)
        row = {f: number(link, f, file=file, field=where + f, default=0.0 if f == "theta" else None)
               for f in LINK_FIELDS}
        row["alpha"] *= to_rad
        row["theta"] *= to_rad
        if link.get("beta") is not None:
            row["beta"] = number(link, "beta", file=file, field=where + "beta") * to_rad
        rows.append(row)
        lim = link.get("limits")
        if lim is not None:
            if not isinstance(lim, list) or len(lim) != 2:
                raise InputError("limits must be [lower, upper] with lower < upper", file=file,
                                 line=line_of(link), field=where + "limits")
            lower, upper = (expect_number(v, field=f"{where}limits[{k}]", file=file, line=line_of(link))
                            for k, v in enumerate(lim))
            if lower >= upper:
                raise InputError(f"limits must be [lower, upper] with lower < upper, got {lim!r}", file=file,
                                 line=line_of(link), field=where + "limits")
            limits.append([lower * to_rad, upper * to_rad])
    if limits and len(limits) != len(rows):
        raise InputError("give limits for every link or for none", file=file, field="links")
    tool = None
    if data.get("tool") is not None:
        node = data["tool"]
        if not isinstance(node, dict):
            raise InputError("expected a mapping {x, y, z}", file=file, field="tool")
        check_keys(node, {"x", "y", "z"}, file=file, field_prefix="tool.")
        tool = [number(node, k, file=file, field=f"tool.{k}", default=0.0) for k in "xyz"]
    if not any(row[f] for row in rows for f in ("a", "d")) and not any(tool or ()):
        raise InputError("every link length (a, d) and the tool offset are 0: the tip never leaves the base "
                         "origin, so touches cannot constrain anything", file=file, field="links")
    name = expect_text(data.get("name", Path(file).stem), field="name", file=file, line=line_of(data))
    length_unit = expect_text(data.get("length_unit", "mm"), field="length_unit", file=file, line=line_of(data))
    return make_robot(name, convention, rows, tool=tool, joint_limits=limits or None, length_unit=length_unit,
                      angle_unit=angle_unit, prior=parse_prior(data.get("prior"), to_rad, file=file))


def parse_prior(node, to_rad: float, *, file: str) -> dict[str, float] | None:
    """The ``prior: {length, angle, tool}`` mapping (positive numbers in the file's units), angles
    in rad; None where absent.  The ``plausibility:`` note of a result written with
    --accept-implausible is read and ignored."""
    if node is None:
        return None
    check_keys(node, PriorScales.CLASSES, file=file, field_prefix="prior.")
    values = {k: v for k, v in node.items() if k in PriorScales.CLASSES}
    PriorScales().updated(values, file=file, line=line_of(node))
    return {k: float(v) * (to_rad if k == "angle" else 1.0) for k, v in values.items()}


def robot_to_dict(robot: Robot) -> dict:
    from_rad = 1.0 / ANGLE_UNITS[robot.angle_unit]
    links = []
    for i in range(robot.n_joints):
        row = {"a": float(robot.a[i]), "d": float(robot.d[i]),
               "alpha": float(robot.alpha[i] * from_rad), "theta": float(robot.theta[i] * from_rad)}
        if robot.has_beta[i]:
            row["beta"] = float(robot.beta[i] * from_rad)
        if robot.joint_limits is not None:
            row["limits"] = [float(v * from_rad) for v in robot.joint_limits[i]]
        links.append(row)
    data = {"name": robot.name, "convention": robot.convention, "length_unit": robot.length_unit,
            "angle_unit": robot.angle_unit, "links": links}
    if robot.tool is not None:
        data["tool"] = dict(zip("xyz", map(float, robot.tool)))
    if robot.prior:
        data["prior"] = {k: v * (from_rad if k == "angle" else 1.0) for k, v in robot.prior.items()}
    return data


class _FlowLinks(yaml.SafeDumper):
    """Writes each link (and limits) on one line, like the files users write by hand."""

    def represent_dict(self, data):
        flow = "a" in data or set(data) == {"x", "y", "z"} or set(data) <= set(PriorScales.CLASSES)
        return self.represent_mapping("tag:yaml.org,2002:map", data.items(), flow_style=flow)

    def represent_list(self, data):
        flow = all(isinstance(v, (int, float)) for v in data)
        return self.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_FlowLinks.add_representer(dict, _FlowLinks.represent_dict)
_FlowLinks.add_representer(list, _FlowLinks.represent_list)


def save_robot(robot: Robot, path, plausibility: list[str] | None = None) -> None:
    """Write ``robot.yaml`` in the robot's own convention and units (floats are kept exactly);
    ``plausibility``: the checks a result written anyway failed, noted at the top level."""
    data = robot_to_dict(robot)
    if plausibility:
        data["plausibility"] = {"status": "implausible, written with --accept-implausible", "failed": plausibility}
    write_atomically(path, yaml.dump(data, Dumper=_FlowLinks, sort_keys=False, width=200))
