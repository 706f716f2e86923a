"""warpcore inside forked torch DataLoader workers.

rayon's global pool is started in the parent by the first batched call; its threads do not
survive ``fork``, so a child that used the pool could hang. ``warpcore/__init__.py`` registers an
``after_in_child`` hook switching the native side to serial execution. This test starts the pool
in the parent, then computes in two forked workers and checks they ran serially (no hang: the
loader's timeout turns one into a failure) and produced the parent's exact numbers.
"""

from __future__ import annotations

import multiprocessing

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader, Dataset

import warpcore as wc

N, C, H, W = 4, 3, 16, 20
K = np.array([[18, 0, 10], [0, 18, 8], [0, 0, 1]], np.float32)


def inputs(index: int):
    rng = np.random.default_rng(index)
    img = rng.uniform(0, 1, (N, C, H, W)).astype(np.float32)
    depth = rng.uniform(1, 10, (N, H, W)).astype(np.float32)
    T = wc.pose_vec_to_mat((rng.uniform(-1, 1, (N, 6)) * 0.1).astype(np.float32))
    return img, depth, T


class WarpDataset(Dataset):
    def __len__(self) -> int:
        return 6

    def __getitem__(self, index: int):
        img, depth, T = inputs(index)
        splat, weight = wc.forward_warp(img, depth, T, K, None, 4.0)
        ssim = wc.ssim(img, img[::-1].copy())
        return {"splat": splat, "weight": weight, "ssim": ssim, "serial": wc._native._is_serial()}


@pytest.mark.skipif("fork" not in multiprocessing.get_all_start_methods(), reason="needs fork")
def test_forked_dataloader_workers_run_serially_and_match_the_parent():
    # Start rayon's global pool in the parent (a batched call runs on it).
    reference = [WarpDataset()[i] for i in range(6)]
    assert reference[0]["serial"] is False
    loader = DataLoader(WarpDataset(), batch_size=None, num_workers=2, multiprocessing_context="fork", timeout=60)
    got = list(loader)
    assert len(got) == 6
    for ref, item in zip(reference, got):
        assert bool(item["serial"]) is True, "a forked worker must switch warpcore to serial execution"
        # Serial and parallel execution give the same bits (one sample per task).
        for key in ("splat", "weight", "ssim"):
            np.testing.assert_array_equal(torch.as_tensor(item[key]).numpy(), ref[key])
    # The parent is unaffected by its children's hook.
    assert wc._native._is_serial() is False
