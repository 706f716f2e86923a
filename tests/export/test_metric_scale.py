"""``infer --camera-height`` and ``poses --camera-height`` (issue 30): depth and trajectories in metres
from the camera's height above the road.

The tiny checkpoint's depth net knows no road, so the depth net is replaced by a fake whose depth
is a known road plane: frame k is a uniform grey g_k, and its "net depth" is the road of a camera
1.65 m up in units where that height reads 1.65 · c_k, c_k = 1 + 4 g_k (a black frame is a wall
at constant depth: no ground). The clip scale must then be the median of 1 / c_k, exactly, and the
written files the relative files times it. The ground finder itself is tested on the synthetic
world's true depth in tests/geometry/test_ground.py.
"""

from __future__ import annotations

import json
import types

import numpy as np
import pytest
import torch
from PIL import Image

from sfmdepth import cli, predict
from sfmdepth import poses as poses_mod
from sfmdepth.data.image_io import read_rgb_uint8, resize_rgb_uint8, scale_intrinsics

H_M = 1.65
SIZE_WH = (128, 64)  # the frames; the tiny checkpoint's nets run at 64x32
NET_WH = (64, 32)
# Pixel intrinsics of the frames: the horizon (cy) at row 20 of 64 leaves 40 rows of road.
K_FRAMES = np.array([[80.0, 0.0, 63.5], [0.0, 80.0, 20.0], [0.0, 0.0, 1.0]])
# uint8 greys: after the resize a uniform frame stays uniform, so the fake reads g = value / 255.
GREYS = {"f0": 51, "f1": 102, "f2": 153, "wall": 0}


def units(grey: int) -> float:
    """c_k of the module docs."""
    return 1.0 + 4.0 * grey / 255.0


def road_or_wall(K_net: np.ndarray, mean_grey: float) -> np.ndarray:
    """The fake net's depth at the net's size: a road seen by a level camera, z = fy · h / (v − cy)
    (far rows and the sky at 80 units: a distant wall), or a wall at 7.5 for a black frame."""
    w, h = NET_WH
    if mean_grey < 0.05:
        return np.full((h, w), 7.5, np.float32)
    c = 1.0 + 4.0 * mean_grey
    v = np.arange(h, dtype=np.float64)[:, None] * np.ones((1, w))
    below = v - K_net[1, 2]
    z = np.where(below > 0, K_net[1, 1] * H_M * c / np.where(below > 0, below, 1.0), np.inf)
    return np.minimum(z, 80.0 * c).astype(np.float32)


@pytest.fixture
def road_net(monkeypatch):
    """Replace the depth net's forward pass (``depth_from_images``), where infer and poses look it up."""

    def install(K_frames: np.ndarray = K_FRAMES, frames_wh: tuple[int, int] = SIZE_WH) -> None:
        K_net = scale_intrinsics(K_frames, frames_wh, NET_WH)

        def depth_from_images(net, imgs):
            assert tuple(imgs.shape[-2:]) == (NET_WH[1], NET_WH[0])
            depth = [road_or_wall(K_net, float(img.mean())) for img in imgs]
            return torch.from_numpy(np.stack(depth))[:, None]

        monkeypatch.setattr(predict, "depth_from_images", depth_from_images)
        monkeypatch.setattr(poses_mod, "depth_from_images", depth_from_images)

    install()
    return install


def _frames(tmp_path, names=("f0", "f1", "f2", "wall"), folder="frames"):
    root = tmp_path / folder
    root.mkdir()
    for name in names:
        Image.fromarray(np.full((SIZE_WH[1], SIZE_WH[0], 3), GREYS[name], np.uint8)).save(root / f"{name}.png")
    return root


def _intrinsics(tmp_path):
    path = tmp_path / "cam.json"
    fx, fy, cx, cy = K_FRAMES[0, 0], K_FRAMES[1, 1], K_FRAMES[0, 2], K_FRAMES[1, 2]
    path.write_text(json.dumps({"fx": fx, "fy": fy, "cx": cx, "cy": cy}))
    return path


def _infer(*args):
    return cli.main(["infer", *map(str, args), "--device", "cpu"])


