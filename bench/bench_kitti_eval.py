"""kitti-eval vs numpy: a full Eigen evaluation (697 frames) and export-gt on real-size scans.

Data (seeded, cached under $TMPDIR/sfmdepth_bench_kitti_v1): 697 synthetic ground-truth frames at
the five KITTI image sizes in Eigen proportions, LiDAR-like (64 beams over the lower image, about
5 % of pixels), written in the export-gt format with numpy; monodepth2-like disparities
(697, 192, 640) float32 (343 MB); and 40 synthetic velodyne scans of 120 000 points with a
KITTI-like calibration. Prints milliseconds and ratios; asserts nothing.

export-gt: every row does the same work per frame (read both calibration files and the .bin scan
from disk, project as spec §4.1, build the frame's ground-truth map); the binary also writes its
GT folder, the numpy rows keep dense maps in memory. Three numpy versions: monodepth2's
`generate_depth_map` vectorised with either duplicate rule (np.minimum.at; argsort by depth +
assignment), and as shipped (a Python loop over `Counter` duplicates, legacy key), also with the
`np.savez_compressed` of the dense maps that its `export_gt_depth.py` ends with. Also the floor:
the time to read the scans' bytes at all. Run on synthetic scans (random point order) and, when
`../shared/data/kitti_sample` (or $SFMDEPTH_KITTI_SAMPLE) exists, on its real scans.
"""

from __future__ import annotations

import json
import os
import resource
from collections import Counter
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
BIN = REPO / "target" / "release" / "kitti-eval"
CACHE = Path(tempfile.gettempdir()) / "sfmdepth_bench_kitti_v2"
# (height, width, frames) of the Eigen test split per date (spec §2).
SIZES = [(375, 1242, 522), (370, 1224, 25), (374, 1238, 25), (370, 1226, 75), (376, 1241, 50)]
N_SCANS = 40


