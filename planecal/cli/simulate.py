"""``planecal simulate ROBOT --planes PLANES --touches N [--errors L,A] [--noise S] -o DIR``: the
files a user brings (robot.yaml, planes.yaml, touches.csv) probed by a simulated robot with
induced errors, plus held-out touches and configurations and the truth, to rehearse a
calibration before touching a real robot.  Every option is checked, and DIR against the inputs,
before anything is simulated; the files are written all together or not at all."""

from __future__ import annotations

from planecal.api import TELL, simulate
from planecal.cli.import_urdf import parse_numbers
from planecal.cli.outputs import check_output_directory, writing
from planecal.cli.predict import add_robot_argument
from planecal.models.data import load_planes
from planecal.models.errors import InputError
from planecal.models.robots import load_robot
from planecal.models.simulate import (
    FILES,
    MAX_ENCODER_NOISE,
    MAX_TOUCHES,
    MAX_TOUCHES_PER_PLANE,
)


def add_arguments(parser) -> None:
    add_robot_argument(parser, "the nominal model: robot.yaml")
    parser.add_argument(
        "--planes",
        required=True,
        help="planes.yaml giving every plane's true normal and offset (and any gauges)",
    )
    parser.add_argument(
        "--touches",
        type=int,
        required=True,
        help=f"touches per plane, at least 3; with --test-touches at most "
        f"{MAX_TOUCHES_PER_PLANE} per plane and {MAX_TOUCHES} over all planes",
    )
    parser.add_argument(
        "--test-touches", type=int, default=10, help="held-out touches per plane (default 10)"
    )
    parser.add_argument(
        "--errors",
        default="2,0.02",
        metavar="LENGTH,ANGLE",
        help="induced errors, uniform within +-LENGTH mm and +-ANGLE rad (ANGLE at most pi; "
        "default 2,0.02)",
    )
    parser.add_argument(
        "--noise",
        type=float,
        default=0.0,
        help=f"encoder noise, standard deviation in rad, 0 to {MAX_ENCODER_NOISE:g} (default 0)",
    )
    parser.add_argument(
        "--tell",
        choices=TELL,
        default="normals",
        help="what planes.yaml tells the calibration: the normals (default), nothing, or all",
    )
    parser.add_argument(
        "--compliance",
        default=None,
        metavar="J:C,...",
        help="joint compliance of the actual robot under gravity: joint J (from 1) deflects by "
        "C rad per N m times its gravity torque (the robot file needs mass and com per link)",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of every random draw, at least 0 (default 0)"
    )
    parser.add_argument(
        "-o",
        "--output",
        required=True,
        metavar="DIR",
        help=f"directory to write the files into: {', '.join(FILES)} (none of them an input)",
    )


def main(args) -> int:
    output = check_output_directory(
        args.output,
        names=FILES,
        what="--output",
        inputs={"robot": args.robot, "planes": args.planes},
    )
    data = simulate(
        load_robot(args.robot),
        load_planes(args.planes),
        args.touches,
        test_touches=args.test_touches,
        errors=parse_numbers(args.errors, ("LENGTH", "ANGLE"), field="--errors"),
        noise=args.noise,
        tell=args.tell,
        seed=args.seed,
        compliance=parse_compliance(args.compliance),
    )
    with writing(output, "--output"):
        paths = data.write(output)
    print(f"wrote {', '.join(str(p) for p in paths.values())}")
    return 0


def parse_compliance(text: str | None) -> dict[int, float] | None:
    """``J:C,...`` as ``{J: C}`` (an InputError naming ``compliance`` where it is not that)."""
    if text is None:
        return None
    found = {}
    for item in text.split(","):
        joint, _, value = item.partition(":")
        try:
            if int(joint) in found:
                raise ValueError
            found[int(joint)] = float(value)
        except ValueError:
            raise InputError(
                f"expected J:C pairs (a joint from 1 and rad per N m, each joint once), got "
                f"{item!r}",
                field="compliance",
            ) from None
    return found
