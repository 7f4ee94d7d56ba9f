"""``planecal calibrate ROBOT.yaml TOUCHES.csv --planes PLANES.yaml``: identify the parameter
errors with one back-end, print a summary, and write the calibrated robot (same schema,
convention and units as the input) only when the calibration succeeded."""

from __future__ import annotations

import contextlib
from dataclasses import replace

from planecal.calibration.evaluation import DEFAULT_FOLDS, LEAVE_ONE_OUT_BELOW, default_folds
from planecal.calibration.flow import (
    DEFAULT_FORMULATION,
    DEFAULT_SOLVER,
    FREE_SETS,
    WEIGHTED_FORMULATION,
    calibrate,
)
from planecal.calibration.record import Calibration, check_folds
from planecal.cli import flag_terms
from planecal.cli.outputs import check_output, check_report_directory, writing
from planecal.cli.predict import add_joint_unit_argument, add_robot_argument
from planecal.models.checks import expect_number
from planecal.models.data import load_inputs
from planecal.models.errors import InputError
from planecal.models.files import ANGLE_UNITS, staged_directory
from planecal.models.formulations import FORMULATIONS
from planecal.models.kinematics import Robot
from planecal.models.noise import NoiseModel
from planecal.models.priors import ASSUMED_NOISE_MM, PriorScales, class_factor, mm_per_unit
from planecal.solvers import available

PRIORS = PriorScales()


def add_input_arguments(
    parser,
    formulation_default: str | None = DEFAULT_FORMULATION,
    default_text: str = DEFAULT_FORMULATION,
) -> None:
    """The user's three files and the formulation: shared by calibrate and identifiability."""
    add_robot_argument(parser, "robot.yaml")
    parser.add_argument(
        "touches",
        help="touches.csv (plane,q1..qN or plane,<joint names>; angles in the robot "
        "file's unit unless the file declares '# angle_unit: deg|rad')",
    )
    parser.add_argument("--planes", required=True, help="planes.yaml")
    add_joint_unit_argument(parser)
    parser.add_argument(
        "--formulation",
        default=formulation_default,
        help=f"{', '.join(FORMULATIONS)} (default {default_text})",
    )


class InstalledSolvers:
    """The installed back-ends' names, listed only when a help text is printed: listing them
    discovers the plug-ins (``importlib.metadata``), which a run of the command need not pay."""

    def __str__(self) -> str:
        return ", ".join(available())


