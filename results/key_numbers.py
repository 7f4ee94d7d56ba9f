"""The numbers results/README.md quotes, recomputed from the committed runs.csv files and the
touch-design study's table (design_study/tables/touch_design.csv):

    python results/key_numbers.py

prints one Markdown paragraph per sweep config (medians over converged seeds, as the tables) and
one for the touch designs (their ratios to random touches)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from planecal.experiments.config import load_config
from planecal.experiments.plots import growth_exponent
from planecal.experiments.runs import CONVERGED, RunsFile
from planecal.experiments.tables import efficiency
from planecal.models.formatting import (
    format_length,
    format_milliseconds,
    format_setting,
    format_significant,
)

HERE = Path(__file__).parent


def rows(name: str):
    frame = RunsFile(HERE / name / "runs.csv").frame()
    wanted = {t.row_id(s) for t in load_config(name).trials() for s in t.solvers}
    return frame[frame["row_id"].isin(wanted)]


def position(group) -> str:
    ok = group[group["status"] == CONVERGED]
    return format_length(ok["position_rms"].median(), "mm") if len(ok) else "–"


def converged(group) -> str:
    return f"{int((group['status'] == CONVERGED).sum())}/{len(group)}"


def noise_robustness() -> list[str]:
    frame = rows("noise_robustness")
    out = []
    for variant, by_variant in frame.groupby("variant", sort=False):
        lm = by_variant[by_variant["solver"] == "lm"]
        steps = [
            f"{format_setting(level)} rad: {position(g)} (efficiency "
            f"{format_significant(efficiency(g[g['status'] == CONVERGED]), 2)})"
            for level, g in lm.groupby("noise.encoder")
        ]
        out.append(
            f"*{variant}*, lm, held-out position error at encoder noise " + "; ".join(steps) + "."
        )
        huber = by_variant[by_variant["solver"] == "huber"]
        if by_variant["noise.false_trigger_rate"].max() > 0 and len(huber):
            level = 1e-5
            out.append(
                f"With false triggers at {format_setting(level)} rad, huber "
                f"{position(huber[huber['noise.encoder'] == level])} against lm "
                f"{position(lm[lm['noise.encoder'] == level])}."
            )
    return out


def design_study() -> list[str]:
    frame = rows("design_study")
    lm = frame[frame["solver"] == "lm"]
    out = []
    for variant, group in lm.groupby("variant", sort=False):
        keys = [
            c
            for c in ("n_planes", "touches_per_plane", "ridge", "formulation", "design")
            if group[c].nunique() > 1
        ]
        if keys:
            steps = [
                f"{format_setting(v)}: {position(g)} ({converged(g)} converged"
                + (
                    f", Cramér–Rao trace {format_significant(g['crb_trace'].median(), 3)})"
                    if keys[0] == "design"
                    else ")"
                )
                for v, g in group.groupby(keys[0], sort=False)
            ]
            out.append(f"*{variant}* ({keys[0]}): " + "; ".join(steps) + ".")
        else:
            out.append(f"*{variant}*: {position(group)} ({converged(group)} converged).")
    return out


def runtime_scaling() -> list[str]:
    frame = rows("runtime_scaling")
    ok = frame[frame["status"] == CONVERGED]
    out = []
    for variant, by_variant in ok.groupby("variant", sort=False):
        parts = []
        for solver, group in by_variant.groupby("solver", sort=False):
            stats = group.groupby("n_touches")["solve_time"].median()
            slope, _ = growth_exponent(stats.index, stats.to_numpy())
            parts.append(
                f"{solver} slope {format_significant(slope, 2)}, "
                f"{format_milliseconds(stats.iloc[-1])} at {int(stats.index[-1]):,}"
            )
        out.append(f"*{variant}*: " + "; ".join(parts) + " touches.")
    return out


def touch_design() -> list[str]:
    """Each planned design's predicted and realised held-out tip RMS and Cramér–Rao trace as
    fractions of random touches', from the study ``benchmarks/bench_planning.py --study`` wrote."""
    table = pd.read_csv(HERE / "design_study" / "tables" / "touch_design.csv")
    planned = table[table["design"] != "random"]
    seeds = ", ".join(sorted({str(n) for n in table["seeds"]}))
    steps = [
        f"{row['design']}: predicted {row['predicted / random']:.2f}, realised "
        f"{row['realised / random']:.2f}, trace {row['trace / random']:.2f}"
        for _, row in planned.iterrows()
    ]
    return [
        f"*tip criteria*, {seeds} seeds, held-out tip RMS and Cramér–Rao trace as fractions "
        "of random touches': " + "; ".join(steps) + "."
    ]


if __name__ == "__main__":
    for name, lines in (
        ("noise_robustness", noise_robustness()),
        ("design_study", design_study()),
        ("runtime_scaling", runtime_scaling()),
        ("touch_design", touch_design()),
    ):
        print(f"{name}:\n" + "\n".join(f"- {line}" for line in lines) + "\n")
