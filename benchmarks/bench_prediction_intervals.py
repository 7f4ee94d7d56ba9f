"""How well the prediction intervals of ``planecal predict --planes`` hold: calibrate with
:func:`planecal.calibrate` (defaults) on simulated training touches, predict held-out touches of
the same planes (:func:`planecal.predict_touches`), and measure per case the fraction of
held-out touches with |residual| <= 1.645 sd (target TARGET_COVERAGE) and the median over seeds
of the ratio predicted / realised held-out RMS (target TARGET_RATIO).

    python benchmarks/bench_prediction_intervals.py [--seeds 200] [--jobs 2] [--out DIR]

Cases (:data:`CASES`): the paper's PUMA 560 with a gauge (4 planes x 40 touches), the UR5 on
three tilted planes of unknown pose (3 x 40), and a 15-joint chain touching one table of
unknown pose 25 times, calibrated with the defaults; and that chain again with the prior scales
declared at the standard deviations of the simulated errors (uniform within +-2 mm and
+-0.02 rad), which separates the prior's mismatch from the rest; encoder noise and the probe's
0.1 mm retract steps; 20-25 held-out touches a plane.  Writes ``coverage.csv``, ``coverage.md``
and ``reliability.png`` (nominal against empirical coverage of the central intervals at several
levels, one line per case) into ``--out`` (default results/prediction_intervals).  Exit status
1 where a case misses a target.
"""

from __future__ import annotations

import argparse
import csv
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TARGET_COVERAGE = (0.87, 0.93)  # of |residual| <= 1.645 sd: the nominal 90 % interval
TARGET_RATIO = (0.9, 1.1)  # median predicted / realised held-out RMS
Z90 = 1.6448536269514722  # the normal 95 % point: |e| <= Z90 sd is the central 90 % interval
LEVELS = (0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99)  # the reliability diagram's nominal coverages
FIRST_SEED = 1000
DRAWS = 400  # draws of the predictive distribution per seed
MOVE = 0.5  # mm: how far the first plane moves for its held-out touches in the moved-plane check


def long_chain():
    """The 15-joint chain of the small-data tests (63 parameters), from their module."""
    import importlib.util

    path = Path(__file__).resolve().parent.parent / "tests" / "test_small_data.py"
    found = importlib.util.spec_from_file_location("small_data", path)
    module = importlib.util.module_from_spec(found)
    found.loader.exec_module(module)
    return module.long_chain()


def spec(case: str, seed: int):
    """The simulation of ``case`` with ``seed``."""
    from planecal.models.simulate import SimulatedPlane, SimulationSpec, paper_spec

    if case == "PUMA paper, gauge":
        return paper_spec(gauge=True, encoder_noise=5e-5, test_touches_per_plane=20, seed=seed)
    if case == "UR5, tilted planes":
        tilted = (
            SimulatedPlane("A", (1.0, 0.35, 0.2), 550.0, normal_known=False),
            SimulatedPlane("B", (0.3, 1.0, -0.25), 500.0, normal_known=False),
            SimulatedPlane("C", (0.25, -0.3, 1.0), 50.0, normal_known=False),
        )
        return paper_spec(
            robot="ur5", planes=tilted, encoder_noise=5e-5, test_touches_per_plane=20, seed=seed
        )
    return SimulationSpec(
        robot=long_chain(),
        planes=(SimulatedPlane("T", (0.0, 0.0, 1.0), -200.0, normal_known=False),),
        touches_per_plane=25,
        test_touches_per_plane=25,
        encoder_noise=1e-4,
        seed=seed,
    )


CHAIN = "15-joint chain, one table, 25 touches"
# the same chain calibrated with the prior scales the simulation draws its errors from: uniform
# within +-2 mm and +-0.02 rad, standard deviations 2 / sqrt(3) mm and 0.02 / sqrt(3) rad
CHAIN_TRUE_PRIOR = "15-joint chain, prior scales declared at the simulated errors' sd"
CASES = ("PUMA paper, gauge", "UR5, tilted planes", CHAIN, CHAIN_TRUE_PRIOR)


def run(job: tuple[str, int]) -> dict:
    """One seed of one case: the held-out residuals in sd, the predicted and realised RMS, the
    noise estimate's interval against the true RMS noise; or why the calibration refused."""
    from planecal.threads import planecal_blas

    case, seed = job
    with planecal_blas():
        return _run(case, seed)


