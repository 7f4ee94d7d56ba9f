"""A calibration as corrections of the nominal model: a plain mapping (JSON) and Universal
Robots' calibration (``delta_theta``, ``delta_a``, ``delta_d``, ``delta_alpha``: one correction
per joint of UR's own DH table, with the calibrated Base and TCP poses; metres and radians).

UR's table is the standard DH of every UR arm: theta offsets 0 (at zero every link's x axis
points the same way), twists 90, 0, 0, 90, -90, 0 degrees, a1 = a4 = a5 = a6 = 0, d2 = d3 = 0,
frame 0 the robot's Base and frame 6 its tool flange.  A nominal model in another DH form (a
URDF's import: pi offsets, a2 > 0, the flange in the tool) is mapped onto it exactly: each link
frame turned by pi about its z where its x points the other way (a and alpha change sign),
frame 0 and frame 6 turned about and moved along their axes to UR's Base and flange.  A Hayati
beta (a tilt of near-parallel axes that DH has no parameter for) is converted exactly to DH: the
common normal of the tilted axes lies far out along them, so d of those links grows to metres or
kilometres, as in UR's own factory calibrations."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from .compliance import COMPLIANCE_UNIT, check_rigid, modelled_joints
from .errors import InputError, PlanecalError
from .files import LENGTH_UNITS
from .kinematics import LINK_FIELDS, Robot, forward_kinematics, make_robot
from .transforms import inverse, pose, pose_xyz_rpy, screw, xyz_rpy
from .urdf import CHECK_TOLERANCE, ROUNDING, link_frames

UR_KEYS = {"theta": "dh_theta", "a": "dh_a", "d": "dh_d", "alpha": "dh_alpha"}  # a DH table
# the corrections of UR's table, keyed as in the controller's calibration.conf
DELTA_KEYS = {f: "delta_" + f for f in UR_KEYS}
UR_ALPHA = np.array([np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0])  # every UR arm's twists
UR_ZERO = (("a", (0, 3, 4, 5)), ("d", (1, 2)))  # UR's table: these a and d are 0
UR_SHAPE = 1e-6  # metres and rad: how closely a nominal model must lay out as UR's table
PARALLEL = 1e-12  # |sin| of the angle between axes below which no common normal is placed


def with_added_betas(nominal: Robot, calibrated: Robot) -> Robot:
    """``nominal`` with beta 0 on the links where the calibration added Hayati's beta (near-parallel
    axes): the same model, the calibrated robot's parameters."""
    if nominal.n_joints != calibrated.n_joints:
        return nominal
    added = calibrated.has_beta & ~nominal.has_beta
    return replace(nominal, beta=np.where(added, 0.0, nominal.beta)) if added.any() else nominal


def check_same_model(nominal: Robot, calibrated: Robot) -> None:
    if (
        nominal.parameter_names != calibrated.parameter_names
        or nominal.convention != calibrated.convention
    ):
        raise InputError(
            f"the nominal robot ({nominal.convention}, {len(nominal.parameter_names)} parameters) "
            "is "
            f"not the model the calibrated one ({calibrated.convention}, "
            f"{len(calibrated.parameter_names)} parameters) was calibrated from",
            field="nominal",
        )


def corrections(nominal: Robot, calibrated: Robot) -> dict:
    """Per parameter its nominal value, calibrated value and correction, in the robot's length
    unit and radians (a compliance in rad per N m, from a nominal 0 where the nominal model has
    none)."""
    nominal = with_added_betas(nominal, calibrated)
    if calibrated.compliance is not None:  # a compliance the nominal lacks counts from 0
        nominal = nominal.with_compliance(
            modelled_joints(calibrated) | modelled_joints(nominal), calibrated.masses
        )
    check_same_model(nominal, calibrated)
    record = {
        "convention": calibrated.convention,
        "length_unit": calibrated.length_unit,
        "angle_unit": "rad",
        "joints": calibrated.columns,
        "parameters": {
            name: {"nominal": float(a), "calibrated": float(b), "correction": float(b - a)}
            for name, a, b in zip(
                calibrated.parameter_names, nominal.parameters, calibrated.parameters
            )
        },
    }
    if calibrated.compliance is not None:
        masses = calibrated.masses
        record["compliance"] = {
            "unit": COMPLIANCE_UNIT,
            "model": "joint i reads q_i + c_i tau_i(q), tau_i the gravity torque (N m) of the "
            "masses below on the calibrated geometry",
            "mass_kg": [float(m) for m in masses.mass],
            "com": [[float(v) for v in row] for row in masses.com],
            "payload_kg": float(masses.payload),
            "gravity_m_s2": [float(g) for g in masses.gravity],
        }
    return record


