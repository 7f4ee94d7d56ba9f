"""One set of validation helpers for every input: yaml files, TOML configs, command-line values
and back-end options.  Each raises :class:`InputError` naming the file, line and field."""

from __future__ import annotations

import math
from numbers import Integral, Real

from .errors import InputError


def expect_number(value, *, field: str, file=None, line=None, integer: bool = False,
                  minimum: float | None = None, maximum: float | None = None,
                  exclusive_minimum: bool = False) -> float | int:
    """``value`` as a finite float (an int with ``integer``) within the bounds given, else an
    InputError naming ``field``.  Booleans are not numbers."""
    kind = Integral if integer else Real
    if isinstance(value, bool) or not isinstance(value, kind) or not math.isfinite(value):
        raise InputError(f"expected a finite {'integer' if integer else 'number'}, got {value!r}",
                         file=file, line=line, field=field)
    value = int(value) if integer else float(value)
    if minimum is not None and (value < minimum or (exclusive_minimum and value <= minimum)):
        raise InputError(f"must be {'>' if exclusive_minimum else '>='} {minimum:g}, got {value!r}",
                         file=file, line=line, field=field)
    if maximum is not None and value > maximum:
        raise InputError(f"must be <= {maximum:g}, got {value!r}", file=file, line=line, field=field)
    return value


def expect_choice(value, choices, *, field: str, file=None, line=None):
    """``value`` if it is one of ``choices``, else an InputError listing them."""
    if isinstance(value, bool) or value not in tuple(choices):
        raise InputError(f"must be one of {', '.join(map(str, choices))}, got {value!r}",
                         file=file, line=line, field=field)
    return value


def expect_flag(value, *, field: str, file=None, line=None) -> bool:
    if not isinstance(value, bool):
        raise InputError(f"expected true or false, got {value!r}", file=file, line=line, field=field)
    return value


def expect_keys(mapping, allowed, *, prefix: str = "", file=None, line=None, ignore=()) -> None:
    """Raise on a key of ``mapping`` outside ``allowed`` (typos must not be silently ignored);
    ``prefix`` is prepended to the key to name the field."""
    if not isinstance(mapping, dict):
        raise InputError("expected a mapping (a table)", file=file, line=line, field=prefix.rstrip(".") or None)
    for key in mapping:
        if key not in ignore and key not in allowed:
            raise InputError(f"unknown key (allowed: {', '.join(sorted(allowed))})", file=file, line=line,
                             field=f"{prefix}{key}")
