"""Checkpoint files: the one place that writes, verifies and reads them (train, predict, study).

A checkpoint is a ``torch.save`` archive (a zip file) of plain tensors and values, written
atomically (temp file + ``fsync`` + rename, ``sfmdepth.files``) and read with
``torch.load(weights_only=True)``, so loading never runs pickled code. Before torch parses it, the
archive's own CRC-32 of every entry is verified: a flipped byte is refused with the file's name
instead of resuming from silently damaged weights.
"""

from __future__ import annotations

import os
import shutil
import zipfile
from pathlib import Path
from typing import Any

import torch

from .config import TrainConfig
from .files import write_atomic

#: Version of the checkpoint layout (``Trainer.state_dict``).
CHECKPOINT_FORMAT = 1
#: ``<run-dir>/checkpoints/`` holds ``step_NNNNNNN.pt`` and ``last.pt``.
CHECKPOINT_DIR = "checkpoints"
LAST_CHECKPOINT = "last.pt"


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used; the message names the file and the reason."""


def save_checkpoint_file(obj: Any, path: str | os.PathLike) -> Path:
    """``torch.save`` atomically: never a torn checkpoint, whatever interrupts the write.

    Raises:
        OSError: the write failed; torch reports a full disk only as an ``iostream error``, so the
            message names the file and the free space left on its disk.
    """
    path = Path(path)

    def write(f) -> None:
        # The free space is measured here, while the partial temporary file still holds its
        # space: write_atomic removes it on the way out, and measured after that the disk would
        # seem to have room for the checkpoint that did not fit.
        try:
            torch.save(obj, f)
            f.flush()  # a full disk may show only when the buffered tail is written
            os.fsync(f.fileno())
        except (RuntimeError, OSError) as exc:
            try:
                written = f" after {f.tell() / 2**20:.0f} MiB of it"
            except (AttributeError, OSError, ValueError):  # a closed or wrapped file
                written = ""
            raise _WriteFailed(exc, path, f"{_free_space(path.parent)} when the write failed{written}") from exc

    try:
        return write_atomic(path, write)
    except _WriteFailed:
        raise
    except (RuntimeError, OSError) as exc:  # before or after torch.save: creating or renaming the file
        raise _WriteFailed(exc, path, _free_space(path.parent)) from exc


class _WriteFailed(OSError):
    """A checkpoint write that failed: the file, the cause and the free space on its disk."""

    def __init__(self, exc: BaseException, path: Path, free: str) -> None:
        message = f"cannot write checkpoint {path}: {exc} ({free})"
        errno = exc.errno if isinstance(exc, OSError) else None
        super().__init__(*((message,) if errno is None else (errno, message)))


def _free_space(folder: Path) -> str:
    try:
        free = shutil.disk_usage(folder).free
    except OSError as exc:
        return f"free space unknown: {exc}"
    return f"{free / 2**20:.0f} MiB free on its disk"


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


def config_of(ckpt: dict[str, Any], path: str | os.PathLike) -> "TrainConfig":
    """The validated training config a checkpoint carries (types, ranges and the size cap of
    ``TrainConfig.validate``): a config asking for a 131072² input is refused by name here, before
    anything is allocated for it.

    Raises:
        CheckpointError: no config, or one that is not a valid :class:`TrainConfig`.
    """
    try:
        cfg = TrainConfig.from_dict(ckpt["config"])
        cfg.validate()
    except KeyError:
        raise CheckpointError(f"checkpoint {path} has no config") from None
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {path}: its config is not usable: {exc}") from None
    return cfg


def load_weights(net: torch.nn.Module, ckpt: dict[str, Any], key: str, path: str | os.PathLike) -> None:
    """``net.load_state_dict(ckpt[key])``, with a one-line refusal when the weights do not fit the
    network the checkpoint's config describes (a config saying resnet50 beside resnet18 weights).

    Raises:
        CheckpointError: the entry is missing, or its keys or shapes differ from the network's.
    """
    if key not in ckpt or not isinstance(ckpt[key], dict):
        raise CheckpointError(f"checkpoint {path} has no {key!r} weights")
    state, own = ckpt[key], net.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    resized = [k for k in own if k in state and tuple(state[k].shape) != tuple(own[k].shape)]
    if missing or unexpected or resized:
        cfg = ckpt.get("config", {})
        first = (
            f"first: {resized[0]} is {tuple(state[resized[0]].shape)} in the file, "
            f"{tuple(own[resized[0]].shape)} in the network"
            if resized
            else f"first: {(missing or unexpected)[0]}"
        )
        raise CheckpointError(
            f"checkpoint {path}: its {key!r} weights do not fit the network its config describes "
            f"(encoder {cfg.get('encoder')!r}, width_mult {cfg.get('width_mult')!r}): {len(missing)} missing, "
            f"{len(unexpected)} unexpected and {len(resized)} differently shaped tensors ({first}); the config "
            "and the weights come from different runs"
        )
    net.load_state_dict(state)
