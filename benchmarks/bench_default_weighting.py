"""The default calibration against the fit weighted at the true noise model, on a user-shaped grid.

    python benchmarks/bench_default_weighting.py [--seeds 9] [--jobs 2] [--out DIR]

Robots: the paper's PUMA 560 with a gauge (planes X, Y, Z, Z2) and the UR5 on three tilted
planes of unknown pose.  Grid per robot: touches per plane 15, 40, 100 x encoder noise 0, 2e-5,
5e-5, 1e-4 rad x probe step 1 and 0.2 mm (retract steps of a tenth) x ``seeds`` seeds (216 runs
at 9).  Per run: :func:`planecal.calibrate` with defaults (weighted where the residuals estimate
the noise model, :mod:`planecal.calibration.weighting`), with the true noise model declared, and
unweighted (``formulation="point-to-plane"``); each scored by the identifiable position RMS on
200 held-out configurations (all three aligned along the unweighted fit's unidentifiable
directions) and the held-out touches' RMS distance from their planes, or recorded as refused.
Writes ``runs.csv`` and ``table.md`` (see :func:`table`) into ``--out`` (default
results/default_weighting); exit status 1 where the default's ratio of medians to the fit at the
true noise model exceeds TARGET_RATIO.
"""

from __future__ import annotations

import argparse
import csv
import itertools
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TOUCHES = (15, 40, 100)
ENCODER = (0.0, 2e-5, 5e-5, 1e-4)
PROBE_STEP = (1.0, 0.2)
ROBOTS = ("PUMA paper, gauge", "UR5, tilted planes")
FITS = ("default", "true noise model", "unweighted")
TARGET_RATIO = 1.15


def spec(robot: str, touches: int, encoder: float, step: float, seed: int):
    from planecal.models.simulate import SimulatedPlane, paper_spec

    common = dict(
        touches_per_plane=touches,
        test_touches_per_plane=20,
        encoder_noise=encoder,
        probe_step=step,
        seed=seed,
    )
    if robot == ROBOTS[0]:
        return paper_spec(gauge=True, **common)
    tilted = (
        SimulatedPlane("A", (1.0, 0.35, 0.2), 550.0, normal_known=False),
        SimulatedPlane("B", (0.3, 1.0, -0.25), 500.0, normal_known=False),
        SimulatedPlane("C", (0.25, -0.3, 1.0), 50.0, normal_known=False),
    )
    return paper_spec(robot="ur5", planes=tilted, **common)


def run(task: tuple) -> list[dict]:
    """Every fit of one grid point and seed, scored."""
    import planecal
    from planecal.calibration.evaluation import plane_residuals
    from planecal.experiments.metrics import identifiable_position_rms
    from planecal.models.errors import PlanecalError
    from planecal.models.numerics import rms
    from planecal.models.simulate import simulate

    robot, touches, encoder, step, seed = task
    s = spec(robot, touches, encoder, step, seed)
    data = simulate(s)
    options = {
        "default": {},
        "true noise model": {"noise_model": s.noise_model()},
        "unweighted": {"formulation": "point-to-plane"},
    }
    rows, fits = [], {}
    for fit, kwargs in options.items():
        try:
            fits[fit] = planecal.calibrate(data.nominal, data.planes, data.touches, **kwargs)
        except PlanecalError as exc:
            fits[fit] = exc
    # one alignment for every fit: the unweighted fit's unidentifiable directions (an alignment on
    # each fit's own problem can settle on another minimum and score one robot far apart)
    common = fits["unweighted"].problem_all if "unweighted" not in refused(fits) else None
    for fit, c in fits.items():
        row = dict(robot=robot, touches=touches, encoder=encoder, step=step, seed=seed, fit=fit)
        if fit in refused(fits):
            rows.append(row | {"written": False, "why": str(c).splitlines()[0][:200]})
            continue
        problem_all = common or c.problem_all
        rows.append(
            row
            | {
                "written": True,
                "weighted": c.problem.is_weighted,
                "position_um": 1e3
                * identifiable_position_rms(problem_all, c.robot, data.actual, data.test_q),
                "held_out_um": 1e3 * rms(plane_residuals(c.robot, data.planes, data.test_touches)),
                "why": "" if c.weighting is None else c.weighting.reason[:200],
            }
        )
    return rows


def refused(fits: dict) -> set[str]:
    return {name for name, c in fits.items() if isinstance(c, Exception)}


def table(rows: list[dict]) -> str:
    """Per robot and fit: runs written, weighted, the medians of both scores, and against the fit
    at the true noise model the ratio of the position medians, the geometric mean of the per-run
    ratios and the worst grid cell's ratio of medians (over its seeds)."""
    lines = [
        "| robot | fit | written | weighted | median position RMS (µm) | median held-out (µm) | "
        "ratio of medians | geometric mean ratio | worst cell |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for robot in ROBOTS:
        truth = {
            key(r): r["position_um"]
            for r in rows
            if r["robot"] == robot and r["fit"] == "true noise model" and r["written"]
        }
        for fit in FITS:
            part = [r for r in rows if r["robot"] == robot and r["fit"] == fit]
            done = [r for r in part if r["written"]]
            paired = [r for r in done if key(r) in truth]
            position = np.median([r["position_um"] for r in done])
            ratios = np.log([r["position_um"] / truth[key(r)] for r in paired])
            cells = {}
            for r in paired:
                cells.setdefault(key(r)[:4], []).append((r["position_um"], truth[key(r)]))
            worst = max(
                np.median([a for a, _ in v]) / np.median([b for _, b in v]) for v in cells.values()
            )
            lines.append(
                f"| {robot} | {fit} | {len(done)}/{len(part)} | "
                f"{sum(bool(r['weighted']) for r in done)} | {position:.3g} | "
                f"{np.median([r['held_out_um'] for r in done]):.3g} | "
                f"{position / np.median(list(truth.values())):.3f} | "
                f"{np.exp(np.mean(ratios)):.3f} | {worst:.3f} |"
            )
    return "\n".join(lines) + "\n"


def key(row: dict) -> tuple:
    return row["robot"], row["touches"], row["encoder"], row["step"], row["seed"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=9)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "default_weighting")
    args = parser.parse_args()
    from planecal.experiments.progress import open_progress

    tasks = list(itertools.product(ROBOTS, TOUCHES, ENCODER, PROBE_STEP, range(args.seeds)))
    rows = []
    with (
        ProcessPoolExecutor(args.jobs) as pool,
        open_progress(len(tasks), "default weighting", enabled=True) as bar,
    ):
        for part in pool.map(run, tasks, chunksize=4):
            rows += part
            bar.update(1)
    args.out.mkdir(parents=True, exist_ok=True)
    fields = list(dict.fromkeys(k for r in rows for k in r))
    with open(args.out / "runs.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fields)
        writer.writeheader()
        writer.writerows(rows)
    text = (
        "The default calibration against the fit weighted at the true noise model and the "
        f"unweighted one ({len(tasks)} runs; `benchmarks/bench_default_weighting.py`).\n\n"
        + table(rows)
    )
    (args.out / "table.md").write_text(text)
    print(text)
    missed = [
        line
        for line in text.splitlines()
        if "| default |" in line and float(line.rstrip(" |").rsplit("|", 1)[-1]) > TARGET_RATIO
    ]
    return 1 if missed else 0


if __name__ == "__main__":
    raise SystemExit(main())
