"""Reading a ``.npz`` archive of plain arrays from a user-given path: never unpickling, every
problem one :class:`ModelFileError` naming the file (the body model and the lifter's weights
are read through it)."""
from __future__ import annotations

from pathlib import Path
from typing import Iterable

import numpy as np

from mfpm_ros.files import input_file_problem

from .safe_pickle import ModelFileError

__all__ = ["read_npz"]


def read_npz(path: str | Path, keys: Iterable[str] | None = None, *, kind: str = "model file",
             what: str = "model arrays") -> dict[str, np.ndarray]:
    """The arrays ``keys`` (those the file has; None: all) of the ``.npz`` at ``path``.

    ``kind`` names the file in the missing/empty messages ("no such model file"), ``what``
    its contents ("an .npz archive of model arrays"). A member that is a pickled object array
    is refused, never unpickled; a truncated or corrupt archive, a single ``.npy`` array or an
    unreadable file are reported as such."""
    path = Path(path)
    problem = input_file_problem(path, kind)
    if problem:
        raise ModelFileError(f"{path}: {problem}")
    arrays: dict[str, np.ndarray] = {}
    key = None
    try:
        npz = np.load(path, allow_pickle=False)
        if not isinstance(npz, np.lib.npyio.NpzFile):
            raise ModelFileError(f"{path}: holds a single .npy array, not an .npz archive of {what}")
        with npz:
            for key in (npz.files if keys is None else keys):
                if key in npz.files:
                    value = npz[key]
                    if not isinstance(value, np.ndarray):
                        raise ModelFileError(f"{path}: member {key!r} is not an .npy array")
                    arrays[key] = value
    except ModelFileError:
        raise
    except ValueError as exc:
        if "allow_pickle" in str(exc) and key is not None:
            raise ModelFileError(f"{path}: array {key!r} is a pickled Python object; refused "
                                 f"({what} must be plain numbers)") from None
        raise ModelFileError(f"{path}: not a readable .npz archive ({exc})") from None
    except Exception as exc:  # noqa: BLE001 - BadZipFile, EOFError, zlib.error, OSError ...
        where = f" while reading array {key!r}" if key else ""
        raise ModelFileError(f"{path}: truncated or corrupt .npz archive{where} "
                             f"({type(exc).__name__}: {exc})") from None
    return arrays
