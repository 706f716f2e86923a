"""`sfmdepth prepare`: the frame cache gives the same samples bit for bit, and fails loudly."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
import torch

from sfmdepth.data import DataError, KittiRawDataset
from sfmdepth.data import prepare as prep
from sfmdepth.data.kitti import cache_frame_path

DRIVE = "2011_09_26/2011_09_26_drive_0013_sync"


@pytest.fixture()
def split(tmp_path):
    path = tmp_path / "split.txt"
    path.write_text(f"{DRIVE} 5 l\n{DRIVE} 6 l\n{DRIVE} 10 l\n")
    return path


def test_cache_is_bit_identical(kitti_sample, split, tmp_path):
    cache = tmp_path / "cache"
    stats = prep.prepare(kitti_sample, split, 128, 416, cache)
    # Frames needed: 4–7 for lines 5 and 6, 9–11 for line 10: 7 distinct files.
    assert stats == {"frames": 7, "written": 7, "existing": 0}
    arr = np.load(cache_frame_path(cache, 128, 416, DRIVE, 2, 4))
    assert arr.dtype == np.uint8 and arr.shape == (3, 128, 416)
    manifest = json.loads((cache / "128x416" / "manifest.json").read_text())
    assert manifest["height"] == 128 and manifest["width"] == 416
    plain = KittiRawDataset(kitti_sample, split, 128, 416, augment=True, seed=3)
    cached = KittiRawDataset(kitti_sample, split, 128, 416, augment=True, seed=3, cache_dir=cache)
    for i in range(len(plain)):
        a, b = plain[i], cached[i]
        for key in ("img_tgt", "img_srcs", "K"):
            assert torch.equal(a[key], b[key]), (i, key)
    # A rerun resumes: nothing to write.
    assert prep.prepare(kitti_sample, split, 128, 416, cache)["existing"] == 7


def test_cache_errors(kitti_sample, split, tmp_path):
    cache = tmp_path / "cache"
    with pytest.raises(DataError, match=r"no frame cache for 128x416 .*run `sfmdepth prepare"):
        KittiRawDataset(kitti_sample, split, 128, 416, cache_dir=cache)
    prep.prepare(kitti_sample, split, 128, 416, cache)
    cache_frame_path(cache, 128, 416, DRIVE, 2, 11).unlink()
    with pytest.raises(DataError, match=r"split\.txt line 3.*neighbour t\+1.*cached frame.*0000000011\.npy"):
        KittiRawDataset(kitti_sample, split, 128, 416, cache_dir=cache)
    np.save(cache_frame_path(cache, 128, 416, DRIVE, 2, 11), np.zeros((3, 64, 208), np.uint8))
    ds = KittiRawDataset(kitti_sample, split, 128, 416, cache_dir=cache)
    with pytest.raises(DataError, match=r"cached frame .*0000000011\.npy is uint8 \(3, 64, 208\)"):
        ds[2]
    # Another size has its own cache.
    with pytest.raises(DataError, match="no frame cache for 64x208"):
        KittiRawDataset(kitti_sample, split, 64, 208, cache_dir=cache)


def test_prepare_cli_errors(kitti_sample, tmp_path, capsys):
    bad = tmp_path / "bad.txt"
    bad.write_text(f"{DRIVE} 71 l\n")  # frame 72 is not in the sample (it has 0–71)
    parser = argparse.ArgumentParser()
    prep.add_arguments(parser)
    args = parser.parse_args(["--root", str(kitti_sample), "--split", str(bad), "--out", str(tmp_path / "c")])
    assert prep.run(args) == 2
    err = capsys.readouterr().err
    assert "bad.txt line 1" in err and "0000000072.png" in err
