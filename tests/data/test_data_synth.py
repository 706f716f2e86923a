"""The synthetic KITTI-format generator: layout, calibration, determinism, geometry consistency
(LiDAR vs true depth, true depth + true pose explain the next frame), and loading it."""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from PIL import Image

from sfmdepth.data import KittiRawDataset, intrinsics_from_calib, read_split
from sfmdepth.data import synth

DATE = "2000_01_01"


def parse_calib(path: Path) -> dict:
    """Independent reader of KITTI's ``key: numbers`` files (strings skipped)."""
    out = {}
    for line in path.read_text().splitlines():
        key, _, value = line.partition(":")
        try:
            out[key] = np.array([float(x) for x in value.split()])
        except ValueError:
            pass
    return out


def velo_to_image(root: Path):
    """``M = P_rect_02 · R_rect_00 · [R | T]`` (spec §4.1), from the written files."""
    cam = parse_calib(root / DATE / "calib_cam_to_cam.txt")
    velo = parse_calib(root / DATE / "calib_velo_to_cam.txt")
    Tv = np.eye(4)
    Tv[:3, :3] = velo["R"].reshape(3, 3)
    Tv[:3, 3] = velo["T"]
    Rr = np.eye(4)
    Rr[:3, :3] = cam["R_rect_00"].reshape(3, 3)
    return cam["P_rect_02"].reshape(3, 4) @ Rr @ Tv


def read_png(path: Path) -> np.ndarray:
    with Image.open(path) as img:
        return np.asarray(img, np.float32) / 255


def drive_dir(root: Path, d: int) -> Path:
    return root / DATE / f"{DATE}_drive_{d:04d}_sync"


def test_layout(synth_root, synth_kw):
    n = synth_kw["frames_per_drive"]
    assert (synth_root / DATE / "calib_cam_to_cam.txt").is_file()
    assert (synth_root / DATE / "calib_velo_to_cam.txt").is_file()
    for d in (1, 2):
        folder = drive_dir(synth_root, d)
        for f in range(n):
            for sub, ext in [
                ("image_02", "png"),
                ("image_03", "png"),
                ("velodyne_points", "bin"),
                ("depth_02", "npy"),
                ("depth_03", "npy"),
            ]:
                assert (folder / sub / "data" / f"{f:010d}.{ext}").is_file(), (sub, f)
        with Image.open(folder / "image_02" / "data" / "0000000000.png") as img:
            assert img.size == (416, 128) and img.mode == "RGB"
        depth = np.load(folder / "depth_02" / "data" / "0000000000.npy")
        assert depth.dtype == np.float32 and depth.shape == (128, 416)
        assert (depth > 0).mean() > 0.8 and np.all(depth >= 0)  # mostly surfaces, 0 = sky
        scan = np.fromfile(folder / "velodyne_points" / "data" / "0000000000.bin", dtype="<f4").reshape(-1, 4)
        assert 5000 < len(scan) < 64 * 500  # 64 beams × 500 azimuths at most, sky gives none
        rng = np.linalg.norm(scan[:, :3], axis=1)
        assert rng.max() < synth.LIDAR_MAX_RANGE_M and np.all(scan[:, 0] > 0)  # forward 100° only
        assert np.all((scan[:, 3] >= 0) & (scan[:, 3] <= 1))
        poses = np.loadtxt(folder / "poses_02.txt")
        assert poses.shape == (n, 12)
    # Splits: monodepth2 format; drive 2 is the test drive, frames with both neighbours, every
    # 2nd frame (test_every=2); train is drive 1, both sides, frames 1 … n−2.
    train = read_split(synth_root / "train_files.txt")
    test = read_split(synth_root / "test_files.txt")
    assert [(e.frame, e.side) for e in test] == [(2, "l"), (4, "l"), (6, "l")]
    assert {e.drive for e in test} == {f"{DATE}/{DATE}_drive_0002_sync"}
    assert {e.drive for e in train} == {f"{DATE}/{DATE}_drive_0001_sync"}
    assert sorted((e.frame, e.side) for e in train) == sorted((f, s) for f in range(1, n - 1) for s in "lr")
    first = (synth_root / "test_files.txt").read_text().splitlines()[0]
    assert first == f"{DATE}/{DATE}_drive_0002_sync 0000000002 l"