def ur_calibration(nominal: Robot, calibrated: Robot, chain=None) -> dict:
    """Universal Robots' calibration of ``calibrated``: per joint the correction of UR's DH
    table, the table it corrects, and the Base and TCP poses, calibrated and nominal; the UR
    model they make reproduces the calibrated tip (checked on random readings).

    Parameters
    ----------
    nominal : Robot
        The model it was calibrated from: standard DH, six revolute joints, laid out as UR's
        table once mapped (see the module text).
    calibrated : Robot
        The calibrated robot.
    chain : UrdfChain, optional
        For a nominal imported from a URDF, that URDF's chain (:func:`.urdf_export.nominal_for`):
        UR's Base is the link the first joint hangs on, the flange the tip link.  Without it the
        Base is the robot's frame 0 and the flange its last frame.

    Returns
    -------
    dict
        ``delta_theta``, ``delta_a``, ``delta_d``, ``delta_alpha``: the corrections (m, rad),
        joint 1 first, as UR's calibration.conf keys them; ``nominal``: UR's table they correct
        and ``calibrated``: the corrected table (``dh_theta``, ``dh_a``, ``dh_d``, ``dh_alpha``);
        ``base`` and ``tcp``: ``{calibrated, nominal}`` poses ``[x, y, z, rx, ry, rz]`` (m;
        rotation vector, rad) of the Base in the reference frame and of the TCP in the flange
        frame; ``notes``: the Hayati tilts converted to DH
        (only where there are any).

    Raises
    ------
    InputError
        Not a standard-DH arm of six revolute joints, a nominal that does not lay out as UR's
        table, an imported nominal without its chain, or a tilt too small for DH to hold in
        double precision (the message names it and the fix).
    """
    check_rigid(calibrated, "UR's calibration")
    nominal = with_added_betas(nominal, calibrated)
    check_same_model(nominal, calibrated)
    _check_ur_arm(calibrated)
    if nominal.urdf is not None and chain is None:
        raise InputError(
            "the nominal robot was imported from a URDF: UR's Base and flange are links of it "
            "(the one the first joint hangs on, the tip link), so the UR calibration needs its "
            "chain",
            field="chain",
        )
    flat_nominal, _ = _without_beta(nominal)
    turns = _ur_turns(flat_nominal, chain)
    table_nominal, base_nominal = _ur_table(flat_nominal, turns)
    _check_ur_table(table_nominal, nominal.length_unit)
    tcp_nominal = _tcp(flat_nominal, table_nominal, base_nominal)
    for convert in (True, False):  # a tilt too small to convert may be too small to matter
        flat, tilts = _without_beta(calibrated, convert)
        table, base = _ur_table(flat, turns)
        tcp = _tcp(flat, table, base)
        miss = _ur_miss(calibrated, _ur_robot(table, base, tcp, calibrated.length_unit))
        if miss is None or not tilts:
            break
    if miss is not None:
        _refuse_ur_model(miss, tilts)
    metres = LENGTH_UNITS[calibrated.length_unit] / 1000.0
    correction = {f: table[f] - table_nominal[f] for f in LINK_FIELDS}
    for f in ("theta", "alpha"):
        correction[f] = _wrapped(correction[f])
    result = _ur_lists(correction, metres, DELTA_KEYS) | {
        "nominal": _ur_lists(table_nominal, metres),
        "calibrated": _ur_lists(table, metres),
        "base": {"calibrated": _ur_pose(base, metres), "nominal": _ur_pose(base_nominal, metres)},
        "tcp": {"calibrated": _ur_pose(tcp, metres), "nominal": _ur_pose(tcp_nominal, metres)},
    }
    if tilts:
        result["notes"] = [_tilt_note(tilts, convert, correction["d"] * metres)]
    return result