def add_arguments(parser) -> None:
    add_input_arguments(
        parser,
        None,
        f"{WEIGHTED_FORMULATION} when a noise flag is given, else {DEFAULT_FORMULATION} "
        f"and then {WEIGHTED_FORMULATION} where its residuals estimate the noise model (the "
        "summary says which and why); --formulation NAME fits that one only",
    )
    add_noise_arguments(parser, "noise model (any of them makes the weighted fit the default)")
    solver = parser.add_argument(
        "--solver", default=DEFAULT_SOLVER, help="back-end: %(listed)s (default %(default)s)"
    )
    solver.listed = InstalledSolvers()
    parser.add_argument(
        "--free",
        default="auto",
        help="parameters to identify: 'auto' (default: a minimal identifiable set, or for small "
        "data the model that predicts held-out touches best: nominal, that set, or a MAP fit "
        "of every parameter), 'identifiable', 'dh' (a minimal identifiable set of the DH rows, "
        "base and tool, no Hayati beta: what export --format ur can hold), 'all', or a "
        "comma-separated list of names",
    )
    parser.add_argument(
        "--ridge",
        type=float,
        default=None,
        help="regulariser Lambda on the scaled parameter errors (1 unit ~ 1 length unit "
        "of tip motion); default none",
    )
    parser.add_argument(
        "--prior",
        action="store_true",
        help="MAP fit: Lambda = noise^2 / prior scale^2 per parameter (lengths "
        f"{PRIORS.length:g} mm, angles {PRIORS.angle:g} rad, tool {PRIORS.tool:g} mm, or the "
        "robot file's prior: and the --prior-* flags), on every parameter unless --free names them",
    )
    for name, what, default in (
        ("length", "link lengths a, d", f"{PRIORS.length:g} mm"),
        ("angle", "angles alpha, theta, beta", f"{PRIORS.angle:g} rad"),
        ("tool", "the tool offset", f"{PRIORS.tool:g} mm"),
        ("compliance", "modelled joint compliances (rad per N m)", f"{PRIORS.compliance:g}"),
    ):
        parser.add_argument(
            f"--prior-{name}",
            type=float,
            default=None,
            help=f"prior standard deviation of the errors of {what}, in the robot's units, for "
            f"the plausibility checks and --prior; overrides the robot file's prior.{name} "
            f"(default {default})",
        )
    parser.add_argument(
        "--compliance",
        default=None,
        metavar="JOINTS|auto",
        help="fit joint compliance under gravity, dq_i = c_i tau_i(q), needing the links' "
        "masses (mass, com per link in the robot file, or a URDF's inertials): the joints "
        "(numbers from 1 or names, comma separated), or auto: every revolute joint gravity loads "
        "where cross-validation finds the gain significant",
    )
    parser.add_argument(
        "--noise",
        type=float,
        default=None,
        help="standard deviation (RMS) of a touch's distance from its plane, in the robot's length "
        "unit: the fit's residual must be consistent with it (default "
        f"{ASSUMED_NOISE_MM:g} mm, a touch probe's), and --prior weights with it (default: "
        "estimated from the fit, or that level where too few touches)",
    )
    parser.add_argument(
        "--max-iterations",
        type=int,
        default=None,
        help="the back-end's iteration cap (its own option: max_iterations, or outer_iterations "
        "for hopfield); default the back-end's",
    )
    parser.add_argument(
        "--accept-implausible",
        action="store_true",
        help="write a result that fails the plausibility checks anyway, marked as such",
    )
    parser.add_argument("-o", "--output", help="write the calibrated robot here (only on success)")
    parser.add_argument("--report", metavar="DIR", help="write report.md and figures into DIR")
    parser.add_argument(
        "--folds",
        type=int,
        default=None,
        help=f"k-fold cross-validation on held-out touches (default with --report: leave-one-out "
        f"below {LEAVE_ONE_OUT_BELOW} touches, else {DEFAULT_FOLDS} folds; none without; "
        "0 turns it off)",
    )


def main(args) -> int:
    inputs = {"robot": args.robot, "touches": args.touches, "planes": args.planes}
    output = check_output(args.output, what="output", inputs=inputs)
    report_dir = check_report_directory(args.report, inputs=inputs)
    if args.folds is not None:
        check_folds(args.folds)
    calibration = calibrate_files(
        args.robot,
        args.touches,
        args.planes,
        joint_unit=args.joint_unit,
        solver=args.solver,
        formulation=args.formulation,
        free=parse_free(args.free),
        ridge=args.ridge,
        prior=args.prior,
        noise=args.noise,
        max_iterations=args.max_iterations,
        accept_implausible=args.accept_implausible,
        noise_flags=noise_flags(args),
        prior_flags={k: getattr(args, f"prior_{k}") for k in PriorScales.CLASSES},
        compliance=args.compliance,
    )
    folds = cv_folds(args.folds, report_dir, calibration)
    write_outputs(calibration, output, report_dir, folds, args.command_line)
    # without --report the false-trigger screening is in-sample only (no refits): the summary
    # counts them
    summary = calibration.summary(
        folds, refit=bool(report_dir), output=output, report_dir=report_dir
    )
    print(flag_terms(summary, args.flags))  # the summary's parameter names as this command's flags
    return 0


def write_outputs(calibration: Calibration, output, report_dir, folds: int, command: str) -> None:
    """The report into a directory beside ``report_dir``, then the calibrated robot (so it appears
    only when everything else succeeded), then the report moved into place; a failed write
    leaves neither output behind.  Both carry their provenance, ``command`` its command line."""
    with contextlib.ExitStack() as stack:
        if report_dir:
            stack.enter_context(writing(report_dir, "report"))
            stage = stack.enter_context(staged_directory(report_dir))
            calibration.report(stage, folds, command=command)
        if output:
            with writing(output, "output"):
                calibration.save(output, folds=folds, command=command)


