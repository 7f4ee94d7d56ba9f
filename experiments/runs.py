"""``runs.csv``: the long table of ``planecal run``, one row per (setting, seed, back-end).  Its
column schema and row statuses are defined here only, and :class:`RunsFile` is its one reader
and writer."""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path

from planecal.models.errors import InputError
from planecal.models.files import write_atomically
from planecal.solvers.base import Status

from .metrics import AXES, TABLE3_STAGES, TABLE3_STATS

CONVERGED, SKIPPED, FAILED = Status.CONVERGED.value, "skipped", Status.FAILED.value
SETTING_COLUMNS = ("variant", "robot", "planes", "gauges", "n_planes", "touches_per_plane",
                   "test_touches_per_plane", "test_configurations", "length_error", "angle_error",
                   "formulation", "free", "ridge", "design", "noise.encoder", "noise.probe_step",
                   "noise.probe_repeatability", "noise.false_trigger_rate")
ID_COLUMNS = ("row_id", "setting_id", "seed", "solver", "backend", "options")
RESULT_COLUMNS = ("status", "message", "iterations", "build_time", "setup_time", "solve_time", "cost",
                  "n_touches", "n_unknowns", "n_free")
METRIC_COLUMNS = (
    "param_error", "param_error_rel", "param_error_lengths", "param_error_angles", "position_rms",
    "position_rms_raw", "position_rms_translation_removed", "scale_error", "length_ratio",
    "cal_rms_before", "cal_rms_after", "heldout_rms_before", "heldout_rms_after",
    "heldout_max_before", "heldout_max_after", "crb_trace", "predicted_trace",
    *(f"{stage}_{stat}_d{a}" for stage in TABLE3_STAGES for stat in TABLE3_STATS for a in AXES))
DETAIL_COLUMNS = ("free_set", "unidentifiable", "induced", "induced_free", "identified")
COLUMNS = (*SETTING_COLUMNS, *ID_COLUMNS, *RESULT_COLUMNS, *METRIC_COLUMNS, *DETAIL_COLUMNS)
TEXT_COLUMNS = ("variant", "robot", "planes", "gauges", "formulation", "free", "design", "row_id", "setting_id", "solver",
                "backend", "options", "status", "message", *DETAIL_COLUMNS)
NUMERIC_COLUMNS = tuple(c for c in COLUMNS if c not in TEXT_COLUMNS)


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
