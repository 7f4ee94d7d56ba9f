"""``planecal predict ROBOT.yaml JOINTS.csv [-o POSITIONS.csv]``: tip positions of a robot model
for joint readings (columns q1..qN or the robot's joint names; angles in the robot's unit, a
``# angle_unit:`` comment in the file or ``--joint-unit``).  The output keeps the input's other
columns (plane label, marker) and names the unit in its header: ``...,x_mm,y_mm,z_mm``.  With
``-o`` it prints one line saying what it wrote; without, the CSV is all it prints.

``planecal predict CALIBRATED.yaml TOUCHES.csv --planes PLANES.yaml [--reregister]``: for touches
of planes (a ``plane`` column) and a robot file ``planecal calibrate`` wrote, each touch's
signed distance from its plane and its predictive sd as two more columns
(``residual_mm,residual_sd_mm``; :func:`planecal.predict_touches`), and per plane whether its
mean residual differs from zero and what that suggests; that summary follows the line saying
what was written, or goes to standard error where the CSV goes to standard output."""

from __future__ import annotations

import csv
import io
import sys

from planecal.api import predict, predict_touches
from planecal.cli import flag_terms
from planecal.cli.outputs import check_output, writing
from planecal.models.data import (
    JointColumns,
    TouchSet,
    load_joint_records,
    load_joint_table,
    load_planes,
)
from planecal.models.errors import InputError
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
    parser.add_argument(
        "--planes",
        help="planes.yaml: with a calibrated robot file and touches (a plane column), add each "
        "touch's residual from its plane and its predictive sd; a pose given here replaces the "
        "identified one",
    )
    parser.add_argument(
        "--reregister",
        action="store_true",
        help="with --planes: fit each plane's offset (and unknown normal, 3+ touches not on one "
        "line) on these touches before scoring, as after re-touching a moved plane",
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


def residuals_csv(prediction, extra_names, extra_rows) -> str:
    """CSV text of the tips, residuals and their sd after the input's other columns (repr)."""
    unit = prediction.robot.length_unit
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(
        [
            *extra_names,
            *(f"{axis}_{unit}" for axis in "xyz"),
            f"residual_{unit}",
            f"residual_sd_{unit}",
        ]
    )
    for extra, tip, e, sd in zip(
        extra_rows, prediction.tips, prediction.residual, prediction.sd, strict=True
    ):
        writer.writerow([*extra, *(repr(float(v)) for v in (*tip, e, sd))])
    return out.getvalue()


def main_planes(args, output) -> int:
    """``--planes``: residuals and their predictive sd (see the module text)."""
    robot = load_robot(args.robot)
    planes = load_planes(args.planes)
    file = str(args.joints)
    q, lines, extra_names, extra_rows = load_joint_records(
        args.joints, JointColumns.of(robot, args.joint_unit)
    )
    if "plane" not in extra_names:
        raise InputError(
            "has no plane column: `planes` scores touches of planes (header plane,q1..qN)",
            file=file,
            field="plane",
        )
    column = extra_names.index("plane")
    labels = [row[column].strip() for row in extra_rows]
    for label, line in zip(labels, lines, strict=True):
        if not label:
            raise InputError(
                "empty plane label: give every touch the label of its plane",
                file=file,
                line=int(line),
                field="plane",
            )
    touches = TouchSet(labels, q, file, lines)
    prediction = predict_touches(args.robot, touches, planes, reregister=args.reregister)
    text, summary = (
        residuals_csv(prediction, extra_names, extra_rows),
        flag_terms(prediction.summary(), getattr(args, "flags", {})),
    )
    if output:
        with writing(output, "--output"):
            write_atomically(output, text)
        print(f"wrote {len(q)} residuals with their sd ({robot.length_unit}) to {output}")
        print(summary)
    else:
        sys.stdout.write(text)
        print(summary, file=sys.stderr)
    return 0


def main(args) -> int:
    inputs = {"robot": args.robot, "joints": args.joints}
    if args.planes:
        inputs["planes"] = args.planes
    output = check_output(args.output, what="--output", inputs=inputs)
    if args.reregister and not args.planes:
        raise InputError("re-registers planes: give them with `planes`", field="reregister")
    if args.planes:
        return main_planes(args, output)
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
