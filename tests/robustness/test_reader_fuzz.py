"""Property-based fuzzing of the Python readers (split, calibration, images, checkpoints).

Every input — random bytes, or a valid file with bytes flipped — gives a result or a named error
(``DataError``/``CheckpointError``/``ValueError``/``FileNotFoundError``), never another exception.
A fixed budget keeps ``make test`` fast; ``make fuzz`` runs more examples
(``SFMDEPTH_FUZZ_EXAMPLES``).
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from sfmdepth import checkpoint
from sfmdepth.data.errors import DataError
from sfmdepth.data.image_io import read_rgb_uint8
from sfmdepth.data.kitti import intrinsics_from_calib, read_split

EXAMPLES = int(os.environ.get("SFMDEPTH_FUZZ_EXAMPLES", "60"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
NAMED = (DataError, checkpoint.CheckpointError, ValueError, FileNotFoundError)


def _mutate(data: bytes, flips: list[tuple[int, int]]) -> bytes:
    out = bytearray(data)
    for pos, value in flips:
        if out:
            out[pos % len(out)] = value
    return bytes(out)


flips = st.lists(st.tuples(st.integers(0, 2**31), st.integers(0, 255)), max_size=8)
SPLIT = b"2011_09_26/2011_09_26_drive_0013_sync 0000000005 l\n2011_09_26/2011_09_26_drive_0013_sync 10 r\n"
CALIB = (
    b"calib_time: 09-Jan-2012 13:57:47\nS_rect_02: 1.242000e+03 3.750000e+02\n"
    b"P_rect_02: 7.215377e+02 0 6.095593e+02 4.485728e+01 0 7.215377e+02 1.728540e+02 2.163791e-01 0 0 1 "
    b"2.745884e-03\n"
)


@FUZZ
@given(data=st.binary(max_size=300) | flips.map(lambda f: _mutate(SPLIT, f)))
def test_split_reader(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("split") / "s.txt"
    path.write_bytes(data)
    try:
        entries = read_split(path)
    except NAMED:
        return
    assert entries and all(e.side in ("l", "r") and e.frame >= 0 for e in entries)


@FUZZ
@given(data=st.binary(max_size=300) | flips.map(lambda f: _mutate(CALIB, f)))
def test_calibration_reader(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("calib") / "calib_cam_to_cam.txt"
    path.write_bytes(data)
    try:
        K, size = intrinsics_from_calib(path, 2)
    except NAMED:
        return
    assert K.shape == (3, 3) and np.all(np.isfinite(K)) and min(size) >= 1


@pytest.fixture(scope="module")
def png_bytes(tmp_path_factory) -> bytes:
    path = tmp_path_factory.mktemp("png") / "a.png"
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (12, 16, 3), dtype=np.uint8)).save(path)
    return path.read_bytes()


@FUZZ
@given(f=flips)
def test_image_reader(tmp_path_factory, png_bytes, f):
    path = tmp_path_factory.mktemp("img") / "a.png"
    path.write_bytes(_mutate(png_bytes, f))
    try:
        img, size = read_rgb_uint8(path)
    except NAMED:
        return
    assert img.dtype == np.uint8 and img.shape[0] == 3


@pytest.fixture(scope="module")
def checkpoint_bytes(tmp_path_factory) -> bytes:
    import torch

    path = tmp_path_factory.mktemp("ckpt") / "c.pt"
    checkpoint.save_checkpoint_file({"format": checkpoint.CHECKPOINT_FORMAT, "w": torch.arange(64.0)}, path)
    return path.read_bytes()


@FUZZ
@given(f=flips, cut=st.integers(0, 4096))
def test_checkpoint_reader(tmp_path_factory, checkpoint_bytes, f, cut):
    path = tmp_path_factory.mktemp("ck") / "c.pt"
    data = _mutate(checkpoint_bytes, f)
    path.write_bytes(data[: len(data) - cut] if cut < len(data) else b"")
    try:
        ck = checkpoint.load_checkpoint_file(path)
    except NAMED:
        return
    # Accepted only when every tensor byte is intact (the archive's CRCs).
    assert ck["w"].tolist() == list(range(64))
