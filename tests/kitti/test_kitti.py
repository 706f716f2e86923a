"""warpcore.kitti (the kitti-eval crate from Python) against independent numpy code and real KITTI.

The numpy reference below is written from spec §4.1 (projection), §7 (crops), §8 (metrics),
§9 (OpenCV's generic bilinear resize) and §6.1 (monodepth2's order: mask → median → clamp).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import warpcore.kitti as kitti

DRIVE_13 = "2011_09_26/2011_09_26_drive_0013_sync"


# ---------------------------------------------------------------- independent numpy reference


def read_calib(path: Path) -> dict[str, np.ndarray]:
    out = {}
    for line in path.read_text().splitlines():
        key, _, value = line.partition(":")
        try:
            out[key] = np.array([float(v) for v in value.split()])
        except ValueError:
            pass  # text entries such as calib_time
    return out


def numpy_gt(velo: Path, calib_dir: Path, legacy: bool) -> np.ndarray:
    cam = read_calib(calib_dir / "calib_cam_to_cam.txt")
    v2c = read_calib(calib_dir / "calib_velo_to_cam.txt")
    Tv = np.eye(4)
    Tv[:3, :3] = v2c["R"].reshape(3, 3)
    Tv[:3, 3] = v2c["T"]
    Rr = np.eye(4)
    Rr[:3, :3] = cam["R_rect_00"].reshape(3, 3)
    P = cam["P_rect_02"].reshape(3, 4)
    M = (P @ Rr) @ Tv
    W, H = (int(v) for v in cam["S_rect_02"])
    pts = np.fromfile(velo, dtype="<f4").reshape(-1, 4)
    pts = pts[pts[:, 0] >= 0].astype(np.float64)
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    # Element-wise sums in a fixed order (a BLAS dot may round differently at exact half pixels).
    a = M[0, 0] * x + M[0, 1] * y + M[0, 2] * z + M[0, 3]
    b = M[1, 0] * x + M[1, 1] * y + M[1, 2] * z + M[1, 3]
    c = M[2, 0] * x + M[2, 1] * y + M[2, 2] * z + M[2, 3]
    col = np.round(a / c) - 1  # np.round: half to even
    row = np.round(b / c) - 1
    keep = (col >= 0) & (row >= 0) & (col < W) & (row < H)
    col, row, d = col[keep].astype(np.int64), row[keep].astype(np.int64), x[keep]
    depth = np.zeros((H, W))
    depth[row, col] = d  # last write wins
    key = row * (W - 1) + col - 1 if legacy else row * W + col
    order = np.argsort(key, kind="stable")
    ks = key[order]
    starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    counts = np.diff(np.r_[starts, len(ks)])
    mins = np.minimum.reduceat(d[order], starts)
    for s, n, m in zip(starts, counts, mins):
        if n > 1:
            first = order[s]  # stable sort: the first point of the group in file order
            depth[row[first], col[first]] = m
    depth[depth < 0] = 0
    return depth.astype(np.float32)


def numpy_resize(src: np.ndarray, H: int, W: int) -> np.ndarray:
    """OpenCV's generic INTER_LINEAR (spec §9): f32 coordinates, horizontal pass first."""
    sh, sw = src.shape

    def taps(n_src, n_dst, reset):
        d = np.arange(n_dst, dtype=np.float64)
        f = ((d + 0.5) * (n_src / n_dst) - 0.5).astype(np.float32)
        s = np.floor(f)
        f = (f - s).astype(np.float32)
        s = s.astype(np.int64)
        if reset:
            f[s < 0] = 0
            s[s < 0] = 0
            f[s >= n_src - 1] = 0
            s[s >= n_src - 1] = n_src - 1
        return np.clip(s, 0, n_src - 1), np.clip(s + 1, 0, n_src - 1), np.float32(1) - f, f

    x0, x1, a0, a1 = taps(sw, W, True)
    y0, y1, b0, b1 = taps(sh, H, False)
    src = src.astype(np.float32)
    t = src[:, x0] * a0 + src[:, x1] * a1
    return t[y0] * b0[:, None] + t[y1] * b1[:, None]


