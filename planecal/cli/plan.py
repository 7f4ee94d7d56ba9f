"""``planecal plan ROBOT --planes PLANES --touches N [--criterion A|D|E] [--candidates M]
[--seed S] -o plan.csv``: where to touch.  Candidate touches put the nominal tip on each plane
(its normal and approximate offset from the planes file) within the joint limits, reached along
the normal; N of them are chosen for the criterion of the predicted covariance of the
identifiable parameters under the noise model (:mod:`planecal.models.design`).  Writes
``plane,q1..qN`` in the robot's angle unit and prints the plan against random touches."""

from __future__ import annotations

import numpy as np

from planecal.cli.calibrate import add_noise_arguments, noise_flags, noise_model
from planecal.cli.outputs import check_output, writing
from planecal.models.checks import expect_number
from planecal.models.data import load_planes, save_touches
from planecal.models.design import CRITERIA, DEFAULT_CANDIDATES, Plan, plan_touches
from planecal.models.formatting import format_number
from planecal.models.noise import NoiseModel
from planecal.models.robots import load_robot

ASSUMED_NOISE = NoiseModel(retract_step=0.1, source="assumed (the paper's 0.1 mm retract step)")


def add_arguments(parser) -> None:
    parser.add_argument("robot", help="robot.yaml or a built-in robot name")
    parser.add_argument(
        "--planes",
        required=True,
        help="planes.yaml with each plane's normal and approximate offset",
    )
    parser.add_argument(
        "--touches", type=int, required=True, metavar="N", help="touches to plan, over all planes"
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
        help=f"candidate touches, spread evenly over the planes (default {DEFAULT_CANDIDATES})",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of the candidates and random designs (default 0)"
    )
    parser.add_argument("-o", "--output", required=True, help="write the plan here (plane,q1..qN)")
    add_noise_arguments(
        parser, "noise model the plan weighs touches by (default: the paper's 0.1 mm retract step)"
    )


def main(args) -> int:
    for flag, value, least in (
        ("--touches", args.touches, 1),
        ("--candidates", args.candidates, 1),
        ("--seed", args.seed, 0),
    ):
        expect_number(value, field=flag, integer=True, minimum=least)
    output = check_output(
        args.output, what="--output", inputs={"robot": args.robot, "planes": args.planes}
    )
    robot = load_robot(args.robot)
    planes = load_planes(args.planes)
    noise = noise_model(robot, noise_flags(args)) or ASSUMED_NOISE
    plan = plan_touches(
        robot, planes, args.touches, noise, args.criterion, args.candidates, args.seed
    )
    with writing(output, "--output"):
        save_touches(plan.touches, output, angle_unit=robot.angle_unit)
    print(summary(plan, robot.parameter_names, noise, output))
    return 0


def summary(plan: Plan, names: list[str], noise: NoiseModel, output: str) -> str:
    counts = ", ".join(
        f"{label} {int(np.sum(plan.touches.labels == label))}"
        for label in plan.touches.plane_labels
    )
    share, direction = plan.largest_variance
    top = np.argsort(-np.abs(direction))[:3]
    along = ", ".join(
        f"{names[j]} {format_number(direction[j] / np.abs(direction).max(), 2)}" for j in top
    )
    lines = [
        f"planned {len(plan.touches)} touches ({counts}) from {plan.candidates} candidates for criterion "
        f"{plan.criterion}, weighing by the noise model ({noise.describe()}); written to {output}",
        f"criterion {plan.criterion}: planned {format_number(plan.value)}, random {format_number(np.mean(plan.random_values))} "
        f"(mean of {len(plan.random_values)} random designs of {len(plan.touches)} touches spread evenly over the planes)",
        f"Cramér–Rao trace of the identifiable parameters (length units^2, angles times reach): planned "
        f"{format_number(plan.crb_trace)}, random {format_number(plan.random_crb_trace)} "
        f"({format_number(plan.crb_trace / plan.random_crb_trace, 2)} x)",
        f"largest predicted variance: {format_number(100 * share, 2)} % of the trace, along {along} "
        "(scaled units): a gauge or a plane that constrains this combination helps most",
    ]
    if not plan.scale_observable:
        lines.append(
            "the length scale is NOT observable from these planes: a gauge (two parallel planes a known "
            "distance apart) fixes it, whatever the touches"
        )
    return "\n".join(lines)
