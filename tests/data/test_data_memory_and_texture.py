"""The in-memory frame cache of `KittiRawDataset` and the synthetic world's texture grain."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sfmdepth.data.kitti import KittiRawDataset
from sfmdepth.data.synth import synthesize


def test_memory_cache_gives_the_same_samples(synth_root):
    # The cache keeps the decoded frame; augmentation happens after it, on a copy. So samples of
    # every epoch equal those of a loader that decodes every time (budget 0), bit for bit.
    split = synth_root / "train_files.txt"
    cached = KittiRawDataset(synth_root, split, 64, 224, augment=True, seed=5)
    plain = KittiRawDataset(synth_root, split, 64, 224, augment=True, seed=5, memory_cache_mb=0)
    for epoch in (0, 1):
        cached.set_epoch(epoch)
        plain.set_epoch(epoch)
        for i in range(len(cached)):
            a, b = cached[i], plain[i]
            for key in ("img_tgt", "img_srcs", "K"):
                assert torch.equal(a[key], b[key]), (epoch, i, key)
    assert cached._memory and not plain._memory
    # Kept frames are read-only: a caller cannot corrupt later samples.
    frame = next(iter(cached._memory.values()))
    with pytest.raises(ValueError):
        frame[0, 0, 0] = 1


def test_memory_cache_respects_its_budget(synth_root):
    split = synth_root / "train_files.txt"
    one_frame = 3 * 64 * 224  # bytes of one uint8 frame
    ds = KittiRawDataset(synth_root, split, 64, 224, memory_cache_mb=2.5 * one_frame / 2**20)
    for i in range(len(ds)):
        ds[i]
    assert len(ds._memory) == 2


def _median_gradient(root) -> float:
    from PIL import Image

    grads = []
    for p in sorted(root.glob("*/*/image_02/data/*.png")):
        im = np.asarray(Image.open(p).convert("L"), np.float32) / 255.0
        gx, gy = np.diff(im, axis=1)[:-1], np.diff(im, axis=0)[:, :-1]
        grads.append(np.median(np.hypot(gx, gy)))
    return float(np.mean(grads))


def test_texture_grain_raises_image_gradients(tmp_path):
    # docs/recipes.md: the grain is fine noise on every surface, so the median image gradient
    # must grow with it (at G = 0 it is the demo's world, unchanged).
    kw = dict(seed=0, num_drives=1, frames_per_drive=3, width=208, height=64)
    flat = _median_gradient(synthesize(tmp_path / "g0", **kw))
    grain = _median_gradient(synthesize(tmp_path / "g3", texture_grain=3.0, **kw))
    assert grain > 1.5 * flat, (flat, grain)
