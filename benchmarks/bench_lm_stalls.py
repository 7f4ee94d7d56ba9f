"""lm against lstsq on many paper trials: lm must never stop short where lstsq converges.

    python benchmarks/bench_lm_stalls.py [--trials 1000] [--first-seed 0]
        [--variant "point-to-plane + gauge"]

The Quickstart's setting (``experiments/configs/paper_simulation.toml``, the variant given), one
trial per seed: both back-ends solve the same problem; printed: the count of each pair of
statuses, and every trial where lm did not converge but lstsq did (seed, lm's message, both
costs).
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
from pathlib import Path

from planecal.experiments import trials
from planecal.experiments.config import load_config
from planecal.solvers import get_solver

CONFIG = Path(__file__).resolve().parents[1] / "experiments" / "configs" / "paper_simulation.toml"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=1000)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--variant", default="point-to-plane + gauge")
    args = parser.parse_args(argv)
    config = load_config(CONFIG)
    setting = next(s for s in config.settings if s.variant == args.variant)
    pairs, short = collections.Counter(), []
    for seed in range(args.first_seed, args.first_seed + args.trials):
        prepared = trials.prepare(
            dataclasses.replace(config.trials()[0], setting=setting, seed=seed)
        )
        lm, lstsq = (get_solver(name).solve(prepared.problem) for name in ("lm", "lstsq"))
        pairs[lm.status.value, lstsq.status.value] += 1
        if lstsq.ok and not lm.ok:
            short.append((seed, lm.message, lm.cost, lstsq.cost))
    print(f"{args.trials} trials of {args.variant!r}: (lm, lstsq) statuses {dict(pairs)}")
    print(f"lm short of converged where lstsq converged: {len(short)}")
    for seed, message, cost_lm, cost_lstsq in short:
        print(f"  seed {seed}: {message}; cost lm {cost_lm:.6g}, lstsq {cost_lstsq:.6g}")


if __name__ == "__main__":
    main()
