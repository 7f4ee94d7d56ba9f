"""``planecal predict ROBOT.yaml JOINTS.csv [-o POSITIONS.csv]``: tip positions of a robot model
(columns ``x,y,z`` in the robot's length unit) for joint readings ``q1..qN`` (in its angle unit)."""

from __future__ import annotations

import sys

from planecal.models.data import load_joints
from planecal.models.kinematics import forward_kinematics
from planecal.models.files import write_atomically
from planecal.models.robots import load_robot

from .outputs import check_output, writing


def add_arguments(parser) -> None:
    parser.add_argument("robot", help="robot.yaml (e.g. a calibrated one) or a built-in robot name")
    parser.add_argument("joints", help="CSV with columns q1..qN (extra columns are ignored)")
    parser.add_argument("-o", "--output", help="write the positions here instead of to standard output")


def positions_csv(robot, q) -> str:
    """CSV text of the tip positions, every float written exactly (repr)."""
    tips = forward_kinematics(robot, q)
    return "x,y,z\n" + "".join(",".join(repr(float(v)) for v in row) + "\n" for row in tips)


def main(args) -> int:
    output = check_output(args.output, what="--output", inputs={"robot": args.robot, "joints": args.joints})
    robot = load_robot(args.robot)
    q = load_joints(args.joints, n_joints=robot.n_joints, angle_unit=robot.angle_unit)
    text = positions_csv(robot, q)
    if output:
        with writing(output, "--output"):
            write_atomically(output, text)
    else:
        sys.stdout.write(text)
    return 0