def test_calibration_files(synth_root):
    calib = synth_root / DATE / "calib_cam_to_cam.txt"
    keys = parse_calib(calib)
    for cam in range(4):
        for key in ("S", "K", "D", "R", "T", "S_rect", "R_rect", "P_rect"):
            assert f"{key}_0{cam}" in keys
    # K of P_rect_02 is KITTI's scaled to 416×128 (the rig's K), full size 416×128.
    K, size = intrinsics_from_calib(calib, cam=2)
    np.testing.assert_allclose(K, [[241.67, 0, 204.17], [0, 246.28, 59.0], [0, 0, 1]], atol=0.01)
    assert size == (416, 128)
    # Camera 2 is 6 cm left of camera 0, camera 3 0.47 m right: P[:, 3] = K t.
    values = parse_calib(calib)
    np.testing.assert_allclose(np.linalg.solve(K, values["P_rect_02"].reshape(3, 4)[:, 3]), [0.06, 0, 0], atol=1e-6)
    np.testing.assert_allclose(np.linalg.solve(K, values["P_rect_03"].reshape(3, 4)[:, 3]), [-0.47, 0, 0], atol=1e-6)
    velo = parse_calib(synth_root / DATE / "calib_velo_to_cam.txt")
    R = velo["R"].reshape(3, 3)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=2e-6)
    # Realistic: within 1° of the axis swap, LiDAR 0.27 m behind the camera (KITTI's T).
    swap = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]])
    assert np.degrees(np.arccos((np.trace(R @ swap.T) - 1) / 2)) < 1.5
    np.testing.assert_allclose(velo["T"], [-0.004069766, -0.07631618, -0.2717806], atol=1e-7)


def test_lidar_agrees_with_true_depth(synth_root):
    # Project each LiDAR point with the written calibration (independent code, spec §4.1 without
    # the −1 shift); its camera depth w must equal the true depth at the pixel it rounds to,
    # except where that pixel centre sees another surface (edges) or another slope position.
    M = velo_to_image(synth_root)
    folder = drive_dir(synth_root, 1)
    for f in (0, 5):
        scan = np.fromfile(folder / "velodyne_points" / "data" / f"{f:010d}.bin", dtype="<f4").reshape(-1, 4)
        depth = np.load(folder / "depth_02" / "data" / f"{f:010d}.npy")
        X = np.c_[scan[:, :3].astype(np.float64), np.ones(len(scan))]
        a, b, w = M @ X.T
        col, row = np.round(a / w).astype(int), np.round(b / w).astype(int)
        ok = (w > 0) & (col >= 0) & (row >= 0) & (col < 416) & (row < 128)
        rel = np.abs(depth[row[ok], col[ok]] - w[ok]) / w[ok]
        assert ok.sum() > 10000  # 64 beams cover a good part of a 416×128 image
        assert np.median(rel) < 0.01 and (rel < 0.05).mean() > 0.9, (np.median(rel), (rel < 0.05).mean())


def test_true_depth_and_pose_explain_the_next_frame(synth_root):
    # Inverse-warp frame t+1 into frame t with the true depth of t and the true relative pose
    # (poses_02.txt, T_world_cam2), sampling with torch's grid_sample. Brightness constancy holds
    # (fixed Lambertian light), so the warp must match except at occlusions and moving cars; an
    # identity "warp" is far worse. This ties images, depth, poses and K together.
    folder = drive_dir(synth_root, 1)
    K, _ = intrinsics_from_calib(synth_root / DATE / "calib_cam_to_cam.txt")
    poses = np.loadtxt(folder / "poses_02.txt").reshape(-1, 3, 4)

    def T_world(i):
        T = np.eye(4)
        T[:3] = poses[i]
        return T

    img = [read_png(folder / "image_02" / "data" / f"{i:010d}.png") for i in (3, 4)]
    depth = np.load(folder / "depth_02" / "data" / "0000000003.npy").astype(np.float64)
    T_src_tgt = np.linalg.inv(T_world(4)) @ T_world(3)
    v, u = np.mgrid[0:128, 0:416].astype(np.float64)
    X = depth[..., None] * np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    Xs = X @ T_src_tgt[:3, :3].T + T_src_tgt[:3, 3]
    us, vs = K[0, 0] * Xs[..., 0] / Xs[..., 2] + K[0, 2], K[1, 1] * Xs[..., 1] / Xs[..., 2] + K[1, 2]
    valid = (depth > 0) & (Xs[..., 2] > 0.1) & (us >= 0) & (us <= 415) & (vs >= 0) & (vs <= 127)
    grid = torch.from_numpy(np.stack([2 * us / 415 - 1, 2 * vs / 127 - 1], -1)[None]).float()
    src = torch.from_numpy(img[1].transpose(2, 0, 1)[None].copy())
    warped = F.grid_sample(src, grid, mode="bilinear", padding_mode="zeros", align_corners=True)[0].numpy()
    err_warp = np.abs(warped.transpose(1, 2, 0) - img[0]).mean(-1)[valid]
    err_identity = np.abs(img[1] - img[0]).mean(-1)[valid]
    assert valid.mean() > 0.5
    assert np.median(err_warp) < 0.02 and err_warp.mean() < 0.5 * err_identity.mean(), (
        np.median(err_warp),
        err_warp.mean(),
        err_identity.mean(),
    )


