"""LiDAR → ground truth round trip: the generator's true depth scored by kitti-eval against the
ground truth that kitti-eval makes from the generated scans (`export-gt`)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sfmdepth.data import read_split

kitti = pytest.importorskip("warpcore.kitti", reason="warpcore.kitti (helper B's evaluator) not built")


def _export_true_depth(root: Path, split: Path, out: Path, undo_shift: bool) -> Path:
    """Write the true depth of each split frame as a prediction (split index names). The sky
    (0 = no surface) is predicted at 80 m, the evaluation's cap, as any depth model would."""
    out.mkdir()
    for i, entry in enumerate(read_split(split)):
        depth = np.load(root / entry.drive / "depth_02" / "data" / f"{entry.frame:010d}.npy")
        depth[depth == 0] = 80.0
        if undo_shift:  # predict at (r, c) the depth of pixel (r + 1, c + 1): cancels the −1 shift
            depth[:-1, :-1] = depth[1:, 1:].copy()
        np.save(out / f"{i:06d}.npy", depth)
    return out


def _evaluate(root: Path, gt: Path, pred: Path, tmp: Path) -> dict:
    split = root / "test_files.txt"
    report = tmp / f"{pred.name}.json"
    assert (
        kitti.main(
            [
                "eval",
                "--pred",
                str(pred),
                "--gt",
                str(gt),
                "--split",
                str(split),
                "--pred-kind",
                "depth",
                "--json",
                str(report),
                "--threads",
                "1",
            ]
        )
        == 0
    )
    return json.loads(report.read_text())


@pytest.mark.parametrize("gt_depth", ["camera", "lidar"])
def test_true_depth_scores_near_perfectly(synth_root, tmp_path, gt_depth):
    split = synth_root / "test_files.txt"
    gt = tmp_path / "gt"
    assert (
        kitti.main(
            [
                "export-gt",
                "--raw",
                str(synth_root),
                "--split",
                str(split),
                "--out",
                str(gt),
                "--gt-depth",
                gt_depth,
                "--threads",
                "1",
            ]
        )
        == 0
    )
    r = _evaluate(synth_root, gt, _export_true_depth(synth_root, split, tmp_path / "pred", False), tmp_path)
    assert r["n_frames"] == 3
    # Not exactly perfect, for two reasons: (1) the protocol's one-pixel shift (spec §4.1 step 7:
    # col = round(u) − 1, row = round(v) − 1) compares each LiDAR depth with the true depth one
    # pixel up-left of where the point projects: the road's depth changes by a few % per row at
    # 416×128, and thin poles and object edges are only a pixel or two wide; (2) LiDAR sampling:
    # a point's depth is that of the point, the map's that of the pixel centre, and the LiDAR
    # (0.27 m behind, 7.6 cm above the camera) sees points the camera does not. With
    # gt_depth=lidar the depth is x_velo, 0.27 m more than the camera z; median scaling absorbs
    # most of it. Measured on this 3-frame fixture: abs_rel ≈ 0.054, a1 ≈ 0.974, a3 ≈ 0.990.
    assert r["abs_rel"] < 0.08 and r["a1"] > 0.95 and r["a3"] > 0.98, r
    assert abs(r["ratio_median"] - 1.0) < 0.05  # true metric depth: median scaling ≈ 1
    # Cancelling the shift leaves only the sampling effects: the error must drop by more than
    # half (measured ≈ 0.011 vs 0.036 on the default 19-frame test split).
    r_undone = _evaluate(synth_root, gt, _export_true_depth(synth_root, split, tmp_path / "pred_shift", True), tmp_path)
    assert r_undone["abs_rel"] < 0.5 * r["abs_rel"] and r_undone["a1"] > 0.98, r_undone


def test_ground_truth_is_the_depth_shifted_one_pixel(synth_root):
    # Per pixel: kitti-eval's camera-depth ground truth at (row, col) comes from a point that
    # projects to (row + 1, col + 1) after rounding (the −1 shift), so it must match the true
    # depth there, up to sub-pixel position: median relative error well under 1 %.
    entry = read_split(synth_root / "test_files.txt")[0]
    velo = synth_root / entry.drive / "velodyne_points" / "data" / f"{entry.frame:010d}.bin"
    gt = kitti.gt_depth_from_velodyne(velo, synth_root / entry.date, cam=2, gt_depth="camera")
    depth = np.load(synth_root / entry.drive / "depth_02" / "data" / f"{entry.frame:010d}.npy")
    rows, cols = np.nonzero(gt[:-1, :-1] > 0)
    rel = np.abs(depth[rows + 1, cols + 1] - gt[rows, cols]) / gt[rows, cols]
    assert len(rows) > 5000
    assert np.median(rel) < 0.01 and (rel < 0.05).mean() > 0.9
    # Without undoing the shift it is clearly worse (the shift is really there).
    rel_unshifted = np.abs(depth[rows, cols] - gt[rows, cols]) / gt[rows, cols]
    assert np.median(rel_unshifted) > 2 * np.median(rel)
