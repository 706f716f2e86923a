"""Checkpoint files: the one place that writes, verifies and reads them (train, predict, study).

A checkpoint is a ``torch.save`` archive (a zip file) of plain tensors and values, written
atomically (temp file + ``fsync`` + rename, ``sfmdepth.files``) and read with
``torch.load(weights_only=True)``, so loading never runs pickled code. Before torch parses it, the
archive's own CRC-32 of every entry is verified: a flipped byte is refused with the file's name
instead of resuming from silently damaged weights.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path
from typing import Any

import torch

from .files import write_atomic

#: Version of the checkpoint layout (``Trainer.state_dict``).
CHECKPOINT_FORMAT = 1
#: ``<run-dir>/checkpoints/`` holds ``step_NNNNNNN.pt`` and ``last.pt``.
CHECKPOINT_DIR = "checkpoints"
LAST_CHECKPOINT = "last.pt"


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used; the message names the file and the reason."""


def save_checkpoint_file(obj: Any, path: str | os.PathLike) -> Path:
    """``torch.save`` atomically: never a torn checkpoint, whatever interrupts the write."""
    return write_atomic(Path(path), lambda f: torch.save(obj, f))


def verify_checkpoint_file(path: str | os.PathLike) -> None:
    """Check that ``path`` is a complete, undamaged torch archive.

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: empty, not a torch archive, or an entry whose CRC-32 does not match.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    size = path.stat().st_size
    if size == 0:
        raise CheckpointError(f"checkpoint {path} is empty (0 bytes): the write that made it never finished")
    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
    except zipfile.BadZipFile as exc:
        raise CheckpointError(f"checkpoint {path} ({size} bytes) is not a torch archive: {exc}") from None
    except (OSError, EOFError, ValueError, NotImplementedError) as exc:
        raise CheckpointError(f"checkpoint {path} ({size} bytes) is damaged: {exc}") from None
    if bad is not None:
        raise CheckpointError(
            f"checkpoint {path} is corrupt: entry {bad!r} fails its CRC-32 check "
            f"(the file was damaged after it was written)"
        )


def load_checkpoint_file(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint written by ``sfmdepth train``, verified first (see module docstring).

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: damaged, foreign, or of another format version.
    """
    path = Path(path)
    verify_checkpoint_file(path)
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises several types for a foreign file
        # torch's message suggests weights_only=False, i.e. running the file's pickled code: not
        # an option for a file we cannot read, so the hint is left out.
        reason = str(exc).split("\n")[0].split(" Re-running `torch.load`")[0].strip()
        if "weights_only" in reason:
            reason = "it holds objects other than tensors and plain values"
        raise CheckpointError(f"checkpoint {path} cannot be read as an sfmdepth checkpoint: {reason}") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is not an sfmdepth checkpoint (format {CHECKPOINT_FORMAT})")
    return ckpt


def existing_checkpoints(run_dir: str | os.PathLike) -> list[Path]:
    """The checkpoint files of a run folder, oldest step first (``last.pt`` last); may be empty."""
    folder = Path(run_dir) / CHECKPOINT_DIR
    if not folder.is_dir():
        return []
    numbered = sorted(folder.glob("step_*.pt"))
    last = folder / LAST_CHECKPOINT
    return numbered + ([last] if last.is_file() else [])
