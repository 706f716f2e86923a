"""Depth map files that other tools read: KITTI 16-bit depth PNGs and coloured ``.ply`` point clouds.

* **KITTI depth PNG** — the format of KITTI's annotated depth maps (Uhrig et al. 2017) and of
  kitti-eval's ``--gt`` folders: ``uint16``, ``value = round(depth_m · 256)``, ``0`` = no depth.
  Depths beyond 65535/256 ≈ 256 m are clipped to 65535 (the format's largest value).
* **PLY** — binary little-endian, one vertex per pixel with a depth: ``float x y z`` (metres, or
  the prediction's units, in the camera frame: x right, y down, z forward — docs/design.md
  "Conventions") and ``uchar red green blue``. The points are ``d · K⁻¹ (u, v, 1)ᵀ``, computed by
  warpcore's ``points_from_depth`` (the one implementation of the back-projection).

Every file says which scale it carries: the PLY in a header ``comment``, the PNGs and ``.npy``
files in the ``depth_scale.json`` that :func:`sfmdepth.predict.infer` writes beside them.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Union

import numpy as np
import warpcore

from .data.image_io import check_shape, save_png16_atomic
from .files import write_atomic

PathLike = Union[str, "os.PathLike[str]"]

#: KITTI's depth PNG: metres × 256 in a uint16.
KITTI_DEPTH_FACTOR = 256.0
KITTI_DEPTH_MAX = 65535


def kitti_depth_png_values(depth: np.ndarray) -> np.ndarray:
    """``uint16`` values of the KITTI depth PNG of ``depth (H, W)``: ``round(d · 256)``, 0 where
    ``d`` is not a finite positive number, clipped to 65535."""
    check_shape(depth, (None, None), "depth")
    d = np.asarray(depth, dtype=np.float64)
    ok = np.isfinite(d) & (d > 0)
    values = np.where(ok, np.rint(np.where(ok, d, 0.0) * KITTI_DEPTH_FACTOR), 0.0)
    # A positive depth below 1/512 m would round to 0 (= "no depth"): keep it as the smallest value.
    values = np.where(ok & (values < 1), 1.0, values)
    return np.minimum(values, KITTI_DEPTH_MAX).astype(np.uint16)


def save_kitti_depth_png(path: PathLike, depth: np.ndarray) -> Path:
    """Write ``depth (H, W)`` as a KITTI 16-bit depth PNG, atomically (readable by kitti-eval)."""
    return save_png16_atomic(path, kitti_depth_png_values(depth))


def point_cloud(depth: np.ndarray, K: np.ndarray, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points and colours of every pixel with a finite positive depth.

    Args:
        depth: ``(H, W)`` depth.
        K: ``(3, 3)`` pixel intrinsics at the depth map's resolution.
        rgb: ``(3, H, W)`` uint8 colours.

    Returns:
        ``(points (N, 3) float32, colours (N, 3) uint8)`` in row-major pixel order.
    """
    check_shape(depth, (None, None), "depth")
    h, w = depth.shape
    check_shape(K, (3, 3), "K")
    check_shape(rgb, (3, h, w), "rgb")
    d = np.ascontiguousarray(depth, dtype=np.float32)
    xyz = warpcore.points_from_depth(d, np.ascontiguousarray(K, dtype=np.float32))  # (3, H, W)
    keep = (np.isfinite(d) & (d > 0)).reshape(-1)
    points = xyz.reshape(3, -1).T[keep]
    colours = np.ascontiguousarray(rgb, dtype=np.uint8).reshape(3, -1).T[keep]
    return np.ascontiguousarray(points, dtype=np.float32), np.ascontiguousarray(colours)


def save_ply(path: PathLike, points: np.ndarray, colours: np.ndarray, comments: tuple[str, ...] = ()) -> Path:
    """Write a binary little-endian PLY of ``points (N, 3)`` with ``colours (N, 3)`` uint8, atomically."""
    check_shape(points, (None, 3), "points")
    check_shape(colours, (points.shape[0], 3), "colours")
    for c in comments:
        if "\n" in c or "\r" in c:
            raise ValueError(f"a PLY comment must be one line, got {c!r}")
    header = ["ply", "format binary_little_endian 1.0"]
    header += [f"comment {c}" for c in comments]
    header += [
        f"element vertex {points.shape[0]}",
        "property float x",
        "property float y",
        "property float z",
        "property uchar red",
        "property uchar green",
        "property uchar blue",
        "end_header",
    ]
    vertex = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")])
    rows = np.empty(points.shape[0], dtype=vertex)
    for i, name in enumerate("xyz"):
        rows[name] = points[:, i]
    for i, name in enumerate("rgb"):
        rows[name] = colours[:, i]
    blob = ("\n".join(header) + "\n").encode("ascii") + rows.tobytes()
    return write_atomic(path, lambda f: f.write(blob))
