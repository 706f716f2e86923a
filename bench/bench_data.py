"""Data loading speed: KITTI triplets at 128×416 through a DataLoader (2 workers), decoding the
1242×375 PNGs vs reading the `sfmdepth prepare` cache; the cost of one PNG decode and resize;
and the synthetic generator's rendering speed. Prints figures and ratios; asserts nothing."""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, RandomSampler

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
from conftest import kitti_sample_root  # noqa: E402

from sfmdepth.data import KittiRawDataset  # noqa: E402
from sfmdepth.data.image_io import read_rgb_uint8  # noqa: E402
from sfmdepth.data.prepare import prepare  # noqa: E402
from sfmdepth.data.synth import synthesize  # noqa: E402

DRIVE = "2011_09_26/2011_09_26_drive_0013_sync"
HEIGHT, WIDTH = 128, 416
SAMPLES = 240
WORKERS = 2
BATCH = 8


def loader_rate(ds) -> float:
    """Samples per second of a DataLoader over `ds` (after one warm-up batch)."""
    sampler = RandomSampler(ds, replacement=True, num_samples=SAMPLES, generator=torch.Generator().manual_seed(0))
    loader = DataLoader(ds, batch_size=BATCH, sampler=sampler, num_workers=WORKERS, persistent_workers=False)
    it = iter(loader)
    next(it)
    start = time.perf_counter()
    n = 0
    for batch in it:
        n += batch["img_tgt"].shape[0]
    return n / (time.perf_counter() - start)


def main() -> None:
    root = kitti_sample_root()
    if not (root / DRIVE).is_dir():
        print(f"bench_data: KITTI sample not found at {root}; skipping the loader figures")
    else:
        with tempfile.TemporaryDirectory() as tmp:
            split = Path(tmp) / "split.txt"
            split.write_text("".join(f"{DRIVE} {f} l\n" for f in range(1, 11)))
            png = root / DRIVE / "image_02" / "data" / "0000000005.png"
            reps = 20
            t0 = time.perf_counter()
            for _ in range(reps):
                read_rgb_uint8(png)
            t_decode = (time.perf_counter() - t0) / reps * 1e3
            t0 = time.perf_counter()
            for _ in range(reps):
                read_rgb_uint8(png, HEIGHT, WIDTH)
            t_both = (time.perf_counter() - t0) / reps * 1e3
            cache = Path(tmp) / "cache"
            prepare(root, split, HEIGHT, WIDTH, cache)
            npy = next((cache / f"{HEIGHT}x{WIDTH}").rglob("*.npy"))
            t0 = time.perf_counter()
            for _ in range(reps * 5):
                np.load(npy)
            t_npy = (time.perf_counter() - t0) / (reps * 5) * 1e3
            print(
                f"one frame: PNG 1242x375 decode {t_decode:.2f} ms, decode+resize {t_both:.2f} ms, "
                f"cached .npy {t_npy:.3f} ms  (cache {t_both / t_npy:.0f}x faster)"
            )
            plain = KittiRawDataset(root, split, HEIGHT, WIDTH, augment=True)
            cached = KittiRawDataset(root, split, HEIGHT, WIDTH, augment=True, cache_dir=cache)
            r_png = loader_rate(plain)
            r_cache = loader_rate(cached)
            print(
                f"DataLoader {WORKERS} workers, batch {BATCH}, {HEIGHT}x{WIDTH}, augment on, {SAMPLES} samples "
                f"(cpus: {os.cpu_count()}):"
            )
            print(f"  PNG decode  {r_png:7.1f} samples/s  ({1e3 / r_png:.1f} ms/sample)")
            print(
                f"  prepare cache {r_cache:7.1f} samples/s  ({1e3 / r_cache:.1f} ms/sample)  ratio {r_cache / r_png:.1f}x"
            )
    with tempfile.TemporaryDirectory() as tmp:
        n = 20
        t0 = time.perf_counter()
        synthesize(Path(tmp) / "s", seed=0, num_drives=1, frames_per_drive=n)
        dt = time.perf_counter() - t0
        print(
            f"synth 416x128: {n} frames (image + depth + 64-beam scan) in {dt:.2f} s = {n / dt:.1f} frames/s "
            f"({dt / n * 1e3:.0f} ms/frame); the default 3 drives x 100 frames ~ {300 * dt / n:.0f} s"
        )


if __name__ == "__main__":
    main()
