"""The compact summary ``planecal run`` prints: the accuracy table cut to one line per setting
and back-end (converged n/N, median held-out position error, median solve time, efficiency), at
most WIDTH columns, why rows failed, and the files that hold the wide tables; every line fits
WIDTH columns (a path longer than a line aside).  Numbers through
:mod:`planecal.models.formatting`: three significant figures (efficiency two), lengths in the
unit that reads as a plain number, times in ms."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pandas as pd

from planecal.experiments.runs import FAILED
from planecal.experiments.schema import Config
from planecal.experiments.tables import accuracy_table, ordered, varying
from planecal.models.formatting import (
    format_length,
    format_milliseconds,
    format_setting,
    format_significant,
)

WIDTH = 100
FAILURES_SHOWN = 3  # distinct messages of failed rows the summary quotes
MAX_MESSAGE = 300  # characters of each
GAP = "  "
HEADER = ("back-end", "converged", "position", "solve", "efficiency")
NOTE = (
    "position: median held-out tip position error; solve: median solve time; efficiency: "
    "Cramér–Rao trace / mean squared parameter error (– without noise); medians over converged "
    "seeds."
)


def summary_lines(frame: pd.DataFrame, config: Config) -> list[str]:
    """The summary table, ``WIDTH`` columns at most.  A variant whose settings differ (a sweep)
    gets a heading line and one block per setting, labelled by what differs within it
    (``noise.encoder=1e-05``); names too long for the label column are shortened with "…"."""
    if not len(frame):
        return ["no rows to summarise"]
    frame = ordered(frame, config)
    unit = config.settings[0].robot.length_unit
    blocks = []  # (heading or None, [(label, cells)])
    for variant, rows in frame.groupby("variant", sort=False):
        keys = varying(rows)
        table = accuracy_table(rows, config).frame
        cells = [
            (
                ", ".join(f"{k}={format_setting(r[k])}" for k in keys),
                (
                    r["solver"],
                    r["converged"],
                    format_length(r[f"position RMS ({unit})"], unit),
                    format_milliseconds(r["solve (s)"]),
                    format_significant(r["efficiency"], 2),
                ),
            )
            for _, r in table.iterrows()
        ]
        shown = "" if variant == "default" else variant
        if keys:
            blocks.append((shown, [("  " * bool(shown) + label, c) for label, c in cells]))
        else:
            blocks.append((None, [(shown, c) for _, c in cells]))
    rows = [r for _, block in blocks for r in block]
    widths = [max(len(h), *(len(c[j]) for _, c in rows)) for j, h in enumerate(HEADER)]
    room = WIDTH - len(GAP) * len(widths)  # for the label and the cells
    label_width = min(
        max(len("setting"), *(len(label) for label, _ in rows)),
        max(len("setting"), room - sum(widths)),
    )
    widths[0] = min(widths[0], room - label_width - sum(widths[1:]))  # long back-end labels cut

    def line(label, cells):
        first = [
            cut(label, label_width).ljust(label_width),
            cut(cells[0], widths[0]).ljust(widths[0]),
        ]
        return GAP.join(
            first + [c.rjust(w) for c, w in zip(cells[1:], widths[1:], strict=True)]
        ).rstrip()

    lines = [line("setting", HEADER)]
    for heading, block in blocks:
        if heading:
            lines.append(cut(heading, WIDTH))
        for previous, (label, cells) in zip(
            [None, *(label for label, _ in block)], block, strict=False
        ):
            lines.append(line(label if label != previous else "", cells))
    return lines


def cut(text: str, width: int) -> str:
    """``text`` shortened with "…" to ``width`` characters where it is longer."""
    return text if len(text) <= width else text[: width - 1] + "…"


def wrapped(text: str) -> str:
    """``text`` in lines of at most :data:`WIDTH` columns, the continued ones indented; only a
    word longer than a line (a long path) can exceed it, kept whole on a line of its own."""
    lines = textwrap.wrap(
        text, WIDTH, subsequent_indent=GAP, break_long_words=False, break_on_hyphens=False
    )
    return "\n".join(lines)


def summary_text(frame: pd.DataFrame, config: Config, out, table_names, figures) -> str:
    """The summary table, what its columns mean, and where the wide tables and figures are."""
    out = Path(out)
    where = [f"Wide tables in {(out / 'report.md').as_posix()} and:"]
    where += [
        f"  {name}: {(out / 'tables' / name).as_posix()}.md (also .csv, .tex)"
        for name in table_names
    ]
    if figures:
        where.append(f"  {len(figures)} figure(s) in {(out / 'figures').as_posix()}/")
    return "\n".join(
        [
            *summary_lines(frame, config),
            "",
            *textwrap.wrap(NOTE, WIDTH),
            *map(wrapped, failure_lines(frame)),
            *map(wrapped, where),
        ]
    )


def failure_lines(frame: pd.DataFrame, shown: int = FAILURES_SHOWN) -> list[str]:
    """Why rows failed (an error, not a back-end's stop): the ``shown`` commonest messages with
    their counts, and how many other messages there are."""
    if not len(frame):
        return []
    counts = frame.loc[frame["status"] == FAILED, "message"].fillna("").value_counts()
    lines = [
        f"failed x{n}: {cut(' '.join(str(m).split()), MAX_MESSAGE)}"
        for m, n in counts.head(shown).items()
    ]
    if len(counts) > shown:
        lines.append(f"failed: {len(counts) - shown} other message(s) in runs.csv")
    return lines
