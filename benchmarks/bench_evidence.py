"""A TALOS-shaped battery for the default calibration with noise and prior scales from the data.

    python benchmarks/bench_evidence.py [--seeds 3] [--out FILE.csv]

Cases: the 15-joint chain of ``tests/test_small_data.py`` (63 parameters) touching one table of
unknown pose, 21 and 29 training touches and 9 validation touches; errors uniform within
+-LENGTH_ERROR mm and +-ANGLE_ERROR rad, probe repeatability (the touch noise) 0.5, 1, 2 and
3 mm, encoder noise 1e-4 rad; the validation touches see the table SHIFT mm higher (it moved
between sessions).  Per case: whether ``planecal.calibrate`` with default options wrote a
robot, and the transfer RMS of the validation touches from the table fitted to the training
touches with the written robot (as figaroh scores it), against the nominal robot and the MAP fit
at the true noise and the true error scales (a baseline no user has: it knows the answer).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import planecal  # noqa: E402
from planecal.calibration.flow import ImplausibleResultError  # noqa: E402
from planecal.models.numerics import rms  # noqa: E402
from planecal.models.planes import fit_planes  # noqa: E402
from planecal.models.priors import PriorScales  # noqa: E402
from planecal.models.simulate import SimulatedPlane, SimulationSpec, simulate  # noqa: E402
from planecal.models.tips import plane_deviations  # noqa: E402
from planecal.solvers import SolverError  # noqa: E402

LENGTH_ERROR = 3.0  # mm
ANGLE_ERROR = 0.01  # rad
SHIFT = 2.0  # mm: the table's move between the training and the validation session
NOISES = (0.5, 1.0, 2.0, 3.0)  # mm
TOUCHES = (21, 29)
VALIDATION = 9


def case(touches: int, noise: float, seed: int):
    from test_small_data import long_chain

    spec = SimulationSpec(
        robot=long_chain(),
        planes=(SimulatedPlane("T", (0.0, 0.0, 1.0), -200.0, normal_known=False),),
        touches_per_plane=touches,
        test_touches_per_plane=VALIDATION,
        length_error=LENGTH_ERROR,
        angle_error=ANGLE_ERROR,
        encoder_noise=1e-4,
        probe_repeatability=noise,
        seed=seed,
    )
    return simulate(spec)


def transfer(robot, ds) -> float:
    """RMS of the validation touches from the table fitted to the training touches, the table
    moved by SHIFT between the sessions."""
    fitted = fit_planes(robot, ds.planes, ds.touches)
    return rms(plane_deviations(robot, ds.test_touches, fitted) - SHIFT)


def oracle(ds, noise: float) -> float:
    """Transfer of the MAP fit at the true noise and error scales (uniform: bound / sqrt 3)."""
    scales = PriorScales(length=LENGTH_ERROR / 3**0.5, angle=ANGLE_ERROR / 3**0.5, tool=5.0)
    try:
        c = planecal.calibrate(
            ds.nominal,
            ds.planes,
            ds.touches,
            prior=True,
            noise=noise,
            prior_scales=scales,
            accept_implausible=True,
        )
    except SolverError:
        return float("nan")
    return transfer(c.robot, ds)


def run(seeds: int) -> list[dict]:
    rows = []
    for touches in TOUCHES:
        for noise in NOISES:
            for seed in range(seeds):
                ds = case(touches, noise, seed)
                row = {"touches": touches, "noise_mm": noise, "seed": seed}
                row["nominal_mm"] = transfer(ds.nominal, ds)
                row["oracle_map_mm"] = oracle(ds, noise)
                try:
                    c = planecal.calibrate(ds.nominal, ds.planes, ds.touches)
                    row["written"], row["default_mm"] = True, transfer(c.robot, ds)
                    row["why"] = ""
                    p = c.plausibility
                    row["sigma_mm"] = p.noise if np.isfinite(p.noise_dof) else np.nan
                except (ImplausibleResultError, SolverError) as exc:
                    row["written"], row["default_mm"] = False, np.nan
                    row["why"], row["sigma_mm"] = str(exc)[:160], np.nan
                rows.append(row)
                print(
                    f"{touches:3d} touches noise {noise:3.1f} seed {seed}: "
                    f"nominal {row['nominal_mm']:.2f} oracle {row['oracle_map_mm']:.2f} "
                    f"default {row['default_mm']:.2f} written {row['written']} "
                    f"sigma {row['sigma_mm']:.3g} {row['why'][:90]}",
                    flush=True,
                )
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    rows = run(args.seeds)
    written = [r for r in rows if r["written"]]
    print(f"written {len(written)} of {len(rows)}")
    for touches in TOUCHES:
        part = [r for r in rows if r["touches"] == touches]
        med = {
            k: float(np.nanmedian([r[k] for r in part]))
            for k in ("nominal_mm", "oracle_map_mm", "default_mm")
        }
        print(f"{touches} touches, median transfer RMS mm: {med}")
    if args.out:
        with args.out.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
