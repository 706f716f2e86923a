"""KITTI raw loader on the real sample (drive 0013 frames 0–11), and every bad-data case."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from sfmdepth.data import DataError, KittiRawDataset, intrinsics_from_calib, load_rgb, read_split
from sfmdepth.data.kitti import SplitEntry

DRIVE = "2011_09_26/2011_09_26_drive_0013_sync"


def write_split(path: Path, lines) -> Path:
    path.write_text("".join(line + "\n" for line in lines))
    return path


def pil_like_weights(n_in: int, n_out: int) -> np.ndarray:
    """Independent re-implementation of an antialiased bilinear (triangle) resampling matrix:
    output pixel i is centred at (i + 0.5)·s − 0.5 in input pixels, s = n_in / n_out, and the
    triangle is widened to a radius of s when shrinking (what Pillow's BILINEAR does)."""
    scale = n_in / n_out
    support = max(scale, 1.0)
    weights = np.zeros((n_out, n_in))
    for i in range(n_out):
        centre = (i + 0.5) * scale
        j = np.arange(max(int(centre - support + 0.5), 0), min(int(centre + support + 0.5), n_in))
        w = np.clip(1.0 - np.abs((j - centre + 0.5) / support), 0.0, None)
        weights[i, j] = w / w.sum()
    return weights


def reference_resize(path: Path, height: int, width: int) -> np.ndarray:
    img = np.asarray(Image.open(path).convert("RGB"), np.float64).transpose(2, 0, 1) / 255.0
    wy, wx = pil_like_weights(img.shape[1], height), pil_like_weights(img.shape[2], width)
    return wy @ img @ wx.T  # (y, h) · (c, h, w) · (w, x)


def test_read_split_padded_and_unpadded(tmp_path):
    # monodepth2's eigen split pads frames to 10 digits, eigen_benchmark does not: both are 5.
    split = write_split(tmp_path / "s.txt", [f"{DRIVE} 0000000005 l", "", f"{DRIVE} 5 r"])
    entries = read_split(split)
    assert [(e.drive, e.frame, e.side, e.line_no) for e in entries] == [(DRIVE, 5, "l", 1), (DRIVE, 5, "r", 3)]
    assert entries[0].image_path("/k") == Path(f"/k/{DRIVE}/image_02/data/0000000005.png")
    assert entries[1].image_path("/k") == Path(f"/k/{DRIVE}/image_03/data/0000000005.png")
    assert entries[0].camera == 2 and entries[1].camera == 3 and entries[0].date == "2011_09_26"


def test_read_split_real_eigen(kitti_sample):
    # specs/kitti-eval.md §3.1: the Eigen test split has 697 lines, all side l; the sample README
    # says frames 0, 5 and 10 of drive 0013 are among them.
    entries = read_split(kitti_sample / "splits" / "eigen" / "test_files.txt")
    assert len(entries) == 697
    assert {e.side for e in entries} == {"l"}
    frames_0013 = {e.frame for e in entries if e.drive == DRIVE}
    assert {0, 5, 10} <= frames_0013


@pytest.mark.parametrize(
    "bad",
    [
        f"{DRIVE} 5",  # no side
        "2011_09_26_drive_0013_sync 5 l",  # drive without date folder
        f"{DRIVE} five l",  # not a number
        f"{DRIVE} -1 l",  # negative frame
        f"{DRIVE} 5 x",  # unknown side
    ],
)
def test_read_split_bad_line_names_file_and_line(tmp_path, bad):
    split = write_split(tmp_path / "bad_split.txt", [f"{DRIVE} 5 l", bad])
    # kitti-eval's parser (through warpcore.kitti), the rule of evaluation too: file and line named.
    with pytest.raises(DataError, match=r"split file .*bad_split\.txt: line 2: "):
        read_split(split)


def test_read_split_takes_both_line_forms_like_the_evaluator(tmp_path):
    # One parser (kitti-eval's, spec §3.2): SfMLearner's path form is the same entry as
    # monodepth2's, for training as for evaluation, and what one refuses the other refuses.
    import warpcore.kitti as kitti

    lines = [f"{DRIVE} 5 l", f"{DRIVE}/image_03/data/0000000006.png", f"/{DRIVE}/ 7 l"]
    entries = read_split(write_split(tmp_path / "forms.txt", lines))
    assert [(e.drive, e.frame, e.side, e.line_no) for e in entries] == [
        (DRIVE, 5, "l", 1),
        (DRIVE, 6, "r", 2),
        (DRIVE, 7, "l", 3),
    ]
    assert [(e.drive, e.frame, e.side, e.line_no) for e in entries] == kitti.read_split(tmp_path / "forms.txt")
    bad = write_split(tmp_path / "plus.txt", [f"{DRIVE} +5 l"])
    with pytest.raises(kitti.KittiEvalError, match="line 1: frame is not a non-negative integer"):
        kitti.read_split(bad)
    with pytest.raises(DataError, match="line 1: frame is not a non-negative integer"):
        read_split(bad)


def test_read_split_empty_and_missing(tmp_path):
    with pytest.raises(DataError, match="no entries"):
        read_split(write_split(tmp_path / "empty.txt", []))
    with pytest.raises(DataError, match="nope.txt"):
        read_split(tmp_path / "nope.txt")


def test_intrinsics_at_training_size(kitti_sample, tmp_path):
    calib = kitti_sample / "2011_09_26" / "calib_cam_to_cam.txt"
    K, size = intrinsics_from_calib(calib, cam=2)
    # P_rect_02 of 2011_09_26 (the file): fx = fy = 721.5377, cx = 609.5593, cy = 172.854;
    # S_rect_02 = 1242 375.
    np.testing.assert_allclose(K, [[721.5377, 0, 609.5593], [0, 721.5377, 172.854], [0, 0, 1]])
    assert size == (1242, 375)
    # Scaled to 416×128 (fx·416/1242 …): the values fx 241.67, fy 246.28, cx 204.17, cy 59.0.
    ds = KittiRawDataset(kitti_sample, write_split(tmp_path / "s.txt", [f"{DRIVE} 5 l"]), 128, 416)
    np.testing.assert_allclose(ds[0]["K"].numpy(), [[241.67, 0, 204.17], [0, 246.28, 59.0], [0, 0, 1]], atol=0.01)
    # The right camera has the same rectified K (only P_rect_03's 4th column differs).
    K3, _ = intrinsics_from_calib(calib, cam=3)
    np.testing.assert_allclose(K3, K)


def test_sample_is_the_triplet_resized(kitti_sample, tmp_path):
    split = write_split(tmp_path / "s.txt", [f"{DRIVE} 1 l", f"{DRIVE} 5 l", f"{DRIVE} 10 l"])
    ds = KittiRawDataset(kitti_sample, split, 128, 416)
    assert len(ds) == 3
    sample = ds[1]
    assert sample["index"] == 1
    assert sample["img_tgt"].shape == (3, 128, 416) and sample["img_tgt"].dtype == torch.float32
    assert sample["img_srcs"].shape == (2, 3, 128, 416) and sample["K"].shape == (3, 3)
    data = kitti_sample / DRIVE / "image_02" / "data"
    # Target is frame 5, sources are frames 4 then 6 ([t−1, t+1]); each is the file resized by an
    # antialiased triangle filter, re-implemented above. Pillow rounds to uint8 between its two
    # passes, hence a tolerance of a couple of grey levels.
    for got, frame in [(sample["img_tgt"], 5), (sample["img_srcs"][0], 4), (sample["img_srcs"][1], 6)]:
        ref = reference_resize(data / f"{frame:010d}.png", 128, 416)
        err = np.abs(got.numpy() - ref)
        assert err.max() <= 2.5 / 255 and err.mean() < 0.6 / 255, (frame, err.max(), err.mean())
    # The three frames really differ (the car moves ~1 m per frame).
    assert (sample["img_srcs"][0] - sample["img_tgt"]).abs().mean() > 0.01
    # load_rgb is the same decoder as the dataset.
    np.testing.assert_array_equal(load_rgb(data / "0000000005.png", 128, 416), sample["img_tgt"].numpy())
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=3)))
    assert batch["img_srcs"].shape == (3, 2, 3, 128, 416) and batch["K"].shape == (3, 3, 3)
    assert batch["index"].tolist() == [0, 1, 2]


