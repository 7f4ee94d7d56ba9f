"""``planecal run CONFIG.toml [--out DIR] [--jobs N] [--scheduler ADDRESS|local] [--device cuda]``.

Each trial (setting, seed) simulates its data set once and calibrates it with every back-end;
each back-end gives one row of ``DIR/runs.csv`` (setting columns, status, timings, metrics).
:func:`run_trial` is a pure function of the :class:`~experiments.config.Trial` (plain,
picklable data), so trials can run in other processes: ``--jobs N`` local processes, or the
workers of a ``dask.distributed`` cluster (``--scheduler``).  Where a back-end can batch
(``hopfield``: ``solve_batch``), the trials of one setting form one task (:func:`run_batch`) and
that back-end solves all their problems in one call; the rows are those of solving them one by
one (a batched row's setup and solve time are its share of the batch's).  Rows are appended and
flushed by this process alone as tasks complete, and only whole: a re-run into the same DIR
skips the rows already there (an interrupted sweep resumes; a batch solves only its missing
seeds).  Then the tables and figures the config's ``[report]`` asks for are written into DIR
and the tables printed.
"""

from __future__ import annotations

import contextlib
import csv
import functools
import importlib.util
import io
import json
import math
import multiprocessing
import os
import re
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from planecal.models.errors import InputError
from planecal.models.identifiability import analyze
from planecal.models.problem import Problem, build_problem
from planecal.models.robots import write_atomically
from planecal.models.simulate import SimulatedDataset, simulate
from planecal.solvers.base import REGISTRY, Result, Status, UnsupportedProblemError

from . import metrics
from .config import SETTING_COLUMNS, Config, SolverSpec, Trial, load_config

SKIPPED, FAILED = "skipped", Status.FAILED.value
ID_COLUMNS = ("row_id", "setting_id", "seed", "solver", "backend", "options")
RESULT_COLUMNS = ("status", "message", "iterations", "build_time", "setup_time", "solve_time", "cost",
                  "n_touches", "n_unknowns", "n_free")
METRIC_COLUMNS = (
    "param_error", "param_error_rel", "position_rms", "position_rms_raw", "scale_error", "length_ratio",
    "cal_rms_before", "cal_rms_after", "heldout_rms_before", "heldout_rms_after",
    "heldout_max_before", "heldout_max_after", "crb_trace",
    *(f"{stage}_{stat}_d{a}" for stage in metrics.TABLE3_STAGES for stat in metrics.TABLE3_STATS
      for a in metrics.AXES))
DETAIL_COLUMNS = ("free_set", "unidentifiable", "induced", "induced_free", "identified")
COLUMNS = (*SETTING_COLUMNS, *ID_COLUMNS, *RESULT_COLUMNS, *METRIC_COLUMNS, *DETAIL_COLUMNS)
TEXT_COLUMNS = ("variant", "robot", "planes", "gauges", "formulation", "free", "row_id", "setting_id", "solver",
                "backend", "options", "status", "message", *DETAIL_COLUMNS)
NUMERIC_COLUMNS = tuple(c for c in COLUMNS if c not in TEXT_COLUMNS)
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
DEVICE_PATTERN = re.compile(r"cpu|cuda(:\d+)?")
DASK_FIX = 'pip install -e ".[dask]"'
WORKER_WAIT_S = 60  # how long an existing cluster may take to show its first worker

Task = tuple[Trial, ...]  # one trial, or trials of one setting run as a batch