def numpy_frame(gt: np.ndarray, disp: np.ndarray) -> dict[str, float]:
    """monodepth2 eigen protocol on one frame (spec §6.1), in float64 after the resize."""
    H, W = gt.shape
    depth = 1.0 / numpy_resize(disp, H, W).astype(np.float64)
    crop = np.zeros_like(gt, bool)
    r0, r1, c0, c1 = (np.array([0.40810811 * H, 0.99189189 * H, 0.03594771 * W, 0.96405229 * W])).astype(np.int32)
    crop[r0:r1, c0:c1] = True
    mask = (gt > 1e-3) & (gt < 80) & crop
    g, p = gt[mask].astype(np.float64), depth[mask]
    ratio = np.median(g) / np.median(p)
    p = np.clip(p * ratio, 1e-3, 80)
    thresh = np.maximum(g / p, p / g)
    return {
        "abs_rel": np.mean(np.abs(g - p) / g),
        "sq_rel": np.mean((g - p) ** 2 / g),
        "rmse": np.sqrt(np.mean((g - p) ** 2)),
        "rmse_log": np.sqrt(np.mean((np.log(g) - np.log(p)) ** 2)),
        "a1": np.mean(thresh < 1.25),
        "a2": np.mean(thresh < 1.25**2),
        "a3": np.mean(thresh < 1.25**3),
        "ratio": ratio,
        "n_valid": int(mask.sum()),
    }


METRICS = ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"]


# ---------------------------------------------------------------- real data


@pytest.mark.parametrize("frame", [0, 5, 10])
@pytest.mark.parametrize("legacy", [False, True])
def test_gt_equals_numpy_projection(kitti_sample: Path, frame: int, legacy: bool) -> None:
    velo = kitti_sample / DRIVE_13 / "velodyne_points/data" / f"{frame:010d}.bin"
    calib = kitti_sample / "2011_09_26"
    ours = kitti.gt_depth_from_velodyne(velo, calib, legacy_sub2ind=legacy)
    ref = numpy_gt(velo, calib, legacy)
    assert ours.dtype == np.float32 and ours.shape == (375, 1242)
    assert (ref > 0).sum() > 10000  # a real scan, not an empty map
    np.testing.assert_array_equal(ours, ref)


def test_camera_depth_agrees_with_annotated_map(kitti_sample: Path) -> None:
    # Annotated maps are camera depth at the correct pixel; ours sit one pixel up-left (§4.1).
    velo = kitti_sample / "2011_09_26/2011_09_26_drive_0001_sync/velodyne_points/data/0000000005.bin"
    ann = kitti.gt_depth_from_png(
        kitti_sample
        / "data_depth_annotated/train/2011_09_26_drive_0001_sync/proj_depth/groundtruth/image_02/0000000005.png"
    )
    cam = kitti.gt_depth_from_velodyne(velo, kitti_sample / "2011_09_26", gt_depth="camera")
    lid, an = cam[:-1, :-1], ann[1:, 1:]
    both = (lid > 0) & (an > 0)
    assert both.sum() > 5000
    assert np.median(np.abs(lid[both] - an[both]) / an[both]) < 0.01


