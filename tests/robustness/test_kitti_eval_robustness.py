"""Hostile inputs to ``kitti-eval`` (issue 13), end to end through the command line and ``warpcore``.

Each bad input must give a named error (the message says which file, option or value), a non-zero
exit code (or a ``ValueError`` subclass in Python), and leave nothing behind: no temporary file and
no half-written output. The data are a tiny synthetic KITTI raw tree (calibration A of spec §12.4,
two scans of two points), so every test runs in well under a second.

The command is ``$KITTI_EVAL_BIN`` when set (e.g. ``target/release/kitti-eval``), else the
``kitti-eval`` console script of this environment (the same Rust code through ``warpcore``).
"""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import numpy as np
import pytest

import warpcore
import warpcore.kitti as kitti
from kitti_eval_cli import fails_with, run

DRIVE = "2011_09_26/2011_09_26_drive_0001_sync"
# Spec §12.4, calibration A: W = 1200, H = 360; points 11 and 6 land at (179, 599) and (59, 0).
CAM_TO_CAM = (
    "calib_time: 09-Jan-2012 13:57:47\n"
    "S_rect_02: 1.200000e+03 3.600000e+02\n"
    "R_rect_00: 1 0 0 0 1 0 0 0 1\n"
    "P_rect_02: 700 0 600 45 0 700 180 0.2 0 0 1 0.003\n"
)
VELO_TO_CAM = "R: 0 -1 0 0 0 -1 1 0 0\nT: 0 -0.08 -0.27\n"
POINTS = np.array([[50.2669983, 0.0617142841, -0.0804857165, 0.5], [30.2670002, 25.7331429, 5.06237125, 0.5]], "<f4")


def succeeds(res: subprocess.CompletedProcess[str]) -> str:
    assert res.returncode == 0, (res.returncode, res.stderr)
    return res.stdout


@pytest.fixture()
def raw(tmp_path: Path) -> Path:
    """``tmp_path`` with ``raw/`` (a KITTI raw tree), ``split.txt`` and ``pred.npy`` (2, 8, 16)."""
    date = tmp_path / "raw" / "2011_09_26"
    velo = date / "2011_09_26_drive_0001_sync" / "velodyne_points" / "data"
    velo.mkdir(parents=True)
    (date / "calib_cam_to_cam.txt").write_text(CAM_TO_CAM)
    (date / "calib_velo_to_cam.txt").write_text(VELO_TO_CAM)
    for frame in range(2):
        POINTS.tofile(velo / f"{frame:010d}.bin")
    (tmp_path / "split.txt").write_text(f"{DRIVE} 0 l\n{DRIVE} 1 l\n")
    np.save(tmp_path / "pred.npy", np.full((2, 8, 16), 0.05, np.float32))
    return tmp_path


def export(root: Path, name: str, *extra: str) -> Path:
    out = root / name
    succeeds(run("export-gt", "--raw", root / "raw", "--split", root / "split.txt", "--out", out, *extra))
    return out


def evaluate(root: Path, gt: Path, *extra: object) -> subprocess.CompletedProcess[str]:
    return run("eval", "--pred", root / "pred.npy", "--gt", gt, "--split", root / "split.txt", *extra)


