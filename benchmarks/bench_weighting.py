"""What weighting by the noise model costs: build + solve time of point-to-plane and of weighted
point-to-plane on the same touches (target: weighting adds under 30 % at 120 000 touches).

    python benchmarks/bench_weighting.py [--per-plane 30000] [--solver lm] [--repeats 3]

PUMA 560, three base-aligned planes plus a gauge plane (4 x per-plane touches), encoder noise
5e-5 rad and the 0.1 mm retract step.  Each formulation is built and solved ``repeats`` times in
turn; the table gives the best time of each and the weighted one's overhead.
"""

from __future__ import annotations

import argparse
import time

TARGET_OVERHEAD = 0.30


def timed(build, solve) -> tuple[float, float, object]:
    start = time.perf_counter()
    problem = build()
    built = time.perf_counter()
    result = solve(problem)
    return built - start, time.perf_counter() - built, result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-plane", type=int, default=30000)
    parser.add_argument("--solver", default="lm")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    from planecal import solvers
    from planecal.models.build import build_problem
    from planecal.models.simulate import paper_spec, simulate

    spec = paper_spec(gauge=True, touches_per_plane=args.per_plane, encoder_noise=5e-5, seed=0)
    data, noise = simulate(spec), spec.noise_model()
    backend = solvers.get_solver(args.solver)
    best = {}
    for _ in range(args.repeats):
        for formulation in ("point-to-plane", "weighted-point-to-plane"):

            def build(formulation=formulation):
                return build_problem(
                    data.nominal, data.planes, data.touches, formulation, noise=noise
                )

            setup, solve, result = timed(build, backend.solve)
            assert result.ok, result.message
            total = setup + solve
            if formulation not in best or total < sum(best[formulation][:2]):
                best[formulation] = (setup, solve, result.iterations)
    print(f"{len(data.touches)} touches, {args.solver}, best of {args.repeats}")
    print(f"{'formulation':<26} {'build (s)':>10} {'solve (s)':>10} {'iterations':>10}")
    for formulation, (setup, solve, iterations) in best.items():
        print(f"{formulation:<26} {setup:>10.3f} {solve:>10.3f} {iterations:>10d}")
    plain, weighted = (sum(best[f][:2]) for f in ("point-to-plane", "weighted-point-to-plane"))
    overhead = weighted / plain - 1
    print(f"weighting overhead {overhead:+.1%} (target under {TARGET_OVERHEAD:.0%})")
    return 0 if overhead < TARGET_OVERHEAD else 1


if __name__ == "__main__":
    raise SystemExit(main())
