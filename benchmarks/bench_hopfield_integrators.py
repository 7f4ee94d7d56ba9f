"""The Hopfield network's integrators, honestly: per integrator and stiffness, the simulated
network time to settle (in units of its fastest time constant), the steps, the wall time, and
how far the result is from the direct solve.

    python benchmarks/bench_hopfield_integrators.py [--touches 40]
        [--integrators exponential implicit rk4]

PUMA 560, paper setup with a gauge, encoder noise 1e-5 rad, point-to-plane.  Stiffness is the
condition number of mu (H'H + Lambda) with Jacobi gains (its spread of time constants), varied
through the free set: the minimal identifiable set, then every parameter with ridges 1e-2 and
1e-6 (smaller ridge, stiffer network).  ``exponential`` jumps 2^k time constants by squaring
(an exact flow, effectively a matrix-function solve); ``implicit`` steps in time with error
control; ``euler`` / ``rk4`` step inside their stability interval, so their steps grow with the
stiffness (capped here by --max-steps).  lm gives the reference time.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--touches", type=int, default=40, help="touches per plane")
    parser.add_argument("--integrators", nargs="+", default=["exponential", "implicit", "rk4"])
    parser.add_argument("--max-steps", type=int, default=200_000)
    args = parser.parse_args()

    from planecal import solvers
    from planecal.models.build import build_problem
    from planecal.models.simulate import paper_spec, simulate

    ds = simulate(
        paper_spec(gauge=True, touches_per_plane=args.touches, encoder_noise=1e-5, seed=0)
    )
    cases = {
        "minimal set": ("identifiable", None),
        "all free, ridge 1e-2": ("all", 1e-2),
        "all free, ridge 1e-6": ("all", 1e-6),
    }
    print(
        f"{'case':<22} {'integrator':<12} {'stiffness':>10} {'net time':>10} {'steps':>9} "
        f"{'wall (s)':>9} {'vs lm':>7} {'|x - x_lm|':>11} status"
    )
    for case, (free, ridge) in cases.items():
        problem = build_problem(ds.nominal, ds.planes, ds.touches, free=free, ridge=ridge)
        start = time.perf_counter()
        reference = solvers.get_solver("lm").solve(problem)
        lm_time = time.perf_counter() - start
        for integrator in args.integrators:
            solver = solvers.get_solver("hopfield", integrator=integrator, max_steps=args.max_steps)
            solver.solve(problem)  # warm torch
            start = time.perf_counter()
            result = solver.solve(problem)
            wall = time.perf_counter() - start
            info = result.info
            print(
                f"{case:<22} {integrator:<12} {max(info['stiffness']):>10.3g} "
                f"{sum(info['network_time']):>10.3g} {sum(info['inner_steps']):>9d} {wall:>9.3f} "
                f"{wall / lm_time:>7.1f} "
                f"{np.linalg.norm(result.x - reference.x) / np.linalg.norm(reference.x):>11.2e} "
                f"{result.status.value}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
