"""`build_dataset` builds every dataset kind the config names, through the real loaders.

Written on small data made here: a folder of frames with an intrinsics JSON (``video``) and a
minimal Cityscapes sequence layout (``cityscapes``). Each check is against what the files
imply: N frames give N − 2 triplets, and the sample schema of ``sfmdepth.data``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from sfmdepth.config import config_from_preset
from sfmdepth.train import build_dataset

H, W = 32, 64


def _frames(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.integers(0, 256, size=(48, 96, 3), dtype=np.uint8) for _ in range(n)]


def test_video_folder_dataset(tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, img in enumerate(_frames(5)):
        Image.fromarray(img).save(folder / f"{i:04d}.png")
    intrinsics = tmp_path / "k.json"
    intrinsics.write_text(json.dumps({"fx": 60.0, "fy": 60.0, "cx": 47.5, "cy": 23.5}))
    cfg = config_from_preset(
        "cpu-tiny", dataset="video", data=str(folder), intrinsics=str(intrinsics), height=H, width=W, augment=False
    )
    ds = build_dataset(cfg)
    # 5 consecutive frames give 3 triplets (t−1, t, t+1).
    assert len(ds) == 3
    sample = ds[0]
    assert tuple(sample["img_tgt"].shape) == (3, H, W)
    assert tuple(sample["img_srcs"].shape) == (2, 3, H, W)
    # fx scales by W/W0 = 64/96.
    assert float(sample["K"][0, 0]) == pytest.approx(60.0 * W / 96, rel=1e-6)


def test_video_dataset_needs_intrinsics(tmp_path):
    cfg = config_from_preset("cpu-tiny", dataset="video", data=str(tmp_path), height=H, width=W)
    with pytest.raises(ValueError, match="--intrinsics"):
        build_dataset(cfg)


def test_cityscapes_dataset(tmp_path):
    city, seq = "aachen", 0
    img_dir = tmp_path / "leftImg8bit_sequence" / "train" / city
    img_dir.mkdir(parents=True)
    for f, img in enumerate(_frames(4)):
        Image.fromarray(img).save(img_dir / f"{city}_{seq:06d}_{f + 10:06d}_leftImg8bit.png")
    cam_dir = tmp_path / "camera" / "train" / city
    cam_dir.mkdir(parents=True)
    (cam_dir / f"{city}_{seq:06d}_{12:06d}_camera.json").write_text(
        json.dumps({"extrinsic": {}, "intrinsic": {"fx": 100.0, "fy": 90.0, "u0": 48.0, "v0": 30.0}})
    )
    cfg = config_from_preset(
        "cpu-tiny", dataset="cityscapes", cityscapes_data=str(tmp_path), height=H, width=W, augment=False
    )
    ds = build_dataset(cfg)
    # 4 frames of one sequence give 2 triplets.
    assert len(ds) == 2
    assert tuple(ds[1]["img_srcs"].shape) == (2, 3, H, W)
