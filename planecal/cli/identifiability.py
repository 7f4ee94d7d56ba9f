"""``planecal identifiability ROBOT.yaml TOUCHES.csv --planes PLANES.yaml [--noise SIGMA] [--json]``:
what the touches can identify of the robot as written, three ways (identified / weakly identified /
unidentifiable), and the near-parallel joints that calibrate switches to Hayati's beta."""

from __future__ import annotations

import json

from planecal.calibration.flow import DEFAULT_SOLVER, check_formulation
from planecal.calibration.map_fit import declared_noise, noise_level
from planecal.cli.calibrate import add_input_arguments
from planecal.models.data import load_inputs
from planecal.models.errors import InputError
from planecal.models.identifiability import DEFAULT_RANK_TOLERANCE, analyze
from planecal.models.parallel_axes import near_parallel_joints, twist_threshold
from planecal.models.priors import PriorScales
from planecal.models.problem import build_problem
from planecal.solvers import get_solver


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


def check_rank_tolerance(tolerance: float | None) -> None:
    if tolerance is not None and not 0 < tolerance < 1:
        raise InputError(
            f"--rank-tolerance must be between 0 and 1 (exclusive), got {tolerance}",
            field="--rank-tolerance",
        )


def main(args) -> int:
    check_formulation(args.formulation)
    check_rank_tolerance(args.rank_tolerance)
    declared = None if args.noise is None else declared_noise(args.noise)
    robot, planes, touches = load_inputs(args.robot, args.touches, args.planes, args.joint_unit)
    priors = PriorScales()
    minimal = build_problem(
        robot, planes, touches, args.formulation, rank_tolerance=args.rank_tolerance
    )
    try:
        noise = noise_level(minimal, get_solver(DEFAULT_SOLVER), declared)
        sigma, noise_source = noise.sigma, noise.describe(robot.length_unit)
    except InputError as exc:  # residuals that are not lengths, too few to estimate their noise
        sigma, noise_source = None, f"no noise level: {exc}"
    problem = build_problem(robot, planes, touches, args.formulation, free="all")
    report = analyze(problem, rank_tolerance=args.rank_tolerance, noise=sigma, priors=priors)
    joints = [joint for joint in near_parallel_joints(robot, priors) if joint.added_beta]
    threshold = twist_threshold(priors)
    if args.json:
        print(
            json.dumps(
                {
                    **report.to_dict(),
                    "n_identified": report.n_identified,
                    "noise_source": noise_source,
                    "near_parallel": [
                        {
                            "row": j.row,
                            "joints": list(j.joints),
                            "alpha": j.alpha,
                            "held": j.held,
                            "change": j.robot_yaml_change(),
                        }
                        for j in joints
                    ],
                },
                indent=2,
            )
        )
    else:
        print(
            f"{robot.name}: {len(touches)} touches on {len(touches.plane_labels)} planes, "
            f"{args.formulation} formulation"
        )
        print(report.summary())
        print(noise_source)
        for joint in joints:
            print(
                f"near-parallel: {joint.problem(threshold)}; calibrate gives link {joint.row} Hayati's "
                f"beta{joint.row} itself; to do it by hand: {joint.robot_yaml_change()}"
            )
    return 0
