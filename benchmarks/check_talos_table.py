"""figaroh's real TALOS table contacts through planecal's defaults (a check on public data, not a
test: the data are not shipped here, and nothing in planecal is tuned to them).

    python benchmarks/check_talos_table.py --data DIR --urdf talos_full_v2.urdf [--out DIR]

``--data``: figaroh-examples' ``examples/talos_table_contact/data/real`` (``left_train.csv``,
``left_validation.csv``, ``right_train.csv``, ``right_validation.csv``: static postures whose
gripper touched one table flush, 32 joint readings in rad after five label fields, read by
position as figaroh reads them); ``--urdf``: example-robot-data's
``robots/talos_data/robots/talos_full_v2.urdf``, the model figaroh calibrates.  Each chain is
the 15 joints from ``<side>_sole_link`` to ``gripper_<side>_base_link`` with figaroh's nominal
contact point 0.12 m below that link's origin, touching one table of unknown pose.  Per chain:
``planecal.calibrate`` with default options on the training postures, then the transfer RMS of
the validation postures (another session) from the table the training postures identify, as
figaroh scores it, against the nominal robot's and figaroh's best published figures.  The
SHA-256 of each file is checked against figaroh's protocol (v1 or v2 headers; rows identical).
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import tempfile
from pathlib import Path

import numpy as np

import planecal
from planecal.calibration.flow import ImplausibleResultError
from planecal.models.numerics import rms
from planecal.models.planes import fit_planes
from planecal.models.tips import plane_deviations

# figaroh-examples' data/real/protocol.yaml: each file's SHA-256 under protocol v1 and v2
PUBLISHED = {
    "left_train.csv": {"d2fadbf1f4a1ab5dcf5c44264f690dad15657f9802eae7794d922d69f806299b"},
    "left_validation.csv": {
        "d103a0a7a2d5394d5d8c02d8ea65af2ecbcb20b978b00746a1cef6f837df6343",
        "7d8766e78806fb72a7ea22de0e4f47881bff61b11392bbf0233f10c71202a8cd",
    },
    "right_train.csv": {
        "799fb85edc7ffa6f14250bfc59f28cf450e6f7d42f90c5e10c68f2037cb18555",
        "694cfaa811045c2ab3c5020804bca92dc2a350957b1c03490da9646080e1f63a",
    },
    "right_validation.csv": {
        "370fcb94a7a13d6dc5d2077d8c0af016982ca2117bcc0ccc58ffa87f7d628c1d",
        "e81f701f69cb7f8fc8cbf11c70eb66fd4744f7f184def9524db96729f5885a15",
    },
}
# the 32 readings of every row, in figaroh's canonical order
JOINTS = (
    [f"arm_left_{i}_joint" for i in range(1, 8)]
    + [f"arm_right_{i}_joint" for i in range(1, 8)]
    + ["gripper_left_joint", "gripper_right_joint", "head_1_joint", "head_2_joint"]
    + [f"leg_left_{i}_joint" for i in range(1, 7)]
    + [f"leg_right_{i}_joint" for i in range(1, 7)]
    + ["torso_1_joint", "torso_2_joint"]
)
LABEL_FIELDS = 5
CONTACT_POINT = (0.0, 0.0, -0.12)  # figaroh's NOMINAL_CONTACT_OFFSET, metres in the tip link
FIGAROH_BEST_MM = {"left": 4.60, "right": 7.58}  # the figures, transfer RMS


SHOWN = ("variance components", "held-out RMS", "plausible", "implausible")  # summary paragraphs


def paragraphs(summary: str) -> list[str]:
    """The summary's paragraphs: a line that is not indented starts one."""
    out: list[str] = []
    for line in summary.splitlines():
        if line.startswith(" ") and out:
            out[-1] += "\n" + line
        else:
            out.append(line)
    return out


def readings(path: Path, names: list[str]) -> np.ndarray:
    """The chain's joint readings of each posture row (rad), by position as figaroh reads them."""
    with open(path, newline="") as handle:
        rows = list(csv.reader(handle))[1:]
    index = [LABEL_FIELDS + JOINTS.index(n) for n in names]
    return np.array([[float(row[i]) for i in index] for row in rows])


def touches_file(path: Path, names: list[str], q: np.ndarray) -> Path:
    """``q`` as a planecal touches file, every posture a touch of the table ``T``."""
    lines = ["plane," + ",".join(names)] + ["T," + ",".join(map(repr, row)) for row in q.tolist()]
    path.write_text("\n".join(lines) + "\n")
    return path


def check_chain(side: str, data: Path, urdf: Path, out: Path) -> dict:
    names = (
        [f"leg_{side}_{i}_joint" for i in range(6, 0, -1)]
        + ["torso_1_joint", "torso_2_joint"]
        + [f"arm_{side}_{i}_joint" for i in range(1, 8)]
    )
    robot = planecal.import_urdf(
        urdf, f"{side}_sole_link", f"gripper_{side}_base_link", tool=CONTACT_POINT
    )
    planes_path = out / "planes.yaml"
    planes_path.write_text("planes:\n  T: {}\n")
    planes = planecal.load_planes(planes_path)
    train, validation = (
        planecal.load_touches(
            touches_file(
                out / f"{side}_{part}.csv", names, readings(data / f"{side}_{part}.csv", names)
            ),
            robot,
            planes,
        )
        for part in ("train", "validation")
    )

    def transfer(model) -> float:
        return rms(plane_deviations(model, validation, fit_planes(model, planes, train)))

    row = {"chain": side, "train": len(train), "validation": len(validation)}
    row["nominal_mm"] = transfer(robot)
    try:
        calibration = planecal.calibrate(robot, planes, train)
        row["written"], row["default_mm"] = True, transfer(calibration.robot)
        row["summary"] = calibration.summary()
    except ImplausibleResultError as refused:
        row["written"], row["default_mm"], row["summary"] = False, np.nan, str(refused)
    return row


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--urdf", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=None, help="keep the touches files here")
    args = parser.parse_args(argv)
    for name, hashes in PUBLISHED.items():
        digest = hashlib.sha256((args.data / name).read_bytes()).hexdigest()
        if digest not in hashes:
            raise SystemExit(f"{args.data / name}: SHA-256 {digest} is not figaroh's published one")
    with tempfile.TemporaryDirectory() as scratch:
        out = args.out or Path(scratch)
        out.mkdir(parents=True, exist_ok=True)
        for side in ("left", "right"):
            row = check_chain(side, args.data, args.urdf, out)
            verdict = "written" if row["written"] else "REFUSED"
            print(
                f"{side}: {row['train']} training, {row['validation']} validation postures; "
                f"{verdict}; transfer RMS nominal {row['nominal_mm']:.2f} mm, default "
                f"{row['default_mm']:.2f} mm, figaroh's best {FIGAROH_BEST_MM[side]:.2f} mm"
            )
            for paragraph in paragraphs(row["summary"]):
                if paragraph.startswith(SHOWN):
                    print("  " + paragraph.replace("\n", "\n  "))


if __name__ == "__main__":
    main()
