"""``planecal predict ROBOT.yaml JOINTS.csv [-o POSITIONS.csv]``: tip positions of a robot model
for joint readings (columns q1..qN or the robot's joint names; angles in the robot's unit, a
``# angle_unit:`` comment in the file or ``--joint-unit``).  The output keeps the input's other
columns (plane label, marker) and names the unit in its header: ``...,x_mm,y_mm,z_mm``.  With
``-o`` it prints one line saying what it wrote; without, the CSV is all it prints."""

from __future__ import annotations

import csv
import io
import sys

from planecal.api import predict
from planecal.cli.outputs import check_output, writing
from planecal.models.data import JointColumns, load_joint_table
from planecal.models.files import ANGLE_UNITS, write_atomically
from planecal.models.robots import builtin_units_text, load_robot


def add_joint_unit_argument(parser) -> None:
    parser.add_argument(
        "--joint-unit",
        choices=sorted(ANGLE_UNITS),
        help="angle unit of the joint readings (default: the file's '# angle_unit:' comment, "
        "else the robot file's angle_unit); prismatic readings are in its length_unit",
    )


class _BuiltinRobots:
    """Formats as :func:`builtin_units_text`, read only when a help text is printed: it loads
    every built-in robot file, which each run of a command would pay for otherwise."""

    def __str__(self) -> str:
        return builtin_units_text()


def add_robot_argument(parser, text: str) -> None:
    """The robot positional, its help ``text`` followed by the built-in robots and their units."""
    action = parser.add_argument("robot", help=f"{text} or a built-in robot: %(builtin_robots)s")
    action.builtin_robots = _BuiltinRobots()  # argparse fills %(name)s from the action's attributes


def add_arguments(parser) -> None:
    add_robot_argument(parser, "robot.yaml (e.g. a calibrated one)")
    parser.add_argument(
        "joints",
        help="CSV with columns q1..qN or the robot's joint names (other columns are "
        "copied to the output)",
    )
    add_joint_unit_argument(parser)
    parser.add_argument(
        "-o", "--output", help="write the positions here instead of to standard output"
    )


def positions_csv(robot, q, extra_names=(), extra_rows=None) -> str:
    """CSV text of the tip positions after the input's other columns, every float written
    exactly (repr); the header names the length unit."""
    tips = predict(robot, q)
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow([*extra_names] + [f"{axis}_{robot.length_unit}" for axis in "xyz"])
    for extra, tip in zip(extra_rows or [[] for _ in tips], tips, strict=True):
        writer.writerow([*extra, *(repr(float(v)) for v in tip)])
    return out.getvalue()


def main(args) -> int:
    output = check_output(
        args.output, what="--output", inputs={"robot": args.robot, "joints": args.joints}
    )
    robot = load_robot(args.robot)
    q, extra_names, extra_rows = load_joint_table(
        args.joints, JointColumns.of(robot, args.joint_unit)
    )
    text = positions_csv(robot, q, extra_names, extra_rows)
    if output:
        with writing(output, "--output"):
            write_atomically(output, text)
        print(f"wrote {len(q)} tip positions ({robot.length_unit}) to {output}")
    else:
        sys.stdout.write(text)
    return 0
