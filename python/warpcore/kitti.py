"""KITTI Eigen-split depth evaluation, backed by the Rust crate ``kitti-eval``.

The same code as the ``kitti-eval`` binary (``cargo build --release -p kitti-eval``); the
protocol is ``docs/design.md`` "Evaluation". Presets: ``monodepth2`` (default; disparity
predictions, resized as disparity) and ``sfmlearner`` (the paper's evaluator; depth predictions,
resized as depth).

Functions:

* :func:`gt_depth_from_velodyne` — ground truth ``(H, W)`` float32 of one LiDAR scan.
* :func:`gt_depth_from_png` — depth of an annotated 16-bit map (value / 256, 0 = none).
* :func:`frame_metrics` — the protocol on one frame (resize, mask, scale, median, clamp, metrics).
* :func:`evaluate` — a whole split; returns the dict of ``kitti-eval eval --json``.
* :func:`convert_gt` — monodepth2's ``gt_depths.npz`` as an ``export-gt`` folder.
* :func:`evaluate_pose` — a camera trajectory's snippet ATE and Sim(3) ATE (``kitti-eval pose``).
* :func:`poses_from_oxts` — camera-2 poses of a KITTI raw drive from its OXTS records.
* :func:`read_split` — a split file's lines, by the rule every part of the project uses.
* :func:`rect_intrinsics` — ``K`` and the image size of a rectified camera from its calibration.
* :func:`main` — the command line (the ``kitti-eval`` console script).

Errors: missing files raise ``FileNotFoundError``; corrupt or mismatched input (counts, shapes,
NaN, a frame without ground truth, a pickled or boolean ``.npy``, a corrupt or unsafe
``gt_depths.npz``, a corrupt ``kitti_gt.json``, a
ground-truth option that contradicts the ground-truth folder, more than 1024 threads, an option
name that does not exist such as ``crop="middle"``) raises
:class:`KittiEvalError`, a ``ValueError``; other I/O failures (a full disk) raise ``OSError``;
wrong argument types raise ``TypeError``. Messages name the file. A bug inside the native code
raises ``RuntimeError`` (never a ``PanicException``).

Ground-truth options (``gt_depth``, ``legacy_sub2ind``, ``eval_split``, ``annotated_root``):
``None`` means "not given": an ``export-gt`` folder's own (its ``kitti_gt.json``), else the
default. Given, one that contradicts the folder, or that the ground truth cannot honour (dense
maps record no options), is an error. Every report records the protocol and the ground truth's
options under ``protocol`` (``protocol["ground_truth"]``).

The ``export-gt`` folder format (readable with ``numpy.load``, no pickle)::

    GT/kitti_gt.json   format marker and options
    GT/index.tsv       index, drive, frame, side, height, width, start, count
    GT/offsets.npy     <i8 (N+1,)   frame i owns entries offsets[i]..offsets[i+1]
    GT/shapes.npy      <i8 (N, 2)   (height, width)
    GT/pixels.npy      <u4 (total,) flat pixel index row*width + col
    GT/depth.npy       <f4 (total,) depth in metres

:func:`load_exported_gt` turns it into dense maps.

monodepth2's ``gt_depths.npz`` (``np.savez_compressed(path, data=gt_depths)``; a pickled object
array when the maps differ in size) is read by Rust, not by ``numpy.load``: a restricted reader
accepts only numpy arrays and dtypes of 2-D little-endian float maps and executes nothing, so a
file whose pickle names any other Python object (``os.system``, ``eval``, …) raises
:class:`KittiEvalError`. Pass it as ``evaluate(pred, gt="gt_depths.npz")``, or convert it once
with :func:`convert_gt` (``source`` ``"npz"`` in ``kitti_gt.json``, frames in file order, no split
recorded); both give exactly the same numbers.

Region metrics (``evaluate(..., regions=ROOT)``, ``kitti-eval eval --regions ROOT``): the seven
metrics also over the moving and the static pixels, from moving-object masks. For the split line
``<date>/<drive> <frame> l|r`` the mask is a 16-bit (or 8-bit) grayscale PNG at
``ROOT/<date>/<drive>/moving_02/data/<frame:010d>.png`` (``moving_03`` for ``r``; ``sfmdepth
synth`` writes them beside ``image_02/``), the size of the ground-truth map: value = moving-object
instance id, 0 = static. It needs split lines (``split=``, or an ``export-gt`` folder that records
them). The rows:

* all pixels — the top-level metrics, exactly as without ``regions``;
* ``moving`` — valid ground-truth pixels (inside the crop and the depth range) with mask > 0;
* ``static`` — valid ground-truth pixels with mask == 0.

Each frame's median-scaling ratio is computed **once**, on all its valid pixels, and every row
scores that same scaled and clamped prediction, so the all-pixel row stays comparable with
published tables. A region's means are over the frames with at least one valid pixel in it;
the others are skipped and counted (``frames_skipped``). ``pred_over_gt`` is the mean over those
frames of the per-frame median of scaled prediction / ground truth over the region: above 1 the
region is predicted too far, below 1 too near. A missing mask raises ``FileNotFoundError`` (naming
the path and the split line); a mask of another size, a colour PNG, or ``regions`` without split
lines raises :class:`KittiEvalError`.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any, Optional, Sequence, Union

import numpy as np

from ._native import kitti as _kitti

KittiEvalError = _kitti.KittiEvalError

PathLike = Union[str, "os.PathLike[str]"]

__all__ = [
    "KittiEvalError",
    "convert_gt",
    "evaluate",
    "evaluate_pose",
    "frame_metrics",
    "gt_depth_from_png",
    "gt_depth_from_velodyne",
    "load_exported_gt",
    "main",
    "poses_from_oxts",
    "read_split",
    "rect_intrinsics",
]


def gt_depth_from_velodyne(
    velo_path: PathLike,
    calib_dir: PathLike,
    cam: int = 2,
    gt_depth: str = "lidar",
    legacy_sub2ind: bool = False,
) -> np.ndarray:
    """Projects one velodyne scan into a depth map (``docs/design.md`` "Evaluation"; spec §4.1).

    Args:
        velo_path: ``velodyne_points/data/<frame>.bin`` (float32 x, y, z, r rows).
        calib_dir: the date folder holding ``calib_cam_to_cam.txt`` and ``calib_velo_to_cam.txt``.
        cam: 2 (left colour) or 3 (right colour).
        gt_depth: ``"lidar"`` (x_velo, the legacy depth of every published table) or ``"camera"``.
        legacy_sub2ind: reproduce monodepth2's duplicate key (differs only in columns 0 and W-1).

    Returns:
        ``(H, W)`` float32 depth in metres, 0 where no point projects; size from ``S_rect_0c``.
    """
    return _kitti.gt_depth_from_velodyne(os.fspath(velo_path), os.fspath(calib_dir), cam, gt_depth, legacy_sub2ind)


def gt_depth_from_png(path: PathLike) -> np.ndarray:
    """Depth ``(H, W)`` float32 of a KITTI 16-bit PNG (``value / 256``; 0 = no data)."""
    return _kitti.gt_depth_from_png(os.fspath(path))


def _f32_2d(name: str, a: Any) -> np.ndarray:
    arr = np.asarray(a)
    if arr.dtype.kind != "f":
        raise TypeError(f"{name} must be a floating-point array, got dtype {arr.dtype}")
    arr = np.squeeze(arr) if arr.ndim == 3 and 1 in (arr.shape[0], arr.shape[-1]) else arr
    if arr.ndim != 2:
        raise KittiEvalError(f"{name} must be a 2-D map (H, W), got shape {np.shape(a)}")
    return np.ascontiguousarray(arr, dtype=np.float32)


def frame_metrics(
    gt: np.ndarray,
    pred: np.ndarray,
    *,
    protocol: str = "monodepth2",
    eval_split: str = "eigen",
    pred_kind: Optional[str] = None,
    mode: str = "mono",
    scale: Optional[float] = None,
    median: Optional[bool] = None,
    crop: Optional[str] = None,
    min_depth: Optional[float] = None,
    max_depth: Optional[float] = None,
    resize_coords: str = "f32",
) -> dict[str, Any]:
    """The evaluation protocol on one frame.

    Args:
        gt: ``(H, W)`` ground-truth depth in metres, 0 = no data.
        pred: ``(h, w)`` prediction (disparity or depth per ``pred_kind``), resized to ``(H, W)``
            with OpenCV's bilinear algorithm.
        protocol, eval_split, pred_kind, mode, scale, crop, min_depth, max_depth, resize_coords:
            as the ``kitti-eval eval`` options (``None`` = the preset's default).
        median: ``False`` disables per-image median scaling (the command line's ``--no-median``);
            ``None`` keeps the preset's; ``True`` with ``mode="stereo"`` is an error.

    Returns:
        ``abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3`` (floats), ``n_valid`` (int) and
        ``ratio`` (the median-scaling ratio, or ``None``).
    """
    return _kitti.frame_metrics(
        _f32_2d("gt", gt),
        _f32_2d("pred", pred),
        protocol,
        eval_split,
        pred_kind,
        mode,
        scale,
        median,
        crop,
        min_depth,
        max_depth,
        resize_coords,
    )


def _frames(name: str, x: Any) -> list[np.ndarray]:
    if isinstance(x, np.ndarray):
        if x.ndim == 4 and x.shape[1] == 1:
            x = x[:, 0]
        if x.ndim != 3:
            raise KittiEvalError(f"{name} must be a stack (N, h, w) or (N, 1, h, w), got shape {x.shape}")
        if x.dtype.kind != "f":
            raise TypeError(f"{name} must be a floating-point array, got dtype {x.dtype}")
        x = np.ascontiguousarray(x, dtype=np.float32)
        return [x[i] for i in range(x.shape[0])]
    return [_f32_2d(f"{name}[{i}]", a) for i, a in enumerate(x)]


def evaluate(
    pred: Union[PathLike, np.ndarray, Sequence[np.ndarray]],
    gt: Union[PathLike, Sequence[np.ndarray]],
    split: Optional[PathLike] = None,
    pred_kind: Optional[str] = None,
    eval_split: Optional[str] = None,
    protocol: str = "monodepth2",
    *,
    mode: str = "mono",
    scale: Optional[float] = None,
    median: Optional[bool] = None,
    crop: Optional[str] = None,
    min_depth: Optional[float] = None,
    max_depth: Optional[float] = None,
    resize_coords: str = "f32",
    eigen_to_benchmark: bool = False,
    threads: int = 0,
    gt_depth: Optional[str] = None,
    legacy_sub2ind: Optional[bool] = None,
    annotated_root: Optional[PathLike] = None,
    regions: Optional[PathLike] = None,
) -> dict[str, Any]:
    """Evaluates a split, exactly as ``kitti-eval eval``.

    Args:
        pred: a ``.npy`` stack or a folder of ``000000.npy`` / ``000000.png`` (path), a stack
            ``(N, h, w)`` / ``(N, 1, h, w)``, or a list of ``(h, w)`` maps, in split order.
        gt: an ``export-gt`` folder, monodepth2's ``gt_depths.npz`` (read without executing its
            pickle; see the module docs), a folder of dense maps named by index, a KITTI raw root
            (with ``split``), or a list of dense ``(H, W)`` maps in metres (0 = none).
        split: split file (required for a raw root; checked against an ``export-gt`` folder).
        pred_kind: ``"disp"`` or ``"depth"`` (default: disp for monodepth2, depth for sfmlearner).
        eval_split: ``"eigen"`` (1e-3 < gt < 80, Garg crop) or ``"eigen_benchmark"``; ``None``:
            an ``export-gt`` folder's (``eigen_benchmark`` for annotated maps), else ``"eigen"``.
        protocol: ``"monodepth2"`` or ``"sfmlearner"``.
        mode, scale, crop, min_depth, max_depth, resize_coords, eigen_to_benchmark, threads,
            gt_depth, legacy_sub2ind, annotated_root: as the command-line options
            (``threads`` at most 1024; ``gt_depth``, ``legacy_sub2ind``: ``None`` = the
            ground-truth folder's, else ``"lidar"`` / ``False``).
        median: ``False`` disables per-image median scaling (the command line's ``--no-median``);
            ``None`` keeps the preset's (on in mono mode); ``True`` with ``mode="stereo"`` is an
            error.
        regions: root of the moving-object masks (``--regions``; see the module docs), or
            ``None``. Needs split lines.

    Returns:
        The JSON document as a dict: ``abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3`` (means over
        images), ``ratio_median``, ``ratio_std`` (``None`` without median scaling), ``n_frames``,
        ``protocol`` (the resolved protocol and, under ``ground_truth``, the ground truth's
        ``type``, ``path``, ``source``, ``gt_depth`` and ``legacy_sub2ind``) and ``per_image`` (a
        list of dicts with the metrics, ``n_valid``, ``ratio``). With ``regions``, also
        ``regions``: ``{"moving": {...}, "static": {...}, "root": str}``, each region with the
        seven metrics (means over the frames that have a pixel of it; ``None`` when none has),
        ``frames``, ``frames_skipped``, ``pixels`` and ``pred_over_gt``; and each ``per_image``
        entry a ``regions`` dict ``{"moving": ..., "static": ...}`` of the seven metrics,
        ``pixels`` and ``pred_over_gt`` (``None`` for a region without a valid pixel in the frame).
        Without ``regions`` the document has no such key.
    """
    kw: dict[str, Any] = {}
    if isinstance(pred, (str, os.PathLike)):
        kw["pred_path"] = os.fspath(pred)
    else:
        kw["pred_frames"] = _frames("pred", pred)
    if isinstance(gt, (str, os.PathLike)):
        kw["gt_path"] = os.fspath(gt)
    else:
        kw["gt_frames"] = _frames("gt", gt)
    doc = _kitti.evaluate(
        **kw,
        split=None if split is None else os.fspath(split),
        protocol=protocol,
        eval_split=eval_split,
        pred_kind=pred_kind,
        mode=mode,
        scale=scale,
        median=median,
        crop=crop,
        min_depth=min_depth,
        max_depth=max_depth,
        resize_coords=resize_coords,
        eigen_to_benchmark=eigen_to_benchmark,
        threads=threads,
        gt_depth=gt_depth,
        legacy_sub2ind=legacy_sub2ind,
        annotated_root=None if annotated_root is None else os.fspath(annotated_root),
        regions=None if regions is None else os.fspath(regions),
    )
    return json.loads(doc)


def convert_gt(npz: PathLike, out: PathLike) -> tuple[int, int]:
    """Converts monodepth2's ``gt_depths.npz`` into an ``export-gt`` folder (``kitti-eval convert-gt``).

    The npz is read by the restricted Rust reader (no pickle code runs); the folder is written
    atomically, and nothing is written when the file is refused.

    Args:
        npz: ``gt_depths.npz`` (a zip holding ``data.npy``: an object array of 2-D float maps, or a
            plain ``(N, H, W)`` float stack).
        out: the output folder (created if needed).

    Returns:
        ``(n_frames, n_pixels)``: maps written and ground-truth pixels (depth > 0) in all.
    """
    n_frames, n_pixels = _kitti.convert_gt(os.fspath(npz), os.fspath(out))
    return int(n_frames), int(n_pixels)


def evaluate_pose(
    pred: PathLike, gt: PathLike, gt_format: str = "kitti", calib: Optional[PathLike] = None
) -> dict[str, Any]:
    """Scores a camera trajectory (``kitti-eval pose``): SfMLearner's snippet ATE and the Sim(3) ATE.

    Args:
        pred: predicted trajectory, KITTI pose format (12 numbers a line: the first 3 rows of the
            4x4 camera-to-world matrix, row-major), one line per frame.
        gt: a KITTI pose file, or with ``gt_format="oxts"`` a KITTI raw drive folder
            (``<drive>/oxts/data/*.txt``).
        gt_format: ``"kitti"`` or ``"oxts"``.
        calib: the date folder of the calibration files (``"oxts"`` only; default the drive's parent).

    Returns:
        The JSON document of ``kitti-eval pose --json``: ``n_frames``, ``n_snippets``,
        ``snippet_ate_mean``, ``snippet_ate_std`` (population), ``snippet_ate`` (per snippet),
        ``ate_rmse`` and ``sim3_scale``; lengths in ground-truth units (metres).
    """
    doc = _kitti.evaluate_pose(os.fspath(pred), os.fspath(gt), gt_format, None if calib is None else os.fspath(calib))
    return json.loads(doc)


def poses_from_oxts(drive: PathLike, calib: Optional[PathLike] = None) -> np.ndarray:
    """Camera-2 camera-to-world poses of a KITTI raw drive from its OXTS records.

    The chain is IMU -> velodyne -> camera 0 -> rectified -> camera 2 (see
    ``kitti_eval::pose::cam2_from_imu``), with the devkit's Mercator projection; the first pose
    is the identity.

    Returns:
        ``(N, 4, 4)`` float64, one pose per ``oxts/data/*.txt`` file in frame order.
    """
    return _kitti.poses_from_oxts(os.fspath(drive), None if calib is None else os.fspath(calib))


def read_split(path: PathLike) -> list[tuple[str, int, str, int]]:
    """The entries of a split file as ``(drive, frame, side, line_no)``, in file order.

    Lines are monodepth2's ``<date>/<drive> <frame> l|r`` (frame padded or not) or SfMLearner's
    ``<date>/<drive>/image_02/data/<frame>.png``; blank lines are skipped, a leading byte-order
    mark is dropped. A malformed line (an invisible character, a drive that is not two folder
    names, a frame that is not digits, a side other than ``l``/``r``) or a file without entries
    raises :class:`KittiEvalError` naming the file and line; a missing file ``FileNotFoundError``.
    This is the parser of evaluation, training and prediction alike.
    """
    return _kitti.read_split(os.fspath(path))


def rect_intrinsics(path: PathLike, cam: int = 2) -> tuple[np.ndarray, Optional[tuple[int, int]]]:
    """``(K (3, 3) float64, (width, height) or None)`` of camera `cam` (0–3) from
    ``calib_cam_to_cam.txt``: ``K`` is the left 3×3 block of ``P_rect_0<cam>``, which must be a
    pinhole projection; the size is ``S_rect_0<cam>`` (``None`` without that line).

    Raises :class:`KittiEvalError` naming file, line and key (a key given twice, a token that is
    not a finite number, a wrong count); ``FileNotFoundError`` for a missing file.
    """
    k, size = _kitti.rect_intrinsics(os.fspath(path), cam)
    return np.asarray(k, dtype=np.float64).reshape(3, 3), size


def load_exported_gt(folder: PathLike) -> list[np.ndarray]:
    """Dense ``(H, W)`` float32 maps of an ``export-gt`` folder, in split order (plain numpy)."""
    folder = Path(folder)
    offsets = np.load(folder / "offsets.npy")
    shapes = np.load(folder / "shapes.npy")
    pixels = np.load(folder / "pixels.npy")
    depth = np.load(folder / "depth.npy")
    out = []
    for i, (h, w) in enumerate(shapes):
        gt = np.zeros((int(h), int(w)), np.float32)
        a, b = offsets[i], offsets[i + 1]
        gt.flat[pixels[a:b]] = depth[a:b]
        out.append(gt)
    return out


def main(argv: Optional[list[str]] = None) -> int:
    """The ``kitti-eval`` command line; returns the exit code (0 ok, 1 error, 2 usage)."""
    args = sys.argv[1:] if argv is None else list(argv)
    sys.stdout.flush()
    sys.stderr.flush()
    return int(_kitti.run_cli(["kitti-eval", *args]))


if __name__ == "__main__":
    raise SystemExit(main())
