"""``planecal calibrate ROBOT.yaml TOUCHES.csv --planes PLANES.yaml``: identify the parameter
errors with one back-end, print a summary, and write the calibrated robot (same schema,
convention and units as the input) only when the calibration succeeded."""

from __future__ import annotations

from planecal.models.checks import expect_choice
from planecal.models.data import load_inputs
from planecal.models.errors import InputError
from planecal.models.identifiability import identifiable_problem
from planecal.models.problem import FORMULATIONS, Problem
from planecal.models.robots import save_robot
from planecal.solvers import Result, Solver, SolverError, Status, UnknownSolverError, available, get_solver

from .. import diagnostics, report
from ..diagnostics import Calibration

DEFAULT_SOLVER = "lm"
DEFAULT_FORMULATION = "point-to-plane"
DEFAULT_FOLDS = 5  # cross-validation folds when a report is written

# What to do when a back-end ends in a status that is not a success.
FIXES = {
    Status.COLLAPSED: "the data do not fix the length scale: add a gauge between two parallel planes "
                      "('gauges:' in the planes file) or a known plane offset, keep the default "
                      "--free identifiable, or add --ridge",
    Status.DIVERGED: "try --solver lm or a --ridge, and check the touches for false triggers",
    Status.MAX_ITERATIONS: "the back-end ran out of iterations: try --solver lm or a --ridge",
    Status.STALLED: "the back-end stopped making progress: try --solver lm or a --ridge",
    Status.INFEASIBLE: "the constraints cannot be met: check the planes file's known offsets and gauges",
    Status.NUMERICAL_ERROR: "the problem is ill-conditioned: keep --free identifiable or add --ridge",
    Status.FAILED: "try another --solver",
}


def add_input_arguments(parser) -> None:
    """The user's three files and the formulation: shared by calibrate and identifiability."""
    parser.add_argument("robot", help="robot.yaml or a built-in robot name")
    parser.add_argument("touches", help="touches.csv (plane,q1..qN, angles in the robot file's unit)")
    parser.add_argument("--planes", required=True, help="planes.yaml")
    parser.add_argument("--formulation", default=DEFAULT_FORMULATION,
                        help=f"{', '.join(FORMULATIONS)} (default {DEFAULT_FORMULATION})")


def add_arguments(parser) -> None:
    add_input_arguments(parser)
    parser.add_argument("--solver", default=DEFAULT_SOLVER,
                        help=f"back-end: {', '.join(available())} (default {DEFAULT_SOLVER})")
    parser.add_argument("--free", default="identifiable",
                        help="parameters to identify: 'identifiable' (default: a minimal identifiable set), "
                             "'all', or a comma-separated list of names")
    parser.add_argument("--ridge", type=float, default=None,
                        help="regulariser Lambda on the scaled parameter errors (1 unit ~ 1 length unit "
                             "of tip motion); default none")
    parser.add_argument("-o", "--output", help="write the calibrated robot here (only on success)")
    parser.add_argument("--report", metavar="DIR", help="write report.md and figures into DIR")
    parser.add_argument("--folds", type=int, default=None,
                        help=f"k-fold cross-validation on held-out touches (default {DEFAULT_FOLDS} with "
                             "--report, none without; 0 turns it off)")


def main(args) -> int:
    folds = check_folds(args.folds, args.report)
    calibration = calibrate(args.robot, args.touches, args.planes, solver=args.solver,
                            formulation=args.formulation, free=parse_free(args.free), ridge=args.ridge)
    # without --report the false-trigger screening is in-sample only (no refits): the summary counts them
    findings = diagnostics.build(calibration, folds=folds, refit=bool(args.report))
    if args.report:
        writing(report.write, findings, args.report, what="--report")
    if args.output:  # last: the calibrated robot appears only when everything else succeeded
        writing(save_robot, calibration.result.robot, args.output, what="--output")
    print(report.summary(findings, output=args.output, report_dir=args.report))
    return 0


def writing(write, value, path, *, what: str) -> None:
    try:
        write(value, path)
    except OSError as exc:
        raise InputError(f"cannot write ({exc.strerror})", file=str(path), field=what) from None


def check_formulation(formulation: str) -> None:
    expect_choice(formulation, FORMULATIONS, field="--formulation")


def check_folds(folds: int | None, report_dir) -> int:
    if folds is None:
        return DEFAULT_FOLDS if report_dir else 0
    if folds == 1 or folds < 0:
        raise InputError(f"--folds must be 0 (off) or at least 2, got {folds}", field="--folds")
    return folds


def parse_free(text: str):
    if text in ("identifiable", "all"):
        return text
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise InputError("--free needs 'identifiable', 'all' or parameter names", field="--free")
    return names


def make_solver(name: str) -> Solver:
    try:
        return get_solver(name)
    except UnknownSolverError as exc:
        raise UnknownSolverError(f"--solver: {exc}") from None


def check_enough_touches(problem: Problem, problem_all: Problem) -> None:
    """More residuals than unknowns, so the fit is overdetermined and its residual variance (hence
    every standard deviation) is defined.  With too few touches the identifiable set shrinks to
    the number of residuals, so this is where too little data shows."""
    n, N = problem.n_unknowns, problem.n_residuals
    if N <= n:
        raise InputError(f"{len(problem.touches)} touches give {N} {problem.formulation} residuals, no more than the "
                         f"{n} unknowns they would have to fix ({problem.n_params} robot parameters + "
                         f"{n - problem.n_params} plane parameters), leaving nothing to check the fit: record more "
                         f"touches (the full model has {problem_all.n_unknowns} unknowns; a reliable fit needs "
                         "several residuals per unknown) or free fewer parameters (--free)",
                         file=problem.touches.source)


def check_supported(solver: Solver, problem: Problem) -> None:
    reason = solver.unsupported_reason(problem)
    if reason:
        takers = [name for name in available() if get_solver(name).unsupported_reason(problem) is None]
        raise SolverError(f"--solver: {reason}; for this problem use --solver "
                          f"{' or '.join(takers) or 'lm'}, or change --formulation")


def solve(solver: Solver, problem: Problem) -> Result:
    """Run the back-end; a status other than success is an error naming the status and the fix."""
    result = solver.solve(problem)
    if not result.ok:
        message = " ".join(result.message.split())
        raise SolverError(f"back-end {result.solver!r} ended {result.status.value} after {result.iterations} "
                          f"iterations ({message}); no calibrated robot written. Fix: {FIXES[result.status]}")
    return result


def calibrate(robot_path, touches_path, planes_path, *, solver: str = DEFAULT_SOLVER,
              formulation: str = DEFAULT_FORMULATION, free="identifiable", ridge=None) -> Calibration:
    """Load, check, build the problem (the identifiable free set from the analysis of the problem
    with every parameter free) and solve it; raise a PlanecalError on anything that fails."""
    check_formulation(formulation)
    backend = make_solver(solver)
    robot, planes, touches = load_inputs(robot_path, touches_path, planes_path)
    problem, problem_all, findings = identifiable_problem(robot, planes, touches, formulation, free=free,
                                                          ridge=ridge)
    check_enough_touches(problem, problem_all)
    check_supported(backend, problem)
    result = solve(backend, problem)
    sources = {"robot": str(robot_path), "touches": str(touches_path), "planes": str(planes_path)}
    return Calibration(robot, planes, touches, problem, problem_all, findings, backend, result, sources)
