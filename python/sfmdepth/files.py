"""The one atomic file writer: every file sfmdepth writes goes through a temporary sibling,
``fsync`` and ``os.replace``, so an interrupted run never leaves a torn checkpoint, config or
prediction.

- A symlink is followed: its target is replaced, the link stays a link.
- Something that is not a regular file (a device such as ``/dev/null``, a fifo) is never renamed
  over: the data are written through to it directly.
- New files get the permissions of the user's umask (like ``open``), not ``mkstemp``'s 0600.
"""

from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path
from typing import BinaryIO, Callable, Union

PathLike = Union[str, "os.PathLike[str]"]
#: Suffix of the temporary siblings (``.<name>.<random>.tmp``); see :func:`remove_stale_temps`.
TEMP_SUFFIX = ".tmp"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_atomic(path: PathLike, write: Callable[[BinaryIO], object]) -> Path:
    """Write ``path`` through a temporary file in the same folder, then ``os.replace`` it.

    Args:
        path: destination; parent folders are created.
        write: called with a binary file object open on the temporary file.

    Returns:
        The path written (a symlink's target).

    Raises:
        IsADirectoryError: ``path`` is a folder.
    """
    path = Path(path)
    if path.is_symlink():
        path = Path(os.path.realpath(path))
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        mode = None
    if mode is not None and stat.S_ISDIR(mode):
        raise IsADirectoryError(f"cannot write {path}: it is a folder")
    if mode is not None and not stat.S_ISREG(mode):
        with open(path, "wb") as f:  # a device or fifo: write through, never replace it
            write(f)
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TEMP_SUFFIX)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_text_atomic(path: PathLike, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return write_atomic(path, lambda f: f.write(text.encode("utf-8")))


def remove_stale_temps(folder: PathLike) -> list[Path]:
    """Delete the temporary siblings that killed writers left in ``folder`` (``.<name>.*.tmp``).

    Call it only on folders this process owns (a run's checkpoint folder at start-up).
    """
    folder = Path(folder)
    removed = []
    if folder.is_dir():
        for p in folder.glob(f".*{TEMP_SUFFIX}"):
            if p.is_file():
                p.unlink(missing_ok=True)
                removed.append(p)
    return removed
