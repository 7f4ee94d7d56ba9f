"""Reading the user's files as text, writing output files safely, and the angle and length
units files use."""

from __future__ import annotations

import contextlib
import os
import re
import secrets
import shutil
import stat
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from .errors import InputError

ANGLE_UNITS = {"rad": 1.0, "deg": np.pi / 180.0}  # radians per unit
LENGTH_UNITS = {"mm": 1.0, "m": 1000.0}  # millimetres per unit


def read_text(path) -> str:
    """The UTF-8 text of ``path`` (a leading byte-order mark dropped); an InputError naming the
    file and the line of an unreadable file or of the first byte that is not UTF-8."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read file ({exc.strerror})", file=str(path)) from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(
            f"is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}); save it "
            "as UTF-8",
            file=str(path),
            line=data.count(b"\n", 0, exc.start) + 1,
        ) from None


def file_slug(text: str) -> str:
    """``text`` as a safe file or directory name: runs of characters other than ASCII letters and
    digits become ``_`` (so no separator, ``..`` or leading dot survives); empty stays empty."""
    return re.sub(r"[^0-9A-Za-z]+", "_", text).strip("_")


def _temporary_beside(target: Path) -> Path:
    return target.with_name(f".{target.name}.{secrets.token_hex(4)}.tmp")


def write_atomically(path, text: str | bytes) -> None:
    """Write ``text`` to a temporary file beside ``path``, then rename it into place, so a reader
    never sees a half-written file.  A symlink is written through to its target; an existing
    file keeps its permissions, a new one gets the usual ones (0666 less the umask)."""
    target = Path(os.path.realpath(path))
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        mode = stat.S_IMODE(os.stat(target).st_mode)
    except FileNotFoundError:
        mode = None
    tmp = _temporary_beside(target)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the kernel applies the umask
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(text.encode() if isinstance(text, str) else text)
            handle.flush()
            os.fsync(handle.fileno())
            if mode is not None:
                os.fchmod(handle.fileno(), mode)
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def staged_directory(path) -> Iterator[Path]:
    """A temporary directory beside ``path`` to write into; on success its files are moved into
    ``path`` (the whole directory renamed into place where ``path`` does not exist yet), on an
    error it is removed and ``path`` is left as it was."""
    target = Path(os.path.realpath(path))
    target.parent.mkdir(parents=True, exist_ok=True)
    stage = _temporary_beside(target)
    stage.mkdir(mode=0o777)
    try:
        yield stage
        if not target.exists():
            os.rename(stage, target)
            return
        for item in sorted(stage.iterdir()):
            os.replace(item, target / item.name)
        stage.rmdir()
    finally:
        shutil.rmtree(stage, ignore_errors=True)