def _run(case: str, seed: int) -> dict:
    import planecal
    from planecal.models.priors import PriorScales
    from planecal.models.simulate import simulate

    data = simulate(spec(case, seed))
    options = {}
    if case == CHAIN_TRUE_PRIOR:
        s = data.spec
        options["prior_scales"] = PriorScales(
            s.length_error / np.sqrt(3), s.angle_error / np.sqrt(3), s.length_error / np.sqrt(3)
        )
    try:
        calibration = planecal.calibrate(data.nominal, data.planes, data.touches, **options)
    except planecal.PlanecalError as exc:
        return {"case": case, "seed": seed, "refused": str(exc).splitlines()[0]}
    prediction = planecal.predict_touches(calibration, data.test_touches, data.planes)
    checks = prediction.planes
    # the ratio predicted / realised RMS that the predictive distribution itself implies: its
    # draws of the held-out residuals (correlated through the shared unknowns), the noise level
    # drawn from its posterior s^2 nu / chi2_nu where it was estimated on nu degrees of freedom
    rng = np.random.default_rng(seed)
    m, inflation = len(prediction.sd), prediction.inflation
    factor = np.linalg.cholesky(prediction.covariance() / inflation + 1e-18 * np.eye(m))
    nu = inflation * 2.0 / (inflation - 1.0) if inflation > 1.0 else np.inf
    level = nu / rng.chisquare(nu, DRAWS) if np.isfinite(nu) else np.ones(DRAWS)
    draws = (factor @ rng.standard_normal((m, DRAWS))) * np.sqrt(level)
    drawn_ms = np.mean(draws**2, axis=0)
    moved = simulate(moved_spec(data.spec))
    assert np.array_equal(moved.actual.parameters, data.actual.parameters)
    shifted = planecal.predict_touches(calibration, moved.test_touches, data.planes)
    first = shifted.planes[[c.label for c in shifted.planes].index(data.spec.planes[0].label)]
    return {
        "case": case,
        "seed": seed,
        "refused": None,
        "z": prediction.residual / prediction.sd,
        "predicted": prediction.predicted_rms,
        "realised": prediction.realised_rms,
        "model_ratio": prediction.predicted_rms / np.sqrt(drawn_ms),
        "pit": float(np.mean(drawn_ms <= prediction.realised_rms**2)),
        "flagged": sum(c.flagged for c in checks),
        "misfit": sum(c.misfit_p is not None and c.misfit_p < 0.05 for c in checks),
        "planes": len(checks),
        "moved_flagged": bool(first.flagged),
        "moved_explained": bool(first.misfit_p is not None and first.misfit_p >= 0.05),
        "moved_mean": first.mean,
        "moved_mean_sd": first.mean_sd,
    }


def moved_spec(spec):
    """``spec`` with its first plane moved MOVE mm along its normal (the actual robot and the
    training touches are those of ``spec``: the simulation draws them first)."""
    from dataclasses import replace

    first = spec.planes[0]
    return replace(spec, planes=(replace(first, offset=first.offset + MOVE), *spec.planes[1:]))


def table(rows: list[dict]) -> list[dict]:
    from scipy.stats import norm

    out = []
    for case in CASES:
        runs = [r for r in rows if r["case"] == case and r["refused"] is None]
        z = np.concatenate([r["z"] for r in runs]) if runs else np.zeros(0)
        ratio = np.array([r["predicted"] / r["realised"] for r in runs])
        coverage = float(np.mean(np.abs(z) <= Z90)) if len(z) else float("nan")
        median = float(np.median(ratio)) if len(ratio) else float("nan")
        entry = {
            "case": case,
            "seeds": sum(r["case"] == case for r in rows),
            "refused": sum(r["case"] == case and r["refused"] is not None for r in rows),
            "held_out_touches": len(z),
            "coverage_1.645sd": coverage,
            "coverage_target": f"[{TARGET_COVERAGE[0]}, {TARGET_COVERAGE[1]}]",
            "median_rms_ratio": median,
            "ratio_target": f"[{TARGET_RATIO[0]}, {TARGET_RATIO[1]}]",
            "ratio_q10": float(np.quantile(ratio, 0.1)) if len(ratio) else float("nan"),
            "ratio_q90": float(np.quantile(ratio, 0.9)) if len(ratio) else float("nan"),
            "model_median_ratio": float(np.median(np.concatenate([r["model_ratio"] for r in runs])))
            if runs
            else float("nan"),
            "pit_mean": float(np.mean([r["pit"] for r in runs])) if runs else float("nan"),
            "pit_below_0.1": float(np.mean([r["pit"] < 0.1 for r in runs])) if runs else 0.0,
            "pit_above_0.9": float(np.mean([r["pit"] > 0.9 for r in runs])) if runs else 0.0,
            "planes_flagged_5pct": float(
                sum(r["flagged"] for r in runs) / max(sum(r["planes"] for r in runs), 1)
            ),
            "reregistered_misfit_5pct": float(
                sum(r["misfit"] for r in runs) / max(sum(r["planes"] for r in runs), 1)
            ),
            "moved_flagged": float(np.mean([r["moved_flagged"] for r in runs])) if runs else 0.0,
            "moved_explained": float(np.mean([r["moved_explained"] for r in runs]))
            if runs
            else 0.0,
            "moved_median_mean_sd": float(np.median([r["moved_mean_sd"] for r in runs]))
            if runs
            else float("nan"),
        }
        entry["met"] = bool(
            TARGET_COVERAGE[0] <= coverage <= TARGET_COVERAGE[1]
            and TARGET_RATIO[0] <= median <= TARGET_RATIO[1]
        )
        entry["reliability"] = [
            float(np.mean(np.abs(z) <= norm.ppf(0.5 + level / 2))) if len(z) else float("nan")
            for level in LEVELS
        ]
        out.append(entry)
    return out


