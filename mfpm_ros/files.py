"""The one check every loader runs on a file it was given, before reading it: so that a missing
file, a directory or an empty file gets the same plain words whichever tool was asked to read it."""
from __future__ import annotations

import os
from pathlib import Path


def input_file_problem(path: str | os.PathLike, kind: str) -> str | None:
    """Why ``path`` cannot be read as a ``kind`` ("model file", "MCAP file", ...), or None.

    The caller raises its own error type with the path and this text, e.g. ``"no such model
    file"``, ``"is a directory, not a model file"``, ``"is empty (0 bytes)"``."""
    path = Path(path)
    if not path.exists():
        return f"no such {kind}"
    if path.is_dir():
        return f"is a directory, not a {kind}"
    try:
        size = path.stat().st_size
    except OSError as exc:
        return f"cannot read ({exc.strerror or exc})"
    if size == 0:
        return "is empty (0 bytes)"
    if not os.access(path, os.R_OK):
        return "is not readable (permission denied)"
    return None
