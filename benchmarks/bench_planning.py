"""Touch planning time: candidates, information and greedy + exchange choice (target: 1 000
candidates x 120 touches under 5 s).

    python benchmarks/bench_planning.py [--candidates 1000] [--touches 120] [--criteria A D E]

PUMA 560, three base-aligned planes plus a gauge plane, encoder noise 1e-5 rad and the 0.1 mm
retract step; prints per criterion the time and the plan's Cramér–Rao trace against random touches.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

TARGET_SECONDS = 5.0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--candidates", type=int, default=1000)
    parser.add_argument("--touches", type=int, default=120)
    parser.add_argument("--criteria", nargs="+", default=["A", "D", "E"])
    args = parser.parse_args()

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
            f"{criterion}: {elapsed:.2f} s; Cramér–Rao trace {plan.crb_trace:.4g} vs random "
            f"{plan.random_crb_trace:.4g} ({plan.crb_trace / plan.random_crb_trace:.2f} x)"
        )
    print(
        f"{args.candidates} candidates x {args.touches} touches: slowest {worst:.2f} s (target "
        f"under {TARGET_SECONDS:g} s)"
    )
    return 0 if worst < TARGET_SECONDS else 1


if __name__ == "__main__":
    raise SystemExit(main())
