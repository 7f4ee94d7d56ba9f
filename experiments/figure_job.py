"""A run's figures drawn in a forked process (POSIX), so that importing matplotlib and simulating
the per-touch figures' data sets overlap the trials, and drawing overlaps writing the tables.

:class:`FigureJob` forks its process when it is made, before the trials start any thread or
import torch; the figures are drawn there by :func:`.plots.write_figures` when
:meth:`FigureJob.draw`
is given the rows, exactly as in this process (the same code on the same rows: the same files).
Where fork is not available, or the process was lost, the figures are drawn here instead.  The
warnings drawing raised are raised again here; the forked process ignores Ctrl-C (the run's own
process handles it and ends the job) and ends with its parent.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import warnings
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import pandas as pd

from planecal.experiments.engines import _exit_with_parent
from planecal.experiments.schema import Config


def _start_child(parent: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True).start()


_prepared: dict = {}  # in the forked process: the per-touch figures' data sets, simulated ahead


def _prepare(config: Config) -> None:
    from planecal.experiments import plots

    _prepared.update(plots.figure_datasets(config))


def _draw(frame: pd.DataFrame, config: Config, out) -> tuple[list[Path], list[tuple]]:
    """The figures' paths and the warnings drawing them raised (to be raised again in the run's
    process, which shows them with its own once the command succeeds)."""
    from planecal.experiments import plots

    with warnings.catch_warnings(record=True) as raised:
        warnings.simplefilter("default")
        paths = plots.write_figures(frame, config, out, _prepared)
    return paths, [(str(w.message), w.category, w.filename, w.lineno) for w in raised]


class FigureJob:
    """The figures of ``config``'s report, prepared from now on in a forked process."""

    def __init__(self, config: Config):
        self.config, self.pool, self.drawing, self.inputs = config, None, None, None
        if config.report.figures and "fork" in multiprocessing.get_all_start_methods():
            self.pool = ProcessPoolExecutor(
                1,
                mp_context=multiprocessing.get_context("fork"),
                initializer=_start_child,
                initargs=(os.getpid(),),
            )
            self.pool.submit(_prepare, config)

    def draw(self, frame: pd.DataFrame, out) -> None:
        """Start drawing the figures of ``frame`` into ``out``."""
        self.inputs = (frame, self.config, out)
        if self.pool is not None:
            try:
                self.drawing = self.pool.submit(_draw, *self.inputs)
            except BrokenProcessPool:
                self.drawing = None

    def paths(self) -> list[Path]:
        """The figures' paths once drawn (here, if there is no forked process or it was lost); an
        error drawing them raised is raised here."""
        drawn = None
        if self.drawing is not None:
            try:
                drawn = self.drawing.result()
            except BrokenProcessPool:
                pass
        paths, raised = drawn or _draw(*self.inputs)
        for message, category, filename, lineno in raised:
            warnings.warn_explicit(message, category, filename, lineno)
        return paths

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> FigureJob:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
