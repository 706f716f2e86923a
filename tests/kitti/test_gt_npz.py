"""monodepth2's ``gt_depths.npz`` read by kitti-eval's restricted Rust reader (no pickle executed).

The files are made here with numpy exactly as monodepth2's ``export_gt_depth.py`` writes them
(``np.savez_compressed(path, data=np.array(gt_depths))``), plus hostile variants. The pickles of
the hostile files are crafted with ``pickle.dumps`` but never loaded in Python.

The command is ``$KITTI_EVAL_BIN`` when set (e.g. ``target/release/kitti-eval``), else the
``kitti-eval`` console script of this environment (the same Rust code through ``warpcore``).
"""

from __future__ import annotations

import io
import json
import os
import pickle
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import warpcore.kitti as kitti
from kitti_eval_cli import fails_with, run

METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


def gt_map(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A sparse float32 depth map in metres (about 40 % of pixels in 2..70 m, 0 = no depth)."""
    depth = rng.uniform(2.0, 70.0, (h, w)).astype(np.float32)
    return np.where(rng.uniform(size=(h, w)) < 0.4, depth, np.float32(0)).astype(np.float32)


@pytest.fixture()
def maps() -> list[np.ndarray]:
    # Two sizes, as KITTI drives differ in size (1242x375, 1241x376, ...), scaled down.
    rng = np.random.default_rng(7)
    return [gt_map(rng, 30, 100), gt_map(rng, 32, 98)]


@pytest.fixture()
def pred(tmp_path: Path) -> Path:
    """monodepth2-style disparity stack (2, 8, 16) in split order."""
    path = tmp_path / "pred_disps.npy"
    np.save(path, np.random.default_rng(3).uniform(0.02, 0.3, (2, 8, 16)).astype(np.float32))
    return path


def savez_ragged(path: Path, maps: list[np.ndarray]) -> Path:
    """monodepth2's writer; with maps of different sizes numpy makes an object array (a pickle)."""
    data = np.array(maps, dtype=object)
    assert data.shape == (len(maps),) and data.dtype == object
    np.savez_compressed(path, data=data)
    return path


def object_array(items: list[np.ndarray]) -> np.ndarray:
    """A 1-D object array holding ``items`` as they are (no shape discovery by numpy)."""
    out = np.empty(len(items), dtype=object)
    for i, a in enumerate(items):
        out[i] = a
    return out


def eval_json(tmp_path: Path, pred: Path, gt: Path, name: str) -> dict[str, Any]:
    out = tmp_path / f"{name}.json"
    res = run("eval", "--pred", pred, "--gt", gt, "--json", out)
    assert res.returncode == 0, res.stderr
    return json.loads(out.read_text())


def numbers(doc: dict[str, Any]) -> dict[str, Any]:
    """What an evaluation computed: means, ratios and per-image metrics (not where the GT came from)."""
    return {
        "mean": [doc[m] for m in METRICS],
        "ratio": (doc["ratio_median"], doc["ratio_std"]),
        "n_frames": doc["n_frames"],
        "per_image": [[f[m] for m in (*METRICS, "n_valid", "ratio")] for f in doc["per_image"]],
    }


def test_ragged_npz_equals_converted_folder_and_in_memory_maps(tmp_path: Path, pred: Path, maps: list[np.ndarray]):
    npz = savez_ragged(tmp_path / "gt_depths.npz", maps)
    direct = eval_json(tmp_path, pred, npz, "direct")
    assert direct["protocol"]["ground_truth"]["type"] == "npz"
    res = run("convert-gt", npz, "--out", tmp_path / "gt_eigen")
    assert res.returncode == 0, res.stderr
    marker = json.loads((tmp_path / "gt_eigen" / "kitti_gt.json").read_text())
    assert (marker["source"], marker["n_frames"], marker["gt_depth"], marker["legacy_sub2ind"]) == (
        "npz",
        2,
        None,
        None,
    )
    # n_pixels counts the depths > 0 that the maps hold.
    assert marker["n_pixels"] == sum(int((m > 0).sum()) for m in maps)
    converted = eval_json(tmp_path, pred, tmp_path / "gt_eigen", "converted")
    # Independent route: the same maps handed over in memory (never through the npz reader).
    in_memory = kitti.evaluate(str(pred), gt=maps)
    # Same pixels and the same protocol code, so the numbers agree exactly, not approximately.
    assert numbers(direct) == numbers(converted) == numbers(in_memory)
    assert direct["n_frames"] == 2 and all(f["n_valid"] > 0 for f in direct["per_image"])
    # The Python route to the same Rust reader, and the folder read back with plain numpy.
    assert numbers(kitti.evaluate(str(pred), gt=str(npz))) == numbers(in_memory)
    for got, want in zip(kitti.load_exported_gt(tmp_path / "gt_eigen"), maps):
        np.testing.assert_array_equal(got, want)


def test_equal_shapes_plain_stack_and_float64(tmp_path: Path, pred: Path, maps: list[np.ndarray]):
    # Equal shapes: np.array makes a plain (N, H, W) float32 array, no pickle at all.
    same = [maps[0], maps[0][::-1].copy()]
    npz = tmp_path / "gt_same.npz"
    np.savez_compressed(npz, data=np.array(same))
    with zipfile.ZipFile(npz) as z:
        assert b"'descr': '<f4'" in z.read("data.npy")[:128]
    want = numbers(kitti.evaluate(str(pred), gt=same))
    assert numbers(eval_json(tmp_path, pred, npz, "same")) == want
    # float64 of float32 values converts back to the same float32 exactly: the same numbers.
    npz64 = tmp_path / "gt_f64.npz"
    np.savez_compressed(npz64, data=np.array(same, dtype=np.float64))
    assert numbers(eval_json(tmp_path, pred, npz64, "f64")) == want
    out = tmp_path / "gt_conv"
    assert kitti.convert_gt(npz, out) == (2, sum(int((m > 0).sum()) for m in same))
    assert numbers(eval_json(tmp_path, pred, out, "conv")) == want


class _RunsShell:
    """Pickles as a call of os.system (what a malicious gt_depths.npz would carry)."""

    def __reduce__(self) -> tuple[Any, ...]:
        return (os.system, ("touch PWNED_BY_PICKLE",))


class _RunsEval:
    """Pickles as a call of builtins.eval."""

    def __reduce__(self) -> tuple[Any, ...]:
        return (eval, ("__import__('os').system('touch PWNED_BY_PICKLE')",))


def write_object_npz(path: Path, pickled: bytes, n: int = 1) -> Path:
    """A zip with ``data.npy`` = an ``|O`` header of shape (n,) followed by ``pickled``."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "|O", "fortran_order": False, "shape": (n,)})
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("data.npy", buf.getvalue() + pickled)
    return path


@pytest.mark.parametrize(
    ("payload", "protocol", "global_name"),
    [(_RunsShell, 2, "system"), (_RunsShell, 3, "system"), (_RunsEval, 3, "builtins.eval")],
)
def test_malicious_pickle_is_refused_and_nothing_runs(
    tmp_path: Path, pred: Path, payload: type, protocol: int, global_name: str, monkeypatch: pytest.MonkeyPatch
):
    # GLOBAL + REDUCE of a callable: a naive unpickler would run the shell command.
    blob = pickle.dumps(payload(), protocol=protocol)
    assert b"R" in blob and global_name.split(".")[-1].encode() in blob
    npz = write_object_npz(tmp_path / "gt_depths.npz", blob)
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "gt_out"
    res = run("convert-gt", npz, "--out", out)
    fails_with(res, "gt_depths.npz", "refused the Python global", global_name, "nothing in the file was executed")
    assert not out.exists()
    fails_with(run("eval", "--pred", pred, "--gt", npz), "refused the Python global")
    with pytest.raises(kitti.KittiEvalError, match="refused the Python global"):
        kitti.evaluate(str(pred), gt=str(npz))
    with pytest.raises(kitti.KittiEvalError, match="refused the Python global"):
        kitti.convert_gt(npz, out)
    assert not out.exists()
    assert not (tmp_path / "PWNED_BY_PICKLE").exists()


def test_truncated_and_corrupt_zip(tmp_path: Path, pred: Path, maps: list[np.ndarray]):
    blob = savez_ragged(tmp_path / "good.npz", maps).read_bytes()
    cut = tmp_path / "cut.npz"
    cut.write_bytes(blob[: len(blob) // 2])
    # Half a zip has no central directory: not an archive at all.
    fails_with(run("eval", "--pred", pred, "--gt", cut), "cut.npz", "not a valid .npz")
    # A flipped byte inside the compressed data: a bad deflate stream or a CRC-32 mismatch.
    bad = bytearray(blob)
    bad[len(bad) // 2] ^= 0xFF
    flipped = tmp_path / "flipped.npz"
    flipped.write_bytes(bytes(bad))
    out = tmp_path / "gt_out"
    fails_with(run("convert-gt", flipped, "--out", out), "flipped.npz", "corrupt .npz member data.npy")
    assert not out.exists()


def test_integer_maps_are_refused_by_dtype(tmp_path: Path, pred: Path):
    ints = object_array([np.ones((30, 100), np.int64), np.ones((32, 98), np.int64)])
    npz = tmp_path / "gt_int.npz"
    np.savez_compressed(npz, data=ints)
    fails_with(run("eval", "--pred", pred, "--gt", npz), "gt_int.npz", "map 0", "'<i8'", "signed integers")
    # The equal-shape case is a plain int stack (no pickle): refused too.
    np.savez_compressed(npz, data=np.ones((2, 30, 100), np.int32))
    fails_with(run("eval", "--pred", pred, "--gt", npz), "gt_int.npz", "signed integers")


def test_three_dimensional_elements_are_refused(tmp_path: Path, pred: Path):
    cubes = object_array([np.ones((2, 30, 100), np.float32), np.ones((2, 32, 98), np.float32)])
    npz = tmp_path / "gt_3d.npz"
    np.savez_compressed(npz, data=cubes)
    out = tmp_path / "gt_out"
    fails_with(run("convert-gt", npz, "--out", out), "gt_3d.npz", "map 0", "3 dimensions")
    assert not out.exists()