def add_arguments(parser) -> None:
    parser.add_argument("config", help="experiment config (TOML; see experiments/configs/)")
    parser.add_argument("--out", help="output directory (default: runs/<config name>); re-running into "
                        "it resumes, skipping the rows already in its runs.csv")
    parser.add_argument("--jobs", type=int, help="tasks run in parallel processes (default 1); with "
                        "--scheduler local, the LocalCluster's workers (default: one per core)")
    parser.add_argument("--scheduler", metavar="ADDRESS", help="run the tasks on a dask.distributed cluster: "
                        "its scheduler's address (tcp://host:8786), or 'local' for a LocalCluster on this "
                        f"machine, on loopback only (needs {DASK_FIX})")
    parser.add_argument("--batch-size", type=int, metavar="N", help="at most N seeds of one setting per "
                        "batched call of a back-end that batches (hopfield) [all of the setting's seeds, "
                        "split so that every worker gets some]; 1 solves them one by one")
    parser.add_argument("--device", help="torch device of the back-ends that have one (hopfield): cpu, cuda "
                        "or cuda:N [the config's option, else cpu]")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(args) -> int:
    for flag, value in (("--jobs", args.jobs), ("--batch-size", args.batch_size)):
        if value is not None and value < 1:
            raise InputError(f"{flag} must be >= 1, got {value}", field=flag)
    if args.scheduler is not None:
        _distributed()
        if args.scheduler != "local" and args.jobs is not None:
            raise InputError("--jobs sets the workers of --scheduler local; an existing cluster has its own "
                             "(dask-worker --nworkers)", field="--jobs")
    config = load_config(args.config)
    if args.device is not None:
        check_device_option(config, args.device)
    out = Path(args.out) if args.out else Path("runs") / config.name
    store = RunsFile(out / "runs.csv")
    plan = config.trials()
    done = store.row_ids()
    pending = [replace(t, device=args.device) for t in (pending_part(t, done) for t in plan) if t is not None]
    total = sum(len(t.solvers) for t in pending)
    planned = len(plan) * len(config.solvers)
    print(f"{config.name}: {len(config.settings)} setting(s) x {len(config.seeds)} seed(s) x "
          f"{len(config.solvers)} back-end(s) = {planned} rows; {planned - total} already in {store.path}")
    start = time.perf_counter()
    if total:
        with open_engine(args.scheduler, args.jobs) as engine:
            if args.device is not None and args.device != "cpu":
                check_device_available(engine, args.device)
            tasks = plan_tasks(pending, engine.workers, args.batch_size)
            if args.scheduler:
                print(f"{len(tasks)} task(s) on {engine.where}, {engine.workers} worker thread(s)")
            run_tasks(tasks, engine, store, total, not args.no_progress, config.name)
    elapsed = time.perf_counter() - start
    from . import plots, tables

    every = store.frame()
    wanted = {t.row_id(s) for t in plan for s in t.solvers}
    frame = every[every["row_id"].isin(wanted)]
    if len(frame) < len(every):
        print(f"note: {len(every) - len(frame)} row(s) of {store.path} come from another version of the "
              "config and are left out of the tables")
    figures = plots.write_figures(frame, config, out)
    print(tables.write_report(frame, config, out, figures))
    print(f"{total} row(s) run in {elapsed:.1f} s; tables, {len(figures)} figure(s) and report.md in {out}")
    return 0


def pending_part(trial: Trial, done: set[str]) -> Trial | None:
    """The trial restricted to the back-ends whose rows are not yet written, or None."""
    solvers = tuple(s for s in trial.solvers if trial.row_id(s) not in done)
    return replace(trial, solvers=solvers) if solvers else None


def can_batch(spec: SolverSpec) -> bool:
    return hasattr(REGISTRY[spec.backend], "solve_batch")


