"""A calibration as corrections of the nominal model: a plain mapping (JSON) and Universal
Robots' calibration yaml (``dh_theta``, ``dh_a``, ``dh_d``, ``dh_alpha``: one correction per
joint, metres and radians)."""

from __future__ import annotations

from .errors import InputError
from .files import LENGTH_UNITS
from .kinematics import LINK_FIELDS, Robot

UR_KEYS = {"theta": "dh_theta", "a": "dh_a", "d": "dh_d", "alpha": "dh_alpha"}
UNREPRESENTABLE = 1e-12  # a correction larger than this that a format has no place for is refused


def check_same_model(nominal: Robot, calibrated: Robot) -> None:
    if (
        nominal.parameter_names != calibrated.parameter_names
        or nominal.convention != calibrated.convention
    ):
        raise InputError(
            f"the nominal robot ({nominal.convention}, {len(nominal.parameter_names)} parameters) is "
            f"not the model the calibrated one ({calibrated.convention}, "
            f"{len(calibrated.parameter_names)} parameters) was calibrated from",
            field="--nominal",
        )


def corrections(nominal: Robot, calibrated: Robot) -> dict:
    """Per parameter its nominal value, calibrated value and correction, in the robot's length
    unit and radians."""
    check_same_model(nominal, calibrated)
    return {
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


def ur_calibration(nominal: Robot, calibrated: Robot) -> dict:
    """UR's DH corrections; refused where the calibration corrected something they cannot hold
    (a Hayati beta, the base or the tool) or the robot is not a standard-DH revolute arm."""
    check_same_model(nominal, calibrated)
    if calibrated.convention != "dh" or calibrated.is_prismatic.any():
        raise InputError(
            "the UR format holds standard DH corrections of revolute joints; this robot is "
            f"{calibrated.convention} with joint types {', '.join(calibrated.joint_types or ())}",
            field="--format",
        )
    delta = calibrated.parameters - nominal.parameters
    layout = calibrated.layout()
    in_dh = {row[f] for row in layout for f in LINK_FIELDS}
    lost = [
        n
        for j, n in enumerate(calibrated.parameter_names)
        if j not in in_dh and abs(delta[j]) > UNREPRESENTABLE
    ]
    if lost:
        raise InputError(
            f"the calibration corrected {', '.join(lost)}, which UR's dh_theta/dh_a/dh_d/dh_alpha "
            "cannot hold: export --format json or to URDF instead, or calibrate with --free naming "
            "only a, d, alpha and theta parameters",
            field="--format",
        )
    metres = LENGTH_UNITS[calibrated.length_unit] / 1000.0
    return {
        key: [float(delta[row[f]] * (metres if f in ("a", "d") else 1.0)) for row in layout]
        for f, key in UR_KEYS.items()
    }