# ------------------------------------------------------------------------------------ bad data
def test_split_line_with_no_file(kitti_sample, tmp_path):
    # Frame 99 of drive 0013 is not in the sample (it has frames 0–71): the error names the split line and the path.
    split = write_split(tmp_path / "s.txt", [f"{DRIVE} 5 l", f"{DRIVE} 99 l"])
    with pytest.raises(DataError, match=r"s\.txt line 2.*frame not found: .*0000000099\.png"):
        KittiRawDataset(kitti_sample, split, 128, 416)


@pytest.mark.parametrize(
    "line, which",
    [
        (f"{DRIVE} 0 l", "t-1"),  # first frame of the sample: no frame −1
        (f"{DRIVE} 71 l", "t+1"),  # last frame present: frame 72 is absent
        ("2011_09_26/2011_09_26_drive_0001_sync 5 l", "t-1"),  # a lone training frame
    ],
)
def test_triplet_crossing_drive_boundary(kitti_sample, tmp_path, line, which):
    split = write_split(tmp_path / "s.txt", [line])
    with pytest.raises(DataError, match=rf"s\.txt line 1.*neighbour {re.escape(which)}.*within one drive"):
        KittiRawDataset(kitti_sample, split, 128, 416)


def test_missing_right_camera(kitti_sample, tmp_path):
    # Drive 0013 ships image_02 only: side r must fail, naming image_03.
    split = write_split(tmp_path / "s.txt", [f"{DRIVE} 5 r"])
    with pytest.raises(DataError, match=r"line 1.*image_03"):
        KittiRawDataset(kitti_sample, split, 128, 416)