def plan_tasks(trials: Sequence[Trial], workers: int, batch_size: int | None = None) -> list[Task]:
    """One task per trial, unless a back-end can batch: then the trials of each setting together,
    in chunks of at most ``batch_size``, split evenly where there are fewer settings than workers."""
    if batch_size == 1 or not any(can_batch(s) for t in trials for s in t.solvers):
        return [(t,) for t in trials]
    groups: dict[str, list[Trial]] = {}
    for trial in trials:
        groups.setdefault(trial.setting.setting_id, []).append(trial)
    limit = batch_size or max(map(len, groups.values()))
    if len(groups) < workers:
        limit = min(limit, math.ceil(len(trials) / workers))
    tasks = []
    for group in groups.values():
        pieces = math.ceil(len(group) / limit)
        bounds = [len(group) * k // pieces for k in range(pieces + 1)]
        tasks += [tuple(group[a:b]) for a, b in zip(bounds, bounds[1:])]
    return tasks


def run_task(task: Task) -> list[dict]:
    """The rows of one task (in a worker process, a Dask worker or here)."""
    return run_trial(task[0]) if len(task) == 1 else run_batch(task)


def run_tasks(tasks: Sequence[Task], engine: "Engine", store: "RunsFile", total: int, progress: bool,
              name: str) -> None:
    """Run the tasks on the engine; append each one's rows as it completes."""
    from tqdm import tqdm

    with tqdm(total=total, desc=name, unit="row", disable=None if progress and total else True) as bar, \
            contextlib.closing(engine.results(tasks)) as results:
        for rows in results:
            store.append(rows)
            bar.update(len(rows))


# -- where the tasks run ------------------------------------------------------------------------

@dataclass
class Engine:
    """``results(tasks)`` yields each task's rows as it completes, on ``workers`` in parallel;
    ``probe(fn)`` runs ``fn()`` where the tasks run (once per worker on a remote cluster)."""

    workers: int
    where: str
    results: Callable[[Sequence[Task]], Iterator[list[dict]]]
    probe: Callable[[Callable], list]


def _here(fn: Callable) -> list:
    return [fn()]


@contextlib.contextmanager
def open_engine(scheduler: str | None, jobs: int | None) -> Iterator[Engine]:
    """Serial (jobs 1), a process pool (``--jobs N``), a LocalCluster (``--scheduler local``, N
    workers, default one per core) or the cluster of an existing scheduler (its own workers)."""
    if scheduler is None:
        jobs = jobs or 1
        yield Engine(jobs, "this machine", _serial_results if jobs == 1 else
                     (lambda tasks: _pool_results(tasks, jobs)), _here)
        return
    distributed = _distributed()
    if scheduler == "local":
        workers = jobs or os.cpu_count() or 1
        # every listener (scheduler, workers, nannies, their HTTP servers) on loopback, random ports
        loopback = {"dashboard": False, "dashboard_address": "127.0.0.1:0"}
        with distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                                      protocol="tcp", scheduler_kwargs=loopback) as cluster, \
                distributed.Client(cluster) as client:
            yield Engine(workers, f"a LocalCluster at {cluster.scheduler_address}",
                         lambda tasks: _dask_results(client, tasks), _here)
        return
    try:
        client = distributed.Client(scheduler)
    except (OSError, ValueError, TypeError) as exc:
        raise InputError(f"cannot connect to the Dask scheduler at {scheduler!r}: {exc}",
                         field="--scheduler") from None
    with client:
        try:
            client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        except TimeoutError:
            raise InputError(f"the Dask scheduler at {scheduler} has no workers after {WORKER_WAIT_S} s (start "
                             f"some: dask-worker {scheduler})", field="--scheduler") from None
        missing = workers_missing(client, __name__)
        if missing:
            raise InputError(f"{len(missing)} Dask worker(s) ({', '.join(missing[:3])}) cannot import planecal: "
                             f"install it on every worker ({DASK_FIX})", field="--scheduler")
        yield Engine(sum(client.nthreads().values()), f"the Dask scheduler at {scheduler}",
                     lambda tasks: _dask_results(client, tasks), lambda fn: list(client.run(fn).values()))


def _distributed():
    try:
        import distributed
    except ImportError:
        raise InputError(f"--scheduler needs dask.distributed, which is not installed ({DASK_FIX})",
                         field="--scheduler") from None
    return distributed


def workers_missing(client, module: str) -> list[str]:
    """The workers that cannot import ``module`` (a task of theirs would never deserialise: it hangs)."""
    found = client.run(importlib.util.find_spec, module, on_error="return")
    return sorted(w for w, spec in found.items() if spec is None or isinstance(spec, BaseException))


def _serial_results(tasks: Sequence[Task]) -> Iterator[list[dict]]:
    for task in tasks:
        yield run_task(task)


def _pool_results(tasks: Sequence[Task], jobs: int) -> Iterator[list[dict]]:
    if len(tasks) <= 1:  # no parallelism to gain: spare the processes' start
        yield from _serial_results(tasks)
        return
    with _single_threaded_children(), ProcessPoolExecutor(
            max_workers=jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(run_task, task) for task in tasks]
        try:
            for future in as_completed(futures):
                yield future.result()
        finally:
            for future in futures:
                future.cancel()