def _tilt_note(tilts, converted: bool, d_corrections) -> str:
    """What became of the Hayati tilts: held as DH (large d corrections) or left out."""
    betas = ", ".join(f"beta{row} = {beta:.3g} rad" for row, beta in tilts)
    if not converted:
        return (
            f"{betas} (Hayati's tilts of near-parallel axes) move the tip by less than 1e-9 of "
            "the reach and are left out"
        )
    joints = sorted({k for row, _ in tilts for k in (row, row + 1) if k <= len(d_corrections)})
    return (
        f"{betas} (Hayati's tilts of near-parallel axes) are held as DH, whose common normal "
        f"of such axes lies far out: d corrections of joints {', '.join(map(str, joints))} of "
        + ", ".join(f"{d_corrections[k - 1]:.4g}" for k in joints)
        + " m, as in UR's own calibrations; for small corrections calibrate with `free='dh'`"
    )


def _check_ur_arm(robot: Robot) -> None:
    if robot.convention != "dh" or robot.is_prismatic.any() or robot.n_joints != 6:
        raise InputError(
            "Universal Robots' calibration corrects the standard DH table of six revolute "
            f"joints; this robot is {robot.convention} with {robot.n_joints} joints "
            f"({', '.join(robot.joint_types or ['revolute'] * robot.n_joints)})"
            + (": import it with convention 'dh'" if robot.convention != "dh" else ""),
            field="calibrated",
        )


def _without_beta(robot: Robot, convert: bool = True) -> tuple[Robot, list[tuple[int, float]]]:
    """The robot in standard DH without Hayati's beta, and the (link, beta) tilts it converted
    (``convert``; else left out: the tip moves by about beta times the lever).

    A link's beta tilts the next axis about its y; the link frame that DH wants instead sits on
    that axis at the foot of its common normal with the previous axis, x along the normal (the
    sign of the tilted frame's x).  Links and tool adjacent to a moved frame are recomputed from
    the frames at the zero configuration; every other parameter stays as it is."""
    if not robot.has_beta.any():
        return robot, []
    n = robot.n_joints
    frames = link_frames(robot, np.zeros(n))
    new, tilts = list(frames[: n + 1]), []
    for i in np.flatnonzero(robot.has_beta):
        if abs(robot.beta[i]) < PARALLEL:  # moves no tip by more than rounding
            continue
        tilts.append((int(i) + 1, float(robot.beta[i])))
        if not convert:
            continue
        if i + 1 < n:
            new[i + 1] = _dh_frame(new[i], frames[i + 1])
        else:  # no next axis: the last frame without the tilt, which the tool takes
            new[n] = (
                new[n - 1]
                @ screw(2, robot.theta[i], robot.d[i])
                @ screw(0, robot.alpha[i], robot.a[i])
            )
    values = {f: getattr(robot, f).copy() for f in LINK_FIELDS}
    moved = [k for k, (old, frame) in enumerate(zip(frames, new)) if frame is not old]
    for i in {k for m in moved for k in (m - 1, m) if 0 <= k < n}:
        row = _dh_row(inverse(new[i]) @ new[i + 1])
        for f in LINK_FIELDS:
            values[f][i] = row[f]
    tool = robot.tool
    if tool is not None and n in moved:
        tip = inverse(new[n]) @ frames[-1]
        tool = tip[:3, 3].copy() if len(tool) == 3 else xyz_rpy(tip)
    return replace(robot, beta=np.full(n, np.nan), tool=tool, **values), tilts


