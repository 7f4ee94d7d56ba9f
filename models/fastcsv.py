"""A vectorised reader for the common case of a clean joint-readings CSV.

:func:`read_clean` parses a file with pandas' C tokenizer and returns its columns only when the
file is provably clean: the header on line 1, one reading per line (no blank line, no quoted
line break), every row as wide as the header, every needed reading a finite number and every
label a string, no reading past the bound given, no field longer than the csv module takes.
Anything else returns None, and the caller's line-by-line reader, the one authority on what is
wrong and where, reads the file instead. So the messages naming file:line:field stay exactly
those of that reader, and only clean files take the fast path.
"""

from __future__ import annotations

import csv
import io

import numpy as np

BYTE_ORDER_MARK = b"\xef\xbb\xbf"


def read_clean(path, needed: list[str], label_column: str | None, bound: float):
    """``(header, labels or None, values (m, len(needed)), lines)`` of a clean file whose stripped
    header has every name in ``needed`` (``label_column`` among them read as text) and whose
    readings are at most ``bound`` in magnitude, or None."""
    import pandas as pd

    try:
        with open(path, "rb") as handle:
            raw = handle.read()
        text = raw[len(BYTE_ORDER_MARK) :] if raw.startswith(BYTE_ORDER_MARK) else raw
        first_end = text.find(b"\n")
        header = [
            h.strip()
            for h in next(
                csv.reader(
                    [text[: first_end if first_end >= 0 else None].decode("utf-8").rstrip("\r")]
                )
            )
        ]
        if not all(h in header for h in needed):
            return None
        columns = [header.index(h) for h in needed]
        text_columns = {header.index(label_column): str} if label_column else {}
        frame = pd.read_csv(
            io.BytesIO(text),
            header=None,
            skiprows=1,
            engine="c",
            dtype=text_columns,
            keep_default_na=False,
            skip_blank_lines=False,
            encoding="utf-8",
        )
    except (OSError, ValueError, UnicodeDecodeError, csv.Error, pd.errors.ParserError):
        return None
    m = len(frame)
    body_lines = text.count(b"\n") - (first_end >= 0) + (not text.endswith(b"\n"))
    if m == 0 or frame.shape[1] != len(header) or body_lines != m or frame.isna().to_numpy().any():
        return None
    numeric = [c for h, c in zip(needed, columns) if h != label_column]
    if any(frame.dtypes[c].kind not in "fi" for c in numeric):
        return None
    texts = [c for c in range(frame.shape[1]) if frame.dtypes[c].kind not in "fi"]
    if any(
        frame[c].str.len().max() > csv.field_size_limit() for c in texts
    ):  # the csv module's limit
        return None
    values = frame.iloc[:, numeric].to_numpy(dtype=float)
    if not (np.abs(values) <= bound).all():  # NaN and infinities fail too
        return None
    labels = None
    if label_column:
        codes, names = pd.factorize(frame.iloc[:, header.index(label_column)])
        names = np.array([name.strip() for name in names], dtype=str)
        if (names == "").any():
            return None
        labels = names[codes]
    return header, labels, values, np.arange(2, m + 2)
