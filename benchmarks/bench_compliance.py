"""Geometric calibration against calibration with joint compliance, on a simulated 7-joint arm.

    python benchmarks/bench_compliance.py [--seeds 20] [--out results/compliance]

The arm is ``tests/data/panda_like.urdf`` (base panda_link0, probe 0.1034 m beyond panda_link8)
with the masses and centres of mass of its URDF inertials and a 1 kg payload.  It touches three
planes (x = 550, y = 350, z = 150 mm) from random configurations, 60 training and 30 held-out
touches each, with errors uniform within +-1 mm and +-0.005 rad and the default 1 mm probe step.
Cases: ``compliant`` (joints 2 and 4 at 3e-4 and 1e-3 rad per N m), ``stiffer`` (both 1e-4) and
``rigid`` (none).  Per seed and model (geometric, compliance of joints 2 and 4,
``compliance="auto"``): whether a robot was written, its held-out RMS (the held-out touches'
distance from the planes fitted to the training touches with the written robot) against the
noise floor (the same score of the actual robot), the estimated compliances, and what ``auto``
chose.  Writes ``table.csv``, ``table.md`` (medians per case and model) and ``compliance.png``.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

import planecal
from planecal.experiments.progress import open_progress
from planecal.models.compliance import gravity_torques
from planecal.models.errors import PlanecalError
from planecal.models.numerics import rms
from planecal.models.planes import fit_planes
from planecal.models.robots import save_robot
from planecal.models.simulate import SimulatedPlane, SimulationSpec, simulate
from planecal.models.tips import plane_deviations

ROOT = Path(__file__).resolve().parents[1]
URDF = ROOT / "tests" / "data" / "panda_like.urdf"
PLANES = (
    SimulatedPlane("X", (1.0, 0.0, 0.0), 550.0),
    SimulatedPlane("Y", (0.0, 1.0, 0.0), 350.0),
    SimulatedPlane("Z", (0.0, 0.0, 1.0), 150.0),
)
PAYLOAD = 1.0  # kg at the probe
CASES = {"compliant": ((2, 3e-4), (4, 1e-3)), "stiffer": ((2, 1e-4), (4, 1e-4)), "rigid": ()}
MODELS = {"geometric": None, "compliance 2, 4": [2, 4], "auto": "auto"}


def arm(directory: Path) -> Path:
    """The arm's robot file, with its URDF's masses and the payload."""
    from dataclasses import replace

    robot = planecal.import_urdf(URDF, "panda_link0", "panda_link8", tool=(0.0, 0.0, 0.1034))
    robot = replace(robot, masses=replace(robot.masses, payload=PAYLOAD))
    path = directory / "arm.yaml"
    save_robot(robot, path)
    return path


def transfer(robot, data) -> np.ndarray:
    """The held-out touches' distances from the planes fitted to the training touches."""
    train = planecal.models.kinematics.forward_kinematics(robot, data.touches.readings)
    planes = fit_planes(robot, data.planes, data.touches, train)
    return plane_deviations(robot, data.test_touches, planes)


def floor(data) -> float:
    """The noise alone: the held-out RMS of the actual robot, scored as the calibrated ones are."""
    return rms(transfer(data.actual, data))


def run(seeds: int, out: Path) -> list[dict]:
    out.mkdir(parents=True, exist_ok=True)
    robot_file = arm(out)
    rows, example = [], {}
    tasks = [(case, seed) for case in CASES for seed in range(seeds)]
    with open_progress(len(tasks), "compliance", enabled=True) as bar:
        for case, seed in tasks:
            rows += trial(robot_file, case, seed, example)
            bar.update(1)
    write(rows, example, out)
    return rows