def listing(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


# ---------------------------------------------------------------- 1. ground-truth folder options


def test_cli_options_conflicting_with_the_gt_folder_are_errors(raw: Path) -> None:
    gt = export(raw, "gt")  # LiDAR depth, correct key: what kitti_gt.json records
    fails_with(evaluate(raw, gt, "--gt-depth", "camera"), "--gt-depth", "'lidar'", "'camera'", "kitti_gt.json")
    fails_with(evaluate(raw, gt, "--legacy-sub2ind"), "--legacy-sub2ind", "legacy_sub2ind false")
    fails_with(evaluate(raw, gt, "--eval-split", "eigen_benchmark"), "--eval-split", "velodyne")
    # Not given: the folder's options apply, and the report says which.
    gt_cam = export(raw, "gt_cam", "--gt-depth", "camera", "--legacy-sub2ind")
    out = raw / "r.json"
    text = succeeds(evaluate(raw, gt_cam, "--json", out))
    truth = json.loads(out.read_text())["protocol"]["ground_truth"]
    assert truth["type"] == "export-gt" and truth["source"] == "velodyne"
    assert truth["gt_depth"] == "camera" and truth["legacy_sub2ind"] is True
    assert "gt_depth=camera" in text and "legacy_sub2ind=true" in text


def test_python_api_checks_the_gt_folder_options_too(raw: Path) -> None:
    gt = export(raw, "gt")
    with pytest.raises(kitti.KittiEvalError, match=r"gt_depth.*'lidar'.*'camera'"):
        kitti.evaluate(raw / "pred.npy", gt, split=raw / "split.txt", gt_depth="camera")
    with pytest.raises(kitti.KittiEvalError, match="legacy_sub2ind"):
        kitti.evaluate(raw / "pred.npy", gt, split=raw / "split.txt", legacy_sub2ind=True)
    doc = kitti.evaluate(raw / "pred.npy", gt, split=raw / "split.txt", gt_depth="lidar")
    assert doc["protocol"]["ground_truth"]["gt_depth"] == "lidar"
    assert doc["protocol"]["ground_truth"]["legacy_sub2ind"] is False
    # Dense maps in memory record no options: asking for one is an error, not silently ignored.
    with pytest.raises(kitti.KittiEvalError, match="gt_depth"):
        kitti.evaluate(np.ones((1, 8, 8), np.float32), [np.full((8, 8), 5.0, np.float32)], gt_depth="camera")


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda t: "{garbage", "not valid JSON"),
        (lambda t: t.replace('"n_pixels": 4, ', ""), 'missing field "n_pixels"'),
        (lambda t: t.replace('"version": 1', '"version": 7'), "version 7"),
        (lambda t: t.replace('"n_frames": 2', '"n_frames": 5'), "5 frames"),
    ],
)
def test_a_corrupt_gt_marker_is_a_named_error(raw: Path, edit, needle: str) -> None:
    gt = export(raw, "gt")
    marker = gt / "kitti_gt.json"
    marker.write_text(edit(marker.read_text()))
    fails_with(evaluate(raw, gt), "kitti_gt.json", needle)
    with pytest.raises(kitti.KittiEvalError, match="kitti_gt.json"):
        kitti.evaluate(raw / "pred.npy", gt, split=raw / "split.txt")


# ---------------------------------------------------------------- 2. output files


def test_json_onto_a_symlink_keeps_the_link(raw: Path) -> None:
    (raw / "reports").mkdir()
    link = raw / "latest.json"
    link.symlink_to("reports/r1.json")  # dangling: the target is created
    succeeds(evaluate(raw, raw / "raw", "--json", link, "--per-image", raw / "per_image.csv"))
    assert link.is_symlink() and json.loads((raw / "reports" / "r1.json").read_text())["n_frames"] == 2
    assert listing(raw / "reports") == ["r1.json"]
    assert (raw / "per_image.csv").read_text().startswith("index,drive,frame,side")


def test_output_modes_follow_the_umask(raw: Path) -> None:
    old = os.umask(0o027)
    try:
        succeeds(evaluate(raw, raw / "raw", "--json", raw / "r.json"))
        gt = export(raw, "gt")
    finally:
        os.umask(old)
    assert stat.S_IMODE((raw / "r.json").stat().st_mode) == 0o640
    assert {stat.S_IMODE(p.stat().st_mode) for p in gt.iterdir()} == {0o640}


def test_json_into_a_fifo_is_written_through(raw: Path) -> None:
    fifo = raw / "fifo"
    os.mkfifo(fifo)
    got: list[str] = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_text()), daemon=True)
    reader.start()
    res = evaluate(raw, raw / "raw", "--json", fifo)
    is_fifo = stat.S_ISFIFO(fifo.lstat().st_mode)
    succeeds(res)
    assert is_fifo, "the fifo was replaced by a regular file"
    reader.join(timeout=20)
    assert got and json.loads(got[0])["n_frames"] == 2


def _dev_full(folder: Path) -> Path:
    """A character device like /dev/full (1, 7) in ``folder``; skips unless we may make one."""
    node = folder / "full"
    try:
        os.mknod(node, 0o666 | stat.S_IFCHR, os.makedev(1, 7))
        with open(node, "wb"):
            pass
    except OSError as e:
        pytest.skip(f"cannot create a character device here: {e}")
    return node


def test_a_full_device_reports_enospc_and_stays_a_device(raw: Path) -> None:
    out = raw / "out"
    out.mkdir()
    full = _dev_full(out)
    fails_with(evaluate(raw, raw / "raw", "--json", full), str(full), "No space left on device")
    assert stat.S_ISCHR(full.lstat().st_mode)
    # A failing --per-image leaves no --json behind (outputs are committed together).
    fails_with(evaluate(raw, raw / "raw", "--json", out / "r.json", "--per-image", full), "No space left on device")
    assert listing(out) == ["full"]
    # export-gt into a folder whose depth.npy is the full device: nothing committed, no temporaries.
    gt = out / "gt"
    gt.mkdir()
    os.mknod(gt / "depth.npy", 0o666 | stat.S_IFCHR, os.makedev(1, 7))
    fails_with(run("export-gt", "--raw", raw / "raw", "--split", raw / "split.txt", "--out", gt), "depth.npy")
    assert listing(gt) == ["depth.npy"]


