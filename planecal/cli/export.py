"""``planecal export CAL.yaml --urdf ORIGINAL.urdf -o calibrated.urdf``: a calibrated robot as a
corrected URDF (joint origins and axes; every link frame moved only by the calibration's own
correction), or as corrections of its nominal model: ``--format ur`` (Universal Robots'
delta_theta, delta_a, delta_d, delta_alpha corrections of UR's DH table, in metres and radians,
with the Base and TCP poses) or ``--format json``."""

from __future__ import annotations

import json

import yaml

from planecal.api import export_urdf
from planecal.calibration.provenance import provenance
from planecal.cli import flag_terms
from planecal.cli.outputs import check_output, writing
from planecal.models.corrections import corrections, ur_calibration
from planecal.models.errors import InputError
from planecal.models.files import write_atomically
from planecal.models.robots import load_robot
from planecal.models.urdf_export import nominal_for

FORMATS = ("urdf", "ur", "json")


def add_arguments(parser) -> None:
    parser.add_argument("calibrated", help="the calibrated robot.yaml (planecal calibrate -o)")
    parser.add_argument(
        "--urdf",
        help="the URDF the robot was imported from (needed for --format urdf; for ur and "
        "json it gives the nominal model)",
    )
    parser.add_argument(
        "--nominal",
        help="the nominal robot.yaml it was calibrated from (for ur and json, instead of --urdf; "
        "ur takes --urdf for a robot imported from a URDF)",
    )
    parser.add_argument(
        "--format", choices=FORMATS, default="urdf", help="urdf (default), ur or json"
    )
    parser.add_argument("-o", "--output", required=True, help="the file to write")


def main(args) -> int:
    inputs = {"calibrated": args.calibrated} | {
        k: v for k, v in (("urdf", args.urdf), ("nominal", args.nominal)) if v
    }
    output = check_output(args.output, what="--output", inputs=inputs)
    robot = load_robot(args.calibrated)
    record = provenance(args.command_line, inputs)
    if args.format == "urdf":
        if not args.urdf:
            raise InputError(
                "--format urdf needs --urdf ORIGINAL.urdf (the URDF the robot was imported from)",
                field="--urdf",
            )
        comment = (
            f"calibrated by planecal {record['planecal']} on {record['date']}: {record['command']}"
        )
        text = export_urdf(robot, args.urdf, comment=comment)
    else:
        if bool(args.urdf) == bool(args.nominal):
            raise InputError(
                f"--format {args.format} needs the nominal model: give --nominal ROBOT.yaml or "
                "--urdf ORIGINAL.urdf (one of them)",
                field="--nominal",
            )
        chain, nominal = (
            (None, load_robot(args.nominal)) if args.nominal else nominal_for(robot, args.urdf)
        )
        if args.format == "ur":
            if chain is None and nominal.urdf is not None:
                raise InputError(
                    "--format ur of a robot imported from a URDF needs --urdf ORIGINAL.urdf (UR's "
                    "Base and flange are links of it) instead of --nominal",
                    field="--urdf",
                )
            # the fix of a refusal or note is calibrate's: `free` as that command's flag
            args.flags = {**getattr(args, "flags", {}), "free": "--free"}
            ur = ur_calibration(nominal, robot, chain)
            notes = [flag_terms(note, args.flags) for note in ur.get("notes", [])]
            ur = ur | ({"notes": notes} if notes else {})
            text = yaml.safe_dump(ur | {"provenance": record}, sort_keys=False, width=100)
        else:
            text = json.dumps(corrections(nominal, robot) | {"provenance": record}, indent=2) + "\n"
    with writing(output, "--output"):
        write_atomically(output, text)
    print(f"wrote {args.output} ({args.format})")
    for note in notes if args.format == "ur" else ():
        print(f"note: {note}")
    return 0
