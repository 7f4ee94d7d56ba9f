"""One set of validation helpers for every input: yaml files, TOML configs, command-line values
and back-end options.  Each raises :class:`InputError` naming the file, line and field."""

from __future__ import annotations

import math
import reprlib
from numbers import Integral, Real

from .errors import InputError

# No quantity of a robot, its planes or its readings is this large in any unit the suite reads
# (mm, m, rad, deg): 1e12 mm is a million km.  Beyond it the squared terms of the least squares
# (1e24 and up) leave no digits for sub-unit residuals, and near 1e154 they overflow to inf.
MAX_MAGNITUDE = 1e12
MAX_TEXT = 200  # characters of a name or unit

_SHOWN = reprlib.Repr()
_SHOWN.maxlevel, _SHOWN.maxlist, _SHOWN.maxtuple, _SHOWN.maxdict, _SHOWN.maxset = 2, 4, 4, 4, 4
_SHOWN.maxstring, _SHOWN.maxother, _SHOWN.maxlong = 60, 60, 40


def shown(value) -> str:
    """``repr(value)`` cut short (nested, long or
    recursive values too), for echoing in a message."""
    try:
        return _SHOWN.repr(value)
    except ValueError:  # an integer past Python's int-to-text limit
        return f"an integer of about {int(value.bit_length() * 0.30103)} digits"


def as_float(value, bound: float = MAX_MAGNITUDE) -> float | None:
    """``value`` as a finite float of magnitude at most
    ``bound``, or None (booleans are not numbers)."""
    if isinstance(value, bool) or not isinstance(value, Real):
        return None
    try:
        number = float(value)
    except OverflowError:  # an integer of hundreds of digits
        return None
    return number if math.isfinite(number) and abs(number) <= bound else None


def expect_number(
    value,
    *,
    field: str,
    file=None,
    line=None,
    integer: bool = False,
    minimum: float | None = None,
    maximum: float | None = None,
    exclusive_minimum: bool = False,
) -> float | int:
    """``value`` as a finite float (an int with ``integer``) of magnitude at most
    :data:`MAX_MAGNITUDE` within the bounds given, else an InputError naming ``field``.  Booleans
    are not numbers."""
    number = as_float(value)
    if number is None or (integer and not isinstance(value, Integral)):
        raise InputError(
            f"expected a finite {'integer' if integer else 'number'} of magnitude at most "
            f"{MAX_MAGNITUDE:g}, got {shown(value)}",
            file=file,
            line=line,
            field=field,
        )
    value = int(value) if integer else number
    if minimum is not None and (value < minimum or (exclusive_minimum and value <= minimum)):
        raise InputError(
            f"must be {'>' if exclusive_minimum else '>='} {minimum:g}, got {value!r}",
            file=file,
            line=line,
            field=field,
        )
    if maximum is not None and value > maximum:
        raise InputError(
            f"must be <= {maximum:g}, got {value!r}", file=file, line=line, field=field
        )
    return value


def expect_choice(value, choices, *, field: str, file=None, line=None):
    """``value`` if it is one of ``choices``, else an InputError listing them."""
    if isinstance(value, bool) or value not in tuple(choices):
        raise InputError(
            f"must be one of {', '.join(map(str, choices))}, got {shown(value)}",
            file=file,
            line=line,
            field=field,
        )
    return value


def expect_flag(value, *, field: str, file=None, line=None) -> bool:
    if not isinstance(value, bool):
        raise InputError(
            f"expected true or false, got {shown(value)}", file=file, line=line, field=field
        )
    return value


def expect_text(value, *, field: str, file=None, line=None) -> str:
    """``value`` as a non-empty one-line string of at most :data:`MAX_TEXT` characters."""
    if (
        not isinstance(value, str)
        or not value.strip()
        or len(value) > MAX_TEXT
        or not value.isprintable()
    ):
        raise InputError(
            f"expected a non-empty one-line text of at most {MAX_TEXT} printable characters, got "
            f"{shown(value)}",
            file=file,
            line=line,
            field=field,
        )
    return value


def expect_keys(mapping, allowed, *, prefix: str = "", file=None, line=None, ignore=()) -> None:
    """Raise on a key of ``mapping`` outside ``allowed`` (typos must not be silently ignored);
    ``prefix`` is prepended to the key to name the field."""
    if not isinstance(mapping, dict):
        raise InputError(
            "expected a mapping (a table)", file=file, line=line, field=prefix.rstrip(".") or None
        )
    for key in mapping:
        if key not in ignore and key not in allowed:
            raise InputError(
                f"unknown key (allowed: {', '.join(sorted(allowed))})",
                file=file,
                line=line,
                field=f"{prefix}{key}",
            )
