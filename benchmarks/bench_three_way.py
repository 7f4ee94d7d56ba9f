"""Cost of the three-way identifiability step against
the solve it follows (not part of the test run).

    python benchmarks/bench_three_way.py [--touches 120000]

The paper PUMA's touches repeated (with fresh encoder noise) up to ``--touches``; times, in the
same run, the lm solve of the minimal identifiable set and the step calibrate adds after it: the
residual sigma, one robot block (a structural Jacobian) and the SVDs of ``weak_parameters`` and
``classify``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from planecal.models.data import TouchSet
from planecal.models.identifiability import (
    classify,
    identifiable_problem,
    residual_sigma,
    robot_block,
    weak_parameters,
)
from planecal.models.parallel_axes import near_parallel_joints, with_beta
from planecal.models.simulate import paper_spec, simulate
from planecal.solvers import get_solver


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--touches", type=int, default=120_000)
    args = parser.parse_args()
    ds = simulate(paper_spec(gauge=True, encoder_noise=1e-5, seed=0))
    reps = max(1, args.touches // len(ds.touches))
    q = np.tile(ds.touches.q, (reps, 1)) + np.random.default_rng(0).normal(
        0.0, 1e-5, (reps * len(ds.touches), 6)
    )
    touches = TouchSet(labels=np.tile(ds.touches.labels, reps), q=q)
    joints = near_parallel_joints(ds.nominal)
    problem = identifiable_problem(
        with_beta(ds.nominal, joints),
        ds.planes,
        touches,
        "point-to-plane",
        held=[joint.held for joint in joints],
    )[0]
    start = time.perf_counter()
    result = get_solver("lm").solve(problem)
    solve = time.perf_counter() - start
    start = time.perf_counter()
    sigma, _ = residual_sigma(problem, result.x)
    block = robot_block(problem, result.x)
    weak, classification = weak_parameters(block, sigma), classify(block, sigma)
    step = time.perf_counter() - start
    print(
        f"{len(touches)} touches: lm solve {solve:.2f} s, three-way step {step:.2f} s "
        f"({100 * step / solve:.0f} % of the solve); weak parameters {[w.name for w in weak]}, "
        f"{classification.n_identified} directions identified"
    )


if __name__ == "__main__":
    main()