def test_infer_camera_height_per_clip_writes_metres_with_one_clip_scale(
    tmp_path, tiny_checkpoint, road_net, one_torch_thread
):
    frames, intr = _frames(tmp_path), _intrinsics(tmp_path)
    rel, out = tmp_path / "rel", tmp_path / "metric"
    assert _infer(frames, "--checkpoint", tiny_checkpoint, "--out", rel, "--format", "npy") == 0
    fmt = "npy,kitti,ply"
    args = (frames, "--checkpoint", tiny_checkpoint, "--out", out, "--format", fmt, "--intrinsics", intr)
    assert _infer(*args, "--camera-height", H_M, "--scale-per-clip") == 0

    doc = json.loads((out / "depth_scale.json").read_text())
    assert doc["scale"] == "camera-height" and doc["per"] == "clip" and doc["camera_height_m"] == H_M
    # Heights in the fake's units are 1.65 · c_k (float32 depth: 1e-5); the wall frame has none.
    for name in ("f0", "f1", "f2"):
        assert doc["heights"][name] == pytest.approx(H_M * units(GREYS[name]), rel=1e-5)
        assert doc["scales"][name] == pytest.approx(1 / units(GREYS[name]), rel=1e-5)
    assert doc["heights"]["wall"] is None and doc["ground_not_found"] == {"wall": "no ground pixels"}
    assert doc["frames_used"] == ["f0", "f1", "f2"]
    # c = 1.8, 2.6, 3.4: the median scale is 1 / 2.6; numpy's linear quartiles of the three scales
    # are the midpoints of neighbours, so the half-IQR is (1/1.8 − 1/3.4) / 4.
    clip = 1 / units(102)
    assert doc["clip_scale"] == pytest.approx(clip, rel=1e-5)
    assert doc["spread"] == pytest.approx((1 / 1.8 - 1 / 3.4) / 4 / clip, rel=1e-4)
    assert doc["measured_at"] == [NET_WH[1], NET_WH[0]] and doc["formats"] == fmt.split(",")

    # Every frame, the wall too, carries the one clip scale: the relative depth times it.
    for name in GREYS:
        metric = np.load(out / f"{name}_depth.npy")
        np.testing.assert_allclose(
            metric, np.load(rel / f"{name}_depth.npy") * np.float32(doc["clip_scale"]), rtol=1e-6
        )
    # The road of f1 (c = clip units) is then 1.65 m below the camera: z = fy · 1.65 / (v − cy') at
    # the frame's own K, with cy' = cy + 0.5: the net's row r is the frame's row 2r + 0.5
    # (align_corners=False) while K scales cy by 1/2 only (the project's convention), a half-pixel
    # shift. To 0.5 % on rows 44–59 (bilinear interpolation of the convex 1 / v: 0.15 %); the last
    # rows are clamped by the upsampling.
    rows = np.load(out / "f1_depth.npy")[44:60, 10:-10]
    v = np.arange(44, 60)[:, None]
    road = np.broadcast_to(K_FRAMES[1, 1] * H_M / (v - K_FRAMES[1, 2] - 0.5), rows.shape)
    np.testing.assert_allclose(rows, road, rtol=0.005)
    header = (out / "f1.ply").read_bytes().split(b"end_header")[0].decode()
    assert "metres, from the camera's height 1.65 m" in header