def _dh_frame(previous: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The standard-DH frame on ``target``'s z line after ``previous``: at the foot of the common
    normal from ``previous``'s z line (through its origin where the lines are parallel), x along
    the normal with the sign of ``target``'s x."""
    o0, z0 = previous[:3, 3], previous[:3, 2]
    p1, z1 = target[:3, 3], target[:3, 2]
    w = np.cross(z0, z1)
    nw = float(np.dot(w, w))
    if np.sqrt(nw) < PARALLEL:
        foot = p1 + z1 * np.dot(o0 - p1, z1)
        x = foot - o0
    else:
        gap, b = p1 - o0, float(np.dot(z0, z1))
        t1 = (np.dot(gap, z0) - b * np.dot(gap, z1)) / nw
        t2 = (b * np.dot(gap, z0) - np.dot(gap, z1)) / nw
        foot = p1 + t2 * z1
        x = w * (np.sign(np.dot(foot - (o0 + t1 * z0), w)) or 1.0)  # exactly along the normal
    x = x - z1 * np.dot(x, z1)
    x = x / np.linalg.norm(x) if np.linalg.norm(x) > 0 else target[:3, 0]
    if np.dot(x, target[:3, 0]) < 0:
        x = -x
    return pose(foot, np.column_stack([x, np.cross(z1, x), z1]))


def _dh_row(T: np.ndarray) -> dict:
    """theta, d, a, alpha of a transform of the form Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    theta = float(np.arctan2(T[1, 0], T[0, 0]))
    return {
        "theta": theta,
        "d": float(T[2, 3]),
        "a": float(T[0, 3] * np.cos(theta) + T[1, 3] * np.sin(theta)),
        "alpha": float(np.arctan2(T[2, 1], T[2, 2])),
    }


def _angle(v1, v2, axis) -> float:
    """Angle from v1 to v2 about ``axis`` (both made perpendicular to it)."""
    v1, v2 = (v - axis * np.dot(v, axis) for v in (v1, v2))
    return float(np.arctan2(np.dot(np.cross(v1, v2), axis), np.dot(v1, v2)))


def _ur_turns(robot: Robot, chain) -> tuple[np.ndarray, float, float]:
    """How the beta-free nominal's frames map onto UR's: each frame's turn about its z (0 or pi
    for frames 1..5, so that every x points along the arm's x, joint 1's axis x joint 2's, at the
    zero configuration), and the shifts of frame 0 to UR's Base and of frame 6 to the flange
    along their axes; refused where the Base or flange is off its joint's axis."""
    metre = 1000.0 / LENGTH_UNITS[robot.length_unit]  # the robot's length unit per metre
    frames = link_frames(robot, np.zeros(robot.n_joints))[:7]
    z, o, xs = ([F[:3, k] for F in frames] for k in (2, 3, 0))
    w = np.cross(z[0], z[1])
    if np.linalg.norm(w) < UR_SHAPE:
        raise InputError(
            "the nominal robot's joints 1 and 2 are parallel; on a Universal Robots arm they are "
            "perpendicular",
            field="nominal",
        )
    x = w / np.linalg.norm(w)
    if chain is None:
        points = ((o[0], "its frame 0"), (o[6], "its last frame"))
    else:
        below = chain.moving[0].proximal
        points = (
            (chain.poses[below][:3, 3] * metre, f"link {below!r}"),
            (chain.poses[chain.tip_link][:3, 3] * metre, f"link {chain.tip_link!r}"),
        )
    shifts = []
    for (point, name), k, what, joint in zip(points, (0, 6), ("Base", "flange"), (1, 6)):
        along = float(np.dot(point - o[k], z[k]))
        off = np.linalg.norm(point - o[k] - along * z[k]) / metre
        if off > UR_SHAPE:
            raise InputError(
                f"UR's {what} is {name} of the nominal robot, which lies {off:.3g} m off joint "
                f"{joint}'s axis; on a Universal Robots arm it is on it",
                field="nominal",
            )
        shifts.append(along)
    turns = np.zeros(7)
    turns[0], turns[6] = _angle(xs[0], x, z[0]), _angle(xs[6], x, z[6])
    turns[1:6] = np.where(np.array([np.dot(v, x) for v in xs[1:6]]) < 0, np.pi, 0.0)
    return turns, shifts[0], shifts[1]


def _ur_table(robot: Robot, turns) -> tuple[dict, np.ndarray]:
    """UR's DH table (the robot's units, rad) and Base pose of the beta-free ``robot``, its frames
    turned and shifted by ``turns``: a frame turned by pi flips its link's a and alpha, frame 0
    moves to the Base and frame 6 to the flange (the last link's row takes the turn and shift
    before its a and alpha, a DH row still, and the TCP the rest)."""
    psi, s0, s6 = turns
    flip = np.append(psi[1:6] != 0.0, False)
    table = {
        "theta": _wrapped(robot.theta - psi[:6] + psi[1:]),
        "d": robot.d + np.array([-s0, 0, 0, 0, 0, s6]),
        "a": np.where(flip, -robot.a, robot.a),
        "alpha": np.where(flip, -robot.alpha, robot.alpha),
    }
    frame0 = np.eye(4) if robot.base is None else pose_xyz_rpy(robot.base)
    return table, frame0 @ screw(2, psi[0], s0)


