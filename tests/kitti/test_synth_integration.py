"""kitti-eval on helper D's synthetic KITTI raw tree (``sfmdepth.data.synth``), as the demo uses it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import warpcore.kitti as kitti

synth = pytest.importorskip("sfmdepth.data.synth")


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("synth") / "raw"
    synth.synthesize(root, seed=0, num_drives=1, frames_per_drive=7, test_every=5)
    return root


def test_true_depth_scores_near_zero_against_camera_gt(synth_root: Path, tmp_path: Path) -> None:
    # The generator's true depth, moved one pixel up-left to match the ground truth's legacy
    # round − 1 shift (spec §4.1), is what the LiDAR measured: with camera depth and no scaling
    # the error is only the LiDAR/rendering sampling difference (well under 1 %). The legacy
    # LiDAR-x depth sits ~0.27 m deeper, so the same prediction scores clearly worse there.
    split = synth_root / "test_files.txt"
    lines = split.read_text().splitlines()
    assert lines, "the generator wrote no test line"
    pred_dir = tmp_path / "pred"
    pred_dir.mkdir()
    for i, line in enumerate(lines):
        drive, frame, _ = line.split()
        depth = np.load(synth_root / drive / "depth_02" / "data" / f"{int(frame):010d}.npy")
        shifted = np.full_like(depth, 100.0)
        shifted[:-1, :-1] = depth[1:, 1:]
        np.save(pred_dir / f"{i:06d}.npy", np.where(shifted > 0, shifted, 100.0).astype(np.float32))
    cam = kitti.evaluate(pred_dir, synth_root, split=split, pred_kind="depth", gt_depth="camera", median=False)
    lidar = kitti.evaluate(pred_dir, synth_root, split=split, pred_kind="depth", gt_depth="lidar", median=False)
    assert cam["n_frames"] == len(lines) and cam["per_image"][0]["n_valid"] > 1000
    assert cam["abs_rel"] < 0.01 and cam["a1"] > 0.99
    assert lidar["abs_rel"] > 2 * cam["abs_rel"]