def test_infer_gives_each_frame_of_a_clip_its_road_and_a_hidden_road_the_nearest(
    tmp_path, tiny_checkpoint, road_net, one_torch_thread
):
    # Frame k's fake road reads 1.65 · c_k, so its own scale is 1 / c_k exactly; the wall (the
    # fourth frame, no ground) takes the nearest found frame's, f2's (the third). The clip's median
    # and spread are still recorded.
    frames, intr = _frames(tmp_path), _intrinsics(tmp_path)
    rel, out = tmp_path / "rel", tmp_path / "metric"
    assert _infer(frames, "--checkpoint", tiny_checkpoint, "--out", rel, "--format", "npy") == 0
    args = (frames, "--checkpoint", tiny_checkpoint, "--out", out, "--format", "npy", "--intrinsics", intr)
    assert _infer(*args, "--camera-height", H_M) == 0
    doc = json.loads((out / "depth_scale.json").read_text())
    assert doc["per"] == "frame" and doc["scale_from"] == {"wall": "f2"}
    assert doc["clip_scale"] == pytest.approx(1 / units(102), rel=1e-5)
    assert "each frame its own s_f" in doc["method"] and "a scale per frame" in doc["note"]
    expected = {"f0": 51, "f1": 102, "f2": 153, "wall": 153}
    for name, grey in expected.items():
        np.testing.assert_allclose(
            np.load(out / f"{name}_depth.npy"),
            np.load(rel / f"{name}_depth.npy") * np.float32(1 / units(grey)),
            rtol=2e-5,
        )
    # Two ways to scale a folder at once are refused, and either without --camera-height is named.
    assert (
        _infer(*args, "--camera-height", H_M, "--scale-per-clip", "--scale-per-image", "--overwrite") == cli.EXIT_ERROR
    )
    assert _infer(*args, "--scale-per-clip", "--overwrite") == cli.EXIT_ERROR


def test_infer_scale_per_image_and_the_python_keyword(tmp_path, tiny_checkpoint, road_net, one_torch_thread):
    # The keyword fit passes through: each image its own scale 1 / c_k, and a single image file is
    # always scaled by itself.
    frames, intr = _frames(tmp_path, ("f0", "f2")), _intrinsics(tmp_path)
    written = predict.infer(
        tiny_checkpoint, frames, tmp_path / "o", device="cpu", formats=("npy",), intrinsics=intr,
        camera_height=H_M, scale_per_image=True,
    )  # fmt: skip
    assert written[-1].name == "depth_scale.json"
    doc = json.loads(written[-1].read_text())
    assert doc["per"] == "image" and "clip_scale" not in doc
    assert doc["scales"] == pytest.approx({"f0": 1 / units(51), "f2": 1 / units(153)}, rel=1e-5)
    single = predict.infer(
        tiny_checkpoint, frames / "f2.png", tmp_path / "one", device="cpu", formats=("npy",), intrinsics=intr,
        camera_height=H_M,
    )  # fmt: skip
    one = json.loads(single[-1].read_text())
    assert one["per"] == "image" and one["scales"]["f2"] == pytest.approx(1 / units(153), rel=1e-5)
    np.testing.assert_allclose(np.load(single[0]), np.load(tmp_path / "o" / "f2_depth.npy"), rtol=1e-6)