def test_a_directory_as_json_is_refused(raw: Path) -> None:
    (raw / "r.json").mkdir()
    fails_with(evaluate(raw, raw / "raw", "--json", raw / "r.json"), "r.json", "directory")
    assert listing(raw / "r.json") == [] and listing(raw) == ["pred.npy", "r.json", "raw", "split.txt"]


# ---------------------------------------------------------------- 3. threads and output sizes


@pytest.mark.parametrize("threads", ["2000", "100000"])
def test_absurd_thread_counts_are_refused(raw: Path, threads: str) -> None:
    fails_with(evaluate(raw, raw / "raw", "--threads", threads), "--threads", threads, "1024")
    with pytest.raises(kitti.KittiEvalError, match="1024"):
        kitti.evaluate(raw / "pred.npy", raw / "raw", split=raw / "split.txt", threads=int(threads))


def test_huge_resize_outputs_raise_value_error_not_abort() -> None:
    # In a child process: before the fix the first call aborted the interpreter (allocation
    # failure) and the second raised pyo3's PanicException, which `except Exception` misses.
    code = textwrap.dedent(
        """
        import numpy as np, warpcore
        img = np.ones((1, 4, 4), np.float32)
        for size in (10**6, 2**40):
            try:
                warpcore.resize_bilinear(img, size, size)
            except Exception as e:
                print(type(e).__name__, isinstance(e, ValueError), str(e))
            else:
                print("no error")
        """
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, (res.returncode, res.stderr)
    lines = res.stdout.splitlines()
    assert len(lines) == 2, res.stdout
    for line, size in zip(lines, ("1000000", str(2**40))):
        assert line.startswith("InvalidValueError True") and size in line and "2^31" in line, line
    # A modest resize still works.
    assert warpcore.resize_bilinear(np.ones((1, 4, 4), np.float32), 8, 8).shape == (1, 8, 8)


# ---------------------------------------------------------------- 4. .npy files


def _npy(dict_text: str, data: bytes) -> bytes:
    header = dict_text.encode()
    return b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header + data


def test_boolean_predictions_are_refused(raw: Path) -> None:
    np.save(raw / "pred.npy", np.ones((2, 8, 16), bool))
    fails_with(evaluate(raw, raw / "raw"), "pred.npy", "boolean")
    with pytest.raises(kitti.KittiEvalError, match="boolean"):
        kitti.evaluate(raw / "pred.npy", raw / "raw", split=raw / "split.txt")


@pytest.mark.parametrize(
    ("header", "needle"),
    [
        ("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 8, 16), 'x': 1}", "unknown key 'x'"),
        ("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 8, 16), 'shape': (2, 8, 16)}", "'shape' appears twice"),
    ],
)
def test_npy_headers_numpy_refuses_are_refused(raw: Path, header: str, needle: str) -> None:
    data = np.full((2, 8, 16), 0.05, "<f4").tobytes()
    (raw / "pred.npy").write_bytes(_npy(header, data))
    fails_with(evaluate(raw, raw / "raw"), "pred.npy", needle)


# ---------------------------------------------------------------- 5. calibration and split files


def test_duplicate_and_non_numeric_calibration_values_are_named(raw: Path) -> None:
    cam = raw / "raw" / "2011_09_26" / "calib_cam_to_cam.txt"
    cam.write_text(CAM_TO_CAM + "S_rect_02: 1242 375\n")
    fails_with(evaluate(raw, raw / "raw"), "calib_cam_to_cam.txt", "S_rect_02", "line 5", "twice")
    cam.write_text(CAM_TO_CAM.replace("P_rect_02: 700 0 600", "P_rect_02: 700 0 6OO"))
    fails_with(evaluate(raw, raw / "raw"), "calib_cam_to_cam.txt", "P_rect_02", '"6OO"', "not a number")
    with pytest.raises(kitti.KittiEvalError, match="6OO"):
        kitti.gt_depth_from_velodyne(
            raw / "raw" / DRIVE / "velodyne_points/data/0000000000.bin", raw / "raw" / "2011_09_26"
        )


def test_a_split_saved_with_a_byte_order_mark_works(raw: Path) -> None:
    plain = succeeds(evaluate(raw, raw / "raw"))
    split = raw / "split.txt"
    split.write_text(split.read_text(), encoding="utf-8-sig")  # what Windows editors write
    assert split.read_bytes().startswith(b"\xef\xbb\xbf")
    assert succeeds(evaluate(raw, raw / "raw")) == plain
    split.write_text(f"{DRIVE} 0 l\n2011_09_26/\ufeff2011_09_26_drive_0001_sync 1 l\n")
    fails_with(evaluate(raw, raw / "raw"), "split.txt", "line 2", "U+FEFF")
