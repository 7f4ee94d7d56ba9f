"""What a user brings besides the robot: ``planes.yaml`` and ``touches.csv`` (DESIGN §5)."""

from __future__ import annotations

import csv
import functools
import io
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import yaml

from .chain import Readings
from .checks import MAX_MAGNITUDE, as_float, expect_choice, expect_number, expect_text, shown
from .errors import InputError
from .fastcsv import read_clean
from .files import ANGLE_UNITS, read_text, write_atomically
from .yamlio import check_keys, line_of, number, read_yaml

MIN_TOUCHES_PER_PLANE = 3
MARKER_COLUMN = "marker"  # the touches file's column naming the contact a touch samples
PARALLEL_TOLERANCE = 1e-6
UNIT_COMMENT = re.compile(
    r"#\s*angle_unit\s*[:=]\s*([A-Za-z]+)"
)  # '# angle_unit: deg' above the header


@dataclass(frozen=True)
class PlaneSpec:
    """What is known about one plane ``n . x = offset``: a unit normal and/or an offset, or
    neither."""

    label: str
    normal: np.ndarray | None = None
    offset: float | None = None


@dataclass(frozen=True)
class Gauge:
    """A known distance between parallel planes: ``offset(second) = offset(first) + distance``,
    both measured along the first plane's normal."""

    first: str
    second: str
    distance: float


@dataclass(frozen=True)
class PlaneSet:
    planes: dict[str, PlaneSpec]
    gauges: list[Gauge] = field(default_factory=list)
    source: str = "the planes file"

    @property
    def labels(self) -> list[str]:
        return list(self.planes)

    @classmethod
    def unposed(cls, labels, source: str = "the planes file") -> PlaneSet:
        """The planes ``labels`` with nothing known of them: every normal and offset to be
        fitted."""
        return cls({label: PlaneSpec(label) for label in labels}, source=source)

    @property
    def sets_scale(self) -> bool:
        """Whether the file gives a fit a length: a gauge or a known offset."""
        return bool(self.gauges) or any(spec.offset is not None for spec in self.planes.values())

    def __repr__(self) -> str:
        """One line per plane (its normal and offset, or that they are to be fitted) and gauge."""
        from .formatting import format_number

        def vector(v) -> str:
            return "[" + ", ".join(format_number(float(c)) for c in v) + "]"

        width = max(map(len, self.planes), default=0)
        lines = [
            f"PlaneSet: {len(self.planes)} plane{'s' * (len(self.planes) != 1)}, "
            f"{len(self.gauges)} gauge{'s' * (len(self.gauges) != 1)}"
            + ("" if self.source == "the planes file" else f" (from {self.source})")
        ]
        for label, spec in self.planes.items():
            normal = "unknown" if spec.normal is None else vector(spec.normal)
            offset = "unknown" if spec.offset is None else format_number(float(spec.offset))
            lines.append(f"  {label.ljust(width)}  normal {normal}, offset {offset}")
        lines += [
            f"  gauge {g.first} -> {g.second}: distance {format_number(float(g.distance))}"
            for g in self.gauges
        ]
        return "\n".join(lines)


