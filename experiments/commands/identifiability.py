"""``planecal identifiability ROBOT.yaml TOUCHES.csv --planes PLANES.yaml [--json]``."""

from __future__ import annotations

import json

from planecal.models.data import load_inputs
from planecal.models.errors import InputError
from planecal.models.identifiability import DEFAULT_RANK_TOLERANCE, analyze
from planecal.models.problem import build_problem

from ..calibration import check_formulation
from .calibrate import add_input_arguments


def add_arguments(parser) -> None:
    add_input_arguments(parser)
    parser.add_argument("--rank-tolerance", type=float, default=None,
                        help="relative singular-value threshold for the numerical rank, between 0 and 1 "
                             f"(default {DEFAULT_RANK_TOLERANCE:g})")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def check_rank_tolerance(tolerance: float | None) -> None:
    if tolerance is not None and not 0 < tolerance < 1:
        raise InputError(f"--rank-tolerance must be between 0 and 1 (exclusive), got {tolerance}",
                         field="--rank-tolerance")


def main(args) -> int:
    check_formulation(args.formulation)
    check_rank_tolerance(args.rank_tolerance)
    robot, planes, touches = load_inputs(args.robot, args.touches, args.planes, args.joint_unit)
    problem = build_problem(robot, planes, touches, args.formulation, free="all")
    report = analyze(problem, rank_tolerance=args.rank_tolerance)
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
    else:
        print(f"{robot.name}: {len(touches)} touches on {len(set(touches.labels))} planes, "
              f"{args.formulation} formulation")
        print(report.summary())
    return 0
