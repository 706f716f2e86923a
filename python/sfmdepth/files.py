"""Files and folders: the one atomic file writer, the folder lock, the output-folder policy, the
ownership record of an output folder, the check that no output is an input, and the name order of
folder readers.

Every file sfmdepth writes goes through a temporary sibling, ``fsync`` and ``os.replace``, so an
interrupted run never leaves a torn checkpoint, config or prediction:

- A symlink is followed: its target is replaced, the link stays a link.
- Something that is not a regular file (a device such as ``/dev/null``, a fifo) is never renamed
  over: the data are written through to it directly.
- New files get the permissions of the user's umask (like ``open``), not ``mkstemp``'s 0600.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import stat
import tempfile
from pathlib import Path
from typing import BinaryIO, Callable, Iterator, Sequence, Union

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


# --------------------------------------------------------------------------------- folder locks
#: The lock file of a folder a command owns while it runs (a run, a study, an output folder).
LOCK_NAME = ".lock"


class FolderInUseError(OSError):
    """Another process holds the folder's lock; the message names the folder and its pid."""


#: Locks this process holds: real path -> [open lock file, depth]. A command that takes a lock
#: its caller already holds (``sfmdepth train`` → ``train.run``) shares it.
_HELD: dict[str, list] = {}


def _holder(lock_path: Path) -> str:
    try:
        pid = lock_path.read_text().strip()
    except OSError:
        pid = ""
    return f"pid {pid}" if pid.isdigit() else "another process"


@contextlib.contextmanager
def lock_folder(folder: PathLike, what: str) -> Iterator[Path]:
    """Hold an exclusive lock on ``folder`` (created) for the ``with`` block.

    The lock is an ``fcntl.flock`` on ``<folder>/.lock`` (which holds the holder's pid), taken
    without waiting: a second command on the same folder is refused at once instead of mixing its
    files with the first one's. The file is removed when the block ends; the kernel drops the lock
    when the holder exits however it exits, so a killed run leaves at most a ``.lock`` file that
    locks nothing. Re-entrant within one process.

    Args:
        folder: the folder the command writes (a run folder, a study folder, an output folder).
        what: the command, for the refusal (``"sfmdepth train"``).

    Raises:
        FolderInUseError: another process holds the lock (its pid is named).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    key = os.path.realpath(folder)
    if key in _HELD:
        _HELD[key][1] += 1
        try:
            yield folder
        finally:
            _HELD[key][1] -= 1
        return
    lock_path = folder / LOCK_NAME
    f = _acquire(lock_path, what, folder)
    try:
        f.seek(0)
        f.truncate()
        f.write(f"{os.getpid()}\n")
        f.flush()
        _HELD[key] = [f, 1]
        yield folder
    finally:
        _HELD.pop(key, None)
        # Unlinked while still held, then closed (which releases it): a process that opened the
        # old file meanwhile finds it gone once it gets the lock and starts again (_acquire).
        lock_path.unlink(missing_ok=True)
        f.close()


def _acquire(lock_path: Path, what: str, folder: Path):  # -> TextIO
    import fcntl  # POSIX only: imported where the lock is taken, not when files.py is read

    for _ in range(100):
        f = open(lock_path, "a+")  # noqa: SIM115 (held open by the caller)
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.close()
            raise FolderInUseError(
                f"{what}: {folder} is in use by another sfmdepth process ({_holder(lock_path)}); wait for it to "
                f"finish or choose another folder"
            ) from None
        try:
            same = os.stat(lock_path).st_ino == os.fstat(f.fileno()).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return f
        f.close()  # the holder released and removed it between our open and our lock: again
    raise FolderInUseError(f"{what}: cannot lock {folder}: its lock file keeps being replaced")


@contextlib.contextmanager
def new_folder_removed_if_left_empty(folder: PathLike) -> Iterator[Path]:
    """For a command that creates ``folder`` (and its missing parents) as it starts: when the block
    fails and has written nothing there, the folders it created are removed again, so a refused
    command (a bad input found after the folder was made) leaves no empty folder behind. A folder
    that existed before, or that holds a file, is never removed."""
    folder = Path(os.path.abspath(folder))
    missing = []
    p = folder
    while not p.exists() and p != p.parent:
        missing.append(p)  # deepest first
        p = p.parent
    try:
        yield folder
    except BaseException:
        for d in missing:
            try:
                d.rmdir()  # only an empty folder
            except OSError:
                break
        raise


# --------------------------------------------------------------------------------- output folders
#: The output-folder policy of every command that writes a folder of results (``predict``,
#: ``infer``, ``synth``): a folder that already holds files is refused unless the user passes
#: ``--overwrite``; with it, the files of the kinds the command writes are removed first, so no
#: file of an earlier run survives beside the new ones (other files are left alone).
OVERWRITE_HELP = (
    "write into a non-empty output folder: the files of the kinds this command writes are removed "
    "first, other files are kept (without it a non-empty folder is refused)"
)


def _visible_entries(folder: Path) -> list[Path]:
    return sorted((p for p in folder.iterdir() if p.name != LOCK_NAME), key=natural_key)


def prepare_output_folder(
    folder: PathLike, overwrite: bool, owned: Callable[[Path], bool] | None = None, what: str = "--out"
) -> list[Path]:
    """Apply the output-folder policy (:data:`OVERWRITE_HELP`) to ``folder``, creating it.

    Args:
        folder: the output folder.
        overwrite: the user's ``--overwrite``.
        owned: which existing entries the command owns (removed with ``overwrite``); None: none.
        what: the option naming the folder, for messages.

    Returns:
        The entries removed.

    Raises:
        FileExistsError: the folder holds files and ``overwrite`` is off, or ``folder`` is a file.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise FileExistsError(f"{what} {folder} is a file, not a folder")
    if folder.is_dir():
        entries = _visible_entries(folder)
        if entries and not overwrite:
            shown = ", ".join(p.name for p in entries[:3]) + (" …" if len(entries) > 3 else "")
            raise FileExistsError(
                f"{what} {folder} is not empty ({len(entries)} entries: {shown}); choose an empty folder or pass "
                "--overwrite (it removes the files this command writes, keeps the others)"
            )
        removed = [p for p in entries if owned is not None and p.is_file() and owned(p)]
        for p in removed:
            p.unlink()
        return removed
    folder.mkdir(parents=True, exist_ok=True)
    return []


