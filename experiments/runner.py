"""``planecal run CONFIG.toml|NAME [--out DIR] [--jobs N] [--scheduler ADDRESS|local] [--device cuda]``.

Each trial (setting, seed) simulates its data set once and calibrates it with every back-end;
each back-end gives one row of ``DIR/runs.csv`` (setting columns, status, timings, metrics).
:func:`.trials.run_trial` is a pure function of the :class:`~.schema.Trial` (plain, picklable
data), so trials can run in other processes (:mod:`.engines`): ``--jobs N`` local processes, or
the workers of a ``dask.distributed`` cluster (``--scheduler``).  Up to ``--batch-size`` trials of
one setting form one task (:func:`.trials.run_batch`, :func:`plan_tasks`): their data sets are
simulated together, and a back-end that can batch (``solve_batch``: hopfield, lstsq, osqp, huber)
solves all their problems in one call; the rows are those of running them one by one (a batched
row's setup and solve time are its share of the batch's).  Rows are appended and
flushed by this process alone as they complete (a batch's back-end by back-end, also from
``--jobs`` workers; from a Dask cluster when its task ends), and only whole, by one run at a time
per DIR (a lock; pool workers end with the run): a re-run into the same DIR skips the rows
already there (an interrupted or killed sweep resumes; a batch solves only its missing seeds).
Without ``--out``, DIR is ``runs/`` and the config's name made a safe file name.  Then the tables
and figures the config's ``[report]`` asks for are written into DIR, and a summary that fits 100
columns (:mod:`.summary`) is printed with the files' names.  Progress (:mod:`.progress`) is a bar
on a terminal and a line every few seconds in a pipe or a log.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from planecal.models.checks import expect_number
from planecal.models.errors import InputError
from planecal.models.files import file_slug

from .config import load_config
from .engines import (DASK_FIX, Engine, check_device_available, check_device_option, dask_security,
                      import_distributed, open_engine)
from .figure_job import FigureJob
from .progress import PROGRESS_EVERY_S, open_progress
from .runs import RowWriter, RunsFile
from .schema import Trial
from .trials import Task

SEEDS_PER_TASK = 50  # default trials of one setting per task: enough that their batched simulation
# (and a batching back-end) runs near its per-trial floor, few enough that rows keep coming back
# and the tasks of a sweep outnumber the workers many times (their unequal costs even out)


def add_arguments(parser) -> None:
    parser.add_argument("config", help="experiment config: a TOML file (docs/configs.md) or the name of a "
                        "shipped one (planecal configs lists them)")
    parser.add_argument("--out", help="output directory (default: runs/<config name>); re-running into "
                        "it resumes, skipping the rows already in its runs.csv")
    parser.add_argument("--jobs", type=int, help="tasks run in parallel processes (default 1); with "
                        "--scheduler local, the LocalCluster's workers (default: one per core)")
    parser.add_argument("--scheduler", metavar="ADDRESS", help="run the tasks on a dask.distributed cluster: "
                        "its scheduler's address (tcp://host:8786, tls://host:8786), or 'local' for a LocalCluster "
                        f"on this machine, on loopback only (needs {DASK_FIX}).  Results come back pickled: connect "
                        "only to a cluster you control, over tls:// across an untrusted network")
    for flag, what in (("--tls-ca-file", "the CA that signed the cluster's certificates"),
                       ("--tls-cert", "this client's certificate"), ("--tls-key", "its private key")):
        parser.add_argument(flag, metavar="FILE", help=f"for a tls:// --scheduler: {what} (PEM)")
    parser.add_argument("--batch-size", type=int, metavar="N", help="at most N seeds of one setting per "
                        "task: simulated together, and solved in one call by a back-end that batches "
                        f"(hopfield, lstsq, osqp, huber) [{SEEDS_PER_TASK}, split so that every worker gets "
                        "some]; 1 runs them one by one")
    parser.add_argument("--device", help="torch device of the back-ends that have one (hopfield): cpu, cuda "
                        "or cuda:N [the config's option, else cpu]")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar or lines")
    parser.add_argument("--progress-every", type=float, default=PROGRESS_EVERY_S, metavar="SECONDS",
                        help="where stderr is not a terminal, a progress line at most this often "
                        f"[{PROGRESS_EVERY_S:g}]")


def main(args) -> int:
    for flag, value in (("--jobs", args.jobs), ("--batch-size", args.batch_size)):
        if value is not None:
            expect_number(value, field=flag, integer=True, minimum=1)
    expect_number(args.progress_every, field="--progress-every", minimum=0.0)
    if args.scheduler is not None:
        import_distributed()
        if args.scheduler != "local" and args.jobs is not None:
            raise InputError("--jobs sets the workers of --scheduler local; an existing cluster has its own "
                             "(dask-worker --nworkers)", field="--jobs")
    security = dask_security(args.scheduler, args.tls_ca_file, args.tls_cert, args.tls_key)
    config = load_config(args.config)
    if args.device is not None:
        check_device_option(config, args.device)
    if args.out is not None and not args.out.strip():
        raise InputError("is empty: give a directory", field="--out")
    out = Path(args.out) if args.out else Path("runs") / (file_slug(config.name) or "run")
    store = RunsFile(out / "runs.csv")
    with store.exclusive():
        return run_config(args, config, store, security)


def run_config(args, config, store: RunsFile, security=None) -> int:
    """Run the config's pending rows into ``store`` (held by this run), then write the tables,
    figures and report beside it."""
    out = store.path.parent
    plan = config.trials()
    done = store.row_ids()
    pending = [replace(t, device=args.device) for t in (pending_part(t, done) for t in plan) if t is not None]
    total = sum(len(t.solvers) for t in pending)
    planned = len(plan) * len(config.solvers)
    print(f"{config.name}: {len(config.settings)} setting(s) x {len(config.seeds)} seed(s) x "
          f"{len(config.solvers)} back-end(s) = {planned} rows; {planned - total} already in {store.path}")
    start = time.perf_counter()
    with FigureJob(config) as figure_job:  # forked before the trials start threads or import torch
        if total:
            with open_engine(args.scheduler, args.jobs, security) as engine:
                if args.device is not None and args.device != "cpu":
                    check_device_available(engine, args.device)
                tasks = plan_tasks(pending, engine.workers, args.batch_size)
                if args.scheduler:
                    print(f"{len(tasks)} task(s) on {engine.where}, {engine.workers} worker thread(s)")
                with open_progress(total, config.name, not args.no_progress, args.progress_every) as progress:
                    run_tasks(tasks, engine, store, progress)
        elapsed = time.perf_counter() - start
        from . import summary, tables

        every = store.frame()
        wanted = {t.row_id(s) for t in plan for s in t.solvers}
        frame = every[every["row_id"].isin(wanted)]
        if len(frame) < len(every):
            print(f"note: {len(every) - len(frame)} row(s) of {store.path} come from another version of the "
                  "config and are left out of the tables")
        figure_job.draw(frame, out)
        sections = tables.write_tables(frame, config, out)  # while the figures are drawn
        figures = figure_job.paths()
    tables.write_report(config, out, sections, figures)
    print(summary.summary_text(frame, config, out, config.report.tables, figures))
    print(f"{total} row(s) run in {elapsed:.1f} s; tables, {len(figures)} figure(s) and report.md in {out}")
    return 0


def pending_part(trial: Trial, done: set[str]) -> Trial | None:
    """The trial restricted to the back-ends whose rows are not yet written, or None."""
    solvers = tuple(s for s in trial.solvers if trial.row_id(s) not in done)
    return replace(trial, solvers=solvers) if solvers else None


def plan_tasks(trials: Sequence[Trial], workers: int, batch_size: int | None = None) -> list[Task]:
    """The trials of each setting together, in chunks of at most ``batch_size`` (default
    SEEDS_PER_TASK; their data sets are simulated in one batch, and a back-end that can batch
    solves their problems in one call), split evenly into smaller chunks where there would be fewer
    tasks than workers; ``batch_size`` 1: one trial per task."""
    if batch_size == 1:
        return [(t,) for t in trials]
    groups: dict[str, list[Trial]] = {}
    for trial in trials:
        groups.setdefault(trial.setting.setting_id, []).append(trial)
    limit = batch_size or SEEDS_PER_TASK
    if sum(math.ceil(len(g) / limit) for g in groups.values()) < workers:
        limit = min(limit, math.ceil(len(trials) / workers))
    tasks = []
    for group in groups.values():
        pieces = math.ceil(len(group) / limit)
        bounds = [len(group) * k // pieces for k in range(pieces + 1)]
        tasks += [tuple(group[a:b]) for a, b in zip(bounds, bounds[1:])]
    return tasks


def run_tasks(tasks: Sequence[Task], engine: Engine, store: RunsFile, progress) -> None:
    """Run the tasks on the engine; append each one's rows as it completes (by a writer thread,
    so that the next rows are computed while these are flushed to disk) and count them in
    ``progress`` (its ``update(rows)``)."""
    with contextlib.closing(engine.results(tasks)) as results, RowWriter(store) as writer:
        for rows in results:
            writer.put(rows)
            progress.update(len(rows))