@dataclass(frozen=True)
class TouchSet:
    """Joint readings (m, n) in radians and the plane label of each touch, in recording order
    (both read-only: :attr:`readings` carries the readings' cos and sin, :attr:`rows_of` each
    label's rows); ``markers``: where several touches are samples of one contact, the contact of
    each (:mod:`.contacts` combines them), else None."""

    labels: np.ndarray
    q: np.ndarray
    source: str = "<memory>"
    lines: np.ndarray | None = None
    markers: np.ndarray | None = None

    def __post_init__(self):
        # the set's own read-only copies, so that what is computed from them once stays theirs
        # even where the caller goes on to change the arrays it gave (a view would follow them)
        for name, dtype in (("q", float), ("labels", None), ("markers", str)):
            if name == "markers" and self.markers is None:
                continue
            own = np.array(getattr(self, name), dtype=dtype)
            own.flags.writeable = False
            object.__setattr__(self, name, own)

    def __len__(self) -> int:
        return len(self.labels)

    @functools.cached_property
    def readings(self) -> Readings:
        """The readings with their cos and sin, computed once for every kinematics pass over these
        touches (a calibration makes a dozen, at different parameters)."""
        return Readings.with_trig(self.q)

    def subset(self, index) -> TouchSet:
        """The touches ``index`` (integers or a mask), with their readings' cos and sin where
        these are computed; the indexed arrays are fresh, so the part takes them uncopied."""
        index = np.asarray(index)
        part = object.__new__(TouchSet)
        for name, value in (
            ("labels", self.labels[index]),
            ("q", self.q[index]),
            ("source", self.source),
            ("lines", None if self.lines is None else self.lines[index]),
            ("markers", None if self.markers is None else self.markers[index]),
        ):
            if name in ("labels", "q", "markers") and value is not None:
                value.flags.writeable = False
            object.__setattr__(part, name, value)
        if "readings" in self.__dict__:  # already computed: take the subset's rather than recompute
            part.__dict__["readings"] = Readings(
                part.q, self.readings.cos[:, index], self.readings.sin[:, index]
            )
        return part

    @staticmethod
    def carry_readings(touch_sets: Sequence[TouchSet]) -> None:
        """:attr:`readings` of each of ``touch_sets`` not yet computed, their cos and sin in one
        call (:meth:`~planecal.models.chain.Readings.many`)."""
        pending = list({id(t): t for t in touch_sets if "readings" not in t.__dict__}.values())
        for t, readings in zip(pending, Readings.many([t.q for t in pending])):
            t.__dict__["readings"] = readings

    def indices_of(self, label: str) -> np.ndarray:
        return np.flatnonzero(self.labels == label)

    @functools.cached_property
    def rows_of(self) -> dict[str, np.ndarray]:
        """The touch indices (read-only) of each plane label, labels in order of first touch:
        found once (every problem, plane fit and check on these touches asks)."""
        names, first, group = np.unique(self.labels, return_index=True, return_inverse=True)
        rows = {}
        for k in np.argsort(first):
            rows[str(names[k])] = index = np.flatnonzero(group == k)
            index.flags.writeable = False
        return rows

    @property
    def plane_labels(self) -> list[str]:
        """The planes touched, in order of first touch."""
        return list(self.rows_of)

    def __repr__(self) -> str:
        """The counts, not the arrays: touches, joints, touches per plane and the source."""
        rows = self.rows_of
        counts = ", ".join(f"{label} {len(index)}" for label, index in rows.items())
        joints = self.q.shape[1] if self.q.ndim == 2 else 0
        return (
            f"TouchSet({len(self)} touches of {joints} joints on plane{'s' * (len(rows) != 1)} "
            f"{counts or '-'}; from {self.source})"
        )


def normal_and_length(values, *, file, line, field_name) -> tuple[np.ndarray, float]:
    """The unit normal along ``values`` (three finite numbers, not all zero, of any magnitude)
    and the length of ``values``, computed without overflow or underflow."""
    numbers = (
        [v for v in values if as_float(v, bound=math.inf) is not None]
        if isinstance(values, list)
        else []
    )
    if len(numbers) != 3 or len(values) != 3 or not any(numbers):
        raise InputError(
            f"normal must be three finite numbers, not all zero; got {shown(values)}",
            file=file,
            line=line,
            field=field_name,
        )
    arr = np.array([float(v) for v in numbers])
    largest = np.abs(arr).max()
    scaled = arr / largest
    length = float(np.linalg.norm(scaled))
    return scaled / length, largest * length


