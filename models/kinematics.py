"""Serial-robot kinematics: standard and modified DH, revolute and prismatic joints, Hayati's
beta, a tool offset or full tool frame, an optional base transform.

A robot's geometry is one flat parameter vector with one name per entry (``a1, d1, alpha1,
theta1, [beta1], ..., [tool_x, tool_y, tool_z, [tool_roll, tool_pitch, tool_yaw]],
[base_x, base_y, base_z, base_roll, base_pitch, base_yaw]``).  Forward kinematics is written once on
rotation-matrix columns, so the same code runs on numpy arrays (vectorised over configurations),
torch tensors and CasADi symbols; :func:`tip_jacobian` is the analytic identification Jacobian
built from the frames the numpy pass records.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from types import SimpleNamespace

import numpy as np

CONVENTIONS = ("dh", "mdh")
LINK_FIELDS = ("a", "d", "alpha", "theta")
LENGTH_FIELDS = ("a", "d")
TOOL_NAMES = ("tool_x", "tool_y", "tool_z")
TOOL_ROTATION_NAMES = ("tool_roll", "tool_pitch", "tool_yaw")
BASE_NAMES = ("base_x", "base_y", "base_z", "base_roll", "base_pitch", "base_yaw")
LENGTH_NAMES = frozenset(TOOL_NAMES + BASE_NAMES[:3])
JOINT_TYPES = ("revolute", "prismatic")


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
    prior: dict[str, float] | None = None  # the file's per-class prior scales (its length unit, rad)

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
        return list(self.joint_names) if self.joint_names else [f"q{j + 1}" for j in range(self.n_joints)]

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
    def parameter_names(self) -> list[str]:
        names = []
        for i in range(self.n_joints):
            names += [f"{f}{i + 1}" for f in LINK_FIELDS]
            if self.has_beta[i]:
                names.append(f"beta{i + 1}")
        if self.tool is not None:
            names += list((TOOL_NAMES + TOOL_ROTATION_NAMES)[:len(self.tool)])
        if self.base is not None:
            names += list(BASE_NAMES)
        return names

    @property
    def parameters(self) -> np.ndarray:
        values = []
        for i in range(self.n_joints):
            values += [self.a[i], self.d[i], self.alpha[i], self.theta[i]]
            if self.has_beta[i]:
                values.append(self.beta[i])
        for extra in (self.tool, self.base):
            if extra is not None:
                values += list(extra)
        return np.array(values, dtype=float)

    @property
    def is_length(self) -> np.ndarray:
        """Boolean mask over :attr:`parameter_names`: True for lengths, False for angles."""
        return np.array([n.rstrip("0123456789") in LENGTH_FIELDS or n in LENGTH_NAMES
                         for n in self.parameter_names])

    @property
    def reach(self) -> float:
        """Characteristic length: sum of all link lengths and the tool offset (the base placement,
        which moves no tip relative to another, is not counted)."""
        not_base = ~np.isin(self.parameter_names, BASE_NAMES)
        return float(np.abs(self.parameters[self.is_length & not_base]).sum())

    def with_parameters(self, values) -> "Robot":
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
            tool, k = values[k:k + len(self.tool)].copy(), k + len(self.tool)
        if self.base is not None:
            base = values[k:k + 6].copy()
        return replace(self, tool=tool, base=base, **fields)

    def layout(self) -> list[dict]:
        """Per link, the index of each of its parameters in the flat vector (beta: None if absent)."""
        rows, k = [], 0
        for i in range(self.n_joints):
            row = {f: k + j for j, f in enumerate(LINK_FIELDS)}
            k += 4
            row["beta"] = k if self.has_beta[i] else None
            k += int(self.has_beta[i])
            rows.append(row)
        return rows

    def tool_index(self) -> int | None:
        """Index of tool_x in the flat vector (the tool's entries follow it)."""
        return self.base_index() - len(self.tool) if self.tool is not None else None

    def base_index(self) -> int:
        """Index of base_x in the flat vector (where it would be, if there is no base)."""
        return len(self.parameter_names) - (6 if self.base is not None else 0)


def make_robot(name, convention, links, tool=None, joint_limits=None, length_unit="mm",
               angle_unit="rad", joint_types=None, joint_names=None, base=None, urdf=None, prior=None) -> Robot:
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
    beta = np.array([float(row["beta"]) if row.get("beta") is not None else np.nan for row in links])
    return Robot(name=name, convention=convention, beta=beta,
                 tool=None if tool is None else np.asarray(tool, dtype=float),
                 joint_limits=None if joint_limits is None else np.asarray(joint_limits, dtype=float),
                 length_unit=length_unit, angle_unit=angle_unit,
                 joint_types=None if joint_types is None else tuple(joint_types),
                 joint_names=None if joint_names is None else tuple(joint_names),
                 base=None if base is None else np.asarray(base, dtype=float), urdf=urdf,
                 prior=dict(prior) if prior else None, **cols)


# ----------------------------------------------------------------------------------------------
# Forward kinematics on rotation columns, generic over numpy / torch / casadi.

def _cross(u, v):
    """Cross product of two stacks of 3-vectors given as ``[x, y, z]`` component lists."""
    return [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]]


