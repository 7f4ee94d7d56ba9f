"""Sweeps through the runner: batched vs one-by-one hopfield, serial vs --jobs vs Dask (not a test).

    python benchmarks/bench_sweep.py [--seeds 200] [--device cpu] [--sweep-seeds 40] [--jobs 2]
        [--skip batch|engines]

Part 1, batching: one setting (the paper's PUMA, three aligned planes x 40 touches,
aligned-difference, encoder noise 1e-5 rad) and ``--seeds`` seeds, hopfield only.  The trials are
prepared (simulated, problems built) once; then the runner's own functions solve and score them
one by one (``solve_and_score``, what ``--batch-size 1`` runs) and in one batch
(``solve_and_score_batch``, the default), and the rows are checked to agree.  Printed: the
solver time (setup + solve, summed over rows), solve-and-score time, and the whole trial
(preparation included) of each, and their ratios.

Part 2, engines: a small sweep (two noise levels x ``--sweep-seeds`` seeds x lm, lstsq,
hopfield) run end to end into fresh directories serially, with ``--jobs`` processes, and on a
``--scheduler local`` Dask cluster of as many workers (its start and shutdown timed apart);
printed: each wall time and its ratio to the serial one.  The serial run is warm (this process
has its imports); the pool's and a fresh cluster's processes start and import inside the
timing, so the sweep runs a second time on the same, now warm, cluster.  On a small sweep
process start and imports are a large part of the parallel runs' time.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from planecal.experiments import engines as engine_module
from planecal.experiments import runner, trials
from planecal.experiments.runs import RunsFile
from planecal.experiments.config import load_config

BATCH_CONFIG = """
name = "bench_batch"
touches_per_plane = 40
test_configurations = 200
formulation = "aligned-difference"
seeds = {seeds}
[noise]
encoder = 1e-5
[solvers.hopfield]
"""

SWEEP_CONFIG = """
name = "bench_engines"
touches_per_plane = 40
test_configurations = 200
formulation = "aligned-difference"
seeds = {seeds}
[solvers.lm]
[solvers.lstsq]
[solvers.hopfield]
[sweep]
noise.encoder = [0.0, 1e-5]
"""

AGREEMENT = ("cost", "param_error", "position_rms", "cal_rms_after")


def load(text: str, directory: Path, name: str):
    path = directory / f"{name}.toml"
    path.write_text(text)
    return load_config(path)


def timed(fn):
    start = time.perf_counter()
    value = fn()
    return value, time.perf_counter() - start


def batching(seeds: int, device: str, directory: Path) -> None:
    config = load(BATCH_CONFIG.format(seeds=seeds), directory, "batch")
    spec = config.solvers[0]
    device_option = None if device == "cpu" else device
    warm = [trials.prepare(t) for t in config.trials()[:2]]
    trials.solve_and_score_batch(warm, spec, device_option)  # library loading, first kernels: untimed
    trials.solve_and_score(warm[0], spec, device_option)
    prepared, t_prepare = timed(lambda: [trials.prepare(t) for t in config.trials()])
    one_by_one, t_one = timed(lambda: [trials.solve_and_score(p, spec, device_option) for p in prepared])
    batched, t_batch = timed(lambda: trials.solve_and_score_batch(prepared, spec, device_option))
    solver_one = sum(r["setup_time"] + r["solve_time"] for r in one_by_one)
    solver_batch = sum(r["setup_time"] + r["solve_time"] for r in batched)
    same_status = sum(a["status"] == b["status"] for a, b in zip(one_by_one, batched))
    gap = {k: max(abs(a[k] - b[k]) / max(abs(a[k]), 1e-300) for a, b in zip(one_by_one, batched)) for k in AGREEMENT}
    shapes = {(tuple(p.problem.unknown_names), p.problem.n_residuals) for p in prepared}
    print(f"batching: {seeds} seeds of one setting ({prepared[0].problem.n_residuals} residuals, "
          f"{prepared[0].problem.n_unknowns} unknowns, {len(shapes)} problem shape(s)), hopfield on {device}")
    print(f"  {'':28s} {'one by one':>11s} {'batched':>11s} {'ratio':>7s}")
    for label, a, b in (("solver (setup + solve) s", solver_one, solver_batch),
                        ("solve and score s", t_one, t_batch),
                        ("whole trials s (+ prepare)", t_prepare + t_one, t_prepare + t_batch)):
        print(f"  {label:28s} {a:11.3f} {b:11.3f} {a / b:7.2f}")
    print(f"  preparation (simulate, build, identifiability, CRB) {t_prepare:.3f} s, the same for both")
    print(f"  rows agree: status {same_status}/{seeds}; max relative difference "
          + ", ".join(f"{k} {v:.1e}" for k, v in gap.items()))


def engines(seeds: int, jobs: int, directory: Path) -> None:
    config = load(SWEEP_CONFIG.format(seeds=seeds), directory, "sweep")
    planned = config.trials()
    total = len(planned) * len(config.solvers)
    trials.run_batch(planned[:2])  # this process's imports and first kernels: the serial run starts warm
    times, frames = {}, {}

    def sweep(label: str, engine) -> None:
        store = RunsFile(directory / label.replace(" ", "_").replace(",", "") / "runs.csv")
        tasks = runner.plan_tasks(planned, engine.workers)
        _, seconds = timed(lambda: runner.run_tasks(tasks, engine, store, total, False, label))
        times[label], frames[label] = (seconds, len(tasks)), store.frame().set_index("row_id").sort_index()

    for label, scheduler, workers in (("serial", None, None), (f"--jobs {jobs}", None, jobs)):
        with engine_module.open_engine(scheduler, workers) as engine:
            sweep(label, engine)
    dask = f"--scheduler local --jobs {jobs}"
    start = time.perf_counter()
    with engine_module.open_engine("local", jobs) as engine:
        started = time.perf_counter() - start
        sweep(f"{dask}, cold workers", engine)
        sweep(f"{dask}, warm workers", engine)
        stopping = time.perf_counter()
    cluster = started + time.perf_counter() - stopping
    serial = times["serial"][0]
    print(f"\nengines: {len(config.settings)} settings x {seeds} seeds x {len(config.solvers)} back-ends "
          f"= {total} rows, end to end ({jobs} workers)")
    print(f"  {'':44s} {'tasks':>5s} {'wall s':>8s} {'serial / this':>13s}")
    for label, (wall, n_tasks) in times.items():
        print(f"  {label:44s} {n_tasks:5d} {wall:8.2f} {serial / wall:13.2f}")
    print(f"  LocalCluster start + shutdown {cluster:.2f} s more; cold processes import planecal and torch "
          "(about 2 s each) inside the timing; a warm cluster has them loaded")
    base = frames["serial"]
    for label, frame in frames.items():
        assert list(frame.index) == list(base.index), label
        gap = np.nanmax(np.abs(frame["position_rms"] - base["position_rms"]) / base["position_rms"].abs())
        print(f"  {label}: same {len(frame)} row ids as serial, status equal: "
              f"{bool((frame['status'] == base['status']).all())}, max relative position_rms difference {gap:.1e}")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=200, help="seeds of the batching comparison")
    parser.add_argument("--device", default="cpu", help="torch device of the batched hopfield (cpu, cuda)")
    parser.add_argument("--sweep-seeds", type=int, default=40, help="seeds per setting of the engine comparison")
    parser.add_argument("--jobs", type=int, default=2, help="processes / Dask workers of the engine comparison")
    parser.add_argument("--skip", choices=("batch", "engines"), help="leave one part out")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        if args.skip != "batch":
            batching(args.seeds, args.device, Path(tmp))
        if args.skip != "engines":
            engines(args.sweep_seeds, args.jobs, Path(tmp))


if __name__ == "__main__":
    main()