def test_no_ground_is_refused_before_anything_is_written(tmp_path, tiny_checkpoint, road_net, capsys, one_torch_thread):
    intr = _intrinsics(tmp_path)
    walls = _frames(tmp_path, ("wall",), folder="walls")
    out = tmp_path / "o"
    rc = _infer(walls, "--checkpoint", tiny_checkpoint, "--out", out, "--intrinsics", intr, "--camera-height", H_M)
    assert rc == cli.EXIT_ERROR
    err = capsys.readouterr().err
    assert "ground was found in none of the 1 frames" in err and "wall: no ground pixels" in err
    assert not out.exists() or not list(out.iterdir())
    # Over an earlier run with --overwrite, the refusal leaves that run's files as they were.
    assert _infer(walls, "--checkpoint", tiny_checkpoint, "--out", out, "--format", "npy") == 0
    before = sorted(p.name for p in out.iterdir())
    rc = _infer(
        walls,
        "--checkpoint",
        tiny_checkpoint,
        "--out",
        out,
        "--intrinsics",
        intr,
        "--camera-height",
        H_M,
        "--overwrite",
    )
    assert rc == cli.EXIT_ERROR and sorted(p.name for p in out.iterdir()) == before
    # --scale-per-image: one image without ground refuses the folder, naming the image.
    mixed = _frames(tmp_path, ("f0", "wall"), folder="mixed")
    out2 = tmp_path / "o2"
    argv = (mixed, "--checkpoint", tiny_checkpoint, "--out", out2, "--intrinsics", intr, "--camera-height", H_M)
    assert _infer(*argv, "--scale-per-image") == cli.EXIT_ERROR
    assert "not found in 1 of 2 images" in capsys.readouterr().err
    assert not out2.exists()  # the folder the refused command made is removed again


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (("--camera-height", "1.65"), "--camera-height needs the camera's intrinsics"),
        (("--camera-height", "0", "--intrinsics", "{intr}"), "--camera-height must be a finite number"),
        (("--camera-height", "nan", "--intrinsics", "{intr}"), "--camera-height must be a finite number"),
        (("--camera-height", "1.65", "--depth-scale", "2", "--intrinsics", "{intr}"), "are 2 scales; give one"),
        (("--scale-per-image",), "give --camera-height"),
    ],
)
def test_bad_camera_height_options_are_named(tmp_path, tiny_checkpoint, capsys, extra, message):
    frames, intr = _frames(tmp_path, ("f0",)), _intrinsics(tmp_path)
    out = tmp_path / "o"
    extra = [e.format(intr=intr) for e in extra]
    assert _infer(frames, "--checkpoint", tiny_checkpoint, "--out", out, *extra) == cli.EXIT_ERROR
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_poses_camera_height_scales_the_translations_by_the_clip_scale(tmp_path, tiny_checkpoint, road_net):
    frames, intr = _frames(tmp_path, ("f0", "f1", "f2", "wall")), _intrinsics(tmp_path)
    base = ["poses", str(frames), "--checkpoint", str(tiny_checkpoint), "--device", "cpu"]
    assert cli.main([*base, "--out", str(tmp_path / "rel.txt")]) == 0
    argv = [*base, "--out", str(tmp_path / "m.txt"), "--camera-height", str(H_M), "--intrinsics", str(intr)]
    assert cli.main(argv) == 0
    rel = np.loadtxt(tmp_path / "rel.txt").reshape(-1, 3, 4)
    metric = np.loadtxt(tmp_path / "m.txt").reshape(-1, 3, 4)
    side = json.loads((tmp_path / "m.txt.json").read_text())
    clip = side["metric_scale"]["clip_scale"]
    # The same clip scale as infer's (the median of 1 / c_k over the frames with ground).
    assert clip == pytest.approx(1 / units(102), rel=1e-5)
    assert side["metric_scale"]["ground_not_found"] == {"wall": "no ground pixels"}
    assert side["scale"].startswith("translations in metres")
    # Four frames have two inner frames: too few for a direction of travel (at least 3 moving),
    # so each frame keeps its own plane, and the record says why.
    travel = side["metric_scale"]["travel"]
    assert travel["used"] is False and travel["reason"] == "2 frame(s) move (at least 3 needed)"
    assert not any(g["travel_in_plane"] for g in side["metric_scale"]["ground"].values())
    np.testing.assert_allclose(metric[:, :, :3], rel[:, :, :3], atol=1e-8)
    np.testing.assert_allclose(metric[:, :, 3], rel[:, :, 3] * clip, rtol=1e-6, atol=1e-12)
    # No ground anywhere: refused, nothing written.
    walls = _frames(tmp_path, ("wall",) * 1, folder="walls")
    for i in range(2):
        (walls / f"w{i}.png").write_bytes((walls / "wall.png").read_bytes())
    argv = [
        "poses",
        str(walls),
        "--checkpoint",
        str(tiny_checkpoint),
        "--device",
        "cpu",
        "--out",
        str(tmp_path / "w.txt"),
    ]
    assert cli.main([*argv, "--camera-height", str(H_M), "--intrinsics", str(intr)]) == cli.EXIT_ERROR
    assert not (tmp_path / "w.txt").exists()


