"""``planecal identifiability ROBOT.yaml TOUCHES.csv --planes PLANES.yaml [--json]``."""

from __future__ import annotations

import json

from models.data import load_inputs
from models.identifiability import analyze
from models.problem import FORMULATIONS, build_problem


def add_arguments(parser) -> None:
    parser.add_argument("robot", help="robot.yaml or a built-in robot name")
    parser.add_argument("touches", help="touches.csv (plane,q1..qN)")
    parser.add_argument("--planes", required=True, help="planes.yaml")
    parser.add_argument("--formulation", default="point-to-plane", choices=FORMULATIONS)
    parser.add_argument("--rank-tolerance", type=float, default=None,
                        help="relative singular-value threshold for the numerical rank (default 1e-8)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def main(args) -> int:
    robot, planes, touches = load_inputs(args.robot, args.touches, args.planes)
    problem = build_problem(robot, planes, touches, args.formulation, free="all")
    report = analyze(problem, rank_tolerance=args.rank_tolerance)
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
    else:
        print(f"{robot.name}: {len(touches)} touches on {len(set(touches.labels))} planes, "
              f"{args.formulation} formulation")
        print(report.summary())
    return 0
