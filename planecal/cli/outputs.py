"""Where the commands write: output paths checked before any work is done (the checks of
:mod:`planecal.models.outputs`: never empty, never one of the command's input files), and
writes whose failure (an unwritable directory, a full disk) is one line naming the option and
the path."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from planecal.models.errors import InputError
from planecal.models.outputs import check_output, check_output_directory, check_report_directory

__all__ = ["check_output", "check_output_directory", "check_report_directory", "writing"]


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
