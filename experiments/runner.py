"""Running an experiment config (:func:`run_experiment`, ``planecal run``).

Each trial (setting, seed) simulates its data set once and calibrates it with every back-end, each
giving one row of ``DIR/runs.csv``.  A trial is plain, picklable data and
:func:`.trials.run_trial` a pure function of it, so trials run in other processes too
(:mod:`.engines`: ``jobs`` local processes or a ``dask.distributed`` cluster); up to
``batch_size`` trials of one setting form a task, simulated and (where a back-end can) solved
together, with the rows of running them one by one.  Rows are appended by this process alone, one
run per DIR at a time (a lock), so a re-run into DIR resumes; then the tables, figures and a
100-column summary (:mod:`.summary`) are written.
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
from planecal.models.outputs import check_output

WRITTEN = ("runs.csv", "report.md")  # the files a run writes at the top of its directory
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

    Examples
    --------
    >>> import contextlib, io, tempfile
    >>> from pathlib import Path
    >>> import planecal
    >>> folder = Path(tempfile.mkdtemp())
    >>> _ = (folder / "tiny.toml").write_text('''name = "tiny"
    ... robot = "puma560-paper"
    ... touches_per_plane = 8
    ... test_configurations = 20
    ... seeds = 2
    ... [solvers.lm]
    ... [report]
    ... tables = ["accuracy"]
    ... ''')
    >>> with contextlib.redirect_stdout(io.StringIO()) as printed:
    ...     out = planecal.run_experiment(folder / "tiny.toml", folder / "runs", progress=False)
    >>> printed.getvalue().splitlines()[0]  # doctest: +ELLIPSIS
    'tiny: 1 setting(s) x 2 seed(s) x 1 back-end(s) = 2 rows; 0 already in .../runs.csv'
    >>> sorted(path.name for path in out.iterdir())
    ['figures', 'report.md', 'runs.csv', 'tables']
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
    check_out(out, config)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(
            f"cannot create the directory ({exc.strerror or exc})", file=str(out), field="out"
        ) from None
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


def check_out(out: Path, config: Config) -> None:
    """Refuse an output directory that is (or is inside) an existing file, or would hold the
    config itself among the files a run writes there (:data:`WRITTEN`)."""
    existing = next(p for p in (out, *out.absolute().parents) if p.exists())
    if not existing.is_dir():
        raise InputError(f"{existing} exists and is not a directory", field="out")
    for name in WRITTEN:
        check_output(out / name, what="out", inputs={"config": str(config.path)})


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
    from planecal.experiments import summary, tables
    from planecal.experiments.summary import wrapped

    out = store.path.parent
    plan = config.trials()
    done = store.row_ids()
    pending = [
        replace(t, device=device) for t in (pending_part(t, done) for t in plan) if t is not None
    ]
    total = sum(len(t.solvers) for t in pending)
    planned = len(plan) * len(config.solvers)
    print(header_text(config, planned - total, store.path))
    start = time.perf_counter()
    with FigureJob(config) as figure_job:  # forked before the trials start threads or import torch
        if total:
            with open_engine(scheduler, jobs, security) as engine:
                if device is not None and device != "cpu":
                    check_device_available(engine, device)
                tasks = plan_tasks(pending, engine.workers, batch_size)
                if scheduler:
                    print(
                        wrapped(
                            f"{len(tasks)} task(s) on {engine.where}, {engine.workers} worker "
                            "thread(s)"
                        )
                    )
                with open_progress(total, config.name, progress, progress_every) as progress:
                    run_tasks(tasks, engine, store, progress)
        elapsed = time.perf_counter() - start

        every = store.frame()
        wanted = {t.row_id(s) for t in plan for s in t.solvers}
        frame = every[every["row_id"].isin(wanted)]
        if len(frame) < len(every):
            print(
                wrapped(
                    f"note: {len(every) - len(frame)} row(s) of {store.path} come from another "
                    "version of the config and are left out of the tables"
                )
            )
        figure_job.draw(frame, out)
        sections = tables.write_tables(frame, config, out)  # while the figures are drawn
        figures = figure_job.paths()
    tables.write_report(config, out, sections, figures)
    print(summary.summary_text(frame, config, out, config.report.tables, figures))
    print(footer_text(total, elapsed, len(figures), out))


def header_text(config: Config, done: int, path) -> str:
    """What a run prints first: its rows, and how many of them ``path`` (runs.csv) holds."""
    from planecal.experiments.summary import wrapped

    planned = len(config.settings) * len(config.seeds) * len(config.solvers)
    return wrapped(
        f"{config.name}: {len(config.settings)} setting(s) x {len(config.seeds)} seed(s) x "
        f"{len(config.solvers)} back-end(s) = {planned} rows; {done} already in {path}"
    )


def footer_text(total: int, elapsed: float, figures: int, out) -> str:
    """What a run prints last: the rows it ran, and where its tables, figures and report are."""
    from planecal.experiments.summary import wrapped

    return wrapped(
        f"{total} row(s) run in {elapsed:.1f} s; tables, {figures} figure(s) and report.md in {out}"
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
        tasks += [tuple(group[a:b]) for a, b in zip(bounds, bounds[1:], strict=False)]
    return tasks


def run_tasks(tasks: Sequence[Task], engine: Engine, store: RunsFile, progress) -> None:
    """Run the tasks on the engine; append each one's rows as it completes (by a writer thread,
    so that the next rows are computed while these are flushed to disk) and count them in
    ``progress`` (its ``update(rows)``)."""
    with contextlib.closing(engine.results(tasks)) as results, RowWriter(store) as writer:
        for rows in results:
            writer.put(rows)
            progress.update(len(rows))
