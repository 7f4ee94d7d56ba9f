"""``planecal identifiability ROBOT.yaml TOUCHES.csv --planes PLANES.yaml [--noise SIGMA] [--json]``:
what the touches can identify of the robot as written, three ways (identified / weakly identified /
unidentifiable), and the near-parallel joints that calibrate switches to Hayati's beta."""

from __future__ import annotations

import json

from planecal.models.checks import expect_number
from planecal.models.data import load_inputs
from planecal.models.errors import InputError
from planecal.models.identifiability import DEFAULT_RANK_TOLERANCE, analyze, residual_sigma
from planecal.models.parallel_axes import near_parallel_joints, twist_threshold
from planecal.models.priors import PriorScales
from planecal.models.problem import build_problem
from planecal.solvers import get_solver

from ..calibration import DEFAULT_SOLVER, check_formulation
from .calibrate import add_input_arguments


def add_arguments(parser) -> None:
    add_input_arguments(parser)
    parser.add_argument("--rank-tolerance", type=float, default=None,
                        help="relative singular-value threshold for the numerical rank, between 0 and 1 "
                             f"(default {DEFAULT_RANK_TOLERANCE:g})")
    parser.add_argument("--noise", type=float, default=None,
                        help="RMS noise of one residual in the robot's length unit, to judge weakly identified "
                             f"directions (default: the residual sigma of a {DEFAULT_SOLVER} fit of the minimal "
                             "identifiable set)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def check_rank_tolerance(tolerance: float | None) -> None:
    if tolerance is not None and not 0 < tolerance < 1:
        raise InputError(f"--rank-tolerance must be between 0 and 1 (exclusive), got {tolerance}",
                         field="--rank-tolerance")


def fitted_noise(robot, planes, touches, formulation: str) -> tuple[float | None, str]:
    """The residual sigma of a fit of the minimal identifiable set, and where it came from (or
    None and why there is none)."""
    problem = build_problem(robot, planes, touches, formulation)
    if problem.n_residuals <= problem.n_unknowns:
        return None, "none: too few residuals for a fit"
    result = get_solver(DEFAULT_SOLVER).solve(problem)
    if not result.ok:
        return None, f"none: the {DEFAULT_SOLVER} fit ended {result.status.value}"
    return residual_sigma(problem, result.x)[0], f"residual sigma of a {DEFAULT_SOLVER} fit of the minimal set"


def main(args) -> int:
    check_formulation(args.formulation)
    check_rank_tolerance(args.rank_tolerance)
    if args.noise is not None:
        expect_number(args.noise, field="--noise", minimum=0.0, exclusive_minimum=True)
    robot, planes, touches = load_inputs(args.robot, args.touches, args.planes)
    priors = PriorScales()
    noise, noise_source = ((args.noise, "declared (--noise)") if args.noise is not None
                           else fitted_noise(robot, planes, touches, args.formulation))
    problem = build_problem(robot, planes, touches, args.formulation, free="all")
    report = analyze(problem, rank_tolerance=args.rank_tolerance, noise=noise, priors=priors)
    joints = [joint for joint in near_parallel_joints(robot, priors) if joint.added_beta]
    threshold = twist_threshold(priors)
    if args.json:
        print(json.dumps({**report.to_dict(), "n_identified": report.n_identified, "noise_source": noise_source,
                          "near_parallel": [{"row": j.row, "joints": list(j.joints), "alpha": j.alpha, "held": j.held,
                                             "change": j.robot_yaml_change()} for j in joints]}, indent=2))
    else:
        print(f"{robot.name}: {len(touches)} touches on {len(set(touches.labels))} planes, "
              f"{args.formulation} formulation")
        print(report.summary())
        print(f"noise: {noise_source}")
        for joint in joints:
            print(f"near-parallel: {joint.problem(threshold)}; calibrate gives link {joint.row} Hayati's "
                  f"beta{joint.row} itself; to do it by hand: {joint.robot_yaml_change()}")
    return 0
