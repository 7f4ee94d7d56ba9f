"""Touch planning time: candidates, information and greedy + exchange choice (target: 1 000
candidates x 120 touches under 5 s), and the touch-design study.

    python benchmarks/bench_planning.py [--candidates 1000] [--touches 120] [--criteria I G A D E]
    python benchmarks/bench_planning.py --study results/design_study [--seeds 20]

PUMA 560, three base-aligned planes plus a gauge plane, encoder noise 1e-5 rad and the 0.1 mm
retract step; prints per criterion the time, the plan's predicted tip RMS over the task region
and its Cramér–Rao trace against random touches.

``--study DIR``: the "touch design" variant of ``experiments/configs/design_study.toml`` (random,
A, D, E, I and G touches, simulated by the runner's own trials, ``lm`` fitting them) over
``--seeds`` seeds: per design the mean Cramér–Rao trace, the tip RMS the bound predicts on the
held-out configurations (at the truth, after the position metric's alignment) and the realised
held-out position RMS; written to DIR/touch_design.md and DIR/tables/touch_design.csv.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

TARGET_SECONDS = 5.0
STUDY_VARIANT = "touch design"
STUDY_SOLVER = "lm"


def timing(args) -> int:
    from planecal.models.data import Gauge, PlaneSet, PlaneSpec
    from planecal.models.design import plan_touches
    from planecal.models.noise import NoiseModel
    from planecal.models.robots import load_robot

    robot = load_robot("puma560-paper")
    poses = {
        "X": ([1, 0, 0], 500.0),
        "Y": ([0, 1, 0], 500.0),
        "Z": ([0, 0, 1], 0.0),
        "Z2": ([0, 0, 1], 200.0),
    }
    planes = PlaneSet(
        {k: PlaneSpec(k, np.array(n, float), c) for k, (n, c) in poses.items()},
        [Gauge("Z", "Z2", 200.0)],
    )
    worst = 0.0
    for criterion in args.criteria:
        start = time.perf_counter()
        plan = plan_touches(
            robot, planes, args.touches, NoiseModel(1e-5, 0.1), criterion, args.candidates
        )
        elapsed = time.perf_counter() - start
        worst = max(worst, elapsed)
        print(
            f"{criterion}: {elapsed:.2f} s; predicted tip RMS {plan.tip_rms:.4g} vs random "
            f"{plan.random_tip_rms:.4g} mm ({plan.tip_rms / plan.random_tip_rms:.2f} x); "
            f"Cramér–Rao trace {plan.crb_trace:.4g} vs random {plan.random_crb_trace:.4g} "
            f"({plan.crb_trace / plan.random_crb_trace:.2f} x)"
        )
    print(
        f"{args.candidates} candidates x {args.touches} touches: slowest {worst:.2f} s (target "
        f"under {TARGET_SECONDS:g} s)"
    )
    return 0 if worst < TARGET_SECONDS else 1


def study(out: Path, seeds: int) -> int:
    """The touch-design comparison (see the module docstring)."""
    import pandas as pd

    from planecal.experiments import metrics, trials
    from planecal.experiments.config import load_config
    from planecal.experiments.schema import Trial
    from planecal.experiments.tables import markdown

    config = load_config("design_study")
    settings = {
        t.setting.setting_id: t for t in config.trials() if t.setting.variant == STUDY_VARIANT
    }
    work = [
        Trial(t.setting, seed, tuple(s for s in t.solvers if s.label == STUDY_SOLVER))
        for t in settings.values()
        for seed in range(seeds)
    ]
    start = time.perf_counter()
    prepared = trials.prepare_all(work)
    records = []
    for trial, ready in zip(work, prepared, strict=True):
        design = trial.setting["design"]
        if isinstance(ready, str):
            records.append({"design": design, "seed": trial.seed, "status": ready})
            continue
        ds = ready.dataset
        row = trials.solve_and_score(ready, trial.solvers[0])
        predicted = metrics.predicted_tip_rms(
            ready.problem_all,
            ds.actual,
            ds.touches,
            ds.planes,
            {k: n for k, (n, _) in ds.true_planes.items()},
            ds.spec.noise_model(),
            ds.test_q,
            ds.align_q,
        )
        records.append(
            {
                "design": design,
                "seed": trial.seed,
                "status": row["status"],
                "touches": len(ds.touches),
                "crb_trace": ready.shared["crb_trace"],
                "predicted_tip_rms": predicted,
                "position_rms": row.get("position_rms", np.nan),
            }
        )
    elapsed = time.perf_counter() - start
    frame = pd.DataFrame(records)
    table = _summary(frame, [t.setting["design"] for t in settings.values()])
    (out / "tables").mkdir(parents=True, exist_ok=True)
    frame.to_csv(out / "tables" / "touch_design_seeds.csv", index=False)
    table.to_csv(out / "tables" / "touch_design.csv", index=False)
    setting = next(iter(settings.values())).setting
    text = "\n".join(
        [
            "# design_study: touch design",
            "",
            f"PUMA 560, planes {' '.join(p.label for p in setting.planes)} (gauge Z-Z2 200 mm), "
            f"{setting['touches_per_plane']} touches per plane, encoder noise "
            f"{setting['noise.encoder']:g} rad, probe step {setting['noise.probe_step']:g} mm; "
            f"the calibration touches random or planned for each criterion on the nominal "
            f"model, fitted by `{STUDY_SOLVER}` (point-to-plane, minimal identifiable set), "
            f"{seeds} seeds.",
            "",
            markdown(table),
            "",
            "Cramér–Rao trace: of the identifiable parameter combinations (scaled units squared), "
            "mean over seeds. Predicted tip RMS: what the bound predicts for the held-out "
            "position error (at the truth, on the held-out configurations, after the alignment "
            "the position metric fits on other configurations: a translation, the "
            "unidentifiable directions), root of the mean over seeds of its square. Realised: "
            "the held-out position RMS of the fit, root mean square over converged seeds, and "
            "its median. The ratios are to random touches.",
            "",
            f"Made by `python benchmarks/bench_planning.py --study {out} --seeds {seeds}` "
            f"({elapsed:.0f} s).",
            "",
        ]
    )
    (out / "touch_design.md").write_text(text)
    print(text)
    return 0


def _summary(frame, designs: list[str]):
    import pandas as pd

    rows = []
    for design in designs:
        part = frame[frame["design"] == design]
        ok = part[part["status"] == "converged"]
        rows.append(
            {
                "design": design,
                "seeds": len(part),
                "converged": f"{len(ok)}/{len(part)}",
                "touches (mean)": part["touches"].mean(),
                "Cramér–Rao trace": part["crb_trace"].mean(),
                "predicted tip RMS (mm)": np.sqrt(np.mean(part["predicted_tip_rms"] ** 2)),
                "realised tip RMS (mm)": np.sqrt(np.mean(ok["position_rms"] ** 2)),
                "realised median (mm)": ok["position_rms"].median(),
            }
        )
    table = pd.DataFrame(rows)
    base = table[table["design"] == "random"].iloc[0]
    for column, name in (
        ("Cramér–Rao trace", "trace / random"),
        ("predicted tip RMS (mm)", "predicted / random"),
        ("realised tip RMS (mm)", "realised / random"),
    ):
        table[name] = table[column] / base[column]
    return table


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--candidates", type=int, default=1000)
    parser.add_argument("--touches", type=int, default=120)
    parser.add_argument("--criteria", nargs="+", default=["I", "G", "A", "D", "E"])
    parser.add_argument("--study", type=Path, metavar="DIR", help="run the touch-design study")
    parser.add_argument("--seeds", type=int, default=20, help="seeds of the study (default 20)")
    args = parser.parse_args()
    if args.study is not None:
        return study(args.study, args.seeds)
    return timing(args)


if __name__ == "__main__":
    raise SystemExit(main())