def load_planes(path) -> PlaneSet:
    """Read ``planes.yaml``: what is known of each plane, and the gauges between them.

    Each plane is ``normal . p = offset`` in the base frame (lengths in the robot's unit) and may
    give its ``normal`` (any length: the equation is scaled to a unit normal), its ``offset``,
    both or neither (an empty mapping: to be fitted); a gauge gives the distance between two
    parallel planes, ``offset(second) = offset(first) + distance``.

    Parameters
    ----------
    path : str or Path
        The YAML file.

    Returns
    -------
    PlaneSet
        ``planes`` ({label: PlaneSpec}) and ``gauges``.

    Raises
    ------
    InputError
        The file is missing, empty or malformed, a normal is zero or not three numbers, or a
        gauge names an unknown plane or non-parallel ones; the message names the file, line and
        field.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> import planecal
    >>> path = Path(tempfile.mkdtemp()) / "planes.yaml"
    >>> _ = path.write_text('''planes:
    ...   X: {normal: [2, 0, 0], offset: 1000}
    ...   Z: {normal: [0, 0, 1]}
    ...   Z2: {normal: [0, 0, 1]}
    ... gauges:
    ...   - {planes: [Z, Z2], distance: 200}
    ... ''')
    >>> planes = planecal.load_planes(path)
    >>> planes.planes["X"].normal.tolist(), planes.planes["X"].offset, planes.planes["Z"].offset
    ([1.0, 0.0, 0.0], 500.0, None)
    >>> planes.gauges[0].distance
    200.0
    """
    file = str(path)
    data = read_yaml(path)
    check_keys(data, {"planes", "gauges"}, file=file, field_prefix="")
    raw = data.get("planes")
    if not isinstance(raw, dict) or not [k for k in raw if k != "__line__"]:
        raise InputError("expected a non-empty mapping of plane labels", file=file, field="planes")
    planes = {}
    for label, node in raw.items():
        if label == "__line__":
            continue
        label = expect_text(str(label), field="planes", file=file, line=line_of(raw))
        where = f"planes.{label}"
        node = {} if node is None else node
        if not isinstance(node, dict):
            raise InputError("expected a mapping {normal, offset}", file=file, field=where)
        check_keys(node, {"normal", "offset"}, file=file, field_prefix=where + ".")
        normal = offset = None
        if node.get("normal") is not None:
            normal, length = normal_and_length(
                node["normal"], file=file, line=line_of(node), field_name=where + ".normal"
            )
        if node.get("offset") is not None:
            if normal is None:
                raise InputError(
                    "an offset needs a known normal",
                    file=file,
                    line=line_of(node),
                    field=where + ".offset",
                )
            offset = expect_number(
                float(number(node, "offset", file=file, field=where + ".offset") / length),
                field=where + ".offset",
                file=file,
                line=line_of(node),
            )
        planes[label] = PlaneSpec(label, normal, offset)
    gauges = []
    raw_gauges = data.get("gauges") or []
    if not isinstance(raw_gauges, list):
        raise InputError(
            f"expected a list of gauges, got {shown(raw_gauges)}",
            file=file,
            line=line_of(data),
            field="gauges",
        )
    for i, node in enumerate(raw_gauges):
        where = f"gauges[{i}]"
        if not isinstance(node, dict):
            raise InputError(
                "expected a mapping {planes: [A, B], distance}", file=file, field=where
            )
        check_keys(node, {"planes", "distance"}, file=file, field_prefix=where + ".")
        pair = node.get("planes")
        if not isinstance(pair, list) or len(pair) != 2 or str(pair[0]) == str(pair[1]):
            raise InputError(
                f"planes must name two different planes, got {shown(pair)}",
                file=file,
                line=line_of(node),
                field=where + ".planes",
            )
        for label in map(str, pair):
            if label not in planes:
                raise InputError(
                    f"plane {shown(label)} is not defined under planes",
                    file=file,
                    line=line_of(node),
                    field=where + ".planes",
                )
        first, second = planes[str(pair[0])], planes[str(pair[1])]
        if (
            first.normal is not None
            and second.normal is not None
            and np.linalg.norm(np.cross(first.normal, second.normal)) > PARALLEL_TOLERANCE
        ):
            raise InputError(
                f"gauge between planes {first.label!r} and {second.label!r} that are not parallel",
                file=file,
                line=line_of(node),
                field=where + ".planes",
            )
        distance = number(node, "distance", file=file, field=where + ".distance")
        if distance == 0:
            raise InputError(
                f"a gauge distance of 0 makes {first.label!r} and {second.label!r} one plane: give "
                "the distance measured between the two faces, or one label for both",
                file=file,
                line=line_of(node),
                field=where + ".distance",
            )
        gauges.append(Gauge(first.label, second.label, distance))
    return PlaneSet(planes, gauges, file)


