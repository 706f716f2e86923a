"""Shared pytest fixtures.

The real KITTI sample lives outside the repository (licence: CC BY-NC-SA 3.0), in
``../shared/data/kitti_sample`` beside the checkout. ``SFMDEPTH_KITTI_SAMPLE`` overrides the path.
Tests that need it skip with a message naming the path when it is absent.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_KITTI_SAMPLE = REPO_ROOT.parent / "shared" / "data" / "kitti_sample"


def kitti_sample_root() -> Path:
    """Path of the real KITTI sample (may not exist)."""
    return Path(os.environ.get("SFMDEPTH_KITTI_SAMPLE", DEFAULT_KITTI_SAMPLE))


@pytest.fixture(scope="session")
def kitti_sample() -> Path:
    """Root of the real KITTI sample; skips the test when it is absent."""
    root = kitti_sample_root()
    if not (root / "2011_09_26" / "calib_cam_to_cam.txt").is_file():
        pytest.skip(f"real KITTI sample not found at {root} (set SFMDEPTH_KITTI_SAMPLE)")
    return root


@pytest.fixture
def one_torch_thread():
    """One torch intra-op thread for the test: the suite shares two cores with other jobs, and
    2-thread torch slows down by an order of magnitude when it competes for a core."""
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory) -> Path:
    """``last.pt`` of a ``cpu-tiny`` run of two steps on the tiny in-memory set (32×64)."""
    import sys

    import torch

    sys.path.insert(0, str(Path(__file__).resolve().parent / "train"))
    from tinydata import TinyDataset, tiny_config

    from sfmdepth import train

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        run = tmp_path_factory.mktemp("tiny_ckpt") / "run"
        train.Trainer(tiny_config(steps=2), run, dataset=TinyDataset(2), progress=False).train()
    finally:
        torch.set_num_threads(old)
    return run / "checkpoints" / "last.pt"
