"""A tiny in-memory training set for the trainer tests (not a test module).

Smooth random textures (so the photometric loss has gradients) at 32×64, three frames per
sample, with the real augmentation of ``sfmdepth.data.augment`` drawn from (seed, index, epoch)
exactly as ``KittiRawDataset`` does — so the exact-resume test covers augmentation too.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from sfmdepth.data.augment import augment_sample, draw_params, rng_for

HEIGHT, WIDTH = 32, 64


class TinyDataset(Dataset):
    """``n`` samples following the ``sfmdepth.data`` schema."""

    def __init__(self, n: int = 6, augment: bool = True, seed: int = 0, nan_index: int | None = None) -> None:
        g = torch.Generator().manual_seed(1234)
        coarse = torch.rand(n, 3, 3, HEIGHT // 4, WIDTH // 4, generator=g)
        self.frames = (
            torch.nn.functional.interpolate(
                coarse.view(n * 3, 3, HEIGHT // 4, WIDTH // 4),
                size=(HEIGHT, WIDTH),
                mode="bilinear",
                align_corners=False,
            )
            .view(n, 3, 3, HEIGHT, WIDTH)
            .numpy()
        )
        if nan_index is not None:
            self.frames[nan_index] = np.nan
        self.K = np.array(
            [[WIDTH * 0.6, 0, (WIDTH - 1) / 2], [0, HEIGHT * 1.9, (HEIGHT - 1) / 2], [0, 0, 1]], dtype=np.float32
        )
        self.augment, self.seed, self.epoch = augment, seed, 0

    def __len__(self) -> int:
        return len(self.frames)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __getitem__(self, i: int) -> dict:
        img_tgt, img_srcs, K = self.frames[i, 1], self.frames[i, [0, 2]], self.K.copy()
        if self.augment:
            img_tgt, img_srcs, K = augment_sample(img_tgt, img_srcs, K, draw_params(rng_for(self.seed, i, self.epoch)))
        return {
            "img_tgt": torch.from_numpy(np.ascontiguousarray(img_tgt, dtype=np.float32)),
            "img_srcs": torch.from_numpy(np.ascontiguousarray(img_srcs, dtype=np.float32)),
            "K": torch.from_numpy(np.ascontiguousarray(K, dtype=np.float32)),
            "index": i,
        }


def tiny_config(**overrides):
    """The ``cpu-tiny`` preset at the tiny dataset's size."""
    from sfmdepth.config import config_from_preset

    base = dict(height=HEIGHT, width=WIDTH, log_every=1, image_every=0, checkpoint_every=1000, seed=3)
    return config_from_preset("cpu-tiny", **{**base, **overrides})


def ddp_worker(rank: int, world_size: int, port: int, out_dir: str, steps: int) -> None:
    """One process of the two-process gloo test: train ``steps`` steps, save its weights."""
    os.environ.update(
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world_size), LOCAL_RANK=str(rank)
    )
    import torch.distributed as dist

    from sfmdepth.train import Trainer

    torch.set_num_threads(1)
    trainer = Trainer(
        tiny_config(steps=steps, batch_size=1), Path(out_dir) / "run", dataset=TinyDataset(8), progress=False
    )
    trainer.sampler.set_position(0, 0)
    seen = list(iter(trainer.sampler))
    trainer.train()

    def params(m):
        return {k: v.detach() for k, v in m.named_parameters()}

    torch.save(
        {
            "depth": params(trainer.depth_net.module),
            "pose": params(trainer.pose_net.module),
            "ema_depth": params(trainer.ema_depth),
            "indices": seen,
            "step": trainer.step,
        },
        Path(out_dir) / f"rank{rank}.pt",
    )
    dist.destroy_process_group()
