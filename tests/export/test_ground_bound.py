"""``infer --ground-bound`` (fit's default, issue 29): no depth beyond the road plane along a
pixel's ray.

The tiny checkpoint's depth net knows no road, so its forward pass is replaced by a fake whose
depth is a known road (a level camera 1.65 units above it, the horizon at the frames' row 20 of
64) with a "car" in the lower centre put 50 times too far — the failure of a self-supervised net on
a car that moves with the camera — and, for a black frame, a wall (no ground). The expected depth
comes from the pinhole formula, independent of the ground finder (tested in
tests/geometry/test_ground.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image

from sfmdepth import cli, predict
from sfmdepth.data.image_io import scale_intrinsics

H = 1.65
SIZE_WH, NET_WH = (128, 64), (64, 32)  # the frames; the tiny checkpoint's nets run at 64x32
K_FRAMES = np.array([[80.0, 0.0, 63.5], [0.0, 80.0, 20.0], [0.0, 0.0, 1.0]])
CAR_ROWS, CAR_COLS = slice(20, 27), slice(26, 38)  # at the net's size, below its horizon (row 10)


def road(K_net: np.ndarray) -> np.ndarray:
    """z = fy · H / (v − cy) below the horizon; the sky and the far rows a wall at 80."""
    w, h = NET_WH
    v = np.arange(h, dtype=np.float64)[:, None] * np.ones((1, w))
    below = v - K_net[1, 2]
    z = np.where(below > 0, K_net[1, 1] * H / np.where(below > 0, below, 1.0), np.inf)
    return np.minimum(z, 80.0).astype(np.float32)


@pytest.fixture
def car_net(monkeypatch):
    K_net = scale_intrinsics(K_FRAMES, SIZE_WH, NET_WH)

    def depth_from_images(net, imgs):
        out = []
        for img in imgs:
            if float(img.mean()) < 0.05:
                out.append(np.full((NET_WH[1], NET_WH[0]), 7.5, np.float32))
            else:
                d = road(K_net)
                d[CAR_ROWS, CAR_COLS] *= 50.0
                out.append(d)
        return torch.from_numpy(np.stack(out))[:, None]

    monkeypatch.setattr(predict, "depth_from_images", depth_from_images)
    return K_net


def _inputs(tmp_path):
    frames = tmp_path / "frames"
    frames.mkdir()
    for name, grey in (("f0", 120), ("wall", 0)):
        Image.fromarray(np.full((SIZE_WH[1], SIZE_WH[0], 3), grey, np.uint8)).save(frames / f"{name}.png")
    intr = tmp_path / "cam.json"
    intr.write_text(json.dumps({"fx": 80.0, "fy": 80.0, "cx": 63.5, "cy": 20.0}))
    return frames, intr


def test_the_bound_brings_the_far_car_onto_the_road_and_names_frames_without_ground(
    tmp_path, tiny_checkpoint, car_net, one_torch_thread
):
    frames, intr = _inputs(tmp_path)
    raw, out = tmp_path / "raw", tmp_path / "bound"
    base = [str(frames), "--checkpoint", str(tiny_checkpoint), "--format", "npy", "--device", "cpu"]
    assert cli.main(["infer", *base, "--out", str(raw)]) == 0
    assert cli.main(["infer", *base, "--out", str(out), "--ground-bound", "--intrinsics", str(intr)]) == 0
    # At the net's size the bounded car is the road behind it: the bounded map is the plain road
    # (1e-4: the plane fitted to the float32 road), upsampled as infer upsamples every map.
    expected = predict.torch.nn.functional.interpolate(
        torch.from_numpy(road(car_net))[None, None], size=SIZE_WH[::-1], mode="bilinear", align_corners=False
    )[0, 0].numpy()
    np.testing.assert_allclose(np.load(out / "f0_depth.npy"), expected, rtol=1e-4)
    assert np.load(raw / "f0_depth.npy")[45, 64] > 10 * expected[45, 64]  # the raw car was far
    # The wall frame shows no ground of its own: in a clip it takes the plane of the nearest frame
    # that does (the camera's mount puts the road in the same place), so its lower rows, nearer
    # than 7.5 on that road, come down onto it; it is named, with the frame it took the plane from.
    wall = np.minimum(7.5, road(car_net))
    expected_wall = predict.torch.nn.functional.interpolate(
        torch.from_numpy(wall)[None, None], size=SIZE_WH[::-1], mode="bilinear", align_corners=False
    )[0, 0].numpy()
    np.testing.assert_allclose(np.load(out / "wall_depth.npy"), expected_wall, rtol=1e-4)
    doc = json.loads((out / "depth_scale.json").read_text())
    assert doc["scale"] == "relative"
    bound = doc["ground_bound"]
    assert bound["frames_without_ground"] == {"wall": "no ground pixels"}
    assert bound["plane_from"] == {"wall": "f0"} and bound["frames_not_bounded"] == []
    # Far beyond (> 1.1 x the road): the car's 7 x 12 pixels of the 64 x 32 map (every pixel has
    # depth); for the wall, its rows where 7.5 > 1.1 x the road (to the plane fit's 1e-4).
    assert bound["beyond_share"]["f0"] == round(7 * 12 / (64 * 32), 4)
    assert bound["beyond_share"]["wall"] == pytest.approx(float((7.5 > 1.1 * road(car_net)).mean()), abs=2e-3)
    # A single image is its own clip: without ground it is written as the net gives it.
    single = tmp_path / "single"
    argv = ["infer", str(frames / "wall.png"), *base[1:], "--out", str(single), "--ground-bound", "--intrinsics"]
    assert cli.main([*argv, str(intr)]) == 0
    np.testing.assert_array_equal(np.load(single / "wall_depth.npy"), np.load(raw / "wall_depth.npy"))
    assert json.loads((single / "depth_scale.json").read_text())["ground_bound"]["frames_not_bounded"] == ["wall"]


def test_the_bound_with_camera_height_keeps_the_scale_of_the_unbounded_road(
    tmp_path, tiny_checkpoint, car_net, one_torch_thread
):
    # The scale comes from the road plane, which the car does not move: 1.65 m over 1.65 units,
    # scale 1; the car's pixels are then the road in metres.
    frames, intr = _inputs(tmp_path)
    out = tmp_path / "metric"
    argv = ["infer", str(frames), "--checkpoint", str(tiny_checkpoint), "--out", str(out), "--format", "npy"]
    assert cli.main([*argv, "--intrinsics", str(intr), "--camera-height", str(H), "--ground-bound"]) == 0
    doc = json.loads((out / "depth_scale.json").read_text())
    assert doc["clip_scale"] == pytest.approx(1.0, rel=1e-5)
    assert doc["ground_bound"]["plane_from"] == {"wall": "f0"}
    assert np.load(out / "f0_depth.npy")[45, 64] < 1.01 * np.load(out / "f0_depth.npy")[45, 20]


def test_the_bound_needs_the_intrinsics(tmp_path, tiny_checkpoint, capsys):
    frames, _ = _inputs(tmp_path)
    argv = ["infer", str(frames), "--checkpoint", str(tiny_checkpoint), "--out", str(tmp_path / "o"), "--ground-bound"]
    assert cli.main(argv) == cli.EXIT_ERROR
    assert "--ground-bound needs the camera's intrinsics" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
