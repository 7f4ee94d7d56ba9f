"""Where the commands write: output paths checked before any work is done (the checks of
:mod:`planecal.models.outputs`: never empty, never one of the command's input files), and
writes whose failure (an unwritable directory, a full disk) is one line naming the option and
the path."""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path

from planecal.models.errors import InputError
from planecal.models.outputs import check_output, check_report_directory

__all__ = ["check_output", "check_output_directory", "check_report_directory", "writing"]


def check_output_directory(
    path, *, names: Iterable[str], what: str, inputs: Mapping[str, str]
) -> str:
    """``path`` if the files ``names`` may be written into it: not empty, neither it nor the
    nearest of its folders that exists a file, and none of the files one of ``inputs``
    ({role: path}) or a directory (each file as :func:`check_output` checks an output)."""
    if not str(path).strip():
        raise InputError("is empty: give a directory", field=what)
    existing = next(p for p in (Path(path), *Path(path).absolute().parents) if p.exists())
    if not existing.is_dir():
        raise InputError(f"{existing} exists and is not a directory", field=what)
    for name in names:
        check_output(Path(path) / name, what=what, inputs=inputs)
    return str(path)


@contextlib.contextmanager
def writing(path, what: str) -> Iterator[None]:
    """Turn an OSError of the writes in the block into an InputError naming ``what`` and
    ``path``."""
    try:
        yield
    except OSError as exc:
        raise InputError(
            f"cannot write ({exc.strerror or exc})", file=str(path), field=what
        ) from None
