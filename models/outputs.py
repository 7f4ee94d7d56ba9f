"""Where planecal may write: an output path is checked before any work is done (never empty,
never a directory where a file is meant, never one of the inputs it would silently overwrite).
The command line, the research runner and :class:`~planecal.calibration.record.Calibration`'s
writers share these checks."""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path

from planecal.models.errors import InputError

REPORT_FILES = ("report.md", "residuals.png", "errors.png")


def same_file(a, b) -> bool:
    """Whether paths ``a`` and ``b`` name one file (through symlinks and hard links)."""
    try:
        return os.path.samefile(a, b)
    except (OSError, ValueError):  # one of them does not exist yet (or names no file)
        return os.path.realpath(a) == os.path.realpath(b)


def check_output(path, *, what: str, inputs: Mapping[str, str]) -> str | None:
    """``path`` (None: no output asked for) if it may be written: not empty, not a directory and
    not one of ``inputs`` ({role: path}), which it would silently overwrite; ``what`` names the
    option or parameter in the error."""
    if path is None:
        return None
    if not str(path).strip():
        raise InputError("is empty: give a file name", field=what)
    for role, source in inputs.items():
        if same_file(path, source):
            raise InputError(
                f"is the {role} file {source}: writing there would overwrite the input; choose "
                "another path",
                field=what,
            )
    if Path(path).is_dir():
        raise InputError(f"{path} is a directory: give a file name", field=what)
    check_folder(Path(path).absolute().parent, what)
    return str(path)


def check_output_directory(
    path, *, names: Iterable[str], what: str, inputs: Mapping[str, str]
) -> str:
    """``path`` if the files ``names`` may be written into it: not empty, neither it nor the
    nearest of its folders that exists a file, and none of the files one of ``inputs``
    ({role: path}) or a directory (each file as :func:`check_output` checks an output)."""
    if not str(path).strip():
        raise InputError("is empty: give a directory", field=what)
    check_folder(Path(path), what)
    for name in names:
        check_output(Path(path) / name, what=what, inputs=inputs)
    return str(path)


def check_report_directory(path, *, inputs: Mapping[str, str], what: str = "report") -> str | None:
    """``path`` (None: no report) if a report may be written into it
    (:func:`check_output_directory` of its report files)."""
    if path is None:
        return None
    return check_output_directory(path, names=REPORT_FILES, what=what, inputs=inputs)


def check_folder(path: Path, what: str) -> None:
    """Refuse ``path`` whose nearest existing folder (``path`` itself where it exists) is a file:
    nothing can be written there."""
    existing = next(p for p in (path, *path.absolute().parents) if p.exists())
    if not existing.is_dir():
        raise InputError(f"{existing} exists and is not a directory", field=what)