# --------------------------------------------------------------------------------- ownership records
#: Format tag of an ownership record (:func:`write_owned_files`).
OWNED_FILES_FORMAT = "sfmdepth-owned-files v1"


def write_owned_files(record: PathLike, files: Sequence[PathLike], what: str) -> Path:
    """Write the ownership record of an output folder: the files ``what`` writes into it.

    ``--overwrite`` of the next run removes exactly these files (:func:`remove_owned_files`) and
    nothing else, so a run that writes fewer files than the one before leaves none of the old ones
    beside the new, and files of the user's are never touched. Write it before the first output
    file: an interrupted run's files are then owned too.

    Args:
        record: the record's path (a JSON file in the output folder).
        files: the files, absolute or relative to the record's folder; all inside it.
        what: the command, recorded for a reader.
    """
    record = Path(record)
    names = []
    for f in files:
        p = Path(f) if Path(f).is_absolute() else record.parent / f
        rel = Path(os.path.abspath(p)).relative_to(os.path.abspath(record.parent))
        names.append(rel.as_posix())
    doc = {"format": OWNED_FILES_FORMAT, "written_by": what, "files": names}
    return write_text_atomic(record, json.dumps(doc, indent=0) + "\n")


def owned_files(record: PathLike) -> list[Path] | None:
    """The files an ownership record lists (inside its folder), None where there is no record.

    Raises:
        ValueError: the record is not one (unreadable JSON, another format), or lists a path
            outside its folder; the message names the record and the way out.
    """
    record = Path(record)
    if not record.is_file():
        return None
    way_out = f"delete {record} and the folder's files by hand (or choose an empty folder)"
    try:
        doc = json.loads(record.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{record}: not a readable ownership record ({exc}); {way_out}") from None
    if not isinstance(doc, dict) or doc.get("format") != OWNED_FILES_FORMAT or not isinstance(doc.get("files"), list):
        raise ValueError(f"{record}: not an ownership record ({OWNED_FILES_FORMAT}); {way_out}")
    out = []
    for name in doc["files"]:
        rel = Path(name) if isinstance(name, str) else None
        if rel is None or not name or rel.is_absolute() or ".." in rel.parts:
            raise ValueError(f"{record}: the entry {name!r} is not a path inside {record.parent}; {way_out}")
        out.append(record.parent / rel)
    return out


def remove_owned_files(record: PathLike) -> list[Path]:
    """Delete the files ``record`` lists (those already gone are skipped), the folders that leaves
    empty, and the record itself. No record: nothing is removed.

    Returns:
        The files removed.
    """
    record = Path(record)
    files = owned_files(record)
    if files is None:
        return []
    removed = []
    root = Path(os.path.abspath(record.parent))
    for p in files:
        if p.is_file() or p.is_symlink():
            p.unlink()
            removed.append(p)
    for p in sorted({q.parent for q in files}, key=lambda q: len(q.parts), reverse=True):
        d = Path(os.path.abspath(p))
        while d != root and root in d.parents:
            try:
                d.rmdir()  # only an empty folder: a user's file keeps its folder
            except OSError:
                break
            d = d.parent
    record.unlink(missing_ok=True)
    return removed


# --------------------------------------------------------------------------------- outputs vs inputs
class OutputIsInputError(ValueError):
    """An output path would replace one of the command's inputs (or another output)."""


def _landing(path: Path) -> Path | None:
    """Where writing ``path`` lands (symlinks followed, absolute), None for a device or fifo
    (written through by :func:`write_atomic`, never replaced)."""
    target = Path(os.path.realpath(path))
    try:
        mode = target.stat().st_mode
    except OSError:
        return target
    return target if stat.S_ISREG(mode) or stat.S_ISDIR(mode) else None


def check_outputs(
    outputs: Sequence[tuple[str, PathLike]],
    input_files: Sequence[tuple[str, PathLike]] = (),
    input_folders: Sequence[tuple[str, PathLike]] = (),
) -> None:
    """Refuse, before anything is read or written, outputs that would destroy an input or each
    other: two outputs on one file, an output that is one of ``input_files`` (same path after
    symlinks, or the same inode: a hard link), or one inside one of ``input_folders`` (folders
    read as a whole: a data root, a frame folder). Devices and fifos are exempt (written through).
    The Python twin of kitti-eval's ``output_files::check_outputs``; every item is ``(flag, path)``.

    Raises:
        OutputIsInputError: naming both flags and paths.
    """
    seen: list[tuple[str, PathLike, Path]] = []
    for flag, path in outputs:
        here = _landing(Path(path))
        if here is None:
            continue
        for other_flag, other_path, other in seen:
            if other == here:
                raise OutputIsInputError(
                    f"{flag} {path} and {other_flag} {other_path} are the same file: the second output would "
                    "replace the first; give each its own path"
                )
        for in_flag, in_path in input_files:
            in_real = Path(os.path.realpath(in_path))
            same = in_real == here
            if not same and here.exists() and in_real.exists():
                same = os.path.samefile(here, in_real)
            if same:
                raise OutputIsInputError(
                    f"{flag} {path} is the input {in_flag} {in_path}: writing it would destroy the input; "
                    "write the output elsewhere"
                )
        for in_flag, folder in input_folders:
            if Path(folder).is_dir():
                root = Path(os.path.realpath(folder))
                if here == root or root in here.parents:
                    raise OutputIsInputError(
                        f"{flag} {path} is inside the input folder {in_flag} {folder}: it could replace a file "
                        "the command reads; write the output outside it"
                    )
        seen.append((flag, path, here))


# --------------------------------------------------------------------------------- name order
def natural_key(path: PathLike) -> list:
    """Sort key of the one ordering rule of every folder reader: natural name order, digits as
    numbers (``f2`` before ``f10``), so frames named without zero padding stay in time order."""
    name = Path(path).name
    return [(0, int(t), t) if t.isdigit() else (1, 0, t) for t in re.split(r"(\d+)", name) if t]
