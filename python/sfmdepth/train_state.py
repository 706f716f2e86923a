"""The :class:`~sfmdepth.train.Trainer`'s state: what a checkpoint holds, writing it, resuming from
it, and starting from another run's weights (``--init``).

A checkpoint stores model, EMA, optimiser, step, the global torch / numpy / Python RNG states and
the data position (epoch, batch within the epoch), so N steps + resume M steps equals N + M steps
(``sfmdepth.train``'s docstring says why the data order allows it). The file format itself (the
atomic write, the CRC, the refusals of a damaged file) is ``sfmdepth.checkpoint``'s.
"""

from __future__ import annotations

import os
import random
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn.parallel import DistributedDataParallel

from .checkpoint import (
    CHECKPOINT_DIR,
    CHECKPOINT_FORMAT,
    LAST_CHECKPOINT,
    CheckpointError,
    config_of,
    load_checkpoint_file,
    load_weights,
    save_checkpoint_file,
)
from .config import TrainConfig
from .files import remove_stale_temps
from .models import pose_width


def _unwrap(module: torch.nn.Module) -> torch.nn.Module:
    return module.module if isinstance(module, DistributedDataParallel) else module


def _rng_state() -> dict[str, Any]:
    # Stored as tensors and plain Python values so torch.load(weights_only=True) can read them.
    np_name, np_keys, np_pos, np_has_gauss, np_gauss = np.random.get_state()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": [np_name, torch.from_numpy(np_keys.astype(np.int64)), int(np_pos), int(np_has_gauss), float(np_gauss)],
        "python": random.getstate(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    name, keys, pos, has_gauss, gauss = state["numpy"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), pos, has_gauss, gauss))
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


class TrainerState:
    """The checkpoint half of :class:`~sfmdepth.train.Trainer` (a mixin: it reads and sets the
    trainer's nets, EMA, optimiser, counters and ``run_dir``)."""

    def state_dict(self) -> dict[str, Any]:
        """Everything :meth:`load_state_dict` needs to continue exactly."""
        return {
            "format": CHECKPOINT_FORMAT,
            "config": self.cfg.to_dict(),
            "step": self.step,
            "train_seconds": self.train_seconds,
            "epoch": self.epoch,
            "batch_in_epoch": self.batch_in_epoch,
            "world_size": self.info.world_size,
            "depth_net": _unwrap(self.depth_net).state_dict(),
            "pose_net": _unwrap(self.pose_net).state_dict(),
            "ema_depth": self.ema_depth.state_dict(),
            "ema_pose": self.ema_pose.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "rng": _rng_state(),
        }

    def load_state_dict(self, ckpt: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` (the run's shape must match: model, batch, world size)."""
        saved = TrainConfig.from_dict(ckpt["config"])
        for name in ("encoder", "width_mult", "height", "width", "batch_size", "seed", "translation", "supervision"):
            if getattr(saved, name) != getattr(self.cfg, name):
                raise ValueError(
                    f"cannot resume: checkpoint has {name}={getattr(saved, name)!r}, "
                    f"this run has {getattr(self.cfg, name)!r}"
                )
        if ckpt["world_size"] != self.info.world_size:
            raise ValueError(
                f"cannot resume exactly: checkpoint was written by {ckpt['world_size']} processes, "
                f"this run has {self.info.world_size}"
            )
        _unwrap(self.depth_net).load_state_dict(ckpt["depth_net"])
        _unwrap(self.pose_net).load_state_dict(ckpt["pose_net"])
        self.ema_depth.load_state_dict(ckpt["ema_depth"])
        self.ema_pose.load_state_dict(ckpt["ema_pose"])
        self.optimizer.load_state_dict(ckpt["optimizer"])
        self.step, self.epoch, self.batch_in_epoch = ckpt["step"], ckpt["epoch"], ckpt["batch_in_epoch"]
        # A checkpoint written before the count existed restarts it at 0.
        self.train_seconds = float(ckpt.get("train_seconds", 0.0))
        _set_rng_state(ckpt["rng"])

    def save_checkpoint(self, name: str | None = None) -> Path | None:
        """Write ``checkpoints/<name>`` atomically (main process only); returns its path."""
        if not self.info.is_main:
            return None
        path = self.run_dir / CHECKPOINT_DIR / (name or f"step_{self.step:07d}.pt")
        save_checkpoint_file(self.state_dict(), path)
        self._last_save = time.monotonic()
        return path

    def remove_stale_temps(self) -> None:
        """Delete the temporary files that a killed run left in ``checkpoints/`` (main process)."""

        if self.info.is_main:
            removed = remove_stale_temps(self.run_dir / CHECKPOINT_DIR)
            if removed:
                print(
                    f"sfmdepth train: removed {len(removed)} temporary files of an interrupted write "
                    f"({removed[0].name} …)",
                    file=sys.stderr,
                )

    def resume(self) -> None:
        """Load ``<run_dir>/checkpoints/last.pt``."""
        self.load_state_dict(load_checkpoint_file(self.run_dir / CHECKPOINT_DIR / LAST_CHECKPOINT, "cpu"))

    def init_from(self, path: str | os.PathLike) -> None:
        """Start from another run's weights (``--init``): its EMA depth and pose nets (the exported
        model) become this run's live and EMA weights; the optimiser, step and data position stay
        fresh. The two runs must have one architecture (encoder, decoder and pose widths).

        Raises:
            FileNotFoundError: no such checkpoint.
            CheckpointError: a damaged or foreign file, or a checkpoint of another architecture
                (the differing option is named).
        """

        ckpt = load_checkpoint_file(path, "cpu")
        src = config_of(ckpt, path)

        for option, theirs, ours in (
            ("encoder", src.encoder, self.cfg.encoder),
            ("width_mult", src.width_mult, self.cfg.width_mult),
            ("pose width", pose_width(src), pose_width(self.cfg)),
        ):
            if theirs != ours:
                raise CheckpointError(
                    f"--init {path}: its {option} is {theirs!r}, this run's is {ours!r}; weights of one "
                    "architecture cannot start another (choose a checkpoint of this preset's architecture)"
                )
        for live, ema, key in (
            (self.depth_net, self.ema_depth, "ema_depth"),
            (self.pose_net, self.ema_pose, "ema_pose"),
        ):
            load_weights(_unwrap(live), ckpt, key, path)
            ema.load_state_dict(_unwrap(live).state_dict())