def trial(robot_file: Path, case: str, seed: int, example: dict) -> list[dict]:
    """One seed of one case, each model calibrated on it and scored."""
    rows = []
    spec = SimulationSpec(
        robot=str(robot_file),
        planes=PLANES,
        touches_per_plane=60,
        test_touches_per_plane=30,
        length_error=1.0,
        angle_error=0.005,
        compliance=CASES[case],
        seed=seed,
    )
    data = simulate(spec)
    noise_floor = floor(data)
    for model, option in MODELS.items():
        row = {"case": case, "seed": seed, "model": model, "noise_floor_mm": noise_floor}
        try:
            calibration = planecal.calibrate(
                data.nominal, data.planes, data.touches, compliance=option
            )
        except PlanecalError as exc:
            rows.append(row | {"written": False, "why": str(exc).splitlines()[0]})
            continue
        robot = calibration.robot
        held = transfer(robot, data)
        c = np.full(robot.n_joints, np.nan) if robot.compliance is None else robot.compliance
        choice = calibration.compliance_choice
        row |= {
            "written": True,
            "held_out_rms_mm": rms(held),
            "ratio_to_floor": rms(held) / noise_floor,
            "c2": c[1],
            "c4": c[3],
            "auto_chose_compliance": "" if choice is None else choice.chosen,
            "why": "",
        }
        rows.append(row)
        if seed == 0 and case == "compliant" and model != "auto":
            torque = gravity_torques(data.nominal, data.test_touches.q)[:, 3]
            example[model] = (torque, held)
    return rows


def write(rows: list[dict], example: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fields = list(dict.fromkeys(k for row in rows for k in row))
    with open(out / "table.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fields)
        writer.writeheader()
        writer.writerows(rows)
    lines = [
        "| case | model | written | median held-out RMS (mm) | median / noise floor | "
        "median c2 | median c4 | auto chose compliance |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for case in CASES:
        for model in MODELS:
            part = [r for r in rows if r["case"] == case and r["model"] == model]
            done = [r for r in part if r["written"]]
            med = {
                k: np.median([r[k] for r in done]) if done else np.nan
                for k in ("held_out_rms_mm", "ratio_to_floor", "c2", "c4")
            }
            chose = (
                f"{sum(r['auto_chose_compliance'] is True for r in done)}/{len(done)}"
                if model == "auto"
                else ""
            )
            lines.append(
                f"| {case} | {model} | {len(done)}/{len(part)} | {med['held_out_rms_mm']:.4g} | "
                f"{med['ratio_to_floor']:.3g} | {med['c2']:.3g} | {med['c4']:.3g} | {chose} |"
            )
    truth = "; ".join(
        f"{case}: " + ", ".join(f"c{j} = {c:g}" for j, c in values)
        for case, values in CASES.items()
        if values
    )
    (out / "table.md").write_text(
        "Held-out RMS of planecal's calibration, geometric or with joint compliance, on the "
        f"simulated 7-joint arm ({truth} rad/(N m); "
        "`benchmarks/bench_compliance.py`).\n\n" + "\n".join(lines) + "\n"
    )
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.2))
    for k, case in enumerate(CASES):
        for m, model in enumerate(MODELS):
            values = [
                r["ratio_to_floor"]
                for r in rows
                if r["case"] == case and r["model"] == model and r["written"]
            ]
            x = k * (len(MODELS) + 1) + m
            left.scatter(
                np.full(len(values), x),
                values,
                s=12,
                alpha=0.6,
                color=f"C{m}",
                label=model if k == 0 else None,
            )
    left.axhline(1.0, color="0.4", lw=1, ls="--", label="noise floor")
    left.set_yscale("log")
    left.set_xticks([k * (len(MODELS) + 1) + 1 for k in range(len(CASES))], list(CASES))
    left.set_ylabel("held-out RMS / noise floor")
    left.set_title("every seed: held-out error against the noise")
    left.legend(fontsize=8)
    for m, (model, (torque, held)) in enumerate(example.items()):
        right.scatter(torque, held, s=10, alpha=0.7, color=f"C{m}", label=model)
    right.set_xlabel("gravity torque on joint 4 (N m)")
    right.set_ylabel("held-out residual (mm)")
    right.set_title("compliant case, seed 0: what the geometric model leaves")
    right.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "compliance.png", dpi=130)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "compliance")
    args = parser.parse_args()
    rows = run(args.seeds, args.out)
    print((args.out / "table.md").read_text())
    print(f"{len(rows)} rows -> {args.out}")


if __name__ == "__main__":
    main()