def save_planes(planes: PlaneSet, path) -> None:
    data = {"planes": {}}
    for label, spec in planes.planes.items():
        node = {}
        if spec.normal is not None:
            node["normal"] = [float(v) for v in spec.normal]
        if spec.offset is not None:
            node["offset"] = float(spec.offset)
        data["planes"][label] = node
    if planes.gauges:
        data["gauges"] = [
            {"planes": [g.first, g.second], "distance": float(g.distance)} for g in planes.gauges
        ]
    write_atomically(path, yaml.safe_dump(data, sort_keys=False, default_flow_style=None))


@dataclass(frozen=True)
class JointColumns:
    """How a robot's joint readings appear in a CSV: by joint name (or positionally q1..qN),
    which are prismatic (lengths, never converted as angles), and the angle unit: ``unit`` the
    robot's default, ``override`` one the user gave (``--joint-unit``); a ``# angle_unit: deg``
    comment above the header declares the file's own, which must agree with an override."""

    n_joints: int
    unit: str = "rad"
    names: tuple[str, ...] | None = None
    prismatic: tuple[bool, ...] | None = None
    override: str | None = None

    @classmethod
    def of(cls, robot, override: str | None = None) -> JointColumns:
        return cls(
            robot.n_joints, robot.angle_unit, robot.joint_names, tuple(robot.is_prismatic), override
        )


def load_touches(
    path,
    robot=None,
    planes: PlaneSet | None = None,
    *,
    joint_unit: str | None = None,
    n_joints: int | None = None,
    angle_unit: str = "rad",
    columns: JointColumns | None = None,
    min_per_plane: int = MIN_TOUCHES_PER_PLANE,
) -> TouchSet:
    """Read ``touches.csv``: a plane label and the joint readings of each touch, validated.

    The header is ``plane,q1..qN`` or ``plane,<the robot's joint names>``, and a ``marker``
    column where touches repeat one contact (the samples of a contact share its marker and plane:
    :func:`.contacts.combine_samples`); other columns are ignored.  The joints are those of
    ``robot`` (its names, its prismatic joints read as lengths, angles in its ``angle_unit``), or,
    without a robot, ``n_joints`` positional ones in ``angle_unit`` (or exactly as ``columns``
    describes them).  A ``# angle_unit: deg`` comment
    above the header declares the file's own unit.

    Parameters
    ----------
    path : str or Path
        The CSV file.
    robot : Robot, optional
        The robot that recorded the touches; give it, or ``n_joints`` (or ``columns``).
    planes : PlaneSet, optional
        Where given, every plane label must be one of its planes.
    joint_unit : {"rad", "deg"}, optional
        The readings' angle unit where it is not the robot's (a declared unit must agree).
    n_joints : int, optional
        Without ``robot``: the number of joint columns, q1..qN.
    angle_unit : {"rad", "deg"}
        Without ``robot``: the readings' default angle unit.
    columns : JointColumns, optional
        Without ``robot``: the joint columns in full (names, prismatic joints, units).
    min_per_plane : int
        Touches needed on every plane (3 constrain a plane).

    Returns
    -------
    TouchSet
        The readings in radians (prismatic ones in the robot's length unit), with each touch's
        plane label, line in the file and marker (where the file has the column).

    Raises
    ------
    InputError
        The file is missing, empty or malformed, its header lacks a joint column, a reading is
        not a finite number, a label is not one of ``planes`` or a plane has too few touches;
        the message names the file, line and column.
    TypeError
        Neither ``robot`` nor ``n_joints``/``columns`` is given, or both are.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> import planecal
    >>> robot = planecal.load_robot("planar3")  # written in degrees
    >>> path = Path(tempfile.mkdtemp()) / "touches.csv"
    >>> _ = path.write_text("plane,q1,q2,q3\\n" + "X,10,20,30\\n" * 3)
    >>> touches = planecal.load_touches(path, robot)
    >>> touches
    TouchSet(3 touches of 3 joints on plane X 3; from .../touches.csv)
    >>> touches.q[0].round(4).tolist()  # in radians
    [0.1745, 0.3491, 0.5236]

    Without a robot, name the joint count (the readings are then angles in ``angle_unit``):

    >>> planecal.load_touches(path, n_joints=3, angle_unit="deg").q[0].round(4).tolist()
    [0.1745, 0.3491, 0.5236]
    >>> planecal.load_touches(path, robot, min_per_plane=4)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    planecal.models.errors.InputError: .../touches.csv...: plane 'X' has 3 touch(es)...
    """
    from .kinematics import Robot

    if robot is not None:
        if not isinstance(robot, Robot):
            raise TypeError(
                f"robot must be a Robot (planecal.load_robot reads one), got {type(robot).__name__}"
            )
        if n_joints is not None or columns is not None:
            raise TypeError("give robot, or n_joints or columns, not both")
        columns = JointColumns.of(robot, joint_unit)
    elif columns is None:
        if n_joints is None:
            raise TypeError("load_touches needs the robot, or n_joints or columns")
        columns = JointColumns(n_joints, angle_unit, override=joint_unit)
    elif n_joints is not None and n_joints != columns.n_joints:
        raise TypeError(f"n_joints={n_joints} but columns has {columns.n_joints} joints")
    return _read_joint_csv(
        path, columns, with_plane=True, planes=planes, min_per_plane=min_per_plane
    )[0]


