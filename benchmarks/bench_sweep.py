"""Sweeps: simulation, scoring, batching and parallel scaling of ``planecal run`` (not a test).

    python benchmarks/bench_sweep.py [--seeds 100] [--sweep-seeds 100] [--jobs 2] [--repeats 5]
        [--solvers lm,lstsq,osqp,hopfield] [--serial-only] [--skip stages|batch|engines]
        [--malloc-defaults]

Part 1, stages (the paper sweep's config, ``paper_simulation``, its two settings, ``--seeds``
seeds each): per trial the simulation alone (``simulate``, one spec at a time, as every trial ran
before) against the runner's batch of ``SEEDS_PER_TASK`` seeds (``simulate_many``; the data sets
are checked to be identical), the rest of the preparation (problems, identifiability, bound and
prediction; a task's trials together, ``trials.prepare_simulated``), and per row the scoring of an
lm result with the runner's shared kinematics passes (``trials.score_many`` of a task's rows
together, and ``trials.score`` of a row alone) against every metric making its own passes (the
scores are checked to agree exactly); medians of ``--repeats`` interleaved repeats.

Part 2, batching: hopfield's batched solve (``solve_and_score_batch``) against one by one, on
``--seeds`` trials of one setting, rows checked to agree.

Part 3, engines: ``paper_simulation`` with ``--sweep-seeds`` seeds and the ``--solvers`` back-ends
run end to end through the runner serially, with ``--jobs`` processes and on a ``--scheduler
local`` Dask cluster of as many workers (its start and shutdown timed apart; run twice, cold and
warm); each wall time with its speed-up over serial and the speed-up per worker, the serial run's
split (simulation, rest of preparation, solving per back-end, scoring), and a check that every
engine wrote the serial rows.  On a 2-core machine 2 workers is the most N that can show.

Like the ``planecal`` command, this process keeps the memory glibc's malloc frees for reuse
(``reuse_freed_memory``); ``--malloc-defaults`` leaves glibc's defaults, to compare.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from planecal.experiments import engines as engine_module
from planecal.experiments import metrics, runner, trials
from planecal.experiments.config import load_config
from planecal.experiments.runs import RunsFile
from planecal.models.numerics import reuse_freed_memory
from planecal.models.simulate import simulate, simulate_many
from planecal.models.tips import Tips

AGREEMENT = ("cost", "param_error", "position_rms", "cal_rms_after")
BATCHED_SETTING = 0  # the aligned-difference setting of paper_simulation


def timed(fn):
    start = time.perf_counter()
    value = fn()
    return value, time.perf_counter() - start


def paper_trials(seeds: int, solvers: list[str] | None = None) -> list:
    config = load_config("paper_simulation")
    plan = [
        dataclasses.replace(t, seed=s)
        for t in config.trials()[:: len(config.seeds)]
        for s in range(seeds)
    ]
    keep = tuple(s for s in config.solvers if solvers is None or s.label in solvers)
    return [dataclasses.replace(t, solvers=keep) for t in plan]


def score_unshared(prepared: trials.Prepared, result) -> dict:
    """The scores as each metric computes them with its own kinematics passes (the reference)."""
    ds, problem, full, est = prepared.dataset, prepared.problem, prepared.problem_all, result.robot
    reference = metrics.reference_planes(est, ds.touches, ds.planes)
    before, after = (
        metrics.heldout_deviation(r, ds.test_touches, reference) for r in (ds.nominal, est)
    )
    return {
        **metrics.identifiable_parameter_error(full, est, ds.actual),
        "position_rms": metrics.identifiable_position_rms(
            full, est, ds.actual, ds.test_q, ds.align_q
        ),
        "position_rms_raw": metrics.rms(metrics.position_errors(est, ds.actual, ds.test_q)),
        "position_rms_translation_removed": metrics.translation_removed_rms(
            est, ds.actual, ds.test_q, ds.align_q
        ),
        "scale_error": metrics.length_scale_error(est, ds.actual, ds.test_q),
        "length_ratio": problem.length_ratio(result.x),
        "cal_rms_before": metrics.rms(metrics.plane_deviations(ds.nominal, ds.touches, reference)),
        "cal_rms_after": metrics.rms(metrics.plane_deviations(est, ds.touches, reference)),
        "heldout_rms_before": before[0],
        "heldout_max_before": before[1],
        "heldout_rms_after": after[0],
        "heldout_max_after": after[1],
        **metrics.table3_statistics(ds.nominal, est, ds.test_touches, reference),
        "identified": json.dumps(
            {k: float(v) for k, v in problem.parameter_errors(result.x).items()}
        ),
    }


def same_dataset(a, b) -> bool:
    return all(
        np.array_equal(x, y)
        for x, y in (
            (a.touches.q, b.touches.q),
            (a.test_touches.q, b.test_touches.q),
            (a.test_q, b.test_q),
            (a.align_q, b.align_q),
        )
    )


def stages(seeds: int, repeats: int) -> None:
    plan = paper_trials(seeds)
    specs = [t.setting.simulation_spec(t.seed) for t in plan]
    batches = [
        specs[k : k + runner.SEEDS_PER_TASK] for k in range(0, len(specs), runner.SEEDS_PER_TASK)
    ]
    lm = next(s for s in plan[0].solvers if s.label == "lm")
    prepared = trials.prepare_all(plan)
    results = [lm.make(None).solve(p.problem) for p in prepared]
    alone, batched = [simulate(s) for s in specs], [d for b in batches for d in simulate_many(b)]
    assert all(same_dataset(a, b) for a, b in zip(alone, batched)), "batched simulation differs"
    shared = [trials.score(p, r) for p, r in zip(prepared, results)]
    unshared = [score_unshared(p, r) for p, r in zip(prepared, results)]
    tasks = [
        slice(k, k + runner.SEEDS_PER_TASK) for k in range(0, len(plan), runner.SEEDS_PER_TASK)
    ]
    batched_scores = [s for t in tasks for s in trials.score_many(prepared[t], results[t])]
    for other in (unshared, batched_scores):
        assert all(
            a.keys() == b.keys() and all(a[k] == b[k] or a[k] != a[k] for k in a)
            for a, b in zip(shared, other)
        )
    times = {
        k: []
        for k in (
            "simulate alone",
            "simulate batched",
            "rest of prepare",
            "score alone",
            "score batched",
            "score unshared",
        )
    }
    datasets = batched
    for _ in range(repeats):  # interleaved
        times["simulate alone"].append(timed(lambda: [simulate(s) for s in specs])[1] / len(specs))
        times["simulate batched"].append(
            timed(lambda: [simulate_many(b) for b in batches])[1] / len(specs)
        )
        times["rest of prepare"].append(
            timed(lambda: [trials.prepare_simulated(plan[t], datasets[t]) for t in tasks])[1]
            / len(plan)
        )
        # the per-trial passes counted
        fresh = [dataclasses.replace(p, tips=Tips()) for p in prepared]
        times["score alone"].append(
            timed(lambda fresh=fresh: [trials.score(p, r) for p, r in zip(fresh, results)])[1]
            / len(results)
        )
        fresh = [dataclasses.replace(p, tips=Tips()) for p in prepared]
        times["score batched"].append(
            timed(lambda fresh=fresh: [trials.score_many(fresh[t], results[t]) for t in tasks])[1]
            / len(results)
        )
        times["score unshared"].append(
            timed(lambda: [score_unshared(p, r) for p, r in zip(prepared, results)])[1]
            / len(results)
        )
    ms = {k: 1e3 * float(np.median(v)) for k, v in times.items()}
    print(
        f"stages: paper_simulation, 2 settings x {seeds} seeds, medians of {repeats} interleaved "
        "repeats"
    )
    print(
        f"  simulation per trial: alone {ms['simulate alone']:.2f} ms, batched "
        f"({runner.SEEDS_PER_TASK} seeds) {ms['simulate batched']:.2f} ms (ratio "
        f"{ms['simulate alone'] / ms['simulate batched']:.2f}; data sets identical)"
    )
    print(
        "  rest of preparation per trial (problems, identifiability, bound, prediction) "
        f"{ms['rest of prepare']:.2f} ms"
    )
    print(
        f"  scoring per row (lm): a task's rows together ({runner.SEEDS_PER_TASK} seeds) "
        f"{ms['score batched']:.2f} ms, a row alone with shared passes {ms['score alone']:.2f} ms, "
        f"each metric its own {ms['score unshared']:.2f} ms (ratio "
        f"{ms['score unshared'] / ms['score batched']:.2f}; scores identical)"
    )


def batching(seeds: int) -> None:
    plan = paper_trials(seeds, ["hopfield"])[
        BATCHED_SETTING * seeds : (BATCHED_SETTING + 1) * seeds
    ]
    spec = plan[0].solvers[0]
    warm = trials.prepare_all(plan[:2])
    trials.solve_and_score_batch(warm, spec)  # library loading, first kernels: untimed
    prepared, t_prepare = timed(lambda: trials.prepare_all(plan))
    one_by_one, t_one = timed(lambda: [trials.solve_and_score(p, spec) for p in prepared])
    batched, t_batch = timed(lambda: trials.solve_and_score_batch(prepared, spec))
    solver_one = sum(r["setup_time"] + r["solve_time"] for r in one_by_one)
    solver_batch = sum(r["setup_time"] + r["solve_time"] for r in batched)
    same_status = sum(a["status"] == b["status"] for a, b in zip(one_by_one, batched))
    gap = {
        k: max(abs(a[k] - b[k]) / max(abs(a[k]), 1e-300) for a, b in zip(one_by_one, batched))
        for k in AGREEMENT
    }
    print(f"\nbatching: {seeds} seeds of one setting, hopfield on the CPU")
    print(f"  {'':28s} {'one by one':>11s} {'batched':>11s} {'ratio':>7s}")
    for label, a, b in (
        ("solver (setup + solve) s", solver_one, solver_batch),
        ("solve and score s", t_one, t_batch),
        ("whole trials s (+ prepare)", t_prepare + t_one, t_prepare + t_batch),
    ):
        print(f"  {label:28s} {a:11.3f} {b:11.3f} {a / b:7.2f}")
    print(
        f"  rows agree: status {same_status}/{seeds}; max relative difference "
        + ", ".join(f"{k} {v:.1e}" for k, v in gap.items())
    )


class Progress:
    def update(self, rows: int) -> None:
        pass


def engines(
    seeds: int, jobs: int, solvers: list[str], directory: Path, parallel: bool = True
) -> None:
    planned = paper_trials(seeds, solvers)
    total = sum(len(t.solvers) for t in planned)
    trials.run_batch(
        planned[:1] + planned[-1:]
    )  # this process's imports and first kernels: the serial run starts warm
    times, frames, split = {}, {}, {"simulation": 0.0, "rest of prepare": 0.0, "scoring": 0.0}

    def sweep(label: str, engine) -> None:
        store = RunsFile(directory / label.replace(" ", "_").replace(",", "") / "runs.csv")
        tasks = runner.plan_tasks(planned, engine.workers)
        _, seconds = timed(lambda: runner.run_tasks(tasks, engine, store, Progress()))
        times[label], frames[label] = (
            (seconds, len(tasks), engine.workers),
            store.frame().set_index("row_id").sort_index(),
        )

    def counted(name, fn):
        def call(*args, **kwargs):
            value, seconds = timed(lambda: fn(*args, **kwargs))
            split[name] += seconds
            return value

        return call

    real = trials.simulate_many, trials.prepare_simulated, trials.score_many
    trials.simulate_many, trials.prepare_simulated, trials.score_many = (
        counted("simulation", real[0]),
        counted("rest of prepare", real[1]),
        counted("scoring", real[2]),
    )
    try:
        with engine_module.open_engine(None, 1) as engine:
            sweep("serial", engine)
    finally:
        trials.simulate_many, trials.prepare_simulated, trials.score_many = real
    cluster = 0.0
    if parallel:
        with engine_module.open_engine(None, jobs) as engine:
            sweep(f"--jobs {jobs}", engine)
        dask = f"--scheduler local --jobs {jobs}"
        start = time.perf_counter()
        with engine_module.open_engine("local", jobs) as engine:
            started = time.perf_counter() - start
            sweep(f"{dask}, cold workers", engine)
            sweep(f"{dask}, warm workers", engine)
            stopping = time.perf_counter()
        cluster = started + time.perf_counter() - stopping
    serial = times["serial"][0]
    print(
        f"\nengines: paper_simulation, 2 settings x {seeds} seeds x {', '.join(solvers)} = {total} "
        "rows, end to end"
    )
    print(f"  {'':40s} {'tasks':>5s} {'wall s':>8s} {'speed-up':>8s} {'per worker':>10s}")
    for label, (wall, n_tasks, workers) in times.items():
        print(
            f"  {label:40s} {n_tasks:5d} {wall:8.2f} {serial / wall:8.2f} "
            f"{serial / wall / workers:10.2f}"
        )
    if parallel:
        print(
            f"  LocalCluster start + shutdown {cluster:.2f} s more; a cold worker imports planecal "
            "inside the timing"
        )
    base = frames["serial"]
    solving = base.groupby("solver")[["setup_time", "solve_time"]].sum().sum(axis=1)
    print(
        f"  serial split: simulation {split['simulation']:.2f} s "
        f"({1e3 * split['simulation'] / len(planned):.2f} ms per trial), rest of preparation "
        f"{split['rest of prepare']:.2f} s, scoring {split['scoring']:.2f} s "
        f"({1e3 * split['scoring'] / len(base):.2f} ms per row), solving "
        + ", ".join(f"{k} {v:.2f} s" for k, v in solving.items())
    )
    for label, frame in frames.items():
        assert list(frame.index) == list(base.index), label
        gap = np.nanmax(
            np.abs(frame["position_rms"] - base["position_rms"]) / base["position_rms"].abs()
        )
        print(
            f"  {label}: same {len(frame)} row ids as serial, status equal: "
            f"{bool((frame['status'] == base['status']).all())}, max relative position_rms "
            f"difference {gap:.1e}"
        )


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--seeds", type=int, default=100, help="seeds per setting of the stage and batching parts"
    )
    parser.add_argument(
        "--repeats", type=int, default=5, help="interleaved repeats of the stage timings"
    )
    parser.add_argument(
        "--sweep-seeds", type=int, default=100, help="seeds per setting of the engine comparison"
    )
    parser.add_argument(
        "--jobs", type=int, default=2, help="processes / Dask workers of the engine comparison"
    )
    parser.add_argument(
        "--solvers", default="lm,lstsq,osqp,hopfield", help="back-ends of the engine comparison"
    )
    parser.add_argument(
        "--serial-only", action="store_true", help="the engine part's serial run alone"
    )
    parser.add_argument(
        "--skip",
        choices=("stages", "batch", "engines"),
        action="append",
        default=[],
        help="leave a part out (repeatable)",
    )
    parser.add_argument(
        "--malloc-defaults",
        action="store_true",
        help="leave glibc's malloc as a process starts (the planecal command keeps freed memory "
        "for reuse, as this benchmark does by default)",
    )
    args = parser.parse_args(argv)
    if not args.malloc_defaults:
        reuse_freed_memory()
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        if "stages" not in args.skip:
            stages(args.seeds, args.repeats)
        if "batch" not in args.skip:
            batching(args.seeds)
        if "engines" not in args.skip:
            engines(
                args.sweep_seeds,
                args.jobs,
                args.solvers.split(","),
                Path(tmp),
                not args.serial_only,
            )


if __name__ == "__main__":
    main()
