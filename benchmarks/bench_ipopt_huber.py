"""ipopt and huber against lm as the touches grow (not a test).

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_ipopt_huber.py [--sizes 120 12000 120000]
        [--seeds 0 1 2] [--repeats 3]

Data as ``bench_solvers.py`` (the paper's PUMA with a gauge, four planes, encoder noise 1e-5 rad,
point-to-plane, the identifiable free set of seed 0's 120-touch problem), one data set per size
and seed.  After one untimed warm-up (library loading), ``--repeats`` rounds each run every
data set and back-end in turn on a fresh copy of the problem (no factor or residual kept from
an earlier solve).  Printed per back-end and size, medians over seeds and rounds: setup, solve
and their sum (wall), the process CPU time, and the ratios of the total and the CPU time to
lm's in the same run; the iterations per seed; then the growth exponents between the two
largest sizes (1 = linear), and how far ipopt's optimum is from lm's (the same objective).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pandas as pd
from bench_solvers import dataset

from planecal import solvers
from planecal.models.build import build_problem

NAMES = ("lm", "ipopt", "huber")


def timed(name: str, problem):
    """One solve on a fresh copy of ``problem``: (setup, solve, process CPU time) and the result."""
    fresh = problem.started_at(problem.x0)
    cpu = time.process_time()
    result = solvers.get_solver(name).solve(fresh)
    return (result.setup_time, result.solve_time, time.process_time() - cpu), result


def interleaved(problems: dict, repeats: int) -> tuple[dict, dict]:
    """Per (back-end, size): the times of every run over seeds and rounds; per (back-end, size,
    seed): the last result."""
    smallest = min(problems)
    for name in NAMES:
        timed(name, problems[smallest])
    times, results = {}, {}
    for _ in range(repeats):
        for (touches, seed), problem in problems.items():
            for name in NAMES:
                spent, results[name, touches, seed] = timed(name, problem)
                times.setdefault((name, touches), []).append(spent)
    return times, results


def table_of(times: dict, results: dict) -> pd.DataFrame:
    rows = []
    for (name, touches), runs in times.items():
        setup, solve, cpu = np.median(np.array(runs), axis=0)
        per_seed = [r for (n, t, _), r in results.items() if (n, t) == (name, touches)]
        rows.append(
            {
                "solver": name,
                "touches": touches,
                "setup s": setup,
                "solve s": solve,
                "total s": float(np.median([s + t for s, t, _ in runs])),
                "cpu s": cpu,
                "iterations": "/".join(str(r.iterations) for r in per_seed),
                "status": "/".join(sorted({r.status.value for r in per_seed})),
            }
        )
    table = pd.DataFrame(rows).sort_values(
        ["touches", "solver"],
        key=lambda c: c.map(NAMES.index) if c.name == "solver" else c,
        kind="stable",
    )
    lm = table[table["solver"] == "lm"].set_index("touches")
    table.insert(
        5,
        "total / lm",
        table["total s"].to_numpy() / lm.loc[table["touches"], "total s"].to_numpy(),
    )
    table.insert(
        7, "cpu / lm", table["cpu s"].to_numpy() / lm.loc[table["touches"], "cpu s"].to_numpy()
    )
    return table


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[120, 12_000, 120_000])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    sizes = sorted(args.sizes)
    first = dataset(120, 0)
    free = build_problem(first.nominal, first.planes, first.touches).free_names
    problems = {}
    for touches in sizes:
        for seed in args.seeds:
            data = dataset(touches, seed)
            problems[touches, seed] = build_problem(
                data.nominal, data.planes, data.touches, free=free
            )
    times, results = interleaved(problems, args.repeats)
    table = table_of(times, results)
    print(
        f"medians over seeds {args.seeds} x {args.repeats} interleaved rounds (wall: setup, solve, "
        "total; process CPU time; iterations per seed):\n"
        + table.to_string(index=False, float_format="{:.4g}".format)
    )
    if len(sizes) > 1:
        small, large = sizes[-2:]
        print(
            f"\ngrowth exponent from {small} to {large} touches (1 = linear), of the total and of "
            "the CPU time:"
        )
        for name in NAMES:
            t = table[table["solver"] == name].set_index("touches")
            total, cpu = (
                np.log(t.loc[large, key] / t.loc[small, key]) / np.log(large / small)
                for key in ("total s", "cpu s")
            )
            print(f"  {name:>6}: {total:.3f}, {cpu:.3f}")
    print("\nsame objective, same optimum (ipopt against lm, worst over seeds):")
    for touches in sizes:
        pairs = [(results["ipopt", touches, s], results["lm", touches, s]) for s in args.seeds]
        cost = max(abs(i.cost - lm.cost) / lm.cost for i, lm in pairs)
        gap = max(float(np.max(np.abs(i.x - lm.x))) for i, lm in pairs)
        print(
            f"  {touches:>7} touches: |cost - lm cost| / lm cost <= {cost:.2g}, max |x_ipopt - "
            f"x_lm| = {gap:.2g}"
        )


if __name__ == "__main__":
    main()
