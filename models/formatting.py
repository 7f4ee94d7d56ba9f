"""The one number formatter of tables, reports and terminal output."""

from __future__ import annotations

import math

import numpy as np

MISSING = "–"


def format_number(value, digits: int = 4) -> str:
    """``digits`` significant figures; scientific notation below 1e-3 and from 1e5; "inf";
    "–" for a missing value (None or NaN); integers and booleans as they are; text unchanged."""
    if value is None or (isinstance(value, (float, np.floating)) and math.isnan(value)):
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
