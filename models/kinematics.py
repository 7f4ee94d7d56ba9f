"""Serial-robot kinematics: standard and modified DH, revolute and prismatic joints, Hayati's
beta, a tool offset or full tool frame, an optional base transform.

A robot's geometry is one flat parameter vector with one name per entry (``a1, d1, alpha1,
theta1, [beta1], ..., [tool_x, tool_y, tool_z, [tool_roll, tool_pitch, tool_yaw]],
[base_x, base_y, base_z, base_roll, base_pitch, base_yaw]``).  On numpy arrays (vectorised over
configurations) the chain runs as elementary steps (:mod:`.chain`): forward kinematics, the
analytic identification Jacobian :func:`tip_jacobian` and the joint Jacobian; on torch tensors and
CasADi symbols it runs forward on rotation-matrix columns (:func:`generic_tip`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace
from types import SimpleNamespace

import numpy as np

from .chain import (
    FAST_CHUNK,
    Chain,
    Readings,
    is_zero,
    jacobian_along_into,
    jacobian_into,
    joint_jacobian_into,
    tips_into,
)
from .compliance import COMPLIANCE_UNIT, MassModel, gravity_torques, reference_torque

CONVENTIONS = ("dh", "mdh")
LINK_FIELDS = ("a", "d", "alpha", "theta")
LENGTH_FIELDS = ("a", "d")
TOOL_NAMES = ("tool_x", "tool_y", "tool_z")
TOOL_ROTATION_NAMES = ("tool_roll", "tool_pitch", "tool_yaw")
BASE_NAMES = ("base_x", "base_y", "base_z", "base_roll", "base_pitch", "base_yaw")
LENGTH_NAMES = frozenset(TOOL_NAMES + BASE_NAMES[:3])
JOINT_TYPES = ("revolute", "prismatic")
COMPLIANCE_PREFIX = "c"  # c<i>: joint i's compliance, rad per N m


@dataclass(frozen=True)
class Robot:
    """A serial robot with revolute and prismatic joints.

    Angles are stored in radians whatever the file's unit; ``angle_unit`` only records how the
    robot is written back.  ``beta`` holds NaN for links without a Hayati parameter.
    Standard DH link transform: Rz(theta+q) Tz(d) Tx(a) Rx(alpha) [Ry(beta)];
    modified DH (Craig): Rx(alpha) Tx(a) [Ry(beta)] Rz(theta+q) Tz(d); a prismatic joint's
    reading adds to d instead of theta.  ``base`` (x, y, z, roll, pitch, yaw; URDF's rpy) places
    frame 0 in the reference frame; ``tool`` (x, y, z[, roll, pitch, yaw]) is the tool frame in
    the last frame, its origin the probe tip.  ``joint_names`` name the joint-reading columns;
    ``urdf`` records where an imported robot came from (its file, links and probe point).

    Examples
    --------
    >>> import planecal
    >>> planecal.load_robot("planar3")
    Robot 'planar3': 3 joints (RRR), standard DH (dh), lengths in mm, angles in rad (written in deg)
      link  a [mm]  d [mm]  alpha [rad]  theta [rad]
      1        400       0            0            0
      2        300       0            0            0
      3        150       0            0            0
    """

    name: str
    convention: str
    a: np.ndarray
    d: np.ndarray
    alpha: np.ndarray
    theta: np.ndarray
    beta: np.ndarray
    tool: np.ndarray | None = None
    joint_limits: np.ndarray | None = None
    length_unit: str = "mm"
    angle_unit: str = "rad"
    joint_types: tuple[str, ...] | None = None
    joint_names: tuple[str, ...] | None = None
    base: np.ndarray | None = None
    urdf: dict | None = None
    prior: dict[str, float] | None = (
        None  # the file's per-class prior scales (its length unit, rad)
    )
    masses: MassModel | None = None
    compliance: np.ndarray | None = None  # rad per N m per joint, NaN where not modelled

    @property
    def n_joints(self) -> int:
        return len(self.a)

    @property
    def is_prismatic(self) -> np.ndarray:
        if self.joint_types is None:
            return np.zeros(self.n_joints, dtype=bool)
        return np.array([t == "prismatic" for t in self.joint_types])

    @property
    def columns(self) -> list[str]:
        """The joint-reading column names: the joint names, or q1..qN."""
        return (
            list(self.joint_names)
            if self.joint_names
            else [f"q{j + 1}" for j in range(self.n_joints)]
        )

    @property
    def joint_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) joint readings: the file's limits, or a full turn where none are given."""
        if self.joint_limits is None:
            return np.full(self.n_joints, -np.pi), np.full(self.n_joints, np.pi)
        return self.joint_limits[:, 0], self.joint_limits[:, 1]

    @property
    def has_beta(self) -> np.ndarray:
        return ~np.isnan(self.beta)

    @property
    def is_compliant(self) -> np.ndarray:
        """Per joint, whether its compliance is a parameter (``c<i>``, rad per N m)."""
        if self.compliance is None:
            return np.zeros(self.n_joints, dtype=bool)
        return ~np.isnan(self.compliance)

    @property
    def is_compliance(self) -> np.ndarray:
        """Boolean mask over :attr:`parameter_names`: True for a compliance (rad per N m)."""
        mask = np.zeros(len(self.parameter_names), dtype=bool)
        mask[self.compliance_index()] = True
        return mask

    @property
    def is_angle(self) -> np.ndarray:
        """Boolean mask over :attr:`parameter_names`: True for angles (rad), neither a length nor
        a compliance."""
        return ~(self.is_length | self.is_compliance)

    def unit_of(self, index: int) -> str:
        """The unit parameter ``index`` is written in: the length unit, the angle unit, or a
        compliance's rad per N m."""
        if self.is_compliance[index]:
            return COMPLIANCE_UNIT
        return self.length_unit if self.is_length[index] else self.angle_unit

    def compliance_index(self) -> np.ndarray:
        """Indices of the compliance parameters in the flat vector (they come last), one per
        compliant joint in joint order."""
        count, total = int(self.is_compliant.sum()), len(self._layout_facts()[0])
        return np.arange(total - count, total)

    def compliance_slots(self) -> list[tuple[int, int, int]]:
        """Per compliant joint (0-based, in order): the joint, its compliance's index and its
        theta's index in the flat vector (a deflection enters as theta does)."""
        layout = self.layout()
        return [
            (int(j), int(k), layout[j]["theta"])
            for j, k in zip(np.flatnonzero(self.is_compliant), self.compliance_index())
        ]

    def with_compliance(self, joints, masses: MassModel | None = None) -> Robot:
        """A copy of this robot with the compliance of ``joints`` (1-based) a parameter (its
        value kept where it was one already, else 0) and the others not modelled; ``masses``
        replaces the mass model."""
        masses = self.masses if masses is None else masses
        if masses is None:
            raise ValueError("joint compliance needs the links' masses (a mass model)")
        values, known = np.full(self.n_joints, np.nan), self.is_compliant
        for j in joints:
            values[j - 1] = self.compliance[j - 1] if known[j - 1] else 0.0
        if (self.is_prismatic & ~np.isnan(values)).any():
            raise ValueError("compliance is modelled on revolute joints only")
        return replace(self, masses=masses, compliance=None if np.isnan(values).all() else values)

    @property
    def parameter_names(self) -> list[str]:
        return list(self._layout_facts()[0])

    @property
    def parameters(self) -> np.ndarray:
        values, has_beta = [], self.has_beta
        for i in range(self.n_joints):
            values += [self.a[i], self.d[i], self.alpha[i], self.theta[i]]
            if has_beta[i]:
                values.append(self.beta[i])
        for extra in (self.tool, self.base):
            if extra is not None:
                values += list(extra)
        values += list(self.compliance[self.is_compliant]) if self.compliance is not None else []
        return np.array(values, dtype=float)

    @property
    def is_length(self) -> np.ndarray:
        """Boolean mask over :attr:`parameter_names`: True for lengths, False for angles."""
        return self._layout_facts()[1].copy()

    def tip_motion_per_unit(self) -> np.ndarray:
        """Per parameter, about how far one unit of it moves the tip (the length unit): 1 for a
        length, the reach for an angle, the reach times the joint's reference torque
        (:func:`.compliance.reference_torque`) for a compliance."""
        motion = np.where(self.is_length, 1.0, self.reach)
        if self.compliance is not None:
            motion[self.compliance_index()] = self.reach * reference_torque(self)[self.is_compliant]
        return motion

    @property
    def reach(self) -> float:
        """Characteristic length: sum of all link lengths and the tool offset (the base placement,
        which moves no tip relative to another, is not counted)."""
        return float(np.abs(self.parameters[self._layout_facts()[2]]).sum())

    def _layout_facts(self) -> tuple:
        """The parameter names, the length mask and the mask of reach's lengths, per structure."""
        return _parameter_layout(
            self.n_joints,
            tuple(self.has_beta.tolist()),
            None if self.tool is None else len(self.tool),
            self.base is not None,
            tuple(np.flatnonzero(self.is_compliant).tolist()),
        )

    def with_parameters(self, values) -> Robot:
        """A copy of this robot with the flat parameter vector replaced."""
        values = np.asarray(values, dtype=float)
        if values.shape != (len(self.parameter_names),):
            raise ValueError(f"expected {len(self.parameter_names)} parameters, got {values.shape}")
        fields = {f: getattr(self, f).copy() for f in (*LINK_FIELDS, "beta")}
        k = 0
        for i in range(self.n_joints):
            for f in LINK_FIELDS:
                fields[f][i] = values[k]
                k += 1
            if self.has_beta[i]:
                fields["beta"][i] = values[k]
                k += 1
        tool = base = None
        if self.tool is not None:
            tool, k = values[k : k + len(self.tool)].copy(), k + len(self.tool)
        if self.base is not None:
            base, k = values[k : k + 6].copy(), k + 6
        compliance = None
        if self.compliance is not None:
            compliance = self.compliance.copy()
            compliance[self.is_compliant] = values[k:]
        return replace(self, tool=tool, base=base, compliance=compliance, **fields)

    def layout(self) -> list[dict]:
        """Per link, the index of each of its parameters in the flat vector (beta: None if
        absent)."""
        rows, k, has_beta = [], 0, self.has_beta
        for i in range(self.n_joints):
            row = {f: k + j for j, f in enumerate(LINK_FIELDS)}
            k += 4
            row["beta"] = k if has_beta[i] else None
            k += int(has_beta[i])
            rows.append(row)
        return rows

    def tool_index(self) -> int | None:
        """Index of tool_x in the flat vector (the tool's entries follow it)."""
        return self.base_index() - len(self.tool) if self.tool is not None else None

    def base_index(self) -> int:
        """Index of base_x in the flat vector (where it would be, if there is no base)."""
        return (
            len(self.parameter_names)
            - (6 if self.base is not None else 0)
            - int(self.is_compliant.sum())
        )

    def __repr__(self) -> str:
        """Its parameter table: one row per link (a, d in the length unit; alpha, theta, beta in
        rad, as stored; beta "-" where the link has none), then the tool and base, each value to
        six significant figures."""
        length = self.length_unit
        kinds = "".join("P" if p else "R" for p in self.is_prismatic)
        convention = {"dh": "standard DH", "mdh": "modified DH (Craig)"}.get(self.convention)
        head = (
            f"Robot {self.name!r}: {self.n_joints} joints ({kinds}), {convention} "
            f"({self.convention}), lengths in {length}, angles in rad "
            f"(written in {self.angle_unit})"
        )
        columns = [f"a [{length}]", f"d [{length}]", "alpha [rad]", "theta [rad]"]
        has_beta = self.has_beta
        if has_beta.any():
            columns.append("beta [rad]")
        rows = []
        for i in range(self.n_joints):
            row = [_shown(v) for v in (self.a[i], self.d[i], self.alpha[i], self.theta[i])]
            if has_beta.any():
                row.append(_shown(self.beta[i]) if has_beta[i] else "-")
            rows.append(row)
        names = self.joint_names or [""] * self.n_joints
        table = [["link", *columns]] + [
            [f"{i + 1} {names[i]}".rstrip(), *row] for i, row in enumerate(rows)
        ]
        widths = [max(len(cells[k]) for cells in table) for k in range(len(columns) + 1)]
        lines = [head] + [
            "  "
            + "  ".join(
                cell.ljust(width) if k == 0 else cell.rjust(width)
                for k, (cell, width) in enumerate(zip(cells, widths, strict=True))
            )
            for cells in table
        ]
        for title, values in (("tool", self.tool), ("base", self.base)):
            if values is not None:
                axes = ("x", "y", "z", "roll", "pitch", "yaw")[: len(values)]
                parts = [f"{n} {_shown(v)}" for n, v in zip(axes, values, strict=True)]
                text = f"{', '.join(parts[:3])} {length}"
                if len(values) > 3:
                    text += f"; {', '.join(parts[3:])} rad"
                lines.append(f"  {title}: {text}")
        if self.masses is not None:
            lines.append(
                f"  masses: {_shown(float(self.masses.mass.sum()))} kg on the links, payload "
                f"{_shown(float(self.masses.payload))} kg"
            )
        if self.compliance is not None:
            parts = [
                f"{COMPLIANCE_PREFIX}{j + 1} {_shown(self.compliance[j])}"
                for j in np.flatnonzero(self.is_compliant)
            ]
            lines.append(f"  compliance: {', '.join(parts)} {COMPLIANCE_UNIT}")
        return "\n".join(lines)


def _shown(value) -> str:
    """A parameter value to six significant figures (0 without a sign)."""
    return "0" if value == 0 else f"{float(value):.6g}"


def make_robot(
    name,
    convention,
    links,
    tool=None,
    joint_limits=None,
    length_unit="mm",
    angle_unit="rad",
    joint_types=None,
    joint_names=None,
    base=None,
    urdf=None,
    prior=None,
) -> Robot:
    """Build a :class:`Robot` from rows of ``{a, d, alpha, theta[, beta]}`` in radians; ``prior``:
    per-class prior scales ``{length, angle, tool}`` (length unit, rad; see :mod:`.priors`)."""
    if convention not in CONVENTIONS:
        raise ValueError(f"convention must be one of {CONVENTIONS}, got {convention!r}")
    if tool is not None and len(tool) not in (3, 6):
        raise ValueError(f"tool must have 3 or 6 entries, got {len(tool)}")
    if base is not None and len(base) != 6:
        raise ValueError(f"base must have 6 entries, got {len(base)}")
    if joint_types is not None and "prismatic" in joint_types and joint_limits is None:
        raise ValueError("a prismatic joint needs joint limits (its travel)")
    cols = {f: np.array([float(row.get(f, 0.0)) for row in links]) for f in LINK_FIELDS}
    beta = np.array(
        [float(row["beta"]) if row.get("beta") is not None else np.nan for row in links]
    )
    return Robot(
        name=name,
        convention=convention,
        beta=beta,
        tool=None if tool is None else np.asarray(tool, dtype=float),
        joint_limits=None if joint_limits is None else np.asarray(joint_limits, dtype=float),
        length_unit=length_unit,
        angle_unit=angle_unit,
        joint_types=None if joint_types is None else tuple(joint_types),
        joint_names=None if joint_names is None else tuple(joint_names),
        base=None if base is None else np.asarray(base, dtype=float),
        urdf=urdf,
        prior=dict(prior) if prior else None,
        **cols,
    )


@functools.lru_cache(maxsize=256)
def _parameter_layout(
    n_joints: int, has_beta: tuple, n_tool: int | None, has_base: bool, compliant: tuple = ()
) -> tuple:
    """A structure's parameter names, length mask and mask of the lengths reach counts (no base,
    no compliance); ``compliant``: the 0-based joints whose compliance ``c<i>`` is a parameter."""
    names = []
    for i in range(n_joints):
        names += [f"{f}{i + 1}" for f in LINK_FIELDS]
        if has_beta[i]:
            names.append(f"beta{i + 1}")
    if n_tool is not None:
        names += list((TOOL_NAMES + TOOL_ROTATION_NAMES)[:n_tool])
    if has_base:
        names += list(BASE_NAMES)
    names += [f"{COMPLIANCE_PREFIX}{i + 1}" for i in compliant]
    is_length = np.array(
        [n.rstrip("0123456789") in LENGTH_FIELDS or n in LENGTH_NAMES for n in names], dtype=bool
    )
    counted = is_length & ~np.isin(names, BASE_NAMES)
    for mask in (is_length, counted):
        mask.flags.writeable = False
    return tuple(names), is_length, counted


# ----------------------------------------------------------------------------------------------
# numpy: the chain of elementary steps (models/chain.py), in passes of FAST_CHUNK configurations.

# touches per block of the callers' chunked passes (models/problem.py): a block's tip Jacobian
# (n_params x 3 x CHUNK doubles, 6 MB at 30 parameters, where a caller takes it whole) and its
# rows stay in cache (16384 made the factor passes ~25 % slower on the 2-core machine, 4096 was
# no faster than 8192)
CHUNK = 8192


def _inputs(robot: Robot, q, params, owner=None):
    """The readings (a :class:`~.chain.Readings` as given, which may carry its trig), the
    parameters and, for a robot with compliant joints, the gravity torque (m, n) the readings
    were deflected by (:mod:`.compliance`; else None)."""
    if not isinstance(q, Readings):
        q = Readings(np.atleast_2d(np.asarray(q, dtype=float)))
    p = robot.parameters if params is None else np.asarray(params, dtype=float)
    if robot.compliance is None:
        return q, p, None
    torque = _torques(robot, q.q)
    c = p[robot.compliance_index()]  # (k,), or one column per configuration or per robot
    if owner is not None:
        c = c[:, owner]
    joints = np.flatnonzero(robot.is_compliant)
    deflected = q.q.copy()
    deflected[:, joints] += (c.T if c.ndim == 2 else c) * torque[:, joints]
    return Readings(deflected), p, torque


_TORQUES: dict[tuple, tuple] = {}  # the last few readings' gravity torques, per robot geometry
TORQUES_KEPT = 4
TORQUES_LARGEST = 100_000  # readings remembered at most (beyond, the memory is not worth it)


def _torques(robot: Robot, q: np.ndarray) -> np.ndarray:
    """:func:`.compliance.gravity_torques` of ``q`` (m, n), remembered for the last TORQUES_KEPT
    readings (of at most TORQUES_LARGEST configurations) and robots: a fit evaluates the same
    touches' torques at every iteration (they do not depend on the parameters it moves)."""
    key = (id(q), q.shape, id(robot.masses), robot.parameters.tobytes())
    found = _TORQUES.get(key)
    if found is not None and found[0] is q:
        return found[1]
    torque = gravity_torques(robot, q)
    if len(q) > TORQUES_LARGEST:
        return torque
    _TORQUES[key] = (q, torque)  # q held: its id stays its own while the entry lives
    while len(_TORQUES) > TORQUES_KEPT:
        del _TORQUES[next(iter(_TORQUES))]
    return torque


def _compliance_rows(robot: Robot, M: np.ndarray, torque, rows=None) -> None:
    """Fill the compliance parameters' rows of ``M`` (n_params, ..., m), a Jacobian over the
    parameters: a deflection c_i tau_i enters as joint i's theta does, times the torque.
    ``rows``: the parameter index of each row of ``M`` where it holds only some."""
    if torque is None:
        return
    row = {k: r for r, k in enumerate(range(len(M)) if rows is None else rows)}
    for joint, index, theta in robot.compliance_slots():
        if index in row:
            M[row[index]] = M[row[theta]] * torque[:, joint]


def _with_thetas(robot: Robot, columns):
    """``columns`` and the theta columns their compliance rows are made from (ascending)."""
    if columns is None or robot.compliance is None:
        return columns
    wanted = set(columns)
    return sorted(
        wanted | {theta for _, index, theta in robot.compliance_slots() if index in wanted}
    )


def _chains(robot: Robot, p: np.ndarray, m: int, owner=None):
    """(slice, :class:`Chain`) per pass over the configurations; ``p`` is (P,), one column per
    configuration (P, m), or one column per robot (P, R) with ``owner`` (m,) each
    configuration's."""
    chain = Chain(robot, p)
    if p.ndim == 2 and owner is None:
        owner = np.arange(m)
    for lo in range(0, m, FAST_CHUNK):
        sl = slice(lo, min(lo + FAST_CHUNK, m))
        yield sl, chain if owner is None else chain.at(owner[sl])


def forward_kinematics(robot: Robot, q, params=None, owner=None) -> np.ndarray:
    """Tip positions (m, 3) for joint angles ``q`` (m, n), or :class:`~.chain.Readings` carrying
    their trig (the same numbers, without a cos or sin per configuration); ``params`` overrides
    the robot's, as one vector, one column per configuration (n_params, m), or one column per
    robot (n_params, R) with ``owner`` (m,) the column of each configuration."""
    q, p, _ = _inputs(robot, q, params, owner)
    out = np.empty((len(q), 3))
    for sl, chain in _chains(robot, p, len(q), owner):
        tips_into(chain, q[sl], out[sl])
    return out


def tip_jacobian(
    robot: Robot, q, params=None, owner=None, columns=None
) -> tuple[np.ndarray, np.ndarray]:
    """Tip positions (m, 3) and the analytic identification Jacobian dP/dp (m, 3, n_params)
    (a view of a (n_params, 3, m) array), or only its ``columns`` (ascending parameter indices:
    (m, 3, len(columns)), the same numbers); ``params``, ``owner`` as in
    :func:`forward_kinematics`."""
    q, p, torque = _inputs(robot, q, params, owner)
    m, wanted = len(q), columns
    columns = _with_thetas(robot, columns)
    tips, J = np.empty((m, 3)), np.empty((len(p) if columns is None else len(columns), 3, m))
    for sl, chain in _chains(robot, p, m, owner):
        jacobian_into(chain, q[sl], tips[sl], J[:, :, sl], columns)
    _compliance_rows(robot, J, torque, columns)
    if columns is not None and len(columns) != len(wanted):
        J = J[[columns.index(k) for k in wanted]]
    return tips, J.transpose(2, 1, 0)


def tip_jacobian_along(
    robot: Robot, q, directions, params=None, owner=None
) -> tuple[np.ndarray, np.ndarray]:
    """Tip positions (m, 3) and the identification Jacobian along ``directions`` (m, 3), one per
    configuration, d(n_t . P_t)/dp (n_params, m), without the (m, 3, n_params) one (what a
    point-to-plane residual needs; the same numbers to rounding as contracting
    :func:`tip_jacobian`'s); ``params``, ``owner`` as in :func:`forward_kinematics`."""
    q, p, torque = _inputs(robot, q, params, owner)
    m = len(q)
    rows = np.ascontiguousarray(np.asarray(directions, dtype=float).T)
    tips, D = np.empty((m, 3)), np.empty((len(p), m))
    for sl, chain in _chains(robot, p, m, owner):
        jacobian_along_into(chain, q[sl], rows[:, sl], tips[sl], D[:, sl])
    _compliance_rows(robot, D, torque)
    return tips, D


def joint_jacobian(robot: Robot, q, params=None, owner=None) -> tuple[np.ndarray, np.ndarray]:
    """Tip positions (m, 3) and dP/dq (m, 3, n) (a view of a (n, 3, m) array): a joint reading
    enters exactly as theta (a prismatic one as d) does (at a compliant robot's deflected readings,
    the torque's own change with q left out); ``params``, ``owner`` as in
    :func:`forward_kinematics`."""
    q, p, _ = _inputs(robot, q, params, owner)
    m = len(q)
    tips, Jq = np.empty((m, 3)), np.empty((robot.n_joints, 3, m))
    for sl, chain in _chains(robot, p, m, owner):
        joint_jacobian_into(chain, q[sl], tips[sl], Jq[:, :, sl])
    return tips, Jq.transpose(2, 1, 0)


# ----------------------------------------------------------------------------------------------
# Forward kinematics on rotation columns, generic over torch / casadi (and numpy, which the
# property test compares the chain with).


def _mul(x, c):
    """``x * c`` with the exact constants 0 and 1 of the base frame folded away."""
    if is_zero(x):
        return 0.0
    return c if isinstance(x, float) and x == 1.0 else x * c


def _add(x, y):
    return y if is_zero(x) else x if is_zero(y) else x + y


def _lin(u, cu, v, cv):
    """Componentwise ``u*cu + v*cv``."""
    return [_add(_mul(u[k], cu), _mul(v[k], cv)) for k in range(3)]


def _axpy(o, s, u):
    """Componentwise ``o + s*u``."""
    return [_add(o[k], _mul(u[k], s)) for k in range(3)]


def _base_frame(robot: Robot, params, ops):
    """Frame 0 in the reference frame: rotation columns and origin (identity without a base)."""
    zero, one = 0.0, 1.0
    if robot.base is None:
        return ([one, zero, zero], [zero, one, zero], [zero, zero, one]), [zero, zero, zero]
    b = robot.base_index()
    x, y, z, roll, pitch, yaw = (params[b + k] for k in range(6))
    cr, sr, cp, sp, cy, sy = (
        ops.cos(roll),
        ops.sin(roll),
        ops.cos(pitch),
        ops.sin(pitch),
        ops.cos(yaw),
        ops.sin(yaw),
    )
    c0 = [cy * cp, sy * cp, -sp]
    c1 = [-sy * cr + cy * sp * sr, cy * cr + sy * sp * sr, cp * sr]
    c2 = [sy * sr + cy * sp * cr, -cy * sr + sy * sp * cr, cp * cr]
    return (c0, c1, c2), [x, y, z]


def generic_tip(robot: Robot, params, q, ops):
    """The tip's components ``[x, y, z]``, running the chain forward on rotation columns.

    ``params`` is the flat parameter vector (floats, a tensor or a CasADi symbol); ``q`` is an
    (m, n) array or tensor of joint readings (or a length-n CasADi vector); ``ops`` gives cos and
    sin.  Positions and rotation columns are component lists so that every operation is
    elementwise.
    """
    (c0, c1, c2), o = _base_frame(robot, params, ops)
    prismatic = robot.is_prismatic
    for i, idx in enumerate(robot.layout()):
        a, d, alpha, theta = (params[idx[f]] for f in LINK_FIELDS)
        qi = q[:, i] if hasattr(q, "ndim") and q.ndim == 2 else q[i]
        if prismatic[i]:
            d = d + qi
        else:
            theta = theta + qi
        ct, st = ops.cos(theta), ops.sin(theta)
        ca, sa = ops.cos(alpha), ops.sin(alpha)
        if robot.convention == "dh":
            x1, y1 = _lin(c0, ct, c1, st), _lin(c1, ct, c0, -st)
            o = _axpy(_axpy(o, d, c2), a, x1)
            c0, c1, c2 = x1, _lin(y1, ca, c2, sa), _lin(c2, ca, y1, -sa)
            if idx["beta"] is not None:
                cb, sb = ops.cos(params[idx["beta"]]), ops.sin(params[idx["beta"]])
                c0, c2 = _lin(c0, cb, c2, -sb), _lin(c0, sb, c2, cb)
        else:
            y1, z1 = _lin(c1, ca, c2, sa), _lin(c2, ca, c1, -sa)
            o = _axpy(o, a, c0)
            x2, z2 = c0, z1
            if idx["beta"] is not None:
                cb, sb = ops.cos(params[idx["beta"]]), ops.sin(params[idx["beta"]])
                x2, z2 = _lin(c0, cb, z1, -sb), _lin(c0, sb, z1, cb)
            c0, c1, c2 = _lin(x2, ct, y1, st), _lin(y1, ct, x2, -st), z2
            o = _axpy(o, d, z2)
    if robot.tool is not None:
        t = robot.tool_index()
        o = [
            o[k] + c0[k] * params[t] + c1[k] * params[t + 1] + c2[k] * params[t + 2]
            for k in range(3)
        ]
    return o


def forward_kinematics_torch(robot: Robot, q, params=None):
    """Tip positions (m, 3) as a torch tensor, differentiable in ``params`` and ``q``."""
    import torch

    q = torch.as_tensor(q, dtype=torch.float64)
    q = q.reshape(1, -1) if q.ndim == 1 else q
    p = torch.as_tensor(robot.parameters if params is None else params, dtype=torch.float64)
    tip = generic_tip(robot, p, q, SimpleNamespace(cos=torch.cos, sin=torch.sin))
    return torch.stack(
        [torch.as_tensor(c, dtype=torch.float64).expand(q.shape[0]) for c in tip], dim=1
    )


def casadi_fk_function(robot: Robot, symbol: str = "SX"):
    """A CasADi ``Function('fk', [p, q], [tip])`` for one configuration (map it over touches)."""
    import casadi as ca

    sym = getattr(ca, symbol)
    p = sym.sym("p", len(robot.parameter_names))
    q = sym.sym("q", robot.n_joints)
    tip = generic_tip(robot, p, q, SimpleNamespace(cos=ca.cos, sin=ca.sin))
    return ca.Function("fk", [p, q], [ca.vertcat(*tip)], ["p", "q"], ["tip"])