def _dask_results(client, tasks: Sequence[Task]) -> Iterator[list[dict]]:
    futures = client.map(run_task, tasks, pure=False)
    try:
        for future in _distributed().as_completed(futures):
            yield future.result()
    finally:
        client.cancel(futures)


@contextlib.contextmanager
def _single_threaded_children():
    """Worker processes use one BLAS/OpenMP thread each (they share the cores between them)."""
    saved = {v: os.environ.get(v) for v in THREAD_VARIABLES}
    for v in THREAD_VARIABLES:
        os.environ.setdefault(v, "1")
    try:
        yield
    finally:
        for v, value in saved.items():
            if value is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = value


# -- devices ------------------------------------------------------------------------------------

def check_device_option(config: Config, device: str) -> None:
    """``--device`` must name a torch device and apply to a back-end of the config."""
    if not DEVICE_PATTERN.fullmatch(device):
        raise InputError(f"--device must be cpu, cuda or cuda:N, got {device!r}", field="--device")
    if not any("device" in REGISTRY[s.backend].defaults for s in config.solvers):
        with_device = sorted(name for name, cls in REGISTRY.items() if "device" in cls.defaults)
        raise InputError(f"--device applies to {', '.join(with_device)}, and {config.path} runs none of them",
                         field="--device")


def cuda_problem(device: str) -> str | None:
    """Why torch cannot run on the CUDA ``device`` in this process, or None where it can."""
    try:
        import torch
    except ImportError:
        return "torch is not installed"
    if not torch.cuda.is_available():
        return f"torch {torch.__version__} sees no CUDA device"
    index = int(device.partition(":")[2] or 0)
    if index >= torch.cuda.device_count():
        return f"torch sees {torch.cuda.device_count()} CUDA device(s), no {device}"
    return None


def check_device_available(engine: Engine, device: str) -> None:
    problems = sorted({p for p in engine.probe(functools.partial(cuda_problem, device)) if p})
    if problems:
        raise InputError(f"--device {device}: {'; '.join(problems)} on {engine.where}; leave --device out to "
                         "run on the CPU", field="--device")


# -- one trial, or a batch of them --------------------------------------------------------------

@dataclass
class Prepared:
    """A trial's simulated data set and problems, shared by all its back-ends."""

    dataset: SimulatedDataset
    problem: Problem
    problem_all: Problem
    shared: dict


def run_trial(trial: Trial) -> list[dict]:
    """The rows of one trial: simulate (setting, seed) once, then solve and score per back-end.
    A back-end that raises or fails gives a failed row; one that cannot take the problem, a
    skipped row with the reason."""
    return run_batch((trial,))


def run_batch(trials: Sequence[Trial]) -> list[dict]:
    """The rows of trials (of one setting), trial by trial as :func:`run_trial` gives them; a
    back-end that can batch solves the problems of all the trials that need it in one call."""
    prepared = []
    for trial in trials:
        try:
            prepared.append(prepare(trial))
        except Exception as exc:  # a setting the simulator or the problem builder rejects fails its rows
            prepared.append(f"setting failed: {describe(exc)}")
    parts: dict[tuple[int, str], dict] = {}
    specs = {s.label: s for t in trials for s in t.solvers}
    for label, spec in specs.items():
        members = [i for i, t in enumerate(trials)
                   if isinstance(prepared[i], Prepared) and any(s.label == label for s in t.solvers)]
        batch, device = [prepared[i] for i in members], trials[0].device
        found = (solve_and_score_batch(batch, spec, device) if can_batch(spec) and len(batch) > 1
                 else [solve_and_score(p, spec, device) for p in batch])
        parts.update(zip(((i, label) for i in members), found))
    rows = []
    for i, trial in enumerate(trials):
        base = {**trial.setting.columns(), "setting_id": trial.setting.setting_id, "seed": trial.seed}
        for spec in trial.solvers:
            row = {**base, "row_id": trial.row_id(spec), "solver": spec.label, "backend": spec.backend,
                   "options": json.dumps(spec.options, sort_keys=True)}
            failure = prepared[i] if isinstance(prepared[i], str) else None
            rows.append({**row, "status": FAILED, "message": failure} if failure else
                        {**row, **prepared[i].shared, **parts[i, spec.label]})
    return rows


