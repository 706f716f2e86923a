"""Where across the image is a fit wrong, and can the photometric loss tell there? (issue 29, item 4)

For fits made by ``bench/fit_clips.py`` (``<out>/<clip>/<name>/seed<N>/``, clips ``0013`` and
``street``), two tables per fit, over vertical bands of the image (left to right):

1. **The error by column band**: AbsRel and the median of ``log(pred / true)`` of the fit's depth
   against the LiDAR (kitti-eval's protocol: Garg crop, 1e-3–80 m, per-frame median scaling; the
   prediction resized bilinearly to the LiDAR image), so a band predicted too far shows as
   ``log > 0``.
2. **What the loss sees there** (drive 0013 only, which has OXTS): per band, the mean of the
   objective's photometric error (SSIM + L1, the minimum over the two neighbours, pixels that leave
   the image excluded, as in training) at the pixels with a LiDAR point, at the training size,
   with the fitted depth or the LiDAR depth (the fitted depth elsewhere, scaled to metres by the
   frame's median ratio) and with the pose net's motion (scaled likewise) or the OXTS motion
   (``warpcore.kitti.poses_from_oxts``). If the LiDAR depth with the OXTS motion does not explain a
   band better than the fitted depth, the loss carries no information about depth there.

    python bench/fit_borders.py --out /tmp/x/bench --name default --seeds 0 1 2

``--per-frame`` adds each frame's AbsRel on the right fifth and elsewhere (on drive 0013 the right
fifth's error sits in the frames where a car overtakes the camera on the right).

Prints the tables; asserts nothing (a study tool). One torch thread.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
CLIPS = {
    "0013": ("kitti_sample", "2011_09_26/2011_09_26_drive_0013_sync"),
    "street": ("kitti_clips", "2011_09_26/2011_09_26_tracking_0001_sync"),
}
#: kitti-eval's Garg crop (rows, columns as fractions of the image) and depth range.
GARG = (0.40810811, 0.99189189, 0.03594771, 0.96405229)
MIN_DEPTH, MAX_DEPTH = 1e-3, 80.0


def lidar(root: Path, drive: str, frame: str) -> np.ndarray:
    import warpcore.kitti

    velo = root / drive / "velodyne_points" / "data" / f"{frame}.bin"
    return warpcore.kitti.gt_depth_from_velodyne(velo, root / drive.split("/")[0], 2).astype(np.float64)


def _scaled(fit: Path, root: Path, drive: str, frame: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(pred, gt, mask)`` of one frame at the LiDAR image's size: the fit's depth resized
    bilinearly and median-scaled on ``mask`` (kitti-eval's protocol: Garg crop, 1e-3–80 m)."""
    import torch
    import torch.nn.functional as F

    gt = lidar(root, drive, frame)
    h, w = gt.shape
    pred = np.load(fit / "depth" / f"{frame}_depth.npy").astype(np.float64).squeeze()
    pred = F.interpolate(torch.from_numpy(pred)[None, None], size=(h, w), mode="bilinear", align_corners=False)
    pred = pred[0, 0].numpy()
    mask = (gt > MIN_DEPTH) & (gt < MAX_DEPTH)
    crop = np.zeros_like(mask)
    crop[int(GARG[0] * h) : int(GARG[1] * h), int(GARG[2] * w) : int(GARG[3] * w)] = True
    mask &= crop
    pred = np.clip(pred * np.median(gt[mask]) / np.median(pred[mask]), MIN_DEPTH, MAX_DEPTH)
    return pred, gt, mask


