"""``sfmdepth infer`` output formats (issue: standard depth files): KITTI 16-bit PNGs, point clouds,
scale options, video frame selection. The checks are independent of the writers: kitti-eval's own
PNG reader, a pinhole formula written out here, a PLY parser written out here, and the synthetic
world's LiDAR."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from sfmdepth import cli
from sfmdepth.depth_formats import KITTI_DEPTH_MAX, kitti_depth_png_values, point_cloud, save_kitti_depth_png, save_ply

PLY_VERTEX = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")])


def read_ply(path):
    """(header lines, vertices) of a binary little-endian PLY with x y z float + r g b uchar."""
    blob = path.read_bytes()
    end = blob.index(b"end_header\n") + len(b"end_header\n")
    header = blob[:end].decode("ascii").splitlines()
    assert header[:2] == ["ply", "format binary_little_endian 1.0"]
    props = [line.split()[1:] for line in header if line.startswith("property")]
    assert props == [
        ["float", "x"],
        ["float", "y"],
        ["float", "z"],
        ["uchar", "red"],
        ["uchar", "green"],
        ["uchar", "blue"],
    ]
    n = int(next(line for line in header if line.startswith("element vertex")).split()[2])
    vertices = np.frombuffer(blob[end:], dtype=PLY_VERTEX)
    assert vertices.shape == (n,), "the body must hold exactly the announced vertices"
    return header, vertices


def test_kitti_png_round_trips_through_kitti_evals_reader(tmp_path):
    # KITTI's format: value = round(d * 256) in a uint16, 0 = no depth. kitti-eval's reader
    # (warpcore.kitti.gt_depth_from_png, the one the evaluation uses) must read back d to within
    # half a step (1/512 m); no depth (0, negative, NaN, inf) reads as 0; beyond 65535/256 m clips.
    import warpcore.kitti

    rng = np.random.default_rng(3)
    depth = rng.uniform(0.5, 80.0, size=(20, 30)).astype(np.float32)
    depth[0, :4] = [0.0, -1.0, np.nan, np.inf]
    depth[1, 0] = 300.0  # beyond the format's range
    depth[1, 1] = 1e-4  # positive but below one step: kept as the smallest depth, not "none"
    path = save_kitti_depth_png(tmp_path / "d.png", depth)
    raw = np.asarray(Image.open(path))
    assert raw.dtype == np.uint16 or np.asarray(Image.open(path).convert("I")).max() == KITTI_DEPTH_MAX
    back = warpcore.kitti.gt_depth_from_png(path)
    assert back.shape == depth.shape
    np.testing.assert_array_equal(back[0, :4], 0.0)
    assert back[1, 0] == pytest.approx(KITTI_DEPTH_MAX / 256.0)
    assert back[1, 1] == pytest.approx(1 / 256.0)
    normal = np.ones_like(depth, dtype=bool)
    normal[0, :4] = normal[1, :2] = False
    assert np.max(np.abs(back[normal] - depth[normal])) <= 1 / 512 + 1e-6
    np.testing.assert_array_equal(kitti_depth_png_values(depth)[normal], np.rint(depth[normal] * 256).astype(np.uint16))


def test_ply_of_true_synthetic_depth_lands_on_the_worlds_points(tmp_path):
    # A synthetic frame's true depth, back-projected with the intrinsics of its calibration file,
    # must give (1) the pinhole points x = (u - cx) z / fx, y = (v - cy) z / fy written out here,
    # and (2) the 3-D points the synthetic LiDAR hit. kitti-eval projects them into the image with
    # their camera-frame z (gt_depth="camera") at col = round(u) - 1, row = round(v) - 1: the
    # protocol's one-pixel shift (specs/kitti-eval.md §4, step 7), so the scan point stored at
    # (row, col) belongs to the cloud's pixel (row + 1, col + 1). There the depths agree up to the
    # rounding of a scan point to a pixel centre: median relative difference well below 1 %
    # (measured 0.45 %; without the shift it is 2.6 %, the road's depth change over one row).
    import warpcore.kitti

    from sfmdepth.data.kitti import intrinsics_from_calib
    from sfmdepth.data.synth import synthesize
    from sfmdepth.data.footage import intrinsics_for

    root = synthesize(tmp_path / "kitti", seed=4, num_drives=1, frames_per_drive=3, width=208, height=64)
    drive = next(root.glob("*/*_sync"))
    depth = np.load(drive / "depth_02" / "data" / "0000000001.npy").astype(np.float32)
    rgb = np.asarray(Image.open(drive / "image_02" / "data" / "0000000001.png").convert("RGB")).transpose(2, 0, 1)
    h, w = depth.shape
    calib = drive.parent / "calib_cam_to_cam.txt"
    K = intrinsics_for(calib, (w, h), camera=2)
    K_file, size = intrinsics_from_calib(calib, cam=2)
    assert size == (w, h)
    np.testing.assert_allclose(K, K_file)

    points, colours = point_cloud(depth, K, rgb)
    path = save_ply(tmp_path / "f.ply", points, colours, comments=("scale: true depth",))
    header, v = read_ply(path)
    assert "comment scale: true depth" in header
    valid = (np.isfinite(depth) & (depth > 0)).reshape(-1)
    assert v.shape[0] == valid.sum()
    u, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    z = depth.astype(np.float64).reshape(-1)[valid]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    np.testing.assert_allclose(v["z"], z, rtol=1e-6)
    np.testing.assert_allclose(v["x"], (u.reshape(-1)[valid] - cx) * z / fx, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(v["y"], (vv.reshape(-1)[valid] - cy) * z / fy, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(np.stack([v["r"], v["g"], v["b"]], 1), rgb.reshape(3, -1).T[valid])

    lidar = warpcore.kitti.gt_depth_from_velodyne(
        drive / "velodyne_points" / "data" / "0000000001.bin", drive.parent, cam=2, gt_depth="camera"
    )
    cloud_z = np.full(h * w, np.nan)
    cloud_z[valid] = v["z"]
    cloud_z = cloud_z.reshape(h, w)[1:, 1:]
    scan = lidar[:-1, :-1]
    hit = (scan > 0) & np.isfinite(cloud_z)
    assert hit.sum() > 100
    rel = np.abs(cloud_z[hit] - scan[hit]) / scan[hit]
    assert np.median(rel) < 0.01, np.median(rel)


def _frames(tmp_path, n=4, size=(40, 70)):
    rng = np.random.default_rng(0)
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(n):
        Image.fromarray((rng.random((*size, 3)) * 255).astype(np.uint8)).save(folder / f"f{i}.png")
    return folder


def _infer(*args):
    return cli.main(["infer", *map(str, args), "--device", "cpu"])


def test_infer_writes_every_format_and_says_the_scale(tmp_path, tiny_checkpoint):
    folder = _frames(tmp_path, n=2)
    intr = tmp_path / "cam.json"
    intr.write_text(json.dumps({"fx": 50.0, "fy": 52.0, "cx": 34.5, "cy": 19.5}))
    out = tmp_path / "out"
    rc = _infer(
        folder, "--checkpoint", tiny_checkpoint, "--out", out, "--format", "disp,npy,kitti,ply", "--intrinsics", intr
    )
    assert rc == 0
    for name in ("f0", "f1"):
        depth = np.load(out / f"{name}_depth.npy")
        assert depth.shape == (40, 70)
        # The KITTI PNG and the point cloud carry the same depth as the .npy.
        import warpcore.kitti

        np.testing.assert_allclose(
            warpcore.kitti.gt_depth_from_png(out / f"{name}_depth.png"), depth, atol=1 / 512 + 1e-6
        )
        header, v = read_ply(out / f"{name}.ply")
        assert v.shape[0] == 40 * 70
        assert any("relative" in line for line in header), header
        np.testing.assert_allclose(v["z"], depth.reshape(-1), rtol=1e-6)
        assert v["x"][0] == pytest.approx((0 - 34.5) * depth[0, 0] / 50.0, rel=1e-5)
    scale = json.loads((out / "depth_scale.json").read_text())
    assert scale["scale"] == "relative" and scale["formats"] == ["disp", "npy", "kitti", "ply"]

    # --depth-scale multiplies; the file says so.
    out2 = tmp_path / "out2"
    assert _infer(folder, "--checkpoint", tiny_checkpoint, "--out", out2, "--format", "npy", "--depth-scale", 2.5) == 0
    np.testing.assert_allclose(np.load(out2 / "f0_depth.npy"), 2.5 * np.load(out / "f0_depth.npy"), rtol=1e-6)
    assert json.loads((out2 / "depth_scale.json").read_text())["depth_scale"] == 2.5
    assert not list(out2.glob("*.png")), "only the chosen format is written"

    # --scale-from-gt: each frame's median matches its ground truth's median (KITTI PNG).
    gt = tmp_path / "gt"
    gt.mkdir()
    truth = np.full((40, 70), 12.0, np.float32)
    truth[:10] = 0.0  # no ground truth in the top rows
    save_kitti_depth_png(gt / "f0.png", truth)
    save_kitti_depth_png(gt / "f1.png", truth * 2)
    out3 = tmp_path / "out3"
    assert _infer(folder, "--checkpoint", tiny_checkpoint, "--out", out3, "--format", "npy", "--scale-from-gt", gt) == 0
    for name, median in (("f0", 12.0), ("f1", 24.0)):
        d = np.load(out3 / f"{name}_depth.npy")
        assert np.median(d[10:]) == pytest.approx(median, rel=1e-5)
    doc = json.loads((out3 / "depth_scale.json").read_text())
    assert doc["scale"] == "median-gt" and set(doc["frames"]) == {"f0", "f1"}


def test_intrinsics_from_a_kitti_calibration_are_scaled_to_the_input(tmp_path, tiny_checkpoint, kitti_sample):
    # A real KITTI calibration (1242x375) used for a 621x188 input: fx, cx scale by 1/2, fy, cy by 188/375.
    from sfmdepth.data.kitti import intrinsics_from_calib
    from sfmdepth.data.footage import intrinsics_for

    calib = kitti_sample / "2011_09_26" / "calib_cam_to_cam.txt"
    K, (w0, h0) = intrinsics_from_calib(calib, cam=2)
    K_small = intrinsics_for(calib, (621, 188), camera=2)
    assert K_small[0, 0] == pytest.approx(K[0, 0] * 621 / w0)
    assert K_small[1, 2] == pytest.approx(K[1, 2] * 188 / h0)
    src = kitti_sample / "2011_09_26" / "2011_09_26_drive_0013_sync" / "image_02" / "data" / "0000000005.png"
    img = Image.open(src).convert("RGB").resize((621, 188))
    img.save(tmp_path / "frame.png")
    out = tmp_path / "o"
    rc = _infer(
        tmp_path / "frame.png", "--checkpoint", tiny_checkpoint, "--out", out, "--format", "ply", "--intrinsics", calib
    )
    assert rc == 0
    _, v = read_ply(out / "frame.ply")
    assert v.shape[0] == 621 * 188


def test_ply_without_intrinsics_and_bad_scale_options_are_refused(tmp_path, tiny_checkpoint, capsys):
    folder = _frames(tmp_path, n=1)
    out = tmp_path / "o"
    assert _infer(folder, "--checkpoint", tiny_checkpoint, "--out", out, "--format", "ply") == cli.EXIT_ERROR
    assert "--intrinsics" in capsys.readouterr().err
    assert _infer(folder, "--checkpoint", tiny_checkpoint, "--out", out, "--format", "exr") == cli.EXIT_ERROR
    assert "exr" in capsys.readouterr().err
    assert _infer(folder, "--checkpoint", tiny_checkpoint, "--out", out, "--depth-scale", "-1") == cli.EXIT_ERROR
    assert "--depth-scale" in capsys.readouterr().err
    assert _infer(folder, "--checkpoint", tiny_checkpoint, "--out", out, "--scale-from-gt", tmp_path) == cli.EXIT_ERROR
    assert "no ground truth" in capsys.readouterr().err
    assert not (out / "depth_scale.json").exists()


def test_video_every_and_max_frames_keep_the_frames_in_order(tmp_path, tiny_checkpoint):
    import imageio.v3 as iio

    rng = np.random.default_rng(1)
    video = tmp_path / "clip.gif"
    iio.imwrite(video, (rng.random((7, 32, 48, 3)) * 255).astype(np.uint8), duration=100, loop=0)
    out = tmp_path / "o"
    rc = _infer(
        video, "--checkpoint", tiny_checkpoint, "--out", out, "--format", "npy", "--every", 2, "--max-frames", 3
    )
    assert rc == 0
    # Frames 0, 2, 4 (every 2nd, at most 3), named by their index in the video.
    assert sorted(p.name for p in out.glob("*.npy")) == [f"frame_{i:06d}_depth.npy" for i in (0, 2, 4)]


def test_predict_monodepth2_stack_is_the_disparity_of_the_folder_and_evaluates(tmp_path, tiny_checkpoint, kitti_sample):
    # monodepth2's evaluate_depth.py --ext_disp_to_eval loads one (N, H, W) array of disparities
    # and takes depth = 1 / disp: the stack must be 1 / the per-line depth maps, in split order,
    # and kitti-eval (which reads the same file with --pred) must score all N frames.
    import warpcore.kitti

    split = tmp_path / "split.txt"
    split.write_text(
        "2011_09_26/2011_09_26_drive_0013_sync 0000000005 l\n2011_09_26/2011_09_26_drive_0013_sync 0000000010 l\n"
    )
    folder = tmp_path / "pred"
    stack = tmp_path / "pred_disps.npy"
    base = ["predict", "--checkpoint", tiny_checkpoint, "--data", kitti_sample, "--split", split, "--device", "cpu"]
    assert cli.main([*map(str, base), "--out", str(folder)]) == 0
    assert cli.main([*map(str, base), "--out", str(stack), "--format", "monodepth2"]) == 0
    disps = np.load(stack)
    assert disps.dtype == np.float32 and disps.ndim == 3 and disps.shape[0] == 2
    for i in range(2):
        np.testing.assert_array_equal(disps[i], np.float32(1.0) / np.load(folder / f"{i:06d}.npy"))
    report = warpcore.kitti.evaluate(stack, kitti_sample, split=split, pred_kind="disp")
    assert report["n_frames"] == 2


def test_predict_monodepth2_needs_a_npy_file(tmp_path, tiny_checkpoint, kitti_sample, capsys):
    split = tmp_path / "split.txt"
    split.write_text("2011_09_26/2011_09_26_drive_0013_sync 0000000005 l\n")
    argv = ["predict", "--checkpoint", tiny_checkpoint, "--data", kitti_sample, "--split", split, "--device", "cpu"]
    rc = cli.main([*map(str, argv), "--out", str(tmp_path / "pred_dir"), "--format", "monodepth2"])
    assert rc == cli.EXIT_ERROR
    assert "one .npy file" in capsys.readouterr().err
    assert not (tmp_path / "pred_dir").exists()


# imageio-ffmpeg leaves its pipes to the ffmpeg process unclosed when ffmpeg refuses the file at
# open (inside the library, before a reader exists to close): a ResourceWarning at garbage
# collection, harmless for a CLI that exits, not ours to fix here.
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_undecodable_video_and_wrong_checkpoint_are_named_errors(tmp_path, tiny_checkpoint, capsys):
    # A file that claims to be a video but holds no decodable frame, and a checkpoint that is not
    # one: each is refused by name with a non-zero exit, and nothing is left that looks like output.
    broken = tmp_path / "broken.mp4"
    broken.write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(range(256)) * 4)
    out = tmp_path / "o"
    assert _infer(broken, "--checkpoint", tiny_checkpoint, "--out", out, "--format", "npy,kitti") == cli.EXIT_ERROR
    err = capsys.readouterr().err
    assert "cannot read video" in err and "broken.mp4" in err
    assert not out.exists() or not list(out.glob("*"))
    frames = _frames(tmp_path, n=1)
    fake = tmp_path / "fake.pt"
    fake.write_bytes(b"not a checkpoint at all")
    out2 = tmp_path / "o2"
    assert _infer(frames, "--checkpoint", fake, "--out", out2) == cli.EXIT_ERROR
    assert "fake.pt" in capsys.readouterr().err
    assert not out2.exists() or not list(out2.glob("*"))