def make_tree(kitti_sample: Path, tmp_path: Path, frames, calib_text=None) -> Path:
    """A KITTI tree in tmp_path linking the real frames (and a given calibration)."""
    root = tmp_path / "raw"
    data = root / DRIVE / "image_02" / "data"
    data.mkdir(parents=True)
    for f in frames:
        (data / f"{f:010d}.png").symlink_to(kitti_sample / DRIVE / "image_02" / "data" / f"{f:010d}.png")
    calib = (kitti_sample / "2011_09_26" / "calib_cam_to_cam.txt").read_text()
    (root / "2011_09_26" / "calib_cam_to_cam.txt").write_text(calib if calib_text is None else calib_text(calib))
    return root


def test_corrupt_frame(kitti_sample, tmp_path):
    root = make_tree(kitti_sample, tmp_path, [4, 6])
    good = (kitti_sample / DRIVE / "image_02" / "data" / "0000000005.png").read_bytes()
    (root / DRIVE / "image_02" / "data" / "0000000005.png").write_bytes(good[:5000])  # truncated
    split = write_split(tmp_path / "s.txt", [f"{DRIVE} 5 l"])
    ds = KittiRawDataset(root, split, 128, 416)  # it exists, so construction passes
    with pytest.raises(DataError, match=r"s\.txt line 1: cannot decode image .*0000000005\.png"):
        ds[0]


def test_calibration_without_p_rect(kitti_sample, tmp_path):
    def drop(text):
        return "".join(ln + "\n" for ln in text.splitlines() if not ln.startswith("P_rect_02"))

    root = make_tree(kitti_sample, tmp_path, [4, 5, 6], drop)
    split = write_split(tmp_path / "s.txt", [f"{DRIVE} 5 l"])
    with pytest.raises(DataError, match=r"line 1: calibration file .*calib_cam_to_cam\.txt: no entry `P_rect_02`"):
        KittiRawDataset(root, split, 128, 416)


def test_calibration_malformed_p_rect(kitti_sample, tmp_path):
    def cut(text):
        lines = text.splitlines()
        return "".join((ln.rsplit(" ", 1)[0] if ln.startswith("P_rect_02") else ln) + "\n" for ln in lines)

    root = make_tree(kitti_sample, tmp_path, [4, 5, 6], cut)
    line_no = 1 + [
        ln.split(":")[0] for ln in cut((kitti_sample / "2011_09_26" / "calib_cam_to_cam.txt").read_text()).splitlines()
    ].index("P_rect_02")
    split = write_split(tmp_path / "s.txt", [f"{DRIVE} 5 l"])
    with pytest.raises(
        DataError, match=rf"calib_cam_to_cam\.txt: line {line_no}: `P_rect_02` has 11 numbers, expected 12"
    ):
        KittiRawDataset(root, split, 128, 416)


def test_image_size_disagrees_with_calibration(kitti_sample, tmp_path):
    def resize(text):
        return text.replace("S_rect_02: 1.242000e+03 3.750000e+02", "S_rect_02: 1.240000e+03 3.750000e+02")

    root = make_tree(kitti_sample, tmp_path, [4, 5, 6], resize)
    split = write_split(tmp_path / "s.txt", [f"{DRIVE} 5 l"])
    ds = KittiRawDataset(root, split, 128, 416)
    with pytest.raises(DataError, match=r"is 1242x375 but its calibration .* says 1240x375"):
        ds[0]


def test_no_s_rect_uses_image_size(kitti_sample, tmp_path):
    # Without S_rect_02 the full size is the image's own (1242×375), so K is the same.
    def drop(text):
        return "".join(ln + "\n" for ln in text.splitlines() if not ln.startswith("S_rect_02"))

    root = make_tree(kitti_sample, tmp_path, [4, 5, 6], drop)
    split = write_split(tmp_path / "s.txt", [f"{DRIVE} 5 l"])
    ds = KittiRawDataset(root, split, 128, 416)
    np.testing.assert_allclose(ds[0]["K"].numpy()[0, 0], 721.5377 * 416 / 1242, rtol=1e-6)
    with pytest.raises(DataError, match="no S_rect_02"):
        intrinsics_from_calib(root / "2011_09_26" / "calib_cam_to_cam.txt")


def test_split_entry_equality_ignores_path():
    a = SplitEntry(DRIVE, 5, "l", 1, Path("a.txt"))
    b = SplitEntry(DRIVE, 5, "l", 1, Path("b.txt"))
    assert a == b and "a.txt line 1" in a.where()
