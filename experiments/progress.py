"""Progress of ``planecal run``: a tqdm bar on a terminal; where stderr is a pipe or a log
file, a plain line at most every ``every`` seconds (rows done / total, elapsed, ETA), and a
last one when the run ends, so CI logs and batch jobs show life."""

from __future__ import annotations

import sys
import time

PROGRESS_EVERY_S = 5.0


def duration(seconds: float) -> str:
    """``42 s``, ``3 min 07 s``, ``1 h 02 min``."""
    seconds = int(round(seconds))
    if seconds < 60:
        return f"{seconds} s"
    if seconds < 3600:
        return f"{seconds // 60} min {seconds % 60:02d} s"
    return f"{seconds // 3600} h {seconds // 60 % 60:02d} min"


class LogProgress:
    """Rows done, written as lines to a stream that is not a terminal."""

    def __init__(self, total: int, name: str, every: float, stream):
        self.total, self.name, self.every, self.stream = total, name, every, stream
        self.done = 0
        self.start = self.last = time.perf_counter()

    def update(self, rows: int) -> None:
        self.done += rows
        now = time.perf_counter()
        if now - self.last >= self.every and self.done < self.total:
            self._line(now)

    def close(self) -> None:
        self._line(time.perf_counter())

    def _line(self, now: float) -> None:
        self.last = now
        elapsed = now - self.start
        eta = (
            f", ETA {duration(elapsed * (self.total - self.done) / self.done)}"
            if 0 < self.done < self.total
            else ""
        )
        print(
            f"{self.name}: {self.done}/{self.total} rows ({100 * self.done // max(self.total, 1)} "
            f"%), "
            f"{duration(elapsed)} elapsed{eta}",
            file=self.stream,
            flush=True,
        )

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_progress(
    total: int, name: str, enabled: bool, every: float = PROGRESS_EVERY_S, stream=None
):
    """A context manager with ``update(rows)``: a tqdm bar where ``stream`` (stderr) is a terminal,
    else a :class:`LogProgress`; silent where not ``enabled`` or nothing is to run."""
    from tqdm import tqdm

    stream = sys.stderr if stream is None else stream
    if not enabled or not total or stream.isatty():
        return tqdm(
            total=total, desc=name, unit="row", file=stream, disable=not (enabled and total)
        )
    return LogProgress(total, name, every, stream)
