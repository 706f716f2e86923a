"""The one atomic file writer: every file sfmdepth writes goes through a temporary sibling and
``os.replace``, so an interrupted run never leaves a torn checkpoint, config or prediction."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import BinaryIO, Callable, Union

PathLike = Union[str, "os.PathLike[str]"]


def write_atomic(path: PathLike, write: Callable[[BinaryIO], object]) -> Path:
    """Write ``path`` through a temporary file in the same folder, then ``os.replace`` it.

    Args:
        path: destination; parent folders are created.
        write: called with a binary file object open on the temporary file.

    Returns:
        The destination path.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_text_atomic(path: PathLike, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return write_atomic(path, lambda f: f.write(text.encode("utf-8")))
