"""``planecal simulate ROBOT --planes PLANES --touches N [--errors L,A] [--noise S] -o DIR``: the
files a user brings (robot.yaml, planes.yaml, touches.csv) probed by a simulated robot with
induced errors, plus held-out touches and configurations and the truth, to rehearse a
calibration before touching a real robot."""

from __future__ import annotations

from planecal.cli.import_urdf import parse_point
from planecal.cli.predict import add_robot_argument
from planecal.models.data import load_planes
from planecal.models.errors import InputError
from planecal.models.files import LENGTH_UNITS
from planecal.models.robots import load_robot
from planecal.models.simulate import SimulatedPlane, SimulationSpec, simulate

KNOWN = ("normals", "nothing", "all")


def add_arguments(parser) -> None:
    add_robot_argument(parser, "the nominal model: robot.yaml")
    parser.add_argument(
        "--planes",
        required=True,
        help="planes.yaml giving every plane's true normal and offset (and any gauges)",
    )
    parser.add_argument("--touches", type=int, required=True, help="touches per plane")
    parser.add_argument(
        "--test-touches", type=int, default=10, help="held-out touches per plane (default 10)"
    )
    parser.add_argument(
        "--errors",
        default="2,0.02",
        metavar="LENGTH,ANGLE",
        help="induced errors, uniform within +-LENGTH mm and +-ANGLE rad (default 2,0.02)",
    )
    parser.add_argument(
        "--noise", type=float, default=0.0, help="encoder noise, standard deviation in rad"
    )
    parser.add_argument(
        "--tell",
        choices=KNOWN,
        default="normals",
        help="what planes.yaml tells the calibration: the normals (default), nothing, or all",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "-o", "--output", required=True, metavar="DIR", help="directory to write the files into"
    )


def main(args) -> int:
    robot = load_robot(args.robot)
    truth = load_planes(args.planes)
    untold = [p.label for p in truth.planes.values() if p.normal is None or p.offset is None]
    if untold:
        raise InputError(
            f"to simulate, every plane needs its true normal and offset; {', '.join(untold)} lack(s) "
            "them",
            file=args.planes,
            field="planes",
        )
    if args.touches < 3 or args.test_touches < 0:
        raise InputError(
            "--touches must be at least 3 and --test-touches at least 0", field="--touches"
        )
    length, angle = parse_point(args.errors + ",0", field="--errors")[:2]
    mm = 1.0 / LENGTH_UNITS[robot.length_unit]  # one millimetre in the robot's unit
    planes = tuple(
        SimulatedPlane(
            p.label, tuple(p.normal), p.offset, args.tell != "nothing", args.tell == "all"
        )
        for p in truth.planes.values()
    )
    spec = SimulationSpec(
        robot=robot,
        planes=planes,
        gauges=tuple(truth.gauges),
        touches_per_plane=args.touches,
        test_touches_per_plane=args.test_touches,
        length_error=length * mm,
        angle_error=angle,
        encoder_noise=args.noise,
        probe_step=1.0 * mm,
        approach_range=(5.0 * mm, 150.0 * mm),
        seed=args.seed,
    )
    paths = simulate(spec).write(args.output)
    print(f"wrote {', '.join(str(p) for p in paths.values())}")
    return 0
