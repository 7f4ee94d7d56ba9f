"""Forward kinematics and the identification Jacobian against peers, in the same run (not part
of the test run).

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_kinematics.py [--sizes 1000 10000 100000 1000000]
        [--repeats 7] [--robot puma560-paper]

For each batch size: planecal (``forward_kinematics``, ``tip_jacobian``), a numpy and a torch loop
over 4x4 homogeneous matrices, that 4x4 chain and planecal's generic component pass (what torch
and CasADi run) each fused by ``jax.jit`` (Jacobian: ``jax.jacfwd``),
pinocchio's forwardKinematics (one configuration per call, up to 10 000), and the memory floor:
``np.copyto`` of an array of the output's size ((m, 3) for FK, (m, 3, n_params) for the
Jacobian: one read and one write of it).  Every method runs once per round, in turn, for
``--repeats`` rounds (after one warm-up call, which also compiles JAX; a call slower than 1 s
runs in as many first rounds as fit in 20 s, one extrapolated past 60 s at the next size is not
run there and says so); the table holds medians, each method's time over planecal's and
planecal's over the floor.  "trig kept" is not a peer: planecal on readings whose cos and sin
are computed once (:class:`~planecal.models.chain.Readings`, what a calibration's passes over its
touches get) at parameters moved off nominal, so theta enters by angle addition.  Peers run on
one thread as numpy does (torch.set_num_threads(1), XLA on one thread); the peers' results are
checked against planecal's first.  The optional ``bench`` dependencies
(``pip install -e .[bench]``) bring jax; a peer that is not installed is left out.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)

import numpy as np  # noqa: E402
from kinematics_peers import jax_generic_peer, jax_peer, numpy_peer, pinocchio_peer, torch_peer  # noqa: E402

from planecal.models.chain import Readings  # noqa: E402
from planecal.models.kinematics import forward_kinematics, tip_jacobian  # noqa: E402
from planecal.models.robots import load_robot  # noqa: E402

FK_FLOOR_GOAL, JACOBIAN_FLOOR_GOAL = 20.0, 8.0
PINOCCHIO_MAX = 10_000  # a Python call per configuration: larger batches only take long
SLOW_CALL, SLOW_BUDGET = 1.0, 20.0  # seconds: a slower call runs in fewer rounds
TOO_SLOW = 60.0  # seconds a call is extrapolated to take at the next size: not run there
CARRIED = (
    "planecal, trig carried"  # the same readings at parameters moved off nominal, their trig kept
)


def peers(robot):
    """name -> (fk, jacobian or None) for every peer that is installed."""
    found = {"numpy 4x4": numpy_peer(robot)}
    for name, make in (
        ("torch 4x4", torch_peer),
        ("jax 4x4", jax_peer),
        ("jax generic", jax_generic_peer),
    ):
        try:
            found[name] = make(robot)
        except ImportError:
            print(f"({name}: not installed, left out)")
    try:
        found["pinocchio"] = (pinocchio_peer(robot), None)
    except (ImportError, ValueError) as error:
        print(f"(pinocchio: left out: {error})")
    return found


def check(robot, methods, q) -> None:
    """Every peer's tips and Jacobian agree with planecal's on a few configurations."""
    tips, J = tip_jacobian(robot, q)
    scale = 1e-9 * max(1.0, robot.reach)
    for name, (fk, jac) in methods.items():
        np.testing.assert_allclose(fk(q), tips, rtol=0, atol=scale, err_msg=name)
        if jac is not None:
            np.testing.assert_allclose(jac(q)[1], J, rtol=0, atol=scale, err_msg=name)


def timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def measure(robot, methods, m: int, repeats: int, rng, skip: set) -> dict[tuple[str, str], float]:
    """Median seconds per (method, "fk" | "jac"), interleaved over ``repeats`` rounds; a method
    whose warm-up call took more than SLOW_CALL seconds runs in the first rounds only (at least
    one), as many as fit in SLOW_BUDGET seconds.  ``skip``: keys too slow to run at this size."""
    q = rng.uniform(*robot.joint_bounds, (m, robot.n_joints))
    n_params = len(robot.parameter_names)
    fk_src, fk_dst = rng.random((m, 3)), np.empty((m, 3))
    jac_src, jac_dst = rng.random((m, 3, n_params)), np.empty((m, 3, n_params))
    calls = {
        ("floor", "fk"): lambda: np.copyto(fk_dst, fk_src),
        ("floor", "jac"): lambda: np.copyto(jac_dst, jac_src),
        ("planecal", "fk"): lambda: forward_kinematics(robot, q),
        ("planecal", "jac"): lambda: tip_jacobian(robot, q),
    }
    carried, moved = Readings.with_trig(q), robot.parameters + rng.normal(0, 1e-3, n_params)
    calls[(CARRIED, "fk")] = lambda: forward_kinematics(robot, carried, moved)
    calls[(CARRIED, "jac")] = lambda: tip_jacobian(robot, carried, moved)
    for name, (fk, jac) in methods.items():
        if name == "pinocchio" and m > PINOCCHIO_MAX:
            continue
        calls[(name, "fk")] = lambda fk=fk: fk(q)
        if jac is not None:
            calls[(name, "jac")] = lambda jac=jac: jac(q)
    calls = {key: call for key, call in calls.items() if key not in skip}
    warm = {key: timed(call) for key, call in calls.items()}  # pages in the outputs, compiles jax
    rounds = {
        key: repeats
        if warm[key] < SLOW_CALL
        else max(1, min(repeats, int(SLOW_BUDGET / warm[key])))
        for key in calls
    }
    times = {key: [] for key in calls}
    for r in range(repeats):
        for key, call in calls.items():
            if r < rounds[key]:
                times[key].append(timed(call))
    return {key: statistics.median(values) for key, values in times.items()}


def report(m: int, medians: dict[tuple[str, str], float]) -> None:
    for what, goal in (("fk", FK_FLOOR_GOAL), ("jac", JACOBIAN_FLOOR_GOAL)):
        ours, floor = medians[("planecal", what)], medians[("floor", what)]
        print(f"{m:>8} {what:>4} {'floor':<11} {floor * 1e3:>10.3f} ms")
        print(
            f"{'':>8} {'':>4} {'planecal':<11} {ours * 1e3:>10.3f} ms   {ours / floor:6.1f}x floor "
            f"(goal <= {goal:.0f}x: {'met' if ours / floor <= goal else 'MISSED'})"
        )
        if (CARRIED, what) in medians:
            carried = medians[(CARRIED, what)]
            print(
                f"{'':>8} {'':>4} {'  trig kept':<11} {carried * 1e3:>10.3f} ms   "
                f"{carried / ours:6.2f}x planecal (a calibration's later passes: readings' trig "
                "computed once, theta != 0; not a peer)"
            )
        for (name, kind), seconds in medians.items():
            if kind == what and name not in ("planecal", "floor", CARRIED):
                verdict = "planecal ahead" if seconds > ours else "PEER AHEAD"
                print(
                    f"{'':>8} {'':>4} {name:<11} {seconds * 1e3:>10.3f} ms   "
                    f"{seconds / ours:6.2f}x planecal ({verdict})"
                )


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 10_000, 100_000, 1_000_000])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--robot", default="puma560-paper")
    args = parser.parse_args(argv)
    robot = load_robot(args.robot)
    rng = np.random.default_rng(0)
    methods = peers(robot)
    check(robot, methods, rng.uniform(*robot.joint_bounds, (5, robot.n_joints)))
    print(
        f"{robot.name}: {robot.n_joints} joints, {len(robot.parameter_names)} parameters; "
        f"medians of {args.repeats} interleaved rounds\n"
    )
    print(f"{'configs':>8} {'':>4} {'method':<11} {'median':>13}   ratio")
    import torch

    torch.set_num_threads(1)
    skip, previous = set(), None
    for m in args.sizes:
        if previous is not None:
            for key, seconds in previous[1].items():
                if seconds * m / previous[0] > TOO_SLOW:
                    skip.add(key)
                    print(
                        f"({key[0]} {key[1]} at {m}: not run, about "
                        f"{seconds * m / previous[0]:.0f} s a call)"
                    )
        medians = measure(robot, methods, m, args.repeats, rng, skip)
        report(m, medians)
        previous = (m, medians)


if __name__ == "__main__":
    main()
