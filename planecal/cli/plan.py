"""``planecal plan ROBOT --planes PLANES --touches N [--criterion I|G|A|D|E] [--region CONFIGS.csv]
[--given TOUCHES.csv] [--until-rms LENGTH] [--candidates M] [--seed S] -o plan.csv``: where to
touch.  Candidate touches put the nominal tip on each plane (its normal and approximate offset
from the planes file) within the joint limits, reached along the normal; N of them are chosen for
the criterion, by default the predicted tip error over the task region (configurations spread
over the joint limits, or those of ``--region``), starting from the information of the touches
already recorded (``--given``); ``--until-rms`` adds touches until the predicted tip RMS reaches
the target (:mod:`planecal.models.design`).  Writes ``plane,q1..qN`` in the robot's angle unit
and prints the plan against random touches."""

from __future__ import annotations

from planecal.api import plan
from planecal.cli.calibrate import add_noise_arguments, noise_flags, noise_model
from planecal.cli.outputs import check_output, writing
from planecal.models.data import load_planes, load_touches
from planecal.models.design import (
    CRITERIA,
    DEFAULT_CANDIDATES,
    DEFAULT_CRITERION,
    MAX_CANDIDATES,
    MAX_PLANNED_TOUCHES,
    REGION_CONFIGURATIONS,
    UNTIL_RMS_CAP,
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
        metavar="N",
        help="touches to plan, over all planes: with the given ones at least 3 per plane and one "
        "per unknown (the identifiable parameter combinations and plane offsets), at most "
        f"{MAX_PLANNED_TOUCHES}; with --until-rms the most to add (default {UNTIL_RMS_CAP}); "
        "required otherwise",
    )
    parser.add_argument(
        "--criterion",
        default=DEFAULT_CRITERION,
        choices=CRITERIA,
        help="I: least mean predicted tip variance over the task region (default); G: least "
        "largest one; A: least mean squared parameter error; D: smallest confidence volume; "
        "E: best worst-determined combination",
    )
    parser.add_argument(
        "--region",
        metavar="CONFIGS.csv",
        help="the task region: a CSV of configurations (q1..qN or the robot's joint names, in "
        f"its angle unit) the tip should be accurate at (default: {REGION_CONFIGURATIONS} "
        "configurations uniform within the joint limits)",
    )
    parser.add_argument(
        "--given",
        metavar="TOUCHES.csv",
        help="touches already recorded (plane,q1..qN): the plan proposes the next ones",
    )
    parser.add_argument(
        "--until-rms",
        type=float,
        metavar="LENGTH",
        help="add touches until the predicted tip RMS over the region reaches this (the robot's "
        "length unit), --touches at most, and say how many it took",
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
        "--seed",
        type=int,
        default=0,
        help="seed of the candidates, the default region and the random designs (default 0)",
    )
    parser.add_argument("-o", "--output", required=True, help="write the plan here (plane,q1..qN)")
    add_noise_arguments(
        parser, "noise model the plan weighs touches by (default: the paper's 0.1 mm retract step)"
    )


def main(args) -> int:
    inputs = {"robot": args.robot, "planes": args.planes}
    inputs.update({k: v for k, v in (("region", args.region), ("given", args.given)) if v})
    output = check_output(args.output, what="--output", inputs=inputs)
    robot = load_robot(args.robot)
    planes = load_planes(args.planes)
    given = None if args.given is None else load_touches(args.given, robot, planes, min_per_plane=0)
    touch_plan = plan(
        robot,
        planes,
        args.touches,
        criterion=args.criterion,
        candidates=args.candidates,
        seed=args.seed,
        noise=noise_model(robot, noise_flags(args)),
        region=args.region,
        given=given,
        until_rms=args.until_rms,
    )
    with writing(output, "--output"):
        touch_plan.save(output)
    print(touch_plan.summary(output))
    return 0