def load_joints(
    path, *, n_joints: int, angle_unit: str = "rad", columns: JointColumns | None = None
) -> np.ndarray:
    """Read a ``q1..qN`` CSV of joint readings (for prediction) into radians."""
    return load_joint_table(path, columns or JointColumns(n_joints, angle_unit))[0]


def load_joint_table(path, columns: JointColumns) -> tuple[np.ndarray, list[str], list[list[str]]]:
    """Joint readings (radians, lengths as written), and the other columns' names and values
    row by row (a plane label, a marker), so that results can be matched to their rows."""
    q, _, extra_names, extra_rows = load_joint_records(path, columns)
    return q, extra_names, extra_rows


def load_joint_records(path, columns: JointColumns):
    """:func:`load_joint_table`'s readings, other columns' names and rows, with each row's line
    in the file (for messages that name it): ``(q, lines, names, rows)``."""
    touches, extra_names, extra_rows = _read_joint_csv(path, columns, with_plane=False)
    return touches.q, touches.lines, extra_names, extra_rows


def _declared_unit(comments: list[tuple[int, str]], columns: JointColumns, file: str) -> str:
    declared = [(line, m.group(1)) for line, text in comments if (m := UNIT_COMMENT.match(text))]
    for line, unit in declared:
        expect_choice(unit, ANGLE_UNITS, field="angle_unit", file=file, line=line)
        if columns.override and unit != columns.override:
            raise InputError(
                f"the file declares its angles in {unit} but `joint_unit` says {columns.override}",
                file=file,
                line=line,
                field="angle_unit",
            )
    return declared[-1][1] if declared else columns.override or columns.unit


def _joint_header(header: list[str], columns: JointColumns) -> list[str]:
    """The joint columns as the header names them: the robot's joint names if it has them and
    they are all there, else q1..qN."""
    if columns.names and all(name in header for name in columns.names):
        return list(columns.names)
    return [f"q{j + 1}" for j in range(columns.n_joints)]