def _is_zero(x) -> bool:
    return isinstance(x, float) and x == 0.0


def _mul(x, c):
    """``x * c`` with the exact constants 0 and 1 of the base frame folded away."""
    if _is_zero(x):
        return 0.0
    return c if isinstance(x, float) and x == 1.0 else x * c


def _add(x, y):
    return y if _is_zero(x) else x if _is_zero(y) else x + y


def _lin(u, cu, v, cv):
    """Componentwise ``u*cu + v*cv``."""
    return [_add(_mul(u[k], cu), _mul(v[k], cv)) for k in range(3)]


def _axpy(o, s, u):
    """Componentwise ``o + s*u``."""
    return [_add(o[k], _mul(u[k], s)) for k in range(3)]


NUMPY_OPS = SimpleNamespace(cos=np.cos, sin=np.sin)


def _base_frame(robot: Robot, params, ops):
    """Frame 0 in the reference frame: rotation columns and origin (identity without a base),
    and the base rotation's roll and pitch axes (for the Jacobian)."""
    zero, one = 0.0, 1.0
    ez = [zero, zero, one]
    if robot.base is None:
        return ([one, zero, zero], [zero, one, zero], ez), [zero, zero, zero], None
    b = robot.base_index()
    x, y, z, roll, pitch, yaw = (params[b + k] for k in range(6))
    cr, sr, cp, sp, cy, sy = ops.cos(roll), ops.sin(roll), ops.cos(pitch), ops.sin(pitch), ops.cos(yaw), ops.sin(yaw)
    c0 = [cy * cp, sy * cp, -sp]
    c1 = [-sy * cr + cy * sp * sr, cy * cr + sy * sp * sr, cp * sr]
    c2 = [sy * sr + cy * sp * cr, -cy * sr + sy * sp * cr, cp * cr]
    return (c0, c1, c2), [x, y, z], (c0, [-sy, cy, zero], ez)


def _frames(robot: Robot, params, q, ops, record: bool):
    """Run the kinematic chain; return tip position and, if ``record``, the per-link frames.

    ``params`` is the flat parameter vector (floats, a tensor or a CasADi symbol); ``q`` is an
    (m, n) array of joint readings (or a length-n CasADi vector).  Positions and rotation columns
    are component lists ``[x, y, z]`` so that every operation is elementwise.
    """
    (c0, c1, c2), o, _ = _base_frame(robot, params, ops)
    frames = []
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
        rec = {}
        if robot.convention == "dh":
            rec["z_prev"], rec["o_prev"] = c2, o
            x1, y1 = _lin(c0, ct, c1, st), _lin(c1, ct, c0, -st)
            o = _axpy(_axpy(o, d, c2), a, x1)
            y2, z2 = _lin(y1, ca, c2, sa), _lin(c2, ca, y1, -sa)
            rec["x_axis"], rec["o_link"], rec["y_beta"] = x1, o, y2
            c0, c1, c2 = x1, y2, z2
            if idx["beta"] is not None:
                cb, sb = ops.cos(params[idx["beta"]]), ops.sin(params[idx["beta"]])
                c0, c2 = _lin(c0, cb, c2, -sb), _lin(c0, sb, c2, cb)
        else:
            rec["x_axis"], rec["o_prev"] = c0, o
            y1, z1 = _lin(c1, ca, c2, sa), _lin(c2, ca, c1, -sa)
            o = _axpy(o, a, c0)
            x2, z2 = c0, z1
            if idx["beta"] is not None:
                cb, sb = ops.cos(params[idx["beta"]]), ops.sin(params[idx["beta"]])
                x2, z2 = _lin(c0, cb, z1, -sb), _lin(c0, sb, z1, cb)
            rec["y_beta"], rec["o_link"], rec["z_axis"] = y1, o, z2
            c0, c1, c2 = _lin(x2, ct, y1, st), _lin(y1, ct, x2, -st), z2
            o = _axpy(o, d, z2)
        if record:
            frames.append(rec)
    last = (c0, c1, c2)
    if robot.tool is not None:
        t = robot.tool_index()
        o = [o[k] + c0[k] * params[t] + c1[k] * params[t + 1] + c2[k] * params[t + 2] for k in range(3)]
    return o, frames, last


CHUNK = 16384  # configurations per pass: the chain's temporaries then stay in cache


def _chunks(p: np.ndarray, m: int):
    """(slice, parameters for it) over the configurations; ``p`` is (P,) or one column per
    configuration (P, m)."""
    for lo in range(0, m, CHUNK):
        sl = slice(lo, min(lo + CHUNK, m))
        yield sl, (p[:, sl] if p.ndim == 2 else p)


