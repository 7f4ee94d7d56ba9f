"""Large touch sets: time and memory of a calibration as the number of touches grows.

    python benchmarks/bench_large.py [--per-plane 400 4000 40000] [--solvers lm osqp]

Three base-aligned planes plus a gauge plane (the paper setup scaled up), point-to-plane.  Each
(size, back-end) runs in a fresh process so its peak resident memory is its own; the table gives
setup (problem building: kinematics, identifiability, plane fits) and solve time apart, the peak
memory traced during build + solve (numpy allocations, tracemalloc) and the process's peak RSS,
plus each quantity relative to the smallest size, so growth reads as a ratio.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
import tracemalloc

TARGET_SECONDS, TARGET_GIB = 2.0, 2.0  # issue 6, at 120 000 touches, for lm and osqp


def measure(per_plane: int, solver: str) -> dict:
    """Simulate, build and solve once in this process; return times and memory."""
    from planecal import solvers
    from planecal.models.problem import build_problem
    from planecal.models.simulate import paper_spec, simulate

    data = simulate(paper_spec(gauge=True, touches_per_plane=per_plane, encoder_noise=1e-5, seed=0))
    backend = solvers.get_solver(solver)
    tracemalloc.start()
    start = time.perf_counter()
    problem = build_problem(data.nominal, data.planes, data.touches)
    built = time.perf_counter()
    result = backend.solve(problem)
    done = time.perf_counter()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return {"touches": len(data.touches), "solver": solver, "status": result.status.value,
            "iterations": result.iterations, "build s": built - start, "solve s": done - built,
            "traced peak MiB": peak / 2**20,
            "max RSS MiB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-plane", type=int, nargs="+", default=[300, 3000, 30000])
    parser.add_argument("--solvers", nargs="+", default=["lm", "osqp"])
    parser.add_argument("--child", nargs=2, metavar=("PER_PLANE", "SOLVER"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(measure(int(args.child[0]), args.child[1])))
        return
    import pandas as pd

    rows = []
    for solver in args.solvers:
        for per_plane in args.per_plane:
            out = subprocess.run([sys.executable, __file__, "--child", str(per_plane), solver],
                                 capture_output=True, text=True, check=True)
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    table = pd.DataFrame(rows)
    for col in ("solve s", "traced peak MiB"):
        first = table.groupby("solver")[col].transform("first")
        table[f"{col} / smallest"] = table[col] / first
    table["touches / smallest"] = table["touches"] / table.groupby("solver")["touches"].transform("first")
    with pd.option_context("display.width", 200, "display.max_columns", 20, "display.float_format", "{:.3g}".format):
        print(table.to_string(index=False))
    largest = table[table["touches"] == table["touches"].max()]
    for _, row in largest.iterrows():
        total = row["build s"] + row["solve s"]
        ok = total < TARGET_SECONDS and row["max RSS MiB"] < TARGET_GIB * 1024
        print(f"{row['solver']} at {row['touches']} touches: build + solve {total:.2f} s, peak RSS "
              f"{row['max RSS MiB'] / 1024:.2f} GiB -> {'meets' if ok else 'MISSES'} the "
              f"{TARGET_SECONDS:g} s / {TARGET_GIB:g} GiB target")


if __name__ == "__main__":
    main()
