"""``runs.csv``: the long table of ``planecal run``, one row per (setting, seed, back-end).  Its
column schema and row statuses are defined here only, :class:`RunsFile` is its one reader and
writer, and :class:`RowWriter` appends a run's rows from a thread of its own."""

from __future__ import annotations

import contextlib
import csv
import fcntl
import io
import os
import queue
import threading
from collections.abc import Iterator
from pathlib import Path

from planecal.experiments.metrics import AXES, TABLE3_STAGES, TABLE3_STATS
from planecal.models.errors import InputError
from planecal.models.files import write_atomically
from planecal.solvers.base import Status

CONVERGED, SKIPPED, FAILED = Status.CONVERGED.value, "skipped", Status.FAILED.value
SETTING_COLUMNS = (
    "variant",
    "robot",
    "planes",
    "gauges",
    "n_planes",
    "touches_per_plane",
    "test_touches_per_plane",
    "test_configurations",
    "length_error",
    "angle_error",
    "formulation",
    "free",
    "ridge",
    "design",
    "noise.encoder",
    "noise.probe_step",
    "noise.probe_repeatability",
    "noise.false_trigger_rate",
)
ID_COLUMNS = ("row_id", "setting_id", "seed", "solver", "backend", "options")
RESULT_COLUMNS = (
    "status",
    "message",
    "iterations",
    "build_time",
    "setup_time",
    "solve_time",
    "cost",
    "n_touches",
    "n_unknowns",
    "n_free",
)
METRIC_COLUMNS = (
    "param_error",
    "param_error_rel",
    "param_error_lengths",
    "param_error_angles",
    "position_rms",
    "position_rms_raw",
    "position_rms_translation_removed",
    "scale_error",
    "length_ratio",
    "cal_rms_before",
    "cal_rms_after",
    "heldout_rms_before",
    "heldout_rms_after",
    "heldout_max_before",
    "heldout_max_after",
    "crb_trace",
    "predicted_trace",
    *(f"{stage}_{stat}_d{a}" for stage in TABLE3_STAGES for stat in TABLE3_STATS for a in AXES),
)
DETAIL_COLUMNS = ("free_set", "unidentifiable", "induced", "induced_free", "identified")
COLUMNS = (*SETTING_COLUMNS, *ID_COLUMNS, *RESULT_COLUMNS, *METRIC_COLUMNS, *DETAIL_COLUMNS)
TEXT_COLUMNS = (
    "variant",
    "robot",
    "planes",
    "gauges",
    "formulation",
    "free",
    "design",
    "row_id",
    "setting_id",
    "solver",
    "backend",
    "options",
    "status",
    "message",
    *DETAIL_COLUMNS,
)
NUMERIC_COLUMNS = tuple(c for c in COLUMNS if c not in TEXT_COLUMNS)


class RunsFile:
    """The long table of rows, written by one run at a time (:meth:`exclusive`): appended a few
    whole rows at a time and flushed, so an interrupted run leaves only complete rows (a torn
    last line is dropped when a run takes the file over), and a failed append (a full disk)
    leaves the file as it was."""

    def __init__(self, path):
        self.path = Path(path)

    @contextlib.contextmanager
    def exclusive(self) -> Iterator[None]:
        """Hold the file's directory for this run (an advisory lock, released when the process
        ends however it ends): a second run into it is refused in one line."""
        directory = self.path.parent
        directory.mkdir(parents=True, exist_ok=True)
        fd = os.open(directory, os.O_RDONLY)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise InputError(
                    "another planecal run is writing into this directory: wait for it to finish, "
                    "or run into another `out`",
                    file=str(directory),
                    field="out",
                ) from None
            if self.path.exists():
                self._repair()
            yield
        finally:
            os.close(fd)  # releases the lock

    def _repair(self) -> None:
        text = self.path.read_text()
        if text and not text.endswith("\n"):
            text = text[: text.rfind("\n") + 1]
            write_atomically(self.path, text)
        header = next(csv.reader(io.StringIO(text)), None)
        if header is not None and tuple(header) != COLUMNS:
            raise InputError(
                "has other columns than this version of planecal writes; run into a new "
                "`out` directory",
                file=str(self.path),
            )

    def rows(self) -> list[dict]:
        """The whole rows, the first of each row id: a row torn short or long is no row, a repeated
        one (an older run's duplicate) is not counted twice.  Every reader of the file reads
        this."""
        if not self.path.exists():
            return []
        first: dict[str, dict] = {}
        with open(self.path, newline="") as handle:
            for row in csv.DictReader(handle):
                if None not in row and None not in row.values():
                    first.setdefault(row["row_id"], row)
        return list(first.values())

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
        data = buffer.getvalue().encode()
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
        start = os.fstat(fd).st_size
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view) :]
            os.fsync(fd)
        except OSError as exc:
            os.ftruncate(
                fd, start
            )  # no torn row: the rows before stay, and a re-run resumes after them
            raise InputError(
                f"cannot append rows ({exc.strerror}); the whole rows written before are kept and "
                "a re-run resumes after them",
                file=str(self.path),
            ) from None
        finally:
            os.close(fd)

    def frame(self):
        """:meth:`rows` as a DataFrame: numeric columns as numbers, empty cells as NaN."""
        import pandas as pd

        frame = pd.DataFrame(self.rows(), columns=list(COLUMNS))
        text = list(TEXT_COLUMNS)
        frame[text] = frame[text].mask(frame[text] == "")
        for column in NUMERIC_COLUMNS:
            frame[column] = pd.to_numeric(frame[column], errors="coerce")
        return frame


class RowWriter:
    """Appends rows to ``store`` in a thread of its own: each append (and its fsync) overlaps the
    work that produces the next rows, and the rows that came in meanwhile go in the next append
    together.  ``put`` raises the writer's error (a full disk) once it has one; leaving the block
    writes every row put before (also on Ctrl-C) and then raises it."""

    def __init__(self, store: RunsFile):
        self.store, self.pending, self.error = store, queue.SimpleQueue(), None
        self.thread = threading.Thread(target=self._write, name="runs.csv writer", daemon=True)

    def __enter__(self) -> RowWriter:
        self.thread.start()
        return self

    def put(self, rows: list[dict]) -> None:
        if self.error is not None:
            raise self.error
        self.pending.put(rows)

    def __exit__(self, *exc) -> None:
        self.pending.put(None)
        self.thread.join()
        if self.error is not None and exc[0] is None:
            raise self.error

    def _write(self) -> None:
        done = False
        while not done:
            rows = [self.pending.get()]
            while not self.pending.empty():
                rows.append(self.pending.get())
            done = rows[-1] is None
            rows = [row for part in rows if part is not None for row in part]
            if rows and self.error is None:
                try:
                    self.store.append(rows)
                except Exception as exc:  # raised to the run by put or on leaving
                    self.error = exc