def test_scene_has_moving_objects():
    scene = synth._make_scene(np.random.default_rng([0, 0]), length_m=100.0)
    lo0, _, _ = scene.boxes_at(0.0)
    lo1, _, _ = scene.boxes_at(1.0)
    moved = np.any(lo0 != lo1, axis=1)
    n_static = scene.lo.shape[0]
    assert not moved[:n_static].any() and moved[n_static:].all() and moved[n_static:].sum() >= 3


def _digest(root: Path) -> dict:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_deterministic_from_seed(tmp_path):
    kw = dict(num_drives=1, frames_per_drive=3, width=64, height=32)
    a = _digest(synth.synthesize(tmp_path / "a", seed=11, **kw))
    b = _digest(synth.synthesize(tmp_path / "b", seed=11, **kw))
    c = _digest(synth.synthesize(tmp_path / "c", seed=12, **kw))
    assert a == b  # every file byte for byte
    png = f"{DATE}/{DATE}_drive_0001_sync/image_02/data/0000000001.png"
    assert a[png] != c[png]
    with pytest.raises(ValueError, match="not empty"):
        synth.synthesize(tmp_path / "a", seed=11, **kw)


def test_loader_trains_on_it(synth_root):
    ds = KittiRawDataset(synth_root, synth_root / "train_files.txt", 128, 416)
    sides = [e.side for e in ds.entries]
    i_l, i_r = sides.index("l"), sides.index("r")
    sample_l, sample_r = ds[i_l], ds[i_r]
    np.testing.assert_allclose(sample_l["K"].numpy(), synth.rig_calibration(416, 128).K, rtol=1e-6)
    np.testing.assert_allclose(sample_r["K"].numpy(), sample_l["K"].numpy())
    # Same frame, other camera: a 0.53 m baseline changes the image but not the scene.
    assert ds.entries[i_l].frame == ds.entries[i_r].frame
    diff = (sample_l["img_tgt"] - sample_r["img_tgt"]).abs().mean().item()
    assert 0.01 < diff < 0.3
    # Loaded at another size, K scales with it.
    half = KittiRawDataset(synth_root, synth_root / "train_files.txt", 64, 208)
    np.testing.assert_allclose(half[0]["K"].numpy()[:2], sample_l["K"].numpy()[:2] / 2, rtol=1e-6)


