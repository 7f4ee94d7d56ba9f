"""``planecal run CONFIG.toml [--out DIR] [--jobs N]``: run an experiment and tabulate it.

Each trial (setting, seed) simulates its data set once and calibrates it with every back-end;
each back-end gives one row of ``DIR/runs.csv`` (setting columns, status, timings, metrics).
:func:`run_trial` is a pure function of the :class:`~experiments.config.Trial` (plain,
picklable data), so trials can run in other processes.  Rows are appended and flushed as trials
complete, and only whole: a re-run into the same DIR skips the rows already there (an
interrupted sweep resumes).  Then the tables and figures the config's ``[report]`` asks for are
written into DIR and the tables printed.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from models.errors import InputError
from models.identifiability import analyze
from models.problem import Problem, build_problem
from models.robots import write_atomically
from models.simulate import SimulatedDataset, simulate
from solvers.base import Result, Status, UnsupportedProblemError

from . import metrics
from .config import SETTING_COLUMNS, SolverSpec, Trial, load_config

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


def add_arguments(parser) -> None:
    parser.add_argument("config", help="experiment config (TOML; see experiments/configs/)")
    parser.add_argument("--out", help="output directory (default: runs/<config name>); re-running into "
                        "it resumes, skipping the rows already in its runs.csv")
    parser.add_argument("--jobs", type=int, default=1, help="trials run in parallel processes (default 1)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(args) -> int:
    if args.jobs < 1:
        raise InputError(f"--jobs must be >= 1, got {args.jobs}", field="--jobs")
    config = load_config(args.config)
    out = Path(args.out) if args.out else Path("runs") / config.name
    store = RunsFile(out / "runs.csv")
    plan = config.trials()
    done = store.row_ids()
    pending = [t for t in (pending_part(t, done) for t in plan) if t is not None]
    total = sum(len(t.solvers) for t in pending)
    planned = len(plan) * len(config.solvers)
    print(f"{config.name}: {len(config.settings)} setting(s) x {len(config.seeds)} seed(s) x "
          f"{len(config.solvers)} back-end(s) = {planned} rows; {planned - total} already in {store.path}")
    start = time.perf_counter()
    run_trials(pending, args.jobs, store, total, not args.no_progress, config.name)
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


def run_trials(trials, jobs: int, store: "RunsFile", total: int, progress: bool, name: str) -> None:
    from tqdm import tqdm

    with tqdm(total=total, desc=name, unit="row", disable=None if progress and total else True) as bar:
        if jobs == 1 or len(trials) <= 1:
            for trial in trials:
                rows = run_trial(trial)
                store.append(rows)
                bar.update(len(rows))
            return
        with _single_threaded_children(), ProcessPoolExecutor(
                max_workers=jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = [pool.submit(run_trial, trial) for trial in trials]
            try:
                for future in as_completed(futures):
                    rows = future.result()
                    store.append(rows)
                    bar.update(len(rows))
            except BaseException:
                for future in futures:
                    future.cancel()
                raise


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


# -- one trial ----------------------------------------------------------------------------------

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
    base = {**trial.setting.columns(), "setting_id": trial.setting.setting_id, "seed": trial.seed}
    rows = [{**base, "row_id": trial.row_id(s), "solver": s.label, "backend": s.backend,
             "options": json.dumps(s.options, sort_keys=True)} for s in trial.solvers]
    try:
        prepared = prepare(trial)
    except Exception as exc:  # a setting the simulator or the problem builder rejects fails every row
        return [{**row, "status": FAILED, "message": f"setting failed: {describe(exc)}"} for row in rows]
    return [{**row, **prepared.shared, **solve_and_score(prepared, spec)} for row, spec in zip(rows, trial.solvers)]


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


def solve_and_score(prepared: Prepared, spec: SolverSpec) -> dict:
    reason = spec.not_installed_reason()
    try:
        solver = spec.make()
        reason = reason or solver.unsupported_reason(prepared.problem)
        if reason:
            return {"status": SKIPPED, "message": reason}
        result = solver.solve(prepared.problem)
    except UnsupportedProblemError as exc:
        return {"status": SKIPPED, "message": str(exc)}
    except Exception as exc:  # a back-end that raises is a failed row, not a crashed run
        return {"status": FAILED, "message": describe(exc)}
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