def prepare(trial: Trial) -> Prepared:
    setting = trial.setting
    ds = simulate(setting.simulation_spec(trial.seed))
    start = time.perf_counter()
    full = build_problem(ds.nominal, ds.planes, ds.touches, setting["formulation"], free="all")
    report = analyze(full)
    free = report.minimal_set if setting["free"] == "identifiable" else "all"
    problem = build_problem(ds.nominal, ds.planes, ds.touches, setting["formulation"], free=free,
                            ridge=setting["ridge"] or None)
    build_time = time.perf_counter() - start
    induced = ds.actual.parameters - ds.nominal.parameters
    names = ds.nominal.parameter_names
    crb = metrics.cramer_rao_trace(full, ds.actual, ds.touches, ds.planes,
                                   {k: n for k, (n, _) in ds.true_planes.items()}, setting["noise.encoder"],
                                   setting["noise.probe_step"], setting["noise.probe_repeatability"])
    shared = {
        "build_time": build_time, "n_touches": len(ds.touches), "n_unknowns": problem.n_unknowns,
        "n_free": problem.n_params, "free_set": " ".join(problem.free_names),
        "unidentifiable": "; ".join(report.unidentifiable), "crb_trace": crb,
        "induced": json.dumps(dict(zip(names, induced.tolist()))),
        "induced_free": json.dumps(dict(zip(names, metrics.induced_in_free_set(
            full, induced, problem.free_names).tolist()))),
    }
    return Prepared(ds, problem, full, shared)


def solve_and_score(prepared: Prepared, spec: SolverSpec, device: str | None = None) -> dict:
    reason = spec.not_installed_reason()
    try:
        solver = spec.make(device)
        reason = reason or solver.unsupported_reason(prepared.problem)
        if reason:
            return {"status": SKIPPED, "message": reason}
        result = solver.solve(prepared.problem)
    except UnsupportedProblemError as exc:
        return {"status": SKIPPED, "message": str(exc)}
    except Exception as exc:  # a back-end that raises is a failed row, not a crashed run
        return {"status": FAILED, "message": describe(exc)}
    return result_part(prepared, result)


def solve_and_score_batch(batch: Sequence[Prepared], spec: SolverSpec, device: str | None = None) -> list[dict]:
    """:func:`solve_and_score` of each member, solved by the back-end's ``solve_batch``, one call
    per problem shape.  Where that cannot start or raises, its members are solved one by one, so
    each failure is the row it would be unbatched."""
    def one_by_one(members):
        return [solve_and_score(batch[k], spec, device) for k in members]

    if spec.not_installed_reason():
        return one_by_one(range(len(batch)))
    try:
        solver = spec.make(device)
    except Exception:
        return one_by_one(range(len(batch)))
    parts: list[dict | None] = [None] * len(batch)
    shapes: dict[tuple, list[int]] = {}
    for k, p in enumerate(batch):
        if solver.unsupported_reason(p.problem):
            parts[k] = solve_and_score(p, spec, device)
        else:
            shapes.setdefault((p.problem.formulation, tuple(p.problem.unknown_names), p.problem.n_residuals),
                              []).append(k)
    for members in shapes.values():
        try:
            results = solver.solve_batch([batch[k].problem for k in members])
        except Exception as exc:  # the batch path's failure must not hide: each row says it was solved alone
            note = f"batch solve failed ({type(exc).__name__}: {one_line(exc)}), solved alone: "
            found = [{**part, "message": note + part["message"]} for part in one_by_one(members)]
        else:
            found = [result_part(batch[k], result) for k, result in zip(members, results)]
        for k, part in zip(members, found):
            parts[k] = part
    return parts


