"""``sfmdepth prepare``: cache KITTI frames resized to the training size, as uint8 ``.npy``.

Decoding a 1242×375 PNG and resizing it costs ~10 ms, three times per sample; reading the
cached 416×128 uint8 array costs well under 1 ms (figures: ``bench/bench_data.py``). The cache
holds every frame a split needs (targets and both neighbours)::

    <out>/<H>x<W>/manifest.json                                 format, size, source root
    <out>/<H>x<W>/<date>/<drive>/image_0<cam>/data/%010d.npy    uint8 (3, H, W)

Pixels are those of `sfmdepth.data.image_io.read_rgb_uint8` (Pillow bilinear, uint8), so
``KittiRawDataset(..., cache_dir=out)`` yields the same samples bit for bit. Existing cache files
are kept (a rerun resumes); every frame is checked against its calibration's image size.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Dict, Tuple

from .errors import DataError
from .image_io import read_rgb_uint8, save_npy_atomic, write_atomic
from .kitti import CACHE_FORMAT, SOURCE_OFFSETS, cache_frame_path, cache_root, intrinsics_from_calib, read_split

__all__ = ["prepare", "add_arguments", "run"]

_Job = Tuple[str, str, Tuple[int, int], int, int, str]  # src, dst, size, height, width, where


def _cache_one(job: _Job) -> None:
    src, dst, size, height, width, where = job
    try:
        img, size0 = read_rgb_uint8(src, height, width)
    except DataError as exc:
        raise DataError(f"{where}: {exc}") from None
    if size0 != size:
        raise DataError(f"{where}: image {src} is {size0[0]}x{size0[1]} but its calibration says {size[0]}x{size[1]}")
    save_npy_atomic(dst, img)


def prepare(
    root, split_file, height: int, width: int, out_dir, jobs: int = 1, progress: bool = False
) -> Dict[str, int]:
    """Cache the frames of a split at (height, width).

    Args:
        root: KITTI raw root.
        split_file: monodepth2-style split file.
        height: training height.
        width: training width.
        out_dir: cache folder (the ``cache_dir`` of `KittiRawDataset`).
        jobs: worker processes.
        progress: print a summary line to stderr.

    Returns:
        ``{"frames": n needed, "written": n written now, "existing": n already cached}``.

    Raises:
        DataError: a missing or corrupt frame or calibration (the split line is named).
    """
    root, out_dir = Path(root), Path(out_dir)
    if int(height) < 1 or int(width) < 1:
        raise ValueError(f"height and width must be positive, got {height}×{width}")
    entries = read_split(split_file)
    sizes: Dict[Tuple[str, int], Tuple[int, int]] = {}
    todo: Dict[Path, _Job] = {}
    existing = 0
    frames = 0
    seen = set()
    for entry in entries:
        key = (entry.date, entry.camera)
        if key not in sizes:
            try:
                sizes[key] = intrinsics_from_calib(entry.calib_path(root), entry.camera)[1]
            except DataError as exc:
                raise DataError(f"{entry.where()}: {exc}") from None
        for offset in (0,) + SOURCE_OFFSETS:
            frame = entry.frame + offset
            dst = cache_frame_path(out_dir, height, width, entry.drive, entry.camera, frame)
            if dst in seen:
                continue
            seen.add(dst)
            frames += 1
            src = entry.image_path(root, frame)
            if not src.is_file():
                raise DataError(
                    f"{entry.where()}: frame {frame} of {entry.drive} (offset {offset:+d}) not found: {src}"
                )
            if dst.is_file():
                existing += 1
                continue
            todo[dst] = (str(src), str(dst), sizes[key], int(height), int(width), entry.where())
    started = time.perf_counter()
    if jobs > 1 and len(todo) > 1:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            for _ in pool.map(_cache_one, todo.values(), chunksize=16):
                pass
    else:
        for job in todo.values():
            _cache_one(job)
    manifest = {
        "format": CACHE_FORMAT,
        "height": int(height),
        "width": int(width),
        "source_root": str(root.resolve()),
        "resize": "pillow-bilinear-uint8",
        "layout": "<drive>/image_0<cam>/data/%010d.npy uint8 (3, H, W)",
    }
    text = json.dumps(manifest, indent=2) + "\n"
    write_atomic(cache_root(out_dir, height, width) / "manifest.json", lambda f: f.write(text.encode()))
    if progress:
        dt = time.perf_counter() - started
        rate = len(todo) / dt if dt > 0 else float("inf")
        print(
            f"prepare: {frames} frames, {len(todo)} written ({rate:.0f}/s), {existing} already cached", file=sys.stderr
        )
    return {"frames": frames, "written": len(todo), "existing": existing}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``sfmdepth prepare``."""
    parser.add_argument("--root", required=True, type=Path, help="KITTI raw root")
    parser.add_argument("--split", required=True, type=Path, help="split file (<date>/<drive> <frame> l|r)")
    parser.add_argument("--height", type=int, default=128, help="training height in pixels")
    parser.add_argument("--width", type=int, default=416, help="training width in pixels")
    parser.add_argument("--out", required=True, type=Path, help="cache folder (pass it as the dataset's cache_dir)")
    parser.add_argument("--jobs", type=int, default=1, help="worker processes")


def run(args: argparse.Namespace) -> int:
    """Run ``sfmdepth prepare`` with parsed `args`; returns the exit code."""
    try:
        stats = prepare(args.root, args.split, args.height, args.width, args.out, jobs=args.jobs, progress=True)
    except (DataError, ValueError, OSError) as exc:
        print(f"sfmdepth prepare: error: {exc}", file=sys.stderr)
        return 2
    print(f"prepare: cache {cache_root(args.out, args.height, args.width)} holds {stats['frames']} frames")
    return 0


if __name__ == "__main__":  # pragma: no cover - convenience
    _parser = argparse.ArgumentParser(prog="python -m sfmdepth.data.prepare", description=__doc__.splitlines()[0])
    add_arguments(_parser)
    raise SystemExit(run(_parser.parse_args()))