def _inputs(robot: Robot, q, params):
    q = np.atleast_2d(np.asarray(q, dtype=float))
    return q, robot.parameters if params is None else np.asarray(params, dtype=float)


def forward_kinematics(robot: Robot, q, params=None) -> np.ndarray:
    """Tip positions (m, 3) for joint angles ``q`` (m, n); ``params`` overrides the robot's, as
    one vector or one column per configuration (n_params, m)."""
    q, p = _inputs(robot, q, params)
    out = np.empty((len(q), 3))
    for sl, ps in _chunks(p, len(q)):
        tip, _, _ = _frames(robot, ps, q[sl], NUMPY_OPS, record=False)
        for k in range(3):
            out[sl, k] = tip[k]
    return out


def tip_jacobian(robot: Robot, q, params=None) -> tuple[np.ndarray, np.ndarray]:
    """Tip positions (m, 3) and the analytic identification Jacobian dP/dp (m, 3, n_params)
    (a view of a (n_params, 3, m) array); ``params`` as in :func:`forward_kinematics`."""
    q, p = _inputs(robot, q, params)
    m = len(q)
    tips, J = np.empty((m, 3)), np.empty((len(p), 3, m))
    for sl, ps in _chunks(p, m):
        _jacobian_into(robot, ps, q[sl], tips[sl], J[:, :, sl])
    return tips, J.transpose(2, 1, 0)


def _jacobian_into(robot: Robot, p, q, tips, J) -> None:
    """Fill ``tips`` (m, 3) and ``J`` (n_params, 3, m) for one chunk of configurations."""
    tip, frames, last = _frames(robot, p, q, NUMPY_OPS, record=True)
    for k in range(3):
        tips[:, k] = tip[k]

    def put(col, vec):
        for k in range(3):
            J[col, k] = vec[k]

    def moment(axis, origin):
        return _cross(axis, [tip[k] - origin[k] for k in range(3)])

    for idx, f in zip(robot.layout(), frames):
        if robot.convention == "dh":
            put(idx["theta"], moment(f["z_prev"], f["o_prev"]))
            put(idx["d"], f["z_prev"])
            put(idx["a"], f["x_axis"])
            put(idx["alpha"], moment(f["x_axis"], f["o_link"]))
        else:
            put(idx["alpha"], moment(f["x_axis"], f["o_prev"]))
            put(idx["a"], f["x_axis"])
            put(idx["theta"], moment(f["z_axis"], f["o_link"]))
            put(idx["d"], f["z_axis"])
        if idx["beta"] is not None:
            put(idx["beta"], moment(f["y_beta"], f["o_link"]))
    if robot.tool is not None:  # the tool frame's rotation moves no tip: its columns are zero
        t = robot.tool_index()
        for j in range(len(robot.tool)):
            put(t + j, last[j] if j < 3 else [0.0, 0.0, 0.0])
    _, origin, rotation_axes = _base_frame(robot, p, NUMPY_OPS)
    if rotation_axes is not None:
        b = robot.base_index()
        for j, axis in enumerate(([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]) + rotation_axes):
            put(b + j, axis if j < 3 else moment(axis, origin))


def joint_jacobian(robot: Robot, q, params=None) -> tuple[np.ndarray, np.ndarray]:
    """Tip positions (m, 3) and dP/dq (m, 3, n): a joint reading enters exactly as theta (a
    prismatic one as d) does."""
    tips, J = tip_jacobian(robot, q, params)
    columns = [row["d" if prismatic else "theta"] for row, prismatic in zip(robot.layout(), robot.is_prismatic)]
    return tips, J[:, :, columns]


def forward_kinematics_torch(robot: Robot, q, params=None):
    """Tip positions (m, 3) as a torch tensor, differentiable in ``params`` and ``q``."""
    import torch

    q = torch.as_tensor(q, dtype=torch.float64)
    q = q.reshape(1, -1) if q.ndim == 1 else q
    p = torch.as_tensor(robot.parameters if params is None else params, dtype=torch.float64)
    ops = SimpleNamespace(cos=torch.cos, sin=torch.sin)
    tip, _, _ = _frames(robot, p, q, ops, record=False)
    return torch.stack([torch.as_tensor(c, dtype=torch.float64).expand(q.shape[0]) for c in tip], dim=1)


def casadi_fk_function(robot: Robot, symbol: str = "SX"):
    """A CasADi ``Function('fk', [p, q], [tip])`` for one configuration (map it over touches)."""
    import casadi as ca

    sym = getattr(ca, symbol)
    p = sym.sym("p", len(robot.parameter_names))
    q = sym.sym("q", robot.n_joints)
    tip, _, _ = _frames(robot, p, q, SimpleNamespace(cos=ca.cos, sin=ca.sin), record=False)
    return ca.Function("fk", [p, q], [ca.vertcat(*tip)], ["p", "q"], ["tip"])