def make_eval_data() -> tuple[Path, Path]:
    gt_dir, pred = CACHE / "gt", CACHE / "pred_disps.npy"
    if (gt_dir / "kitti_gt.json").is_file() and pred.is_file():
        return gt_dir, pred
    CACHE.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    shapes, pixels, depth, offsets, rows = [], [], [], [0], ["index\tdrive\tframe\tside\theight\twidth\tstart\tcount"]
    i = 0
    for h, w, n in SIZES:
        for _ in range(n):
            beams = np.linspace(0.4 * h, h - 1, 64).astype(np.int64)
            r = np.repeat(beams, w // 4)
            c = rng.integers(0, w, r.size)
            flat = np.unique(r * w + c)
            d = (4.0 + 76.0 * (1.0 - (flat // w - 0.4 * h) / (0.6 * h)) + rng.normal(0, 1, flat.size)).clip(1.0, 90.0)
            shapes.append((h, w))
            pixels.append(flat.astype(np.uint32))
            depth.append(d.astype(np.float32))
            rows.append(f"{i}\tsynthetic/drive\t{i}\tl\t{h}\t{w}\t{offsets[-1]}\t{flat.size}")
            offsets.append(offsets[-1] + flat.size)
            i += 1
    tmp = CACHE / "gt.tmp"
    tmp.mkdir(exist_ok=True)
    np.save(tmp / "offsets.npy", np.array(offsets, np.int64))
    np.save(tmp / "shapes.npy", np.array(shapes, np.int64))
    np.save(tmp / "pixels.npy", np.concatenate(pixels))
    np.save(tmp / "depth.npy", np.concatenate(depth))
    (tmp / "index.tsv").write_text("\n".join(rows) + "\n")
    # The complete marker: kitti-eval validates every field (an incomplete one is refused).
    marker = {
        "format": "kitti-eval-gt",
        "version": 1,
        "n_frames": len(shapes),
        "n_pixels": offsets[-1],
        "source": "velodyne",
        "gt_depth": "lidar",
        "legacy_sub2ind": False,
    }
    (tmp / "kitti_gt.json").write_text(json.dumps(marker) + "\n")
    os.replace(tmp, gt_dir)
    disp = (1.0 / rng.uniform(3.0, 60.0, size=(697, 192, 640))).astype(np.float32)
    np.save(CACHE / "pred.tmp.npy", disp)
    os.replace(CACHE / "pred.tmp.npy", pred)
    return gt_dir, pred


def numpy_eval(gt_dir: Path, pred_path: Path, sparse: bool) -> float:
    """monodepth2's eigen protocol in numpy (resize → mask → median → clamp → metrics → mean).

    sparse=False resizes whole maps (what monodepth2 does); sparse=True only at GT pixels.
    """
    offsets, shapes = np.load(gt_dir / "offsets.npy"), np.load(gt_dir / "shapes.npy")
    pixels, depth = np.load(gt_dir / "pixels.npy"), np.load(gt_dir / "depth.npy")
    preds = np.load(pred_path, mmap_mode="r")
    sh, sw = preds.shape[1:]
    errors, ratios = [], []
    for i, (H, W) in enumerate(shapes):

        def taps(n_src, n_dst, reset):
            f = ((np.arange(n_dst) + 0.5) * (n_src / n_dst) - 0.5).astype(np.float32)
            s = np.floor(f)
            f = (f - s).astype(np.float32)
            s = s.astype(np.int64)
            if reset:
                f[(s < 0) | (s >= n_src - 1)] = 0
                s = np.clip(s, 0, n_src - 1)
            return np.clip(s, 0, n_src - 1), np.clip(s + 1, 0, n_src - 1), np.float32(1) - f, f

        x0, x1, a0, a1 = taps(sw, W, True)
        y0, y1, b0, b1 = taps(sh, H, False)
        src = np.asarray(preds[i])
        a, b = offsets[i], offsets[i + 1]
        pix, g = pixels[a:b].astype(np.int64), depth[a:b]
        rr, cc = pix // W, pix % W
        r0, r1, c0, c1 = np.array([0.40810811 * H, 0.99189189 * H, 0.03594771 * W, 0.96405229 * W]).astype(np.int32)
        if sparse:
            m = (rr >= r0) & (rr < r1) & (cc >= c0) & (cc < c1) & (g > 1e-3) & (g < 80)
            rr, cc, g = rr[m], cc[m], g[m]
            t0 = src[y0[rr], x0[cc]] * a0[cc] + src[y0[rr], x1[cc]] * a1[cc]
            t1 = src[y1[rr], x0[cc]] * a0[cc] + src[y1[rr], x1[cc]] * a1[cc]
            p = 1.0 / (t0 * b0[rr] + t1 * b1[rr])
        else:
            gt = np.zeros((H, W), np.float32)
            gt.flat[pix] = g
            t = src[:, x0] * a0 + src[:, x1] * a1
            disp = t[y0] * b0[:, None] + t[y1] * b1[:, None]
            crop = np.zeros((H, W), bool)
            crop[r0:r1, c0:c1] = True
            mask = (gt > 1e-3) & (gt < 80) & crop
            g, p = gt[mask], 1.0 / disp[mask]
        ratio = np.median(g) / np.median(p)
        ratios.append(ratio)
        p = np.clip(p * ratio, 1e-3, 80)
        th = np.maximum(g / p, p / g)
        errors.append(
            [
                np.mean(np.abs(g - p) / g),
                np.mean((g - p) ** 2 / g),
                np.sqrt(np.mean((g - p) ** 2)),
                np.sqrt(np.mean((np.log(g) - np.log(p)) ** 2)),
                np.mean(th < 1.25),
                np.mean(th < 1.25**2),
                np.mean(th < 1.25**3),
            ]
        )
    return float(np.mean(errors, axis=0)[0])


CALIB_CAM = """calib_time: 09-Jan-2012 13:57:47
S_rect_02: 1.242000e+03 3.750000e+02
R_rect_00: 9.999e-01 9.8e-03 -7.4e-03 -9.9e-03 9.999e-01 -4.3e-03 7.4e-03 4.4e-03 1.0e+00
P_rect_02: 7.215377e+02 0.0 6.095593e+02 4.485728e+01 0.0 7.215377e+02 1.728540e+02 2.163791e-01 0.0 0.0 1.0 2.745884e-03
"""
CALIB_VELO = """R: 7.5e-03 -1.0e+00 -6.2e-04 1.5e-02 7.3e-04 -1.0e+00 1.0e+00 7.5e-03 1.5e-02
T: -4.1e-03 -7.6e-02 -2.7e-01
"""


def make_raw_data() -> tuple[Path, Path]:
    raw, split = CACHE / "raw", CACHE / "raw_split.txt"
    if split.is_file():
        return raw, split
    rng = np.random.default_rng(1)
    date = raw / "2011_09_26"
    velo = date / "2011_09_26_drive_0001_sync" / "velodyne_points" / "data"
    velo.mkdir(parents=True, exist_ok=True)
    (date / "calib_cam_to_cam.txt").write_text(CALIB_CAM)
    (date / "calib_velo_to_cam.txt").write_text(CALIB_VELO)
    for f in range(N_SCANS):
        # 64 beams × 1875 azimuths: a full 360° sweep, as the HDL-64E gives (~120k points).
        az = rng.uniform(-np.pi, np.pi, 120_000)
        el = np.deg2rad(rng.choice(np.linspace(-24.8, 2.0, 64), 120_000))
        rng_m = rng.uniform(2, 80, 120_000)
        pts = np.stack(
            [rng_m * np.cos(el) * np.cos(az), rng_m * np.cos(el) * np.sin(az), rng_m * np.sin(el), rng.random(120_000)],
            1,
        ).astype("<f4")
        pts.tofile(velo / f"{f:010d}.bin")
    split.write_text("".join(f"2011_09_26/2011_09_26_drive_0001_sync {f:010d} l\n" for f in range(N_SCANS)))
    return raw, split


def _read_calib(path: Path) -> dict[str, np.ndarray]:
    """A KITTI calibration text file as monodepth2's `read_calib_file` reads it (numeric keys only)."""
    out = {}
    for line in path.read_text().splitlines():
        k, _, v = line.partition(":")
        try:
            out[k] = np.array([float(x) for x in v.split()])
        except ValueError:
            pass
    return out


def numpy_gt_map(raw: Path, drive: str, frame: int, dedupe: str) -> np.ndarray:
    """Ground truth (H, W) float32 of one split line: spec §4.1 as users run it in numpy.

    monodepth2's `generate_depth_map` style, vectorised: read both calibration files (per frame,
    as it does), `np.fromfile` the scan, keep x >= 0, project in f64, round − 1, keep in-image,
    depth = x_velo, per-pixel minimum (correct key; its Python loop over `Counter` duplicates
    replaced by `np.minimum.at`, or by sorting by depth and assigning: `dedupe="minimum.at"|"sort"`).
    """
    date = raw / drive.split("/")[0]
    cam, v2c = _read_calib(date / "calib_cam_to_cam.txt"), _read_calib(date / "calib_velo_to_cam.txt")
    Tv = np.eye(4)
    Tv[:3, :3], Tv[:3, 3] = v2c["R"].reshape(3, 3), v2c["T"]
    Rr = np.eye(4)
    Rr[:3, :3] = cam["R_rect_00"].reshape(3, 3)
    M = cam["P_rect_02"].reshape(3, 4) @ Rr @ Tv
    W, H = (int(x) for x in cam["S_rect_02"])
    velo = np.fromfile(raw / drive / "velodyne_points" / "data" / f"{frame:010d}.bin", np.float32).reshape(-1, 4)
    velo = velo[velo[:, 0] >= 0]
    velo[:, 3] = 1
    uvw = velo @ M.T  # float64
    col = np.round(uvw[:, 0] / uvw[:, 2]) - 1
    row = np.round(uvw[:, 1] / uvw[:, 2]) - 1
    k = (col >= 0) & (row >= 0) & (col < W) & (row < H)
    key = row[k].astype(np.int64) * W + col[k].astype(np.int64)
    d = velo[k, 0].astype(np.float64)
    if dedupe == "minimum.at":
        depth = np.full(H * W, np.inf)
        np.minimum.at(depth, key, d)
        depth[np.isinf(depth)] = 0
    else:
        depth = np.zeros(H * W)
        order = np.argsort(-d)  # each pixel's smallest depth is written last
        depth[key[order]] = d[order]
    depth[depth < 0] = 0
    return depth.reshape(H, W).astype(np.float32)


def monodepth2_gt_map(raw: Path, drive: str, frame: int) -> np.ndarray:
    """monodepth2's `generate_depth_map` as shipped (its `export_gt_depth.py` calls it per frame):
    the legacy `sub2ind` key and a Python loop over `Counter` duplicates, each resolved with an
    `np.where` over all kept points. Restated here (same steps, same order), not copied."""
    date = raw / drive.split("/")[0]
    cam, v2c = _read_calib(date / "calib_cam_to_cam.txt"), _read_calib(date / "calib_velo_to_cam.txt")
    velo2cam = np.vstack((np.hstack((v2c["R"].reshape(3, 3), v2c["T"][:, None])), [0, 0, 0, 1.0]))
    rect = np.eye(4)
    rect[:3, :3] = cam["R_rect_00"].reshape(3, 3)
    p_velo2im = cam["P_rect_02"].reshape(3, 4) @ rect @ velo2cam
    W, H = (int(x) for x in cam["S_rect_02"])
    velo = np.fromfile(raw / drive / "velodyne_points" / "data" / f"{frame:010d}.bin", np.float32).reshape(-1, 4)
    velo[:, 3] = 1.0
    velo = velo[velo[:, 0] >= 0, :]
    im = (p_velo2im @ velo.T).T
    im[:, :2] = im[:, :2] / im[:, 2][:, None]
    im[:, 2] = velo[:, 0]
    im[:, 0] = np.round(im[:, 0]) - 1
    im[:, 1] = np.round(im[:, 1]) - 1
    ok = (im[:, 0] >= 0) & (im[:, 1] >= 0) & (im[:, 0] < W) & (im[:, 1] < H)
    im = im[ok]
    depth = np.zeros((H, W))
    depth[im[:, 1].astype(int), im[:, 0].astype(int)] = im[:, 2]
    inds = im[:, 1] * (W - 1) + im[:, 0] - 1
    for dd in [k for k, count in Counter(inds).items() if count > 1]:
        pts = np.where(inds == dd)[0]
        depth[int(im[pts[0], 1]), int(im[pts[0], 0])] = im[pts, 2].min()
    depth[depth < 0] = 0
    return depth.astype(np.float32)


def split_lines(split: Path) -> list[tuple[str, int]]:
    return [(ln.split()[0], int(ln.split()[1])) for ln in split.read_text().splitlines() if ln.strip()]


def numpy_export(raw: Path, split: Path, dedupe: str) -> list[np.ndarray]:
    """Ground truth of every split line, in memory (nothing written)."""
    return [numpy_gt_map(raw, drive, frame, dedupe) for drive, frame in split_lines(split)]


def _cpu_s() -> float:
    """CPU seconds of this process (all threads) plus its finished children."""
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + ch.ru_utime + ch.ru_stime


class Timing:
    """Best wall time and the CPU time of that run, in ms (CPU shows the cost on a busy machine)."""

    def __init__(self, wall: float, cpu: float) -> None:
        self.wall, self.cpu = wall, cpu

    def __str__(self) -> str:
        return f"{self.wall:9.1f} ms wall {self.cpu:9.1f} ms cpu"


def best_ms(fn, repeat: int = 3) -> Timing:
    best = None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), _cpu_s()
        fn()
        t = Timing((time.perf_counter() - t0) * 1e3, (_cpu_s() - c0) * 1e3)
        if best is None or t.wall < best.wall:
            best = t
    return best


def ratio(a: Timing, b: Timing) -> str:
    return f"ratio {a.wall / b.wall:6.1f}x wall {a.cpu / b.cpu:6.1f}x cpu"


def main() -> None:
    if not BIN.is_file():
        sys.exit(f"{BIN} missing: run `cargo build --release -p kitti-eval` (make bench does)")
    t0 = time.perf_counter()
    gt_dir, pred = make_eval_data()
    raw, split = make_raw_data()
    print(f"data ready in {time.perf_counter() - t0:.1f} s (cache {CACHE})")

    import warpcore.kitti as kitti

    def run_bin(*args):
        subprocess.run([str(BIN), *map(str, args)], check=True, stdout=subprocess.DEVNULL)

    np.load(pred, mmap_mode="r").sum()  # warm the page cache for both sides
    ms_bin = best_ms(lambda: run_bin("eval", "--pred", pred, "--gt", gt_dir))
    ms_py = best_ms(lambda: kitti.evaluate(pred, gt_dir))
    ours = kitti.evaluate(pred, gt_dir)["abs_rel"]
    ms_np_sparse = best_ms(lambda: numpy_eval(gt_dir, pred, sparse=True), repeat=1)
    n_full = 70
    sub = CACHE / "pred_sub.npy"
    if not sub.is_file():
        np.save(sub, np.load(pred, mmap_mode="r")[:n_full])
    # The full-map numpy path is slow: time 70 frames and scale to 697.
    sub_gt = CACHE / "gt_sub"
    if not (sub_gt / "kitti_gt.json").is_file():
        sub_gt.mkdir(exist_ok=True)
        o = np.load(gt_dir / "offsets.npy")
        np.save(sub_gt / "offsets.npy", o[: n_full + 1])
        np.save(sub_gt / "shapes.npy", np.load(gt_dir / "shapes.npy")[:n_full])
        np.save(sub_gt / "pixels.npy", np.load(gt_dir / "pixels.npy")[: o[n_full]])
        np.save(sub_gt / "depth.npy", np.load(gt_dir / "depth.npy")[: o[n_full]])
        (sub_gt / "index.tsv").write_text("".join((gt_dir / "index.tsv").read_text().splitlines(True)[: n_full + 1]))
        (sub_gt / "kitti_gt.json").write_text("{}\n")
    t = best_ms(lambda: numpy_eval(sub_gt, sub, sparse=False), repeat=1)
    ms_np_full = Timing(t.wall * 697 / n_full, t.cpu * 697 / n_full)
    ref = numpy_eval(gt_dir, pred, sparse=True)
    print(
        f"\neval, 697 frames (192x640 disparities -> KITTI sizes, LiDAR-like GT); abs_rel ours {ours:.9f} numpy {ref:.9f}"
    )
    print(f"  kitti-eval binary (end to end, process start incl.)   {ms_bin}")
    print(f"  warpcore.kitti.evaluate (Python API)                  {ms_py}")
    print(f"  numpy, sparse gather at GT pixels                     {ms_np_sparse}   {ratio(ms_np_sparse, ms_bin)}")
    print(f"  numpy, full-map resize as monodepth2 (70 fr. x 697/70){ms_np_full}   {ratio(ms_np_full, ms_bin)}")

    export_rows(raw, split, "synthetic", kitti)
    # The same on the real scans of the repository's KITTI sample (point order as recorded, ~115k
    # points each), when it is there: each scan listed 3 times.
    sample = Path(os.environ.get("SFMDEPTH_KITTI_SAMPLE", REPO.parent / "shared" / "data" / "kitti_sample"))
    bins = sorted(sample.glob("2011_*/2011_*_sync/velodyne_points/data/*.bin"))
    if not bins:
        print(f"\nexport-gt on real scans: skipped, no KITTI sample at {sample} (set SFMDEPTH_KITTI_SAMPLE)")
    else:
        real_split = CACHE / "real_split.txt"
        real_split.write_text("".join(f"{b.parents[3].name}/{b.parents[2].name} {b.stem} l\n" for b in bins) * 3)
        export_rows(sample, real_split, "real (kitti_sample)", kitti)


def export_rows(raw: Path, split: Path, what: str, kitti) -> None:
    """export-gt: the binary (2 threads, 1 thread, legacy key) against the numpy rows."""
    out = CACHE / "gt_export"
    export = [str(BIN), "export-gt", "--raw", str(raw), "--split", str(split), "--out", str(out)]
    run = lambda *extra: subprocess.run([*export, *extra], check=True, stderr=subprocess.DEVNULL)  # noqa: E731
    lines = split_lines(split)
    paths = [raw / d / "velodyne_points" / "data" / f"{f:010d}.bin" for d, f in lines]
    ms_exp1 = best_ms(lambda: run("--threads", "1"), repeat=5)
    ms_legacy = best_ms(lambda: run("--legacy-sub2ind"), repeat=5)
    o, pix, dep = np.load(out / "offsets.npy"), np.load(out / "pixels.npy"), np.load(out / "depth.npy")
    ours = lambda i, m: np.bincount(pix[o[i] : o[i + 1]], dep[o[i] : o[i + 1]], m.size).astype(np.float32)  # noqa: E731
    maps_md2 = [monodepth2_gt_map(raw, d, f) for d, f in lines]
    same_md2 = all(np.array_equal(ours(i, m), m.ravel()) for i, m in enumerate(maps_md2))
    ms_exp = best_ms(lambda: run(), repeat=5)  # last, so the folder read below is this run's
    ms_read = best_ms(lambda: [p.read_bytes() for p in paths], repeat=5)
    ms_api = best_ms(
        lambda: [kitti.gt_depth_from_velodyne(p, raw / d.split("/")[0]) for p, (d, _) in zip(paths, lines)]
    )
    ms_np_min = best_ms(lambda: numpy_export(raw, split, "minimum.at"))
    ms_np_sort = best_ms(lambda: numpy_export(raw, split, "sort"))
    ms_md2 = best_ms(lambda: [monodepth2_gt_map(raw, d, f) for d, f in lines], repeat=2)

    def monodepth2_script():
        # What `export_gt_depth.py` runs end to end: the maps, then one compressed archive.
        maps = [monodepth2_gt_map(raw, d, f) for d, f in lines]
        np.savez_compressed(CACHE / "gt_depths.npz", data=np.array(maps))

    ms_md2_script = best_ms(monodepth2_script, repeat=1)
    # Same maps? Ours rebuilt from the exported folder (module docs of kitti-eval's gt/mod.rs) vs numpy.
    o, pix, dep = np.load(out / "offsets.npy"), np.load(out / "pixels.npy"), np.load(out / "depth.npy")
    maps_np = numpy_export(raw, split, "minimum.at")
    same = all(np.array_equal(ours(i, m), m.ravel()) for i, m in enumerate(maps_np))
    n_np = sum(int((m > 0).sum()) for m in maps_np)
    n_pts = sum(p.stat().st_size for p in paths) // 16
    print(
        f"\nexport-gt, {what}: {len(lines)} scans, {n_pts / len(lines) / 1e3:.0f}k points each -> "
        f"KITTI size (files in the page cache); pixels ours {int(o[-1])} numpy {n_np}, maps identical: {same}; "
        f"--legacy-sub2ind maps identical to monodepth2's: {same_md2}"
    )
    print("  each row: read both calibration files + every .bin scan, project (spec §4.1), one GT map per frame")
    print(f"  kitti-eval export-gt (binary; also writes the GT folder) {ms_exp}")
    print(f"  kitti-eval export-gt --threads 1                         {ms_exp1}")
    print(f"  kitti-eval export-gt --legacy-sub2ind                    {ms_legacy}")
    print(f"  warpcore.kitti.gt_depth_from_velodyne, frame by frame    {ms_api}")
    print(f"  floor: reading the scans alone (Path.read_bytes)         {ms_read}   {ratio(ms_read, ms_exp)}")
    print(f"  numpy, np.minimum.at dedupe (dense maps in memory)       {ms_np_min}   {ratio(ms_np_min, ms_exp)}")
    print(f"  numpy, argsort-by-depth dedupe (dense maps in memory)    {ms_np_sort}   {ratio(ms_np_sort, ms_exp)}")
    print(
        f"  numpy, monodepth2's generate_depth_map as shipped        {ms_md2}   {ratio(ms_md2, ms_legacy)} "
        "(vs --legacy-sub2ind, its duplicate rule)"
    )
    print(
        f"  numpy, monodepth2's export_gt_depth.py (maps + .npz)     {ms_md2_script}   "
        f"{ratio(ms_md2_script, ms_legacy)} (both write their ground truth)"
    )


if __name__ == "__main__":
    main()