def result_part(prepared: Prepared, result: Result) -> dict:
    """The result columns of one back-end's row, scored where the result is finite."""
    row = {"status": result.status.value, "message": one_line(result.message), "iterations": result.iterations,
           "setup_time": result.setup_time, "solve_time": result.solve_time, "cost": result.cost}
    if np.all(np.isfinite(result.x)):
        try:
            with np.errstate(all="ignore"):  # a collapsed or diverged result scores as garbage, quietly
                row.update(score(prepared, result))
        except Exception as exc:  # nor may a result too broken to score crash the run
            row["message"] = f"{row['message']}; not scored: {describe(exc)}"
    return row


def score(prepared: Prepared, result: Result) -> dict:
    """Every metric of one back-end's result (the same functions for every back-end)."""
    ds, problem, full = prepared.dataset, prepared.problem, prepared.problem_all
    est = result.robot
    reference = metrics.reference_planes(est, ds.touches, ds.planes)
    heldout_before = metrics.heldout_deviation(ds.nominal, ds.test_touches, reference)
    heldout_after = metrics.heldout_deviation(est, ds.test_touches, reference)
    return {
        **metrics.identifiable_parameter_error(full, est, ds.actual),
        "position_rms": metrics.identifiable_position_rms(full, est, ds.actual, ds.test_q),
        "position_rms_raw": metrics.rms(metrics.position_errors(est, ds.actual, ds.test_q)),
        "scale_error": metrics.length_scale_error(est, ds.actual, ds.test_q),
        "length_ratio": problem.length_ratio(result.x),
        "cal_rms_before": metrics.rms(metrics.plane_deviations(ds.nominal, ds.touches, reference)),
        "cal_rms_after": metrics.rms(metrics.plane_deviations(est, ds.touches, reference)),
        "heldout_rms_before": heldout_before[0], "heldout_max_before": heldout_before[1],
        "heldout_rms_after": heldout_after[0], "heldout_max_after": heldout_after[1],
        **metrics.table3_statistics(ds.nominal, est, ds.test_touches, reference),
        "identified": json.dumps({k: float(v) for k, v in problem.parameter_errors(result.x).items()}),
    }


def describe(exc: BaseException) -> str:
    return one_line(f"{type(exc).__name__}: {exc}")


def one_line(text) -> str:
    return " ".join(str(text).split())


# -- runs.csv -----------------------------------------------------------------------------------

class RunsFile:
    """The long table of rows: appended one whole trial at a time and flushed, so an interrupted
    run leaves only complete rows (a torn last line is dropped when the file is reopened)."""

    def __init__(self, path):
        self.path = Path(path)
        if self.path.exists():
            self._repair()

    def _repair(self) -> None:
        text = self.path.read_text()
        if text and not text.endswith("\n"):
            text = text[:text.rfind("\n") + 1]
            write_atomically(self.path, text)
        header = next(csv.reader(io.StringIO(text)), None)
        if header is not None and tuple(header) != COLUMNS:
            raise InputError("has other columns than this version of planecal writes; run into a new "
                             "--out directory", file=str(self.path))

    def rows(self) -> list[dict]:
        if not self.path.exists():
            return []
        with open(self.path, newline="") as handle:
            return [r for r in csv.DictReader(handle) if None not in r and None not in r.values()]

    def row_ids(self) -> set[str]:
        return {r["row_id"] for r in self.rows()}

    def append(self, rows: list[dict]) -> None:
        new = not self.path.exists() or self.path.stat().st_size == 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=COLUMNS, restval="", lineterminator="\n")
        if new:
            writer.writeheader()
        writer.writerows(rows)
        with open(self.path, "a", newline="") as handle:
            handle.write(buffer.getvalue())
            handle.flush()
            os.fsync(handle.fileno())

    def frame(self):
        import pandas as pd

        if not self.path.exists():
            return pd.DataFrame(columns=list(COLUMNS))
        frame = pd.read_csv(self.path, dtype={c: str for c in TEXT_COLUMNS}, keep_default_na=False,
                            na_values=[""])
        for column in NUMERIC_COLUMNS:
            frame[column] = pd.to_numeric(frame[column], errors="coerce")
        return frame