def test_poses_camera_height_warns_when_the_pose_nets_two_estimates_disagree(
    tmp_path, tiny_checkpoint, road_net, monkeypatch, capsys
):
    # A fake pose net: the camera drives 1.5 units a frame straight ahead, but every triplet's t+1
    # output says 0.85 of that (its t-1 output is exact). The metres come from the road (the
    # depth), so the trajectory's length inherits the disagreement: recorded and warned about
    # (trajectory.step_agreement; the ratio 0.85 by construction).
    def fake_net(img_tgt, img_srcs):
        b = img_tgt.shape[0]
        vec = torch.tensor([[[0.0, 0.0, 1.5, 0.0, 0.0, 0.0], [0.0, 0.0, -1.5 * 0.85, 0.0, 0.0, 0.0]]] * b)
        return vec, None

    monkeypatch.setattr(
        poses_mod, "load_pose_model", lambda *a, **k: (fake_net, types.SimpleNamespace(height=32, width=64))
    )
    frames, intr = _frames(tmp_path, ("f0", "f1", "f2")), _intrinsics(tmp_path)
    for i, name in enumerate(("f0", "f1", "f2")):  # six frames: three pairs with both estimates
        (frames / f"g{i}.png").write_bytes((frames / f"{name}.png").read_bytes())
    argv = [
        "poses",
        str(frames),
        "--checkpoint",
        str(tiny_checkpoint),
        "--device",
        "cpu",
        "--out",
        str(tmp_path / "m.txt"),
    ]
    assert cli.main([*argv, "--camera-height", str(H_M), "--intrinsics", str(intr)]) == 0
    doc = json.loads((tmp_path / "m.txt.json").read_text())["step_agreement"]
    assert doc["length_ratio"] == pytest.approx(0.85, rel=1e-6) and doc["pairs"] == 3
    assert "15% shorter" in doc["warning"]
    assert "poses --camera-height: the pose net's two estimates" in capsys.readouterr().err


def test_poses_camera_height_planes_hold_the_trajectorys_direction_of_travel(
    tmp_path, tiny_checkpoint, road_net, monkeypatch
):
    # poses measures the direction of travel on the trajectory it writes and hands it to every
    # frame's road finder, as fit does (ground.travel_direction; its own tests are in
    # tests/geometry/test_ground.py). The tiny pose net's random motion gives no usable direction,
    # so the spy hands on a 5-degree pitch: then every plane holds it, which moves the heights of
    # the level fake road off 1.65 · c_k (a plane that is not the road's), so the scale follows it.
    from sfmdepth.geometry import ground

    frames = _frames(tmp_path, ("f0", "f1", "f2"))
    for k, grey in enumerate((60, 80, 110, 130)):
        Image.fromarray(np.full((SIZE_WH[1], SIZE_WH[0], 3), grey, np.uint8)).save(frames / f"g{k}.png")
    pitch = np.array([0.0, np.sin(np.radians(5.0)), np.cos(np.radians(5.0))])
    seen_traj, seen_travel = [], []
    real_travel, real_height = ground.travel_direction, ground.camera_height

    def travel_direction(traj):
        seen_traj.append(traj)
        real = real_travel(traj)
        return ground.Travel(pitch, "", real.frames_moving, 0.0, 5.0)

    def camera_height(depth, K, **kw):
        seen_travel.append(kw.get("travel_cam"))
        return real_height(depth, K, **kw)

    monkeypatch.setattr(ground, "travel_direction", travel_direction)
    monkeypatch.setattr(ground, "camera_height", camera_height)
    base = ["poses", str(frames), "--checkpoint", str(tiny_checkpoint), "--device", "cpu"]
    argv = [
        *base,
        "--out",
        str(tmp_path / "m.txt"),
        "--camera-height",
        str(H_M),
        "--intrinsics",
        str(_intrinsics(tmp_path)),
    ]
    assert cli.main(argv) == 0
    doc = json.loads((tmp_path / "m.txt.json").read_text())["metric_scale"]
    # The trajectory measured is the one written, before its scale (the direction is scale-free).
    written = np.loadtxt(tmp_path / "m.txt").reshape(-1, 3, 4)
    assert len(seen_traj) == 1 and len(seen_traj[0]) == 7
    np.testing.assert_allclose(seen_traj[0][:, :3, :3], written[:, :, :3], atol=1e-9)
    np.testing.assert_allclose(seen_traj[0][:, :3, 3] * doc["clip_scale"], written[:, :, 3], rtol=1e-6, atol=1e-12)
    assert len(seen_travel) == 7 and all(t is pitch for t in seen_travel)
    assert doc["travel"]["used"] is True and doc["travel"]["direction_cam"] == pytest.approx(pitch.tolist())
    assert all(g["travel_in_plane"] for g in doc["ground"].values())
    assert "perpendicular to the clip's direction of travel" in doc["method"]
    # The fake road is level, so a plane pitched 5 degrees off it measures another height.
    assert doc["heights"]["f1"] != pytest.approx(H_M * units(102), rel=1e-3)