def cv_folds(folds: int | None, report_dir, calibration: Calibration) -> int:
    """--folds, or its default: the scheme of :func:`~planecal.calibration.evaluation.default_folds`
    with --report, else none."""
    if folds is not None:
        return folds
    return default_folds(calibration.touches)[0] if report_dir else 0


def parse_free(text: str):
    if text in FREE_SETS:
        return text
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise InputError(
            f"needs {', '.join(map(repr, FREE_SETS))} or parameter names, got {text!r}",
            field="free",
        )
    return names


def add_noise_arguments(parser, title: str) -> None:
    """The noise model's flags (shared by calibrate and plan)."""
    noise = parser.add_argument_group(title)
    noise.add_argument(
        "--encoder-noise",
        type=float,
        metavar="SIGMA",
        help="standard deviation of each joint reading, in the robot file's angle unit",
    )
    noise.add_argument(
        "--probe-step",
        type=float,
        metavar="STEP",
        help="the probe's retract step along the normal, in the length unit: the recorded "
        "touch lies uniformly within one step (variance STEP^2/12); 0.1 for the "
        "paper's 1 mm approach / 0.1 mm retract",
    )
    noise.add_argument(
        "--repeatability",
        type=float,
        metavar="SIGMA",
        help="standard deviation of the probe's trigger point, in the length unit",
    )


NOISE_FLAGS = ("encoder_noise", "probe_step", "repeatability")  # the noise flags' destinations


def noise_flags(args) -> dict[str, float] | None:
    """The noise flags given ({destination: value}, each checked non-negative), or None if none
    is."""
    given = {dest: getattr(args, dest) for dest in NOISE_FLAGS if getattr(args, dest) is not None}
    for dest, value in given.items():
        expect_number(value, field=dest, minimum=0.0)
    return given or None


def noise_model(robot: Robot, flags: dict[str, float] | None) -> NoiseModel | None:
    """The noise model of the flags, the encoder noise converted from the robot's angle unit."""
    if flags is None:
        return None
    return NoiseModel(
        encoder=flags.get("encoder_noise", 0.0) * ANGLE_UNITS[robot.angle_unit],
        retract_step=flags.get("probe_step", 0.0),
        repeatability=flags.get("repeatability", 0.0),
    )


def calibrate_files(
    robot_path,
    touches_path,
    planes_path,
    joint_unit=None,
    prior_flags=None,
    noise_flags=None,
    **options,
) -> Calibration:
    """:func:`..calibration.calibrate` on the user's three files; ``joint_unit``: the touches'
    angle unit where given; ``prior_flags``: the ``--prior-*`` values given (None where not), in
    the robot's units; ``noise_flags``: the noise model's (see :func:`noise_flags`)."""
    robot, planes, touches = load_inputs(robot_path, touches_path, planes_path, joint_unit)
    sources = {"robot": str(robot_path), "touches": str(touches_path), "planes": str(planes_path)}
    return calibrate(
        robot,
        planes,
        touches,
        sources=sources,
        prior_scales=priors_with_flags(robot, prior_flags or {}),
        noise_model=noise_model(robot, noise_flags),
        **options,
    )


def priors_with_flags(robot: Robot, flags: dict) -> PriorScales:
    """The robot's prior scales with the ``--prior-*`` flags given (robot units) replacing them."""
    given = {k: v for k, v in flags.items() if v is not None}
    to_mm, to_rad = mm_per_unit(robot), ANGLE_UNITS[robot.angle_unit]
    PriorScales().updated(given, prefix="prior_")  # each positive and finite (--prior-*)
    return replace(
        PriorScales.for_robot(robot),
        **{k: v * class_factor(k, to_mm=to_mm, to_rad=to_rad) for k, v in given.items()},
    )