def error_by_band(fit: Path, root: Path, split: list[list[str]], bands: int) -> tuple[np.ndarray, np.ndarray]:
    """Per column band: AbsRel over all scored pixels, and the mean over frames of the band's
    median log(pred / true)."""
    abs_sum, count, logs = np.zeros(bands), np.zeros(bands), []
    for drive, frame, _ in split:
        pred, gt, mask = _scaled(fit, root, drive, frame)
        band = np.minimum(np.nonzero(mask)[1] * bands // gt.shape[1], bands - 1)
        p, g = pred[mask], gt[mask]
        abs_sum += np.bincount(band, np.abs(p - g) / g, bands)
        count += np.bincount(band, None, bands)
        logs.append([np.median(np.log(p[band == b] / g[band == b])) if (band == b).sum() > 20 else np.nan
                     for b in range(bands)])  # fmt: skip
    return abs_sum / np.maximum(count, 1), np.nanmean(np.array(logs), axis=0)


def right_fifth_by_frame(fit: Path, root: Path, split: list[list[str]]) -> list[tuple[str, float, float, int]]:
    """Per frame: ``(frame, AbsRel on the right fifth of the width, AbsRel elsewhere, LiDAR points
    on the right fifth)``, so the frames that carry the right edge's error can be looked at."""
    rows = []
    for drive, frame, _ in split:
        pred, gt, mask = _scaled(fit, root, drive, frame)
        right = np.nonzero(mask)[1] >= 0.8 * gt.shape[1]
        err = np.abs(pred[mask] - gt[mask]) / gt[mask]
        rows.append((frame, float(err[right].mean()), float(err[~right].mean()), int(right.sum())))
    return rows


def loss_by_band(fit: Path, root: Path, drive: str, split: list[list[str]], bands: int) -> dict[str, np.ndarray]:
    """Per column band, the photometric error of the four (depth, motion) combinations (module doc)."""
    import torch
    import warpcore.kitti

    from sfmdepth.data.folder import VideoFolderDataset
    from sfmdepth.fit_confidence import _nets
    from sfmdepth.geometry import inverse_warp, mean_normalize, pose_vec_to_mat
    from sfmdepth.losses.photometric import photometric_error

    cfg = json.loads((fit / "fit.json").read_text())["config"]
    depth_net, pose_net, _ = _nets(fit / "run" / "checkpoints" / "last.pt", torch.device("cpu"))
    data = VideoFolderDataset(cfg["data"], cfg["intrinsics"], cfg["height"], cfg["width"])
    K = torch.from_numpy(np.asarray(data.K, np.float32))[None]
    cam_to_world = warpcore.kitti.poses_from_oxts(root / drive)
    h, w = cfg["height"], cfg["width"]
    band = np.minimum(np.arange(w) * bands // w, bands - 1)[None, :]
    kinds = ("fitted depth, pose net", "LiDAR depth, pose net", "fitted depth, OXTS", "LiDAR depth, OXTS")
    sums, count = {k: np.zeros(bands) for k in kinds}, np.zeros(bands)

    def image(i: int) -> torch.Tensor:
        return torch.from_numpy(data.frame_uint8(i).astype(np.float32) / 255.0)[None]

    def error(depth: torch.Tensor, srcs: torch.Tensor, tgt: torch.Tensor, motions: list) -> np.ndarray:
        errs = []
        for s, T in enumerate(motions):
            warped, valid = inverse_warp(srcs[:, s], depth, T, K)
            e = photometric_error(warped, tgt)
            errs.append(torch.where(valid, e, torch.full_like(e, math.inf)))
        return torch.minimum(*errs)[0, 0].numpy()

    with torch.no_grad():
        for _, frame, _ in split:
            i = int(frame)
            if not 0 < i < len(data.files) - 1:
                continue
            gt = lidar(root, drive, frame)
            H, W = gt.shape
            ys, xs = np.nonzero((gt > MIN_DEPTH) & (gt < MAX_DEPTH))
            yn = np.clip((ys + 0.5) * h / H - 0.5, 0, h - 1).round().astype(int)
            xn = np.clip((xs + 0.5) * w / W - 0.5, 0, w - 1).round().astype(int)
            gt_net = np.full((h, w), np.inf)
            np.minimum.at(gt_net, (yn, xn), gt[ys, xs])  # the nearest LiDAR point of each net pixel
            has = np.isfinite(gt_net)
            tgt, srcs = image(i), torch.stack([image(i - 1)[0], image(i + 1)[0]])[None]
            depth = 1.0 / mean_normalize(depth_net(tgt)[0])
            poses, _ = pose_net(tgt, srcs)
            scale = float(np.median(gt_net[has] / depth[0, 0].numpy()[has]))
            fitted = depth * scale
            true = fitted.clone()
            true[0, 0][torch.from_numpy(has)] = torch.from_numpy(gt_net[has].astype(np.float32))
            net_motion = [pose_vec_to_mat(poses[:, s]) for s in range(2)]
            for T in net_motion:
                T[:, :3, 3] *= scale
            oxts = [torch.from_numpy((np.linalg.inv(cam_to_world[j]) @ cam_to_world[i]).astype(np.float32))[None]
                    for j in (i - 1, i + 1)]  # fmt: skip
            errs = dict(zip(kinds, (error(fitted, srcs, tgt, net_motion), error(true, srcs, tgt, net_motion),
                                    error(fitted, srcs, tgt, oxts), error(true, srcs, tgt, oxts))))  # fmt: skip
            for b in range(bands):
                m = has & (band == b)
                for e in errs.values():
                    m &= np.isfinite(e)
                for k, e in errs.items():
                    sums[k][b] += e[m].sum()
                count[b] += m.sum()
    return {k: v / np.maximum(count, 1) for k, v in sums.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="the --out of bench/fit_clips.py")
    ap.add_argument("--name", default="default", help="the variant (--name of fit_clips.py)")
    ap.add_argument("--clips", nargs="+", default=["0013", "street"], choices=sorted(CLIPS))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--bands", type=int, default=10, help="column bands of the error table")
    ap.add_argument("--loss-bands", type=int, default=5, help="column bands of the loss table")
    ap.add_argument(
        "--per-frame", action="store_true", help="also each frame's AbsRel on the right fifth and elsewhere"
    )
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    sys.path.insert(0, str(REPO / "python"))
    for clip in args.clips:
        folder, drive = CLIPS[clip]
        root = SHARED / folder
        for seed in args.seeds:
            fit = args.out / clip / args.name / f"seed{seed}"
            split = [ln.split() for ln in (fit.parent / "split.txt").read_text().splitlines() if ln.strip()]
            absrel, logr = error_by_band(fit, root, split, args.bands)
            print(f"{clip} seed {seed}, {args.bands} column bands, left to right")
            print("  AbsRel          " + " ".join(f"{x:7.3f}" for x in absrel))
            print("  log(pred/true)  " + " ".join(f"{x:+7.3f}" for x in logr))
            if args.per_frame:
                for frame, right, rest, n in right_fifth_by_frame(fit, root, split):
                    print(f"  frame {frame}: AbsRel right fifth {right:.3f} ({n} points), elsewhere {rest:.3f}")
            if (root / drive / "oxts").is_dir():
                print(f"  photometric error at LiDAR pixels, {args.loss_bands} bands")
                for kind, row in loss_by_band(fit, root, drive, split, args.loss_bands).items():
                    print(f"  {kind:24s}" + " ".join(f"{x:7.4f}" for x in row))
    return 0


if __name__ == "__main__":
    sys.exit(main())
