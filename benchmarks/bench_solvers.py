"""Setup and solve time of every available back-end vs the number of touches (not a test).

    python benchmarks/bench_solvers.py [--sizes 120 1200 12000 120000] [--repeats 3]
        [--solvers lm lstsq ...] [--budget 60] [--batch 1000] [--device cpu]

Data: the paper's PUMA setup with a gauge (planes X, Y, Z and Z2 200 mm above Z, a quarter of
the touches each), encoder noise 1e-5 rad, point-to-plane, the identifiable free set of the
120-touch problem.  Per back-end and size: setup of the first (cold) run, best setup and best
solve of ``--repeats`` runs, iterations, status.  A back-end is skipped at a size where its
run is predicted (from the previous size and its growth so far) to take longer than
``--budget`` seconds.  Then the growth exponent of solve time vs touches (log-log slope), and
the batched ``hopfield`` on ``--batch`` paper-size Monte Carlo trials vs as many sequential
``lm`` solves.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pandas as pd

from planecal import solvers
from planecal.models.build import build_problem
from planecal.models.data import TouchSet
from planecal.models.simulate import paper_spec, simulate

PLANES = 4  # X, Y, Z, Z2
ENCODER_NOISE = 1e-5
SLOPE_FROM = 1200  # smaller sizes are dominated by fixed overheads


def dataset(touches: int, seed: int, encoder_noise: float = ENCODER_NOISE):
    return simulate(
        paper_spec(
            gauge=True,
            seed=seed,
            touches_per_plane=touches // PLANES,
            encoder_noise=encoder_noise,
            test_configurations=1,
        )
    )


def predicted_time(rows: list[dict], touches: int) -> float:
    """This back-end's time at ``touches``, extrapolated
    from its measured sizes (at least linear)."""
    done = [
        (r["touches"], r["setup (first) s"] + r["solve s"])
        for r in rows
        if np.isfinite(r["solve s"])
    ]
    if not done:
        return 0.0
    slope = 1.0
    if len(done) > 1:
        (n0, t0), (n1, t1) = done[-2:]
        slope = max(1.0, np.log(t1 / t0) / np.log(n1 / n0))
    n1, t1 = done[-1]
    return t1 * (touches / n1) ** slope


def time_solver(name: str, problem, repeats: int, budget: float) -> dict:
    """Cold setup, best setup and solve over up to
    ``repeats`` runs (fewer once ``budget`` is spent)."""
    runs, spent = [], 0.0
    while len(runs) < repeats and (not runs or spent < budget / 4):
        start = time.perf_counter()
        runs.append(solvers.get_solver(name).solve(problem))
        spent += time.perf_counter() - start
    last = runs[-1]
    return {
        "setup (first) s": runs[0].setup_time,
        "setup s": min(r.setup_time for r in runs),
        "solve s": min(r.solve_time for r in runs),
        "iterations": last.iterations,
        "runs": len(runs),
        "status": last.status.value,
        "cost": last.cost,
    }


def scaling_table(names: list[str], sizes: list[int], repeats: int, budget: float, seed: int):
    first = dataset(sizes[0], seed)
    free = build_problem(first.nominal, first.planes, first.touches).free_names
    rows = {name: [] for name in names}
    for touches in sizes:
        data = first if touches == sizes[0] else dataset(touches, seed)
        problem = build_problem(data.nominal, data.planes, data.touches, free=free)
        for name in names:
            row = {"solver": name, "touches": touches}
            guess = predicted_time(rows[name], touches)
            reason = solvers.get_solver(name).unsupported_reason(problem)
            if (
                reason
                or guess > budget
                or any(r["status"].startswith("skipped") for r in rows[name])
            ):
                why = reason or (
                    f"predicted {guess:.0f} s > {budget:.0f} s"
                    if guess > budget
                    else "skipped at a smaller size"
                )
                row.update(
                    {
                        "setup (first) s": np.nan,
                        "setup s": np.nan,
                        "solve s": np.nan,
                        "iterations": np.nan,
                        "runs": 0,
                        "status": f"skipped: {why}",
                        "cost": np.nan,
                    }
                )
            else:
                row.update(time_solver(name, problem, repeats, budget))
            rows[name].append(row)
            print(
                f"  {name:>9} {touches:>7} touches: "
                + (
                    row["status"]
                    if row["runs"] == 0
                    else f"setup {row['setup (first) s']:.3g} s, solve {row['solve s']:.3g} s, "
                    f"{row['status']}"
                ),
                flush=True,
            )
    return pd.DataFrame([r for name in names for r in rows[name]])


def growth_exponents(table: pd.DataFrame) -> pd.DataFrame:
    """Log-log slope of solve time vs touches: from SLOPE_FROM
    touches on, and between the two largest sizes."""
    out = []
    for name, rows in table.dropna(subset=["solve s"]).groupby("solver", sort=False):
        big = rows[rows["touches"] >= SLOPE_FROM]
        fit = (
            np.polyfit(np.log(big["touches"]), np.log(big["solve s"]), 1)[0]
            if len(big) > 1
            else np.nan
        )
        last = rows.tail(2)
        pair = (
            (
                np.log(last["solve s"].iloc[1] / last["solve s"].iloc[0])
                / np.log(last["touches"].iloc[1] / last["touches"].iloc[0])
            )
            if len(last) == 2
            else np.nan
        )
        out.append(
            {
                "solver": name,
                f"slope (>= {SLOPE_FROM})": fit,
                "slope (two largest)": pair,
                "largest size": int(rows["touches"].max()),
            }
        )
    return pd.DataFrame(out)


def batch_comparison(trials: int, seed: int, device: str) -> str:
    """Batched hopfield on ``trials`` paper-size Monte Carlo trials (same touches, fresh encoder
    noise each) vs as many sequential lm solves."""
    base = dataset(120, seed, encoder_noise=0.0)
    free = build_problem(base.nominal, base.planes, base.touches).free_names
    rng = np.random.default_rng(seed + 1)
    noisy = [
        base.touches.q + rng.normal(0, ENCODER_NOISE, base.touches.q.shape) for _ in range(trials)
    ]
    problems = [
        build_problem(
            base.nominal, base.planes, TouchSet(base.touches.labels, q, f"trial {k}"), free=free
        )
        for k, q in enumerate(noisy)
    ]
    hopfield = solvers.get_solver("hopfield", device=device)
    hopfield.solve_batch(problems[:2])  # warm-up (library loading) outside the timing
    start = time.perf_counter()
    batched = hopfield.solve_batch(problems)
    t_batch = time.perf_counter() - start
    lm = solvers.get_solver("lm")
    start = time.perf_counter()
    sequential = [lm.solve(p) for p in problems]
    t_seq = time.perf_counter() - start
    gap = max(float(np.max(np.abs(b.x - s.x))) for b, s in zip(batched, sequential))
    ok = sum(b.ok for b in batched), sum(s.ok for s in sequential)
    return (
        f"{trials} paper-size trials (120 touches, {problems[0].n_unknowns} unknowns): batched "
        f"hopfield ({device}) {t_batch:.3g} s, sequential lm {t_seq:.3g} s, ratio lm/hopfield = "
        f"{t_seq / t_batch:.3g}; converged {ok[0]}/{trials} vs {ok[1]}/{trials}; max |x_hopfield - "
        f"x_lm| = {gap:.2g}"
    )


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[120, 1200, 12_000, 120_000])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--solvers", nargs="+", default=None, help="default: every available back-end"
    )
    parser.add_argument(
        "--budget", type=float, default=60.0, help="seconds per back-end run before skipping"
    )
    parser.add_argument(
        "--batch", type=int, default=1000, help="Monte Carlo trials for hopfield vs lm (0: skip)"
    )
    parser.add_argument("--device", default="cpu", help="torch device for the batched hopfield")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    names = args.solvers or solvers.available()
    unknown = sorted(set(names) - set(solvers.available()))
    if unknown:
        parser.error(
            f"not available: {', '.join(unknown)} (available: {', '.join(solvers.available())})"
        )
    print(
        f"back-ends: {', '.join(names)}; sizes: {args.sizes}; best of {args.repeats}\n", flush=True
    )
    table = scaling_table(names, sorted(args.sizes), args.repeats, args.budget, args.seed)
    with pd.option_context(
        "display.width", 200, "display.max_columns", 20, "display.float_format", "{:.4g}".format
    ):
        print("\n" + table.to_string(index=False))
        print("\ngrowth of solve time with touches (1 = linear):")
        print(growth_exponents(table).to_string(index=False))
    if args.batch:
        if {"hopfield", "lm"} <= set(solvers.available()):
            print("\n" + batch_comparison(args.batch, args.seed, args.device))
        else:
            print("\nbatch comparison skipped: needs both hopfield and lm")


if __name__ == "__main__":
    main()