@pytest.fixture(scope="module")
def eigen3(kitti_sample: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Split file with the three Eigen test frames of the sample, and its export-gt folder."""
    tmp = tmp_path_factory.mktemp("eigen3")
    lines = [
        line
        for line in (kitti_sample / "splits/eigen/test_files.txt").read_text().splitlines()
        if line.startswith(DRIVE_13 + " ") and int(line.split()[1]) in (0, 5, 10)
    ]
    assert len(lines) == 3
    split = tmp / "split.txt"
    split.write_text("\n".join(lines) + "\n")
    gt = tmp / "gt"
    assert kitti.main(["export-gt", "--raw", str(kitti_sample), "--split", str(split), "--out", str(gt)]) == 0
    return split, gt


def test_lidar_depth_is_deeper_than_the_camera_and_the_scale_report_says_so(
    kitti_sample: Path, eigen3: tuple[Path, Path], tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    # A prediction equal to the camera's depth w at every scored pixel is a right metric depth.
    # Against camera ground truth its scale ratio median(gt)/median(pred) is exactly 1. Against
    # the legacy LiDAR ground truth (x_velo, the default) it is above 1: the velodyne sits 0.27 m
    # behind the cameras (calib_velo_to_cam.txt T_z = -0.2718), so x_velo - w is that offset on
    # every point to within 2 cm (the small rotations between the LiDAR's and the rectified
    # camera's axes, and w's own P[2,3] of 3 mm), and the ratio is 1 + 0.27 m over the scene's
    # median depth. The printed scale report says which ground truth it measured.
    split, _ = eigen3
    t_z = float((kitti_sample / "2011_09_26/calib_velo_to_cam.txt").read_text().split("T:")[1].split()[2])
    assert t_z == pytest.approx(-0.2718, abs=1e-4)
    preds, depths = [], []
    for line in split.read_text().splitlines():
        velo = kitti_sample / DRIVE_13 / "velodyne_points/data" / f"{int(line.split()[1]):010d}.bin"
        cam = kitti.gt_depth_from_velodyne(velo, kitti_sample / "2011_09_26", 2, gt_depth="camera")
        lid = kitti.gt_depth_from_velodyne(velo, kitti_sample / "2011_09_26", 2, gt_depth="lidar")
        both = (cam > 0) & (lid > 0)
        assert np.array_equal(cam > 0, lid > 0)  # the same projected pixels, another stored value
        assert np.median(lid[both] - cam[both]) == pytest.approx(-t_z, abs=0.02)
        preds.append(np.where(cam > 0, cam, 10.0).astype(np.float32))
        depths.append(cam[both])
    pred = tmp_path / "pred.npy"
    np.save(pred, np.stack(preds))
    common = ["eval", "--pred", str(pred), "--gt", str(kitti_sample), "--split", str(split)]
    common += ["--pred-kind", "depth", "--no-median", "--crop", "none"]
    camera = kitti.evaluate(pred, kitti_sample, split=split, pred_kind="depth", median=False, crop="none",
                            gt_depth="camera")  # fmt: skip
    assert camera["scale_ratios"]["median"] == pytest.approx(1.0, abs=1e-6) and camera["abs_rel"] < 1e-6
    lidar = kitti.evaluate(pred, kitti_sample, split=split, pred_kind="depth", median=False, crop="none")
    depth = np.median(np.concatenate(depths))
    assert lidar["scale_ratios"]["median"] == pytest.approx(1.0 - t_z / depth, rel=0.02)
    assert kitti.main(common) == 0
    assert "about 0.27 m deeper than the camera's depth" in capfd.readouterr().out
    assert kitti.main(common + ["--gt-depth", "camera"]) == 0
    assert "deeper than the camera" not in capfd.readouterr().out


def test_exported_gt_is_plain_numpy(kitti_sample: Path, eigen3: tuple[Path, Path]) -> None:
    split, gt = eigen3
    maps = kitti.load_exported_gt(gt)
    frames = [int(line.split()[1]) for line in split.read_text().splitlines()]
    for m, f in zip(maps, frames):
        velo = kitti_sample / DRIVE_13 / "velodyne_points/data" / f"{f:010d}.bin"
        np.testing.assert_array_equal(m, numpy_gt(velo, kitti_sample / "2011_09_26", legacy=False))


def test_evaluate_matches_numpy_protocol(eigen3: tuple[Path, Path], tmp_path: Path) -> None:
    # Random monodepth2-like disparities at 192×640, resized to 375×1242 and evaluated both ways.
    split, gt = eigen3
    rng = np.random.default_rng(3)
    disp = (1.0 / rng.uniform(3.0, 60.0, size=(3, 192, 640))).astype(np.float32)
    np.save(tmp_path / "pred.npy", disp)
    res = kitti.evaluate(tmp_path / "pred.npy", gt, split=split)
    maps = kitti.load_exported_gt(gt)
    refs = [numpy_frame(g, d) for g, d in zip(maps, disp)]
    assert res["n_frames"] == 3
    for name in METRICS:
        mean = np.mean([r[name] for r in refs])
        assert res[name] == pytest.approx(mean, rel=1e-6), name
    ratios = np.array([r["ratio"] for r in refs])
    assert res["ratio_median"] == pytest.approx(np.median(ratios), rel=1e-9)
    assert res["ratio_std"] == pytest.approx(np.std(ratios / np.median(ratios)), rel=1e-6, abs=1e-12)
    for got, ref in zip(res["per_image"], refs):
        assert got["n_valid"] == ref["n_valid"]
    # The same predictions passed in memory give the same document.
    assert kitti.evaluate(disp, gt, split=split) == res


# ---------------------------------------------------------------- synthetic, no data needed


def test_frame_metrics_hand_computed() -> None:
    # GT 10 m on four pixels, prediction depth 5 m everywhere at the same size: median ratio
    # 10/5 = 2 makes p = g exactly, so every error is 0; without median, |10 − 5|/10 = 0.5.
    gt = np.zeros((4, 6), np.float32)
    gt[1:3, 2:4] = 10.0
    pred = np.full((4, 6), 5.0, np.float32)
    r = kitti.frame_metrics(gt, pred, pred_kind="depth", crop="none")
    assert r["ratio"] == 2.0 and r["n_valid"] == 4 and r["abs_rel"] == 0.0 and r["a1"] == 1.0
    r = kitti.frame_metrics(gt, pred, pred_kind="depth", crop="none", median=False)
    assert r["ratio"] is None and r["abs_rel"] == 0.5 and r["rmse"] == 5.0 and r["a3"] == 0.0


def test_frame_metrics_disparity_resize_matches_numpy() -> None:
    rng = np.random.default_rng(0)
    gt = np.where(rng.random((75, 248)) < 0.3, rng.uniform(2, 90, (75, 248)), 0).astype(np.float32)
    disp = rng.uniform(0.02, 0.5, (24, 80)).astype(np.float32)
    ours = kitti.frame_metrics(gt, disp)
    ref = numpy_frame(gt, disp)
    for name in METRICS + ["ratio"]:
        assert ours[name] == pytest.approx(ref[name], rel=1e-9), name
    assert ours["n_valid"] == ref["n_valid"]


def test_bad_input_from_python(tmp_path: Path) -> None:
    gt = np.full((1, 8, 8), 10.0, np.float32)
    pred = np.full((1, 8, 8), 5.0, np.float32)
    pred[0, 3, 4] = np.nan
    with pytest.raises(kitti.KittiEvalError, match=r"NaN at pixel \(row 3, col 4\)"):
        kitti.evaluate(pred, gt, pred_kind="depth", crop="none")
    with pytest.raises(kitti.KittiEvalError, match="2 predictions vs 1 ground-truth"):
        kitti.evaluate(np.ones((2, 8, 8), np.float32), gt, crop="none")
    with pytest.raises(FileNotFoundError, match="missing.npy"):
        kitti.evaluate(tmp_path / "missing.npy", gt)
    with pytest.raises(TypeError, match="floating-point"):
        kitti.evaluate(np.ones((1, 8, 8), np.int32), gt)
    with pytest.raises(ValueError, match="pred_kind"):
        kitti.evaluate(pred, gt, pred_kind="inverse")
    assert issubclass(kitti.KittiEvalError, ValueError)


def test_choice_arguments_use_the_command_line_names() -> None:
    """The Python API parses choices with the CLI's own names (one definition, in the Rust enums)."""
    gt = np.full((1, 8, 8), 10.0, np.float32)
    pred = np.full((1, 8, 8), 5.0, np.float32)
    # A constant depth scaled by the median is exact: every metric is 0 whatever the spelling.
    for eval_split in ("eigen_benchmark", "eigen-benchmark"):  # the CLI's name and its alias
        assert kitti.evaluate(pred, gt, pred_kind="depth", eval_split=eval_split)["abs_rel"] == 0.0
    with pytest.raises(ValueError, match=r"crop must be one of 'garg', 'eigen', 'none', got 'middle'"):
        kitti.evaluate(pred, gt, pred_kind="depth", crop="middle")
    with pytest.raises(ValueError, match=r"protocol must be one of 'monodepth2', 'sfmlearner'"):
        kitti.evaluate(pred, gt, protocol="monodepth")


def test_cli_main_text_json_and_errors(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    gt_dir = tmp_path / "gt"
    gt_dir.mkdir()
    pred_dir = tmp_path / "pred"
    pred_dir.mkdir()
    for i in range(2):
        g = np.zeros((16, 32), np.float32)
        g[4:12, 4:28] = 8.0 + i
        np.save(gt_dir / f"{i:06d}.npy", g)
        np.save(pred_dir / f"{i:06d}.npy", np.full((16, 32), 4.0, np.float32))  # depth; ratio 2 (2.25)
    out = tmp_path / "r.json"
    code = kitti.main(
        [
            "eval",
            "--pred",
            str(pred_dir),
            "--gt",
            str(gt_dir),
            "--pred-kind",
            "depth",
            "--crop",
            "none",
            "--json",
            str(out),
        ]
    )
    text = capfd.readouterr().out
    assert code == 0
    assert text.splitlines()[1] == " Scaling ratios | med: 2.125 | std: 0.059"  # median(2, 2.25); std(r/med)
    doc = json.loads(out.read_text())
    assert doc["n_frames"] == 2 and doc["abs_rel"] == 0.0 and [f["ratio"] for f in doc["per_image"]] == [2.0, 2.25]
    (pred_dir / "000001.npy").unlink()
    code = kitti.main(["eval", "--pred", str(pred_dir), "--gt", str(gt_dir)])
    err = capfd.readouterr().err
    assert code == 1 and err.startswith("kitti-eval: error: ") and "000001.npy" in err
