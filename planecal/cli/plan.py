"""``planecal plan ROBOT --planes PLANES --touches N [--criterion A|D|E] [--candidates M]
[--seed S] -o plan.csv``: where to touch.  Candidate touches put the nominal tip on each plane
(its normal and approximate offset from the planes file) within the joint limits, reached along
the normal; N of them are chosen for the criterion of the predicted covariance of the
identifiable parameters under the noise model (:mod:`planecal.models.design`).  Writes
``plane,q1..qN`` in the robot's angle unit and prints the plan against random touches."""

from __future__ import annotations

from planecal.api import plan
from planecal.cli.calibrate import add_noise_arguments, noise_flags, noise_model
from planecal.cli.outputs import check_output, writing
from planecal.models.data import load_planes
from planecal.models.design import (
    CRITERIA,
    DEFAULT_CANDIDATES,
    MAX_CANDIDATES,
    MAX_PLANNED_TOUCHES,
)
from planecal.models.robots import load_robot


def add_arguments(parser) -> None:
    parser.add_argument("robot", help="robot.yaml or a built-in robot name")
    parser.add_argument(
        "--planes",
        required=True,
        help="planes.yaml with each plane's normal and approximate offset",
    )
    parser.add_argument(
        "--touches",
        type=int,
        required=True,
        metavar="N",
        help="touches to plan, over all planes: at least 3 per plane and one per unknown (the "
        f"identifiable parameter combinations and plane offsets), at most {MAX_PLANNED_TOUCHES}",
    )
    parser.add_argument(
        "--criterion",
        default="A",
        choices=CRITERIA,
        help="A: least mean squared parameter error (default); D: smallest confidence volume; "
        "E: best worst-determined combination",
    )
    parser.add_argument(
        "--candidates",
        type=int,
        default=DEFAULT_CANDIDATES,
        metavar="M",
        help="candidate touches, spread evenly over the planes, at least N and at most "
        f"{MAX_CANDIDATES} (default {DEFAULT_CANDIDATES})",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of the candidates and random designs (default 0)"
    )
    parser.add_argument("-o", "--output", required=True, help="write the plan here (plane,q1..qN)")
    add_noise_arguments(
        parser, "noise model the plan weighs touches by (default: the paper's 0.1 mm retract step)"
    )


def main(args) -> int:
    output = check_output(
        args.output, what="--output", inputs={"robot": args.robot, "planes": args.planes}
    )
    robot = load_robot(args.robot)
    touch_plan = plan(
        robot,
        load_planes(args.planes),
        args.touches,
        criterion=args.criterion,
        candidates=args.candidates,
        seed=args.seed,
        noise=noise_model(robot, noise_flags(args)),
    )
    with writing(output, "--output"):
        touch_plan.save(output)
    print(touch_plan.summary(output))
    return 0