def test_cli_run(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    synth.add_arguments(parser)
    args = parser.parse_args(
        ["--out", str(tmp_path / "s"), "--drives", "1", "--frames", "3", "--width", "32", "--height", "16"]
    )
    assert synth.run(args) == 0
    assert "wrote 3 images of 32x16" in capsys.readouterr().out
    assert synth.run(args) == 2  # not empty: refused, with a message
    assert "not empty" in capsys.readouterr().err
    bad = parser.parse_args(["--out", str(tmp_path / "t"), "--frames", "2"])
    assert synth.run(bad) == 2
    assert "frames_per_drive must be ≥ 3" in capsys.readouterr().err


def _mask(folder: Path, cam: int, f: int) -> np.ndarray:
    with Image.open(folder / f"moving_0{cam}" / "data" / f"{f:010d}.png") as img:
        assert img.mode.startswith("I;16"), img.mode  # 16-bit greyscale, lossless
        return np.asarray(img).astype(np.int64)


def test_moving_masks_layout_and_ids(synth_root, synth_kw):
    import json

    for d in (1, 2):
        folder = drive_dir(synth_root, d)
        doc = json.loads((folder / synth.MOVING_OBJECTS_FILE).read_text())
        ids = {o["id"] for o in doc["objects"]}
        assert ids == set(range(1, len(doc["objects"]) + 1))
        assert {o["kind"] for o in doc["objects"]} <= {"oncoming", "ahead"}
        for o in doc["objects"]:
            assert len(o["frames"]) == synth_kw["frames_per_drive"]
        for cam in (2, 3):
            for f in range(synth_kw["frames_per_drive"]):
                m = _mask(folder, cam, f)
                assert m.shape == (128, 416)
                assert set(np.unique(m)) <= ids | {0}
                # Some mover is in view on these drives (about 500 pixels a frame), never most of the image.
                assert 0 < (m > 0).sum() < 0.2 * m.size


def test_moving_masks_lie_on_the_objects_boxes(synth_root):
    # Independent of the renderer: project each mover's box (moving_objects.json: centre and size,
    # axis-aligned in the world) with poses_02.txt and K; every pixel of id k lies inside the
    # projected box of object k and its true depth between the box's nearest and farthest corner.
    import json

    folder = drive_dir(synth_root, 1)
    K, _ = intrinsics_from_calib(synth_root / DATE / "calib_cam_to_cam.txt")
    poses = np.loadtxt(folder / "poses_02.txt").reshape(-1, 3, 4)
    doc = json.loads((folder / synth.MOVING_OBJECTS_FILE).read_text())
    checked = 0
    for f in (0, 4, 7):
        R, c = poses[f][:, :3], poses[f][:, 3]
        m = _mask(folder, 2, f)
        depth = np.load(folder / "depth_02" / "data" / f"{f:010d}.npy")
        for o in doc["objects"]:
            rows, cols = np.nonzero(m == o["id"])
            if rows.size == 0:
                continue
            _, x, y, z = o["frames"][f][:4]
            half = np.asarray(o["size_m"]) / 2
            corners = np.array(
                [
                    [x + sx * half[0], y + sy * half[1], z + sz * half[2]]
                    for sx in (-1, 1)
                    for sy in (-1, 1)
                    for sz in (-1, 1)
                ]
            )
            cam = (corners - c) @ R  # X_c = Rᵀ (X_w − c)
            assert np.all(cam[:, 2] > 0.1)
            u = K[0, 0] * cam[:, 0] / cam[:, 2] + K[0, 2]
            v = K[1, 1] * cam[:, 1] / cam[:, 2] + K[1, 2]
            assert cols.min() >= u.min() - 1 and cols.max() <= u.max() + 1
            assert rows.min() >= v.min() - 1 and rows.max() <= v.max() + 1
            d = depth[rows, cols]
            assert d.min() >= cam[:, 2].min() - 1e-3 and d.max() <= cam[:, 2].max() + 1e-3
            checked += rows.size
    assert checked > 500


def test_moving_masks_and_velocities_explain_the_next_frame(synth_root):
    # Warp frame 5 into frame 3 with the true depth and camera poses, once rigidly and once moving
    # each masked pixel with its object's true displacement (moving_objects.json, frame 3 → 5).
    # Inside the objects (masks eroded by a pixel: no occlusion borders) the object's motion must
    # explain the image about as well as the rigid warp explains the static scene (within 1.5x:
    # resampling, and textures band-limited by distance), and clearly better
    # than the rigid warp explains the objects; that ties masks, ids and positions to the
    # rendered motion.
    import json

    from scipy.ndimage import binary_erosion

    folder = drive_dir(synth_root, 1)
    K, _ = intrinsics_from_calib(synth_root / DATE / "calib_cam_to_cam.txt")
    poses = np.loadtxt(folder / "poses_02.txt").reshape(-1, 3, 4)
    doc = json.loads((folder / synth.MOVING_OBJECTS_FILE).read_text())
    img = [read_png(folder / "image_02" / "data" / f"{i:010d}.png") for i in (3, 5)]
    depth = np.load(folder / "depth_02" / "data" / "0000000003.npy").astype(np.float64)
    ids = _mask(folder, 2, 3)
    v, u = np.mgrid[0:128, 0:416].astype(np.float64)
    X = depth[..., None] * np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    X_world = X @ poses[3][:, :3].T + poses[3][:, 3]
    shift = np.zeros_like(X_world)
    for o in doc["objects"]:
        shift[ids == o["id"]] = np.subtract(o["frames"][5][1:4], o["frames"][3][1:4])

    def warp_error(points_world):
        Xs = (points_world - poses[5][:, 3]) @ poses[5][:, :3]
        us, vs = K[0, 0] * Xs[..., 0] / Xs[..., 2] + K[0, 2], K[1, 1] * Xs[..., 1] / Xs[..., 2] + K[1, 2]
        valid = (depth > 0) & (Xs[..., 2] > 0.1) & (us >= 0) & (us <= 415) & (vs >= 0) & (vs <= 127)
        grid = torch.from_numpy(np.stack([2 * us / 415 - 1, 2 * vs / 127 - 1], -1)[None]).float()
        src = torch.from_numpy(img[1].transpose(2, 0, 1)[None].copy())
        warped = F.grid_sample(src, grid, mode="bilinear", padding_mode="zeros", align_corners=True)[0].numpy()
        return np.abs(warped.transpose(1, 2, 0) - img[0]).mean(-1), valid

    rigid, valid_r = warp_error(X_world)
    moved, valid_m = warp_error(X_world + shift)
    interior = np.zeros_like(ids, dtype=bool)
    for k in np.unique(ids[ids > 0]):
        interior |= binary_erosion(ids == k)
    on = interior & valid_r & valid_m
    off = (ids == 0) & valid_r
    assert on.sum() > 100
    static = np.median(rigid[off])
    assert np.median(moved[on]) < 1.5 * static, (np.median(moved[on]), static, np.median(rigid[on]))
    assert np.median(rigid[on]) > 2 * np.median(moved[on]), (np.median(rigid[on]), np.median(moved[on]))
    assert np.array_equal(moved[ids == 0], rigid[ids == 0])
