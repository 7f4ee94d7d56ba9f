"""``planecal identifiability ROBOT.yaml TOUCHES.csv --planes PLANES.yaml [--noise SIGMA]
[--json]``: what the touches can identify of the robot as written, three ways (identified /
weakly identified / unidentifiable), and the near-parallel joints that calibrate switches to
Hayati's beta; the report of :func:`planecal.identifiability`, printed."""

from __future__ import annotations

from planecal.api import identifiability
from planecal.cli.calibrate import add_input_arguments
from planecal.models.data import load_inputs
from planecal.models.identifiability import DEFAULT_RANK_TOLERANCE
from planecal.solvers import DEFAULT_SOLVER


def add_arguments(parser) -> None:
    add_input_arguments(parser)
    parser.add_argument(
        "--rank-tolerance",
        type=float,
        default=None,
        help="relative singular-value threshold for the numerical rank, between 0 and 1 "
        f"(default {DEFAULT_RANK_TOLERANCE:g})",
    )
    parser.add_argument(
        "--noise",
        type=float,
        default=None,
        help="standard deviation of a touch's distance from its plane, in the robot's length unit, "
        "to judge weakly identified directions at (default: estimated from a "
        f"{DEFAULT_SOLVER} fit of the minimal identifiable set, or 0.1 mm where too few touches)",
    )
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def main(args) -> int:
    robot, planes, touches = load_inputs(args.robot, args.touches, args.planes, args.joint_unit)
    check = identifiability(
        robot,
        planes,
        touches,
        noise=args.noise,
        formulation=args.formulation,
        rank_tolerance=args.rank_tolerance,
    )
    print(check.to_json() if args.json else check.summary())
    return 0