def test_poses_of_a_kitti_split_take_the_drives_calibration(tmp_path, tiny_checkpoint, road_net, kitti_sample):
    # With --data/--split and no --intrinsics, the K is the drive's calib_cam_to_cam.txt (camera
    # 2 for side l): the fake road, built with that K, is found at exactly 1.65 · c.
    from sfmdepth.data.kitti import intrinsics_from_calib

    K, size = intrinsics_from_calib(kitti_sample / "2011_09_26" / "calib_cam_to_cam.txt", cam=2)
    road_net(K, size)
    split = tmp_path / "split.txt"
    split.write_text("".join(f"2011_09_26/2011_09_26_drive_0013_sync {i} l\n" for i in range(3)))
    out = tmp_path / "t.txt"
    argv = ["poses", "--data", str(kitti_sample), "--split", str(split), "--checkpoint", str(tiny_checkpoint)]
    assert cli.main([*argv, "--device", "cpu", "--out", str(out), "--camera-height", str(H_M)]) == 0
    doc = json.loads((tmp_path / "t.txt.json").read_text())["metric_scale"]
    assert doc["frames_used"] == ["0000000000", "0000000001", "0000000002"]
    for name, h in doc["heights"].items():
        # The real frame's mean grey at the net's size sets c (the fake reads it there).
        img, _ = read_rgb_uint8(
            kitti_sample / "2011_09_26" / "2011_09_26_drive_0013_sync" / "image_02" / "data" / f"{name}.png"
        )
        grey = float((resize_rgb_uint8(img, NET_WH[1], NET_WH[0]).astype(np.float32) / 255.0).mean())
        assert h == pytest.approx(H_M * (1 + 4 * grey), rel=1e-4)


def _fit_of_height(height: float):
    from sfmdepth.geometry.ground import GroundFit

    return GroundFit(True, "", height, np.array([0.0, -1.0, 0.0]), 0.0, 100, 200, 0.5, 1)


@pytest.mark.parametrize(
    ("heights", "uncertain"),
    [
        # 1.65 / h: 1.00, 0.98, 1.02, 0.99, 1.01 -> quartiles 0.99 and 1.01, spread 1 %: agreed.
        ([1.65, 1.65 / 0.98, 1.65 / 1.02, 1.65 / 0.99, 1.65 / 1.01], False),
        # Scales 1, 1, 2, 3, 3 (a hidden road halves or thirds the height in some frames): quartiles
        # 1 and 3, median 2, spread (3 - 1) / 2 / 2 = 50 % > 10 %: named as uncertain.
        ([1.65, 1.65, 1.65 / 2, 1.65 / 3, 1.65 / 3], True),
    ],
)
def test_a_clip_scale_whose_frames_disagree_is_named_uncertain(heights, uncertain, capsys):
    from sfmdepth.metric_scale import UNCERTAIN_SPREAD, metric_scale_doc

    fits = {f"f{i}": _fit_of_height(h) for i, h in enumerate(heights)}
    factors, doc, note = metric_scale_doc(fits, H_M, "clip", (32, 64))
    assert (doc["spread"] > UNCERTAIN_SPREAD) == uncertain
    assert ("warning" in doc) == uncertain
    assert ("uncertain" in note) == uncertain
    err = capsys.readouterr().err
    assert ("warning: --camera-height" in err) == uncertain
    if uncertain:
        assert "50 %" in doc["warning"] and "--speed-from" in doc["warning"]
    # The scale is still the median, warned about or not (the files carry it).
    assert factors["f0"] == pytest.approx(float(np.median([H_M / h for h in heights])))
    # Per frame each frame carries its own scale, so frames that disagree are no warning: their
    # spread is recorded, and each factor is the frame's 1.65 / h.
    spread = doc["spread"]
    factors, doc, note = metric_scale_doc(fits, H_M, "frame", (32, 64))
    assert "warning" not in doc and "uncertain" not in note and doc["spread"] == spread
    assert "warning" not in capsys.readouterr().err
    assert factors == pytest.approx({f"f{i}": H_M / h for i, h in enumerate(heights)})
