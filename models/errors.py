"""The package's own exception types.

Every error a user can provoke with bad input is a :class:`PlanecalError`; its message names
the offending file, line and field so the command line can print it on one line.
"""

from __future__ import annotations

MAX_MESSAGE = 2000  # characters: a message echoes parts of the input, which may be huge
MAX_FIELD = 120


def one_line(text, limit: int = MAX_MESSAGE) -> str:
    """``text`` on one line (whitespace runs collapsed), cut to ``limit`` characters."""
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


class PlanecalError(Exception):
    """Base class of every error planecal raises on purpose."""


class InputError(PlanecalError, ValueError):
    """Bad input data: names the file, line and field where it can."""

    def __init__(
        self,
        message: str,
        *,
        file: str | None = None,
        line: int | None = None,
        field: str | None = None,
    ):
        self.file, self.line, self.field = file, line, field
        where = []
        if file is not None:
            where.append(str(file) + (f":{line}" if line is not None else ""))
        elif line is not None:
            where.append(f"line {line}")
        if field is not None:
            where.append(f"field '{one_line(field, MAX_FIELD)}'")
        super().__init__(one_line((", ".join(where) + ": " if where else "") + message))
