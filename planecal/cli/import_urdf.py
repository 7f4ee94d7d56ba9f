"""``planecal import-urdf ROBOT.urdf --base LINK --tip LINK [--tool X,Y,Z] [--convention dh|mdh]
-o robot.yaml``: the serial chain between two links of a URDF as a robot file, exact in the
chosen convention, positions in the base link's frame, joint names as the CSV column names."""

from __future__ import annotations

from planecal.api import import_urdf
from planecal.calibration.provenance import provenance
from planecal.cli.outputs import check_output, writing
from planecal.models.errors import InputError
from planecal.models.files import ANGLE_UNITS, LENGTH_UNITS
from planecal.models.kinematics import CONVENTIONS
from planecal.models.robots import save_robot


def add_arguments(parser) -> None:
    parser.add_argument("urdf", help="the robot's URDF")
    parser.add_argument("--base", required=True, help="the link whose frame positions are given in")
    parser.add_argument("--tip", required=True, help="the link that carries the probe")
    parser.add_argument(
        "--tool",
        default="0,0,0",
        metavar="X,Y,Z",
        help="the probe tip in the tip link's frame, in metres as in URDF (default 0,0,0)",
    )
    parser.add_argument(
        "--convention",
        choices=CONVENTIONS,
        default="dh",
        help="dh (standard, default) or mdh (Craig's modified); a Hayati beta is added "
        "where consecutive axes are parallel",
    )
    parser.add_argument(
        "--length-unit",
        choices=sorted(LENGTH_UNITS),
        default="mm",
        help="length unit of the robot file (default mm; prismatic readings are then in it)",
    )
    parser.add_argument(
        "--angle-unit",
        choices=sorted(ANGLE_UNITS),
        default="rad",
        help="angle unit of the robot file and its joint readings (default rad, as ROS)",
    )
    parser.add_argument("-o", "--output", required=True, help="the robot.yaml to write")


def parse_numbers(text: str, names: tuple[str, ...], *, field: str) -> list[float]:
    """``text``, comma-separated, as one finite number per name (``X,Y,Z``)."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != len(names) or not all(abs(v) < float("inf") for v in values):
        count = {2: "two", 3: "three"}.get(len(names), str(len(names)))
        raise InputError(f"expected {count} numbers {','.join(names)}, got {text!r}", field=field)
    return values


def main(args) -> int:
    output = check_output(args.output, what="--output", inputs={"urdf": args.urdf})
    robot = import_urdf(
        args.urdf,
        args.base,
        args.tip,
        tool=parse_numbers(args.tool, ("X", "Y", "Z"), field="--tool"),
        convention=args.convention,
        length_unit=args.length_unit,
        angle_unit=args.angle_unit,
    )
    with writing(output, "--output"):
        save_robot(robot, output, provenance=provenance(args.command_line, {"urdf": args.urdf}))
    kinds = ", ".join(
        f"{n} ({'P' if p else 'R'})" for n, p in zip(robot.columns, robot.is_prismatic, strict=True)
    )
    print(
        f"wrote {args.output}: {robot.n_joints} joints {kinds}, {robot.convention}, "
        f"{robot.length_unit}/{robot.angle_unit}; positions in the frame of link {args.base!r}"
    )
    return 0