def _check_ur_table(table: dict, length_unit: str) -> None:
    """The nominal's mapped table is UR's: theta offsets 0, UR's twists, a1 = a4 = a5 = a6 = 0 and
    d2 = d3 = 0."""
    metre = 1000.0 / LENGTH_UNITS[length_unit]
    found = [
        f"theta{k + 1} = {np.degrees(v):.6g} deg"
        for k, v in enumerate(table["theta"])
        if abs(v) > UR_SHAPE
    ]
    found += [
        f"alpha{k + 1} = {np.degrees(v):.6g} deg"
        for k, v in enumerate(table["alpha"])
        if abs(_wrapped(v - UR_ALPHA[k])) > UR_SHAPE
    ]
    found += [
        f"{f}{k + 1} = {table[f][k] / metre:.6g} m"
        for f, rows in UR_ZERO
        for k in rows
        if abs(table[f][k]) > UR_SHAPE * metre
    ]
    if found:
        raise InputError(
            "the nominal robot does not lay out as Universal Robots' DH table (theta offsets 0; "
            "alpha 90, 0, 0, 90, -90, 0 deg; a1, a4, a5, a6, d2, d3 zero), whose corrections the "
            f"UR format holds: mapped onto it, its {', '.join(found[:3])}",
            field="nominal",
        )


def _ur_robot(table: dict, base: np.ndarray, tcp, length_unit: str) -> Robot:
    rows = [{f: float(table[f][k]) for f in LINK_FIELDS} for k in range(6)]
    return make_robot(
        "ur",
        "dh",
        rows,
        tool=None if tcp is None else xyz_rpy(tcp),
        base=xyz_rpy(base),
        length_unit=length_unit,
    )


def _tcp(robot: Robot, table: dict, base: np.ndarray) -> np.ndarray:
    """The tool frame of ``robot`` in the flange frame of its UR model (both at zero, where they
    are rigid with the last link)."""
    flange = link_frames(_ur_robot(table, base, None, robot.length_unit), np.zeros(6))[6]
    return inverse(flange) @ link_frames(robot, np.zeros(robot.n_joints))[-1]


def _ur_miss(calibrated: Robot, model: Robot) -> float | None:
    """How far the UR model's tip is from the calibrated one on random readings, in the robot's
    unit, where more than 1e-9 of the reach; else None."""
    metre = 1000.0 / LENGTH_UNITS[calibrated.length_unit]
    lo, hi = calibrated.joint_bounds
    q = np.random.default_rng(0).uniform(lo, hi, (16, 6))
    miss = float(np.abs(forward_kinematics(model, q) - forward_kinematics(calibrated, q)).max())
    return None if miss <= CHECK_TOLERANCE * max(metre, calibrated.reach) else miss


def _refuse_ur_model(miss: float, tilts) -> None:
    """A UR model that misses the calibrated tip: where tilts were converted, too small for DH in
    double precision and too large to leave out; else a bug."""
    if not tilts:
        raise PlanecalError(
            f"the UR model misses the calibrated tip by {miss:.3g} (the robot's unit); this is a "
            "bug in the mapping"
        )
    raise InputError(
        ", ".join(f"beta{row} = {beta:.3g} rad" for row, beta in tilts)
        + " (Hayati's tilts of near-parallel axes) cannot be held by UR's DH table: too small "
        "for its common normal, which lies further out the smaller the tilt, to be placed in "
        "double precision, too large to leave out; calibrate with `free='dh'` (DH, base and tool "
        "only) or export the corrections as JSON or a corrected URDF",
        field="calibrated",
    )


def _wrapped(angles):
    """Angles in (-pi, pi]."""
    return np.arctan2(np.sin(angles), np.cos(angles))


def _ur_lists(table: dict, metres: float, keys: dict = UR_KEYS) -> dict:
    """``table`` under UR's ``keys``, joint 1 first: lengths in metres, angles in rad (rounding
    noise as 0)."""
    return {
        key: _numbers(table[f] * (metres if f in ("a", "d") else 1.0)) for f, key in keys.items()
    }


def _ur_pose(T: np.ndarray, metres: float) -> list[float]:
    """``[x, y, z, rx, ry, rz]`` as UR writes a pose: metres and a rotation vector in rad."""
    rotation = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    return _numbers(np.concatenate([T[:3, 3] * metres, rotation]))


def _numbers(values) -> list[float]:
    """Plain floats, those below :data:`.urdf.ROUNDING` (rounding noise) written as 0."""
    return [float(v) if abs(v) >= ROUNDING else 0.0 for v in values]