def _read_joint_csv(path, columns: JointColumns, *, with_plane, planes=None, min_per_plane=0):
    file = str(path)
    n_joints = columns.n_joints
    prismatic = columns.prismatic or (False,) * n_joints
    fast = _read_clean_joints(path, columns, with_plane, np.array(prismatic))  # (no markers)
    if fast is not None:
        touches = TouchSet(*fast[:2], file, fast[2])
        if with_plane:
            _check_plane_labels(touches, planes, min_per_plane)
        return touches, [], []
    reader = csv.reader(
        io.StringIO(read_text(path), newline="")
    )  # a spreadsheet's byte-order mark is no column
    try:
        rows = [(reader.line_num, r) for r in reader if any(c.strip() for c in r)]
    except csv.Error as exc:  # e.g. a field past the csv module's 131 072 characters
        raise InputError(
            f"not a readable CSV row ({exc})", file=file, line=max(reader.line_num, 1)
        ) from None
    comments = [(line, ",".join(r).strip()) for line, r in rows if r[0].lstrip().startswith("#")]
    rows = [(line, r) for line, r in rows if not r[0].lstrip().startswith("#")]
    angle_unit = _declared_unit(comments, columns, file)
    if not rows:
        raise InputError("file is empty", file=file)
    header_line, header = rows[0]
    header = [h.strip() for h in header]
    joint_names = _joint_header(header, columns)
    needed = (["plane"] if with_plane else []) + joint_names
    missing = [h for h in needed if h not in header]
    extra_q = _extra_joints(header, n_joints)
    joints = f"the robot has {n_joints} joints" + (
        f" but the header has {', '.join(extra_q)}" if extra_q else ""
    )
    if missing:
        hint = f"; {joints}" if any(h != "plane" for h in missing) or extra_q else ""
        if columns.names:
            hint += f" (name them {', '.join(columns.names)} or q1..q{n_joints})"
        raise InputError(
            f"header lacks column(s) {', '.join(missing)}{hint}", file=file, line=header_line
        )
    if extra_q:
        raise InputError(joints, file=file, line=header_line)
    if len(rows) == 1:
        raise InputError("file has a header but no readings", file=file)
    col = {h: header.index(h) for h in needed}
    extra = [j for j, h in enumerate(header) if h not in col]
    marker = header.index(MARKER_COLUMN) if with_plane and MARKER_COLUMN in header else None
    markers = []
    to_rad = np.where(prismatic, 1.0, ANGLE_UNITS[angle_unit])
    labels, q, lines, extra_rows = [], np.empty((len(rows) - 1, n_joints)), [], []
    for k, (line, row) in enumerate(rows[1:]):
        if len(row) != len(header):
            raise InputError(
                f"expected {len(header)} columns as in the header, got {len(row)}",
                file=file,
                line=line,
            )
        for j, name in enumerate(joint_names):
            text = row[col[name]].strip()
            try:
                value = float(text)
            except ValueError:
                raise InputError(
                    f"not a number: {shown(text)}", file=file, line=line, field=name
                ) from None
            if not math.isfinite(value):
                raise InputError(f"reading is {value}", file=file, line=line, field=name)
            if abs(value) > MAX_MAGNITUDE:
                raise InputError(
                    f"reading {shown(text)} is larger in magnitude than {MAX_MAGNITUDE:g}",
                    file=file,
                    line=line,
                    field=name,
                )
            q[k, j] = value * to_rad[j]
        if with_plane:
            labels.append(row[col["plane"]].strip())
        if marker is not None:
            markers.append(_marker(row[marker], file, line))
        lines.append(line)
        extra_rows.append([row[j] for j in extra])
    touches = TouchSet(
        np.array(labels if with_plane else [""] * len(q)),
        q,
        file,
        np.array(lines),
        None if marker is None else np.array(markers, dtype=str),
    )
    if with_plane:
        _check_plane_labels(touches, planes, min_per_plane)
    return touches, [header[j] for j in extra], extra_rows


def _marker(text: str, file: str, line: int) -> str:
    """A touch's marker: the contact it samples (any text but an empty one)."""
    marker = text.strip()
    if not marker:
        raise InputError(
            "empty marker: give every touch of a file with a marker column the marker of its "
            "contact (samples of one contact share it)",
            file=file,
            line=line,
            field=MARKER_COLUMN,
        )
    return marker