def write(
    entries: list[dict], out: Path, seconds: float, seeds: int, jobs: int, refusals: list[str]
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    columns = [k for k in entries[0] if k != "reliability"]
    with open(out / "coverage.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns + [f"coverage_{level}" for level in LEVELS])
        for e in entries:
            writer.writerow([e[k] for k in columns] + e["reliability"])
    lines = [
        "# Prediction intervals on held-out touches",
        "",
        f"`python benchmarks/bench_prediction_intervals.py --seeds {seeds}` "
        f"({seeds} seeds a case, {seconds:.0f} s on {jobs} processes). Coverage: the fraction "
        "of held-out touches with |residual| <= 1.645 predictive sd; ratio: predicted / "
        "realised held-out RMS, median (10 % and 90 % quantiles) over seeds; model: the median "
        "ratio the predictive distribution itself implies (its own draws of the held-out "
        "residuals, correlated through the shared unknowns), the value an exact predictive "
        "distribution gives.",
        "",
        "| case | seeds | refused | touches | coverage | target | median ratio (q10-q90) | "
        "model | target | met |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for e in entries:
        lines.append(
            f"| {e['case']} | {e['seeds']} | {e['refused']} | {e['held_out_touches']} | "
            f"{e['coverage_1.645sd']:.3f} | {e['coverage_target']} | "
            f"{e['median_rms_ratio']:.3f} ({e['ratio_q10']:.2f}-{e['ratio_q90']:.2f}) | "
            f"{e['model_median_ratio']:.3f} | {e['ratio_target']} | "
            f"{'yes' if e['met'] else 'NO'} |"
        )
    lines += [
        "",
        "Where the realised mean square lies in its predictive distribution (PIT: the fraction "
        "of the distribution's draws below it; uniform, mean 0.5, 10 % of seeds below 0.1 and "
        "10 % above 0.9, where the distribution is right); and the plane checks: unmoved "
        "planes flagged (mean held-out residual beyond its sd at the 5 % level) and whose "
        f"re-registered residuals exceed their sd at 5 %; the first plane moved {MOVE} mm for "
        "its held-out touches: flagged, explained by re-registering it (misfit p >= 0.05), "
        "and the median sd of its mean residual.",
        "",
        "| case | PIT mean | PIT < 0.1 | PIT > 0.9 | unmoved flagged | unmoved misfit | "
        "moved flagged | moved explained | sd of the mean (mm) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for e in entries:
        lines.append(
            f"| {e['case']} | {e['pit_mean']:.3f} | {e['pit_below_0.1']:.3f} | "
            f"{e['pit_above_0.9']:.3f} | {e['planes_flagged_5pct']:.3f} | "
            f"{e['reregistered_misfit_5pct']:.3f} | {e['moved_flagged']:.3f} | "
            f"{e['moved_explained']:.3f} | {e['moved_median_mean_sd']:.3g} |"
        )
    lines += ["", "Empirical coverage of the central intervals (nominal: the column):", ""]
    lines.append("| case | " + " | ".join(f"{level:g}" for level in LEVELS) + " |")
    lines.append("|---|" + "---|" * len(LEVELS))
    for e in entries:
        lines.append(f"| {e['case']} | " + " | ".join(f"{v:.3f}" for v in e["reliability"]) + " |")
    if refusals:
        lines += ["", "Calibrations refused (the seed counts in no figure above):", ""]
        lines += [f"- {refusal}" for refusal in refusals]
    (out / "coverage.md").write_text("\n".join(lines) + "\n")
    fig, ax = plt.subplots(figsize=(5.5, 5))
    ax.plot([0.4, 1.0], [0.4, 1.0], color="grey", linestyle="--", label="ideal")
    for e in entries:
        ax.plot(LEVELS, e["reliability"], marker="o", label=e["case"])
    ax.set_xlabel("nominal coverage of the central interval")
    ax.set_ylabel("empirical coverage on held-out touches")
    ax.set_title(f"Prediction intervals, {seeds} seeds a case")
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "reliability.png", dpi=120)
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=200)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "prediction_intervals")
    args = parser.parse_args()
    jobs = [(case, FIRST_SEED + s) for case in CASES for s in range(args.seeds)]
    start = time.perf_counter()
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as pool:
            rows = list(pool.map(run, jobs, chunksize=8))
    else:
        rows = [run(job) for job in jobs]
    seconds = time.perf_counter() - start
    entries = table(rows)
    refusals = [f"{r['case']}, seed {r['seed']}: {r['refused']}" for r in rows if r["refused"]]
    write(entries, args.out, seconds, args.seeds, args.jobs, refusals)
    print((args.out / "coverage.md").read_text())
    return 0 if all(e["met"] for e in entries) else 1


if __name__ == "__main__":
    raise SystemExit(main())
