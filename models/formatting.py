"""The one number formatter of tables, reports, figures and terminal output, and the wrapping
of terminal summaries to their width."""

from __future__ import annotations

import math
import textwrap

import numpy as np

MISSING = "–"
SUMMARY_WIDTH = 100  # columns of a summary line; a longer one continues on indented lines
# Length units a value may be shown in, largest first, with their size in metres.
METRES_PER_UNIT = {"m": 1.0, "mm": 1e-3, "µm": 1e-6, "nm": 1e-9}


def _missing(value) -> bool:
    return value is None or (isinstance(value, (float, np.floating)) and math.isnan(value))


def format_number(value, digits: int = 4) -> str:
    """``digits`` significant figures; scientific notation below 1e-3 and from 1e5; "inf";
    "–" for a missing value (None or NaN); integers and booleans as they are; text unchanged."""
    if _missing(value):
        return MISSING
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        if v == 0:
            return "0"
        return f"{v:.{digits - 1}e}" if abs(v) < 1e-3 or abs(v) >= 1e5 else f"{v:.{digits}g}"
    return str(value)


def format_column(values, digits: int = 4) -> list[str]:
    """One table column by :func:`format_number`, but in one notation: if any of its floats needs
    scientific notation, all of them get it (``8.365e-07`` beside ``2.336e-01``, never beside
    ``0.2336``)."""
    floats = [
        float(v)
        for v in values
        if isinstance(v, (float, np.floating)) and math.isfinite(v) and v != 0
    ]
    if not any(abs(v) < 1e-3 or abs(v) >= 1e5 for v in floats):
        return [format_number(v, digits) for v in values]
    return [
        f"{float(v):.{digits - 1}e}"
        if isinstance(v, (float, np.floating)) and math.isfinite(v) and v != 0
        else format_number(v, digits)
        for v in values
    ]


def format_setting(value) -> str:
    """A setting's value as short as it reads exactly (1e-05, 0.5, 40, a name), "–" if missing."""
    if _missing(value):
        return MISSING
    if isinstance(value, (float, np.floating)) and float(value).is_integer():
        return str(int(value))
    return f"{value:g}" if isinstance(value, (float, np.floating)) else str(value)


def format_significant(value, digits: int = 3) -> str:
    """``digits`` significant figures in plain decimal notation, never an exponent
    (0.000123, 4.50, 26000); "–" for a missing value."""
    if _missing(value):
        return MISSING
    v = float(value)
    if math.isinf(v) or v == 0:
        return format_number(v)
    rounded = float(f"{v:.{digits - 1}e}")  # rounding first: 9.996 becomes 10.0, not 10.00
    exponent = math.floor(math.log10(abs(rounded)))
    return f"{rounded:.{max(digits - 1 - exponent, 0)}f}"


def length_scale(magnitude: float, unit: str) -> tuple[str, float]:
    """The unit, ``unit`` or a smaller one of METRES_PER_UNIT, in which ``magnitude`` (given in
    ``unit``) reads as a number of at least 1 (nm below that), and the factor converting to it.
    A unit not in METRES_PER_UNIT is kept as it is."""
    if unit not in METRES_PER_UNIT:
        return unit, 1.0
    size = METRES_PER_UNIT[unit]
    smaller = [(name, size / metres) for name, metres in METRES_PER_UNIT.items() if metres <= size]
    if not math.isfinite(magnitude) or magnitude <= 0:
        return unit, 1.0
    return next(
        ((name, factor) for name, factor in smaller if magnitude * factor >= 1), smaller[-1]
    )


def format_length(value, unit: str, digits: int = 3) -> str:
    """A length with ``digits`` significant figures in the unit :func:`length_scale` picks
    (``0.0448 mm`` reads ``44.8 µm``); "–" for a missing value."""
    if _missing(value):
        return MISSING
    shown, factor = length_scale(abs(float(value)), unit)
    return f"{format_significant(float(value) * factor, digits)} {shown}"


def format_milliseconds(seconds, digits: int = 3) -> str:
    """A duration given in seconds, in milliseconds with ``digits`` significant figures."""
    if _missing(seconds):
        return MISSING
    return f"{format_significant(float(seconds) * 1e3, digits)} ms"


def wrapped(lines: list[str], width: int = SUMMARY_WIDTH) -> list[str]:
    """``lines`` (each may hold several, split at its newlines) within ``width`` columns: a longer
    one broken at spaces, continuing on lines indented two columns past its own indent; a word
    longer than that (a long path) stays whole."""
    out = []
    for line in (part for text in lines for part in text.split("\n")):
        indent = line[: len(line) - len(line.lstrip(" "))]
        if len(line) <= width:
            out.append(line)
            continue
        out += textwrap.wrap(
            line,
            width,
            subsequent_indent=indent + "  ",
            break_long_words=False,
            break_on_hyphens=False,
        )
    return out
