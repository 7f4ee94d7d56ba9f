"""Writing output files, and the angle and length units files are written in."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

ANGLE_UNITS = {"rad": 1.0, "deg": np.pi / 180.0}  # radians per unit
LENGTH_UNITS = {"mm": 1.0, "m": 1000.0}  # millimetres per unit


def write_atomically(path, text: str) -> None:
    """Write ``text`` to a temporary file beside ``path``, then rename it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as handle:
            handle.write(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file the usual permissions
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