def _read_clean_joints(path, columns: JointColumns, with_plane: bool, prismatic: np.ndarray):
    """(labels, q in radians, lines) by the vectorised reader when the file is clean, its header
    on line 1 names the joints as :func:`_joint_header` would and it has no other columns that
    must be kept (a joints file's, copied by predict; a touches file's markers); else None."""
    positional = [f"q{j + 1}" for j in range(columns.n_joints)]
    for joint_names in ([list(columns.names)] if columns.names else []) + [positional]:
        needed = (["plane"] if with_plane else []) + joint_names
        clean = read_clean(path, needed, "plane" if with_plane else None, MAX_MAGNITUDE)
        if clean is None:
            continue
        header, labels, q, lines = clean
        if (
            _extra_joints(header, columns.n_joints)
            or (not with_plane and len(header) != len(needed))
            or (with_plane and MARKER_COLUMN in header)
        ):
            return None
        to_rad = np.where(prismatic, 1.0, ANGLE_UNITS[columns.override or columns.unit])
        return labels if with_plane else np.full(len(q), ""), q * to_rad, lines
    return None


def _extra_joints(header: list[str], n_joints: int) -> list[str]:
    """Joint columns of the header beyond the robot's joints."""
    return [h for h in header if re.fullmatch(r"q[0-9]{1,9}", h) and int(h[1:]) > n_joints]


def _write_joint_csv(path, q, angle_unit, labels=None, columns=None, prismatic=None) -> None:
    """``[plane,]q1..qN`` (or the joint names in ``columns``), angles in ``angle_unit``."""
    from_rad = np.where(
        prismatic if prismatic is not None else False, 1.0, 1.0 / ANGLE_UNITS[angle_unit]
    )
    header = list(columns) if columns else [f"q{j + 1}" for j in range(q.shape[1])]
    rows = [[repr(float(v)) for v in row] for row in q * from_rad]
    if labels is not None:
        header, rows = ["plane"] + header, [[str(label)] + row for label, row in zip(labels, rows)]
    write_atomically(path, "\n".join(",".join(r) for r in [header] + rows) + "\n")


def _check_plane_labels(touches: TouchSet, planes: PlaneSet | None, min_per_plane: int) -> None:
    """Every label defined in the planes file (checked first, so a mistyped label is reported as
    such) and enough touches on every plane."""
    order = touches.rows_of  # in order of appearance
    for label in order if planes is not None else ():
        if label not in planes.planes:
            rows = order[label]
            raise InputError(
                f"plane {label!r} ({len(rows)} touch(es), first here) is not defined in "
                f"{planes.source} (defined: {', '.join(planes.labels)}): add it under 'planes:' "
                "there or correct the label",
                file=touches.source,
                line=int(touches.lines[rows[0]]),
                field="plane",
            )
    for label, rows in order.items():
        if len(rows) < min_per_plane:
            raise InputError(
                f"plane {label!r} has {len(rows)} touch(es); at least {min_per_plane} are needed "
                "to constrain a plane: record more on it or remove its touches",
                file=touches.source,
                line=int(touches.lines[rows[-1]]),
                field="plane",
            )


def save_touches(touches: TouchSet, path, *, angle_unit: str = "rad", robot=None) -> None:
    """Write ``touches.csv`` (``plane,q1..qN``, or ``robot``'s joint names, its prismatic
    readings as lengths) with angles in ``angle_unit``."""
    _write_joint_csv(path, touches.q, angle_unit, touches.labels, *_robot_columns(robot))


def save_joints(q, path, *, angle_unit: str = "rad", robot=None) -> None:
    """Write a ``q1..qN`` CSV of joint readings with angles in ``angle_unit`` (see save_touches)."""
    _write_joint_csv(path, np.atleast_2d(q), angle_unit, None, *_robot_columns(robot))


def _robot_columns(robot):
    return (None, None) if robot is None else (robot.joint_names, robot.is_prismatic)


def load_inputs(robot_path, touches_path, planes_path, joint_unit: str | None = None):
    """The three files a user brings, loaded and cross-checked: (robot, planes, touches);
    ``joint_unit``: the touches' angle unit where the user gave one (default the robot's)."""
    from .robots import load_robot

    robot = load_robot(robot_path)
    planes = load_planes(planes_path)
    touches = load_touches(touches_path, robot, planes, joint_unit=joint_unit)
    return robot, planes, touches
