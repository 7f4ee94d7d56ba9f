"""Forward-kinematics and identification-Jacobian throughput (not part of the test run).

    python benchmarks/bench_kinematics.py [--sizes 120 10000 100000] [--repeats 7]

Prints the best-of-N time of the vectorised numpy FK and analytic Jacobian for the paper PUMA,
and, measured in the same run, the ratio of automatic differentiation (torch autograd through
the same FK, CasADi's symbolic Jacobian mapped over configurations) to the analytic Jacobian.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from planecal.models.kinematics import casadi_fk_function, forward_kinematics, forward_kinematics_torch, tip_jacobian
from planecal.models.robots import load_robot

FK_TARGET_MS, JACOBIAN_TARGET_MS = 50.0, 150.0  # issue 2 targets at 100 000 configurations


def best_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def torch_jacobian(robot, q):
    """dP/dp by forward-mode autodiff (one tangent per parameter) through the torch FK."""
    import torch

    return torch.func.jacfwd(lambda v: forward_kinematics_torch(robot, q, v))(torch.tensor(robot.parameters))


def casadi_jacobian_function(robot, m):
    import casadi as ca

    fk = casadi_fk_function(robot)
    p, q = ca.SX.sym("p", fk.size1_in(0)), ca.SX.sym("q", fk.size1_in(1))
    jac = ca.Function("tip_jacobian", [p, q], [ca.jacobian(fk(p, q), p)])
    return jac.map(m, "serial")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[120, 10_000, 100_000])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--robot", default="puma560-paper")
    args = parser.parse_args(argv)
    robot = load_robot(args.robot)
    rng = np.random.default_rng(0)
    print(f"{robot.name}: {robot.n_joints} joints, {len(robot.parameter_names)} parameters\n")
    print(f"{'configs':>8} {'FK ms':>9} {'Jac ms':>9} {'Mconf/s FK':>11} {'torch/analytic':>15} {'casadi/analytic':>16}")
    for m in args.sizes:
        q = rng.uniform(-np.pi, np.pi, (m, robot.n_joints))
        t_fk = best_time(lambda: forward_kinematics(robot, q), args.repeats)
        t_jac = best_time(lambda: tip_jacobian(robot, q), args.repeats)
        t_torch = best_time(lambda: torch_jacobian(robot, q), max(1, args.repeats // 3))
        cas = casadi_jacobian_function(robot, m)
        t_cas = best_time(lambda: cas(robot.parameters, q.T), max(1, args.repeats // 3))
        print(f"{m:>8} {t_fk * 1e3:>9.2f} {t_jac * 1e3:>9.2f} {m / t_fk / 1e6:>11.2f} {t_torch / t_jac:>15.1f}x"
              f" {t_cas / t_jac:>15.1f}x")
        if m == 100_000:
            verdict = "meets" if t_fk * 1e3 < FK_TARGET_MS and t_jac * 1e3 < JACOBIAN_TARGET_MS else "MISSES"
            print(f"{'':>8} targets at 100 000: FK < {FK_TARGET_MS:.0f} ms, Jacobian < {JACOBIAN_TARGET_MS:.0f} ms"
                  f" -> {verdict}")


if __name__ == "__main__":
    main()
