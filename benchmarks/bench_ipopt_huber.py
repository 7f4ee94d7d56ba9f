"""ipopt and huber against lm as the touches grow (issue 14, goal 4; not a test).

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_ipopt_huber.py [--sizes 120 12000 120000] [--repeats 5]

Data as ``bench_solvers.py`` (the paper's PUMA with a gauge, four planes, encoder noise 1e-5 rad,
point-to-plane, the 120-touch problem's identifiable free set).  At each size the three
back-ends run in turn, ``--repeats`` rounds interleaved, each on a fresh copy of the problem (no
factor or residual kept from an earlier solve); printed per back-end: the medians of setup,
solve and their sum, iterations, status, and the ratio of its median total to lm's in the same
run; then the growth exponent of each back-end's median total between the two largest sizes
(1 = linear), and how far ipopt's optimum is from lm's (the same objective: cost and |x|).
"""

from __future__ import annotations

import argparse

import numpy as np
import pandas as pd
from bench_solvers import dataset

from planecal import solvers
from planecal.models.problem import build_problem

NAMES = ("lm", "ipopt", "huber")


def run_size(problem, repeats: int) -> tuple[list[dict], dict]:
    """Interleaved solves of every back-end on fresh copies of ``problem``: rows of medians, and
    the last result of each back-end."""
    runs, last = {name: [] for name in NAMES}, {}
    for _ in range(repeats):
        for name in NAMES:
            result = solvers.get_solver(name).solve(problem.started_at(problem.x0))
            runs[name].append((result.setup_time, result.solve_time))
            last[name] = result
    reference = float(np.median([s + t for s, t in runs["lm"]]))
    rows = []
    for name in NAMES:
        setup, solve = np.median(np.array(runs[name]), axis=0)
        total = float(np.median([s + t for s, t in runs[name]]))
        info = last[name].info
        rows.append({"solver": name, "touches": len(problem.touches), "setup s": setup, "solve s": solve,
                     "total s": total, "x lm": total / reference, "iterations": last[name].iterations,
                     "newton": sum(info.get("newton_iterations", [])) or "", "status": last[name].status.value})
    return rows, last


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[120, 12_000, 120_000])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    sizes = sorted(args.sizes)
    first = dataset(sizes[0], args.seed)
    free = build_problem(first.nominal, first.planes, first.touches).free_names
    rows, gaps = [], []
    for touches in sizes:
        data = first if touches == sizes[0] else dataset(touches, args.seed)
        problem = build_problem(data.nominal, data.planes, data.touches, free=free)
        size_rows, last = run_size(problem, args.repeats)
        rows += size_rows
        lm, ipopt = last["lm"], last["ipopt"]
        gaps.append(f"{touches:>7} touches: ipopt cost - lm cost = {ipopt.cost - lm.cost:.3g} "
                    f"(of {lm.cost:.6g}), max |x_ipopt - x_lm| = {np.max(np.abs(ipopt.x - lm.x)):.2g}")
        print(pd.DataFrame(size_rows).to_string(index=False, float_format="{:.4g}".format), flush=True)
    table = pd.DataFrame(rows)
    print(f"\nmedians of {args.repeats} interleaved runs:\n" + table.to_string(index=False, float_format="{:.4g}".format))
    if len(sizes) > 1:
        small, large = sizes[-2:]
        print(f"\ngrowth exponent of the median total (setup + solve) from {small} to {large} touches:")
        for name in NAMES:
            t = table[table["solver"] == name].set_index("touches")["total s"]
            print(f"  {name:>6}: {np.log(t[large] / t[small]) / np.log(large / small):.3f}")
    print("\nsame objective, same optimum:\n  " + "\n  ".join(gaps))


if __name__ == "__main__":
    main()
