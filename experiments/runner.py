"""Running an experiment config (:func:`run_experiment`, ``planecal run``).

Each trial (setting, seed) simulates its data set once and calibrates it with every back-end;
each back-end gives one row of ``DIR/runs.csv`` (setting columns, status, timings, metrics).
:func:`.trials.run_trial` is a pure function of the :class:`~.schema.Trial` (plain, picklable
data), so trials can run in other processes (:mod:`.engines`): ``jobs`` local processes, or the
workers of a ``dask.distributed`` cluster (``scheduler``).  Up to ``batch_size`` trials of one
setting form one task (:func:`.trials.run_batch`, :func:`plan_tasks`): their data sets are
simulated together, and a back-end that can batch solves all their problems in one call, with the
rows of running them one by one.  Rows are appended and flushed by this process alone as they
complete, by one run at a time per DIR (a lock): a re-run into the same DIR skips the rows already
there, so an interrupted sweep resumes.  Then the tables and figures the config's ``[report]``
asks for are written into DIR, and a summary that fits 100 columns (:mod:`.summary`) is printed.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from planecal.experiments.config import load_config
from planecal.experiments.engines import (
    Engine,
    check_device_available,
    check_device_option,
    import_distributed,
    open_engine,
)
from planecal.experiments.figure_job import FigureJob
from planecal.experiments.progress import PROGRESS_EVERY_S, open_progress
from planecal.experiments.runs import RowWriter, RunsFile
from planecal.experiments.schema import Config, Trial
from planecal.experiments.trials import Task
from planecal.models.checks import expect_number
from planecal.models.errors import InputError
from planecal.models.files import file_slug

SEEDS_PER_TASK = 50  # default trials of one setting per task: enough that their batched simulation
# (and a batching back-end) runs near its per-trial floor, few enough that rows keep coming back
# and the tasks of a sweep outnumber the workers many times (their unequal costs even out)


def run_experiment(
    config,
    out=None,
    *,
    jobs: int | None = None,
    scheduler: str | None = None,
    security=None,
    batch_size: int | None = None,
    device: str | None = None,
    progress: bool = True,
    progress_every: float = PROGRESS_EVERY_S,
) -> Path:
    """Run an experiment config's pending rows and write its tables, figures and report.

    Parameters
    ----------
    config : str, Path or Config
        A TOML file, the name of a shipped config (``planecal configs``) or a loaded config.
    out : str or Path, optional
        The output directory (default ``runs/<config name>``); a re-run into it resumes.
    jobs : int, optional
        Tasks run in parallel local processes (with ``scheduler="local"``, its workers).
    scheduler : str, optional
        A ``dask.distributed`` scheduler's address, or ``"local"`` for a LocalCluster.
    security : optional
        The TLS settings of a ``tls://`` scheduler (:func:`.engines.dask_security`).
    batch_size : int, optional
        At most this many seeds of one setting per task.
    device : str, optional
        The torch device of the back-ends that have one (``"cpu"``, ``"cuda"``).
    progress : bool
        Show a progress bar (a terminal) or progress lines (a pipe or a log).
    progress_every : float
        Where stderr is not a terminal, seconds between progress lines.

    Returns
    -------
    Path
        The output directory, holding ``runs.csv``, the tables, figures and ``report.md``.

    Raises
    ------
    InputError
        A bad config or argument, named.
    """
    for field, value in (("jobs", jobs), ("batch_size", batch_size)):
        if value is not None:
            expect_number(value, field=field, integer=True, minimum=1)
    expect_number(progress_every, field="progress_every", minimum=0.0)
    if scheduler is not None:
        import_distributed()
        if scheduler != "local" and jobs is not None:
            raise InputError(
                "jobs sets the workers of a local scheduler; an existing cluster has its own "
                "(dask-worker --nworkers)",
                field="jobs",
            )
    if not isinstance(config, Config):
        config = load_config(config)
    if device is not None:
        check_device_option(config, device)
    if out is not None and not str(out).strip():
        raise InputError("is empty: give a directory", field="out")
    out = Path(out) if out else Path("runs") / (file_slug(config.name) or "run")
    store = RunsFile(out / "runs.csv")
    with store.exclusive():
        _run_config(
            config,
            store,
            jobs=jobs,
            scheduler=scheduler,
            security=security,
            batch_size=batch_size,
            device=device,
            progress=progress,
            progress_every=progress_every,
        )
    return out


def _run_config(
    config,
    store: RunsFile,
    *,
    jobs,
    scheduler,
    security,
    batch_size,
    device,
    progress,
    progress_every,
) -> None:
    """Run the config's pending rows into ``store`` (held by this run), then write the tables,
    figures and report beside it."""
    out = store.path.parent
    plan = config.trials()
    done = store.row_ids()
    pending = [
        replace(t, device=device) for t in (pending_part(t, done) for t in plan) if t is not None
    ]
    total = sum(len(t.solvers) for t in pending)
    planned = len(plan) * len(config.solvers)
    print(
        f"{config.name}: {len(config.settings)} setting(s) x {len(config.seeds)} seed(s) x "
        f"{len(config.solvers)} back-end(s) = {planned} rows; {planned - total} already in {store.path}"
    )
    start = time.perf_counter()
    with FigureJob(config) as figure_job:  # forked before the trials start threads or import torch
        if total:
            with open_engine(scheduler, jobs, security) as engine:
                if device is not None and device != "cpu":
                    check_device_available(engine, device)
                tasks = plan_tasks(pending, engine.workers, batch_size)
                if scheduler:
                    print(
                        f"{len(tasks)} task(s) on {engine.where}, {engine.workers} worker thread(s)"
                    )
                with open_progress(total, config.name, progress, progress_every) as progress:
                    run_tasks(tasks, engine, store, progress)
        elapsed = time.perf_counter() - start
        from planecal.experiments import summary, tables

        every = store.frame()
        wanted = {t.row_id(s) for t in plan for s in t.solvers}
        frame = every[every["row_id"].isin(wanted)]
        if len(frame) < len(every):
            print(
                f"note: {len(every) - len(frame)} row(s) of {store.path} come from another version of the "
                "config and are left out of the tables"
            )
        figure_job.draw(frame, out)
        sections = tables.write_tables(frame, config, out)  # while the figures are drawn
        figures = figure_job.paths()
    tables.write_report(config, out, sections, figures)
    print(summary.summary_text(frame, config, out, config.report.tables, figures))
    print(
        f"{total} row(s) run in {elapsed:.1f} s; tables, {len(figures)} figure(s) and report.md in {out}"
    )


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
