"""The video-folder loader (frames folder, video file, intrinsics JSON) and the Cityscapes
sequence loader (bottom-25 % crop, K adjusted), on small data written by the tests."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sfmdepth.data import CityscapesSequenceDataset, DataError, VideoFolderDataset
from sfmdepth.data.image_io import resize_rgb_uint8

W0, H0 = 96, 64


def frames(n: int, seed: int = 0) -> list:
    """Smooth random colour frames (H0, W0, 3) uint8, each different."""
    rng = np.random.default_rng(seed)
    small = rng.uniform(0, 255, size=(n, H0 // 8, W0 // 8, 3))
    return [np.asarray(Image.fromarray(s.astype(np.uint8)).resize((W0, H0), Image.Resampling.BICUBIC)) for s in small]


def write_frames(folder: Path, imgs, pattern="f{}.png") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i, img in enumerate(imgs):
        Image.fromarray(img).save(folder / pattern.format(i))
    return folder


def write_json(path: Path, data) -> Path:
    path.write_text(json.dumps(data))
    return path


def test_frames_folder_natural_order_and_K(tmp_path):
    imgs = frames(12)
    folder = write_frames(tmp_path / "frames", imgs)  # f0 … f11: f10 must come after f9
    K_json = write_json(tmp_path / "k.json", {"fx": 80.0, "fy": 70.0, "cx": 47.5, "cy": 31.5})
    ds = VideoFolderDataset(folder, K_json, 32, 48)
    assert len(ds) == 10  # triplets (0,1,2) … (9,10,11)
    s = ds[9]
    # Target frame 10, sources 9 and 11, each resized by the shared resizer.
    for got, i in [(s["img_tgt"], 10), (s["img_srcs"][0], 9), (s["img_srcs"][1], 11)]:
        ref = resize_rgb_uint8(np.ascontiguousarray(imgs[i].transpose(2, 0, 1)), 32, 48).astype(np.float32) / 255
        np.testing.assert_array_equal(got.numpy(), ref)
    # Pixel intrinsics of the 96×64 frames, halved for 48×32 (fx·W/W0, fy·H/H0).
    np.testing.assert_allclose(s["K"].numpy(), [[40, 0, 23.75], [0, 35, 15.75], [0, 0, 1]], rtol=1e-6)


@pytest.mark.parametrize(
    "data",
    [
        {"fx": 80.0 / 96, "fy": 70.0 / 64, "cx": 47.5 / 96, "cy": 31.5 / 64, "normalized": True},
        [[80.0 / 96, 0, 47.5 / 96], [0, 70.0 / 64, 31.5 / 64], [0, 0, 1]],  # manydepth's 3×3 form
        {"fx": 160.0, "fy": 140.0, "cx": 95.0, "cy": 63.0, "width": 192, "height": 128},  # pixels of 2×
    ],
)
def test_intrinsics_json_forms_agree(tmp_path, data):
    # The same camera written three other ways gives the K of the pixel form above.
    folder = write_frames(tmp_path / "frames", frames(3))
    ds = VideoFolderDataset(folder, write_json(tmp_path / "k.json", data), 32, 48)
    np.testing.assert_allclose(ds[0]["K"].numpy(), [[40, 0, 23.75], [0, 35, 15.75], [0, 0, 1]], rtol=1e-6)


def test_video_file(tmp_path):
    import imageio.v3 as iio

    imgs = frames(8, seed=1)
    video = tmp_path / "clip.mp4"
    iio.imwrite(video, np.stack(imgs), plugin="FFMPEG", fps=10, codec="libx264", macro_block_size=16, quality=10)
    K_json = write_json(tmp_path / "k.json", {"fx": 80.0, "fy": 70.0, "cx": 47.5, "cy": 31.5})
    ds = VideoFolderDataset(video, K_json, 32, 48)
    assert len(ds) == 6
    # Lossy H.264: frame 3 decodes close to what was written (mean error of a few grey levels),
    # and much closer to it than to its neighbours.
    ref = [resize_rgb_uint8(np.ascontiguousarray(i.transpose(2, 0, 1)), 32, 48).astype(np.float32) / 255 for i in imgs]
    got = ds[2]["img_tgt"].numpy()
    err = np.abs(got - ref[3]).mean()
    assert err < 0.03 and err < 0.5 * np.abs(got - ref[2]).mean()


def test_folder_bad_data(tmp_path):
    K_json = write_json(tmp_path / "k.json", {"fx": 80.0, "fy": 70.0, "cx": 47.5, "cy": 31.5})
    two = write_frames(tmp_path / "two", frames(2))
    with pytest.raises(DataError, match="has 2 image files, a triplet needs 3"):
        VideoFolderDataset(two, K_json, 32, 48)
    with pytest.raises(DataError, match="not found"):
        VideoFolderDataset(tmp_path / "nothing", K_json, 32, 48)
    folder = write_frames(tmp_path / "frames", frames(4))
    with pytest.raises(DataError, match=r"k2\.json lacks cy"):
        VideoFolderDataset(folder, write_json(tmp_path / "k2.json", {"fx": 1, "fy": 1, "cx": 1}), 32, 48)
    with pytest.raises(DataError, match=r"k3\.json: fx must be a finite number > 0"):
        VideoFolderDataset(folder, write_json(tmp_path / "k3.json", {"fx": -1, "fy": 1, "cx": 1, "cy": 1}), 32, 48)
    (tmp_path / "k4.json").write_text("{fx: 1")
    with pytest.raises(DataError, match=r"k4\.json is not valid JSON"):
        VideoFolderDataset(folder, tmp_path / "k4.json", 32, 48)
    # A corrupt frame and a frame of another size are named.
    (folder / "f2.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    ds = VideoFolderDataset(folder, K_json, 32, 48)
    with pytest.raises(DataError, match=r"cannot decode image .*f2\.png"):
        ds[1]
    Image.fromarray(np.zeros((10, 10, 3), np.uint8)).save(folder / "f2.png")
    with pytest.raises(DataError, match=r"f2\.png is 10x10, the first frame f0\.png is 96x64"):
        ds[0]
    bad_video = tmp_path / "bad.mp4"
    bad_video.write_bytes(b"not a video")
    with pytest.raises(DataError, match=r"cannot (decode|read) video .*bad\.mp4"):
        VideoFolderDataset(bad_video, K_json, 32, 48)


def make_cityscapes(root: Path, split="train", cities=("aachen",), seqs=(0, 1), n=4, camera=True):
    imgs = {}
    for city in cities:
        for seq in seqs:
            for f, img in enumerate(frames(n, seed=seq)):
                name = f"{city}_{seq:06d}_{f + 10:06d}"
                write_frames(root / "leftImg8bit_sequence" / split / city, [img], pattern=name + "_leftImg8bit.png")
                imgs[(city, seq, f + 10)] = img
            if camera:
                cam_dir = root / "camera" / split / city
                cam_dir.mkdir(parents=True, exist_ok=True)
                intrinsic = {"fx": 100.0 + seq, "fy": 90.0, "u0": 48.0, "v0": 30.0}
                write_json(
                    cam_dir / f"{city}_{seq:06d}_{12:06d}_camera.json", {"extrinsic": {}, "intrinsic": intrinsic}
                )
    return imgs


def test_cityscapes_crop_resize_and_K(tmp_path):
    imgs = make_cityscapes(tmp_path)
    ds = CityscapesSequenceDataset(tmp_path, 24, 48)
    # Two snippets of frames 10…13: targets 11 and 12 in each have both neighbours.
    assert len(ds) == 4
    s = ds[0]
    # Crop the bottom 25 % (keep rows 0…47 of 64), then resize to 48×24; K keeps fx, fy, cx, cy
    # through the crop and scales by 48/96 and 24/48.
    for got, f in [(s["img_tgt"], 11), (s["img_srcs"][0], 10), (s["img_srcs"][1], 12)]:
        cropped = np.ascontiguousarray(imgs[("aachen", 0, f)][:48].transpose(2, 0, 1))
        np.testing.assert_array_equal(got.numpy(), resize_rgb_uint8(cropped, 24, 48).astype(np.float32) / 255)
    np.testing.assert_allclose(s["K"].numpy(), [[50, 0, 24], [0, 45, 15], [0, 0, 1]], rtol=1e-6)
    # The second snippet has its own camera file (fx 101).
    assert ds[2]["K"][0, 0].item() == pytest.approx(50.5)
    # With frame_gap 2, frames 10…13 hold no triplet (t ± 2 would need 9…14 … 15).
    with pytest.raises(DataError, match="both neighbours at ±2"):
        CityscapesSequenceDataset(tmp_path, 24, 48, frame_gap=2)


def test_cityscapes_bad_data(tmp_path):
    with pytest.raises(DataError, match="sequence folder not found"):
        CityscapesSequenceDataset(tmp_path, 24, 48)
    make_cityscapes(tmp_path / "a", camera=False)
    with pytest.raises(DataError, match=r"no camera file .*aachen_000000_\*_camera\.json"):
        CityscapesSequenceDataset(tmp_path / "a", 24, 48)
    make_cityscapes(tmp_path / "b", n=2)
    with pytest.raises(DataError, match="both neighbours"):
        CityscapesSequenceDataset(tmp_path / "b", 24, 48)
    make_cityscapes(tmp_path / "c")
    cam = next((tmp_path / "c" / "camera").rglob("*.json"))
    cam.write_text(json.dumps({"intrinsic": {"fx": 1.0}}))
    with pytest.raises(DataError, match=rf"camera file .*{cam.name}: needs intrinsic"):
        CityscapesSequenceDataset(tmp_path / "c", 24, 48)
