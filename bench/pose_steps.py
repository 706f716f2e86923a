"""The pose net's two estimates of each step, on finished fits of ``bench/fit_clips.py`` (issue 30:
the trajectory in metres is 7–10 % long on drive 0013).

Two measurements per fit:

1. **Is each translation its own depth's photometric optimum?** Per triplet centred at ``k`` (both
   neighbours trained on), the fused depth of frame ``k`` and the pose net's ``T = [R | t]`` per
   source; the photometric error of the rigid warp with ``[R | a·t]`` for ``a`` on a grid
   (0.70–1.30, step 0.02), over the pixels the training loss keeps at ``a = 1`` (valid at every
   ``a``, auto-masked: the warped error below the unwarped source's), both sources' minimum and each
   source alone; ``a*`` = the vertex of the parabola through the grid minimum and its neighbours.
   ``a* = 1``: the translation is what the depth explains best.
2. **The trajectory's length per estimate**: the pose net's ``t+1`` output of the triplet at ``k``
   and the inverted ``t−1`` output of the triplet at ``k+1`` (``poses`` averages the two), each
   alone and averaged, scaled by ``poses --camera-height``'s clip scale, against the distance driven
   (OXTS for drive 0013) or the true poses (the synthetic world), over the moving pairs (true
   step above 0.1 × its median)::

    python bench/pose_steps.py --out /tmp/clips --fits 0013/default/seed0 stopgo/default/seed0 --json rows.json

Ratios are true / metric (1 = the length is right; below 1: the trajectory is too long).
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fit_clips  # noqa: E402  (the clips and their splits, one definition)

GRID = np.round(np.arange(0.70, 1.301, 0.02), 3)


def vertex(a: np.ndarray, e: np.ndarray) -> float:
    """The minimum of a parabola through the grid minimum and its two neighbours (the grid's end if
    the minimum is there)."""
    i = int(np.argmin(e))
    if i == 0 or i == len(a) - 1:
        return float(a[i])
    p = np.polyfit(a[i - 1 : i + 2], e[i - 1 : i + 2], 2)
    return float(-p[1] / (2 * p[0])) if p[0] > 0 else float(a[i])


@torch.no_grad()
def photometric_optimum(dnet, pnet, frames: list[np.ndarray], K: np.ndarray) -> tuple[float, float, float]:
    """``a*`` of one triplet (uint8 ``(3, H, W)`` frames ``[k−1, k, k+1]``): both sources' minimum,
    the ``t−1`` source alone, the ``t+1`` source alone."""
    from sfmdepth.geometry import pose_vec_to_mat
    from sfmdepth.geometry.camera import project_safe
    from sfmdepth.geometry.warp import sample_projected
    from sfmdepth.losses.photometric import photometric_error
    from sfmdepth.predict import depth_from_images

    x = torch.from_numpy(np.stack(frames).astype(np.float32) / 255.0)
    tgt, srcs = x[1:2], x[[0, 2]]
    depth = depth_from_images(dnet, tgt).double().repeat(2, 1, 1, 1)
    vec, _ = pnet(tgt, srcs[None])
    T = pose_vec_to_mat(vec.reshape(2, 6).double())
    src, tgt2 = srcs.double(), tgt.double().repeat(2, 1, 1, 1)
    Kb = torch.from_numpy(K).double()[None].repeat(2, 1, 1)
    identity = photometric_error(src, tgt2)
    errors = []
    for a in GRID:
        Ta = T.clone()
        Ta[:, :3, 3] *= a
        u, v, _, valid_z = project_safe(depth, Ta, Kb, None)
        warped, valid = sample_projected(src, u, v, valid_z)
        errors.append(torch.where(valid, photometric_error(warped, tgt2), torch.full_like(identity, float("inf"))))
    E = torch.stack(errors)  # (A, 2, 1, H, W)
    one = int(np.argmin(np.abs(GRID - 1.0)))
    everywhere = torch.isfinite(E).all(0)
    best = E[one].min(0).values
    keep = everywhere.all(0) & (best < identity.min(0).values)
    both = vertex(GRID, np.array([float(e.min(0).values[keep].mean()) for e in E]))
    per = []
    for i in range(2):
        ki = everywhere[i] & (E[one, i] < identity[i])
        per.append(vertex(GRID, np.array([float(e[i][ki].mean()) for e in E])))
    return both, per[0], per[1]


def true_steps(frames: Path, names: list[str]) -> np.ndarray:
    """The distance between consecutive frames: OXTS (the horizontal speed over the records' times)
    or the synthetic world's true poses."""
    from sfmdepth.speed_scale import frame_number, read_oxts

    oxts = frames.parent.parent / "oxts"
    if oxts.is_dir():
        speed = read_oxts(oxts, names)
        t = speed.frame_times_s[[frame_number(n, str(oxts)) for n in names]]
        return np.array([speed.distance_m(t[i], t[i + 1]) for i in range(len(names) - 1)])
    poses = np.loadtxt(frames.parent.parent / "poses_02.txt").reshape(-1, 3, 4)
    return np.linalg.norm(np.diff(poses[:, :, 3], axis=0), axis=1)


def main() -> int:
    ap = fit_clips.finished_fits_parser(__doc__)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    from sfmdepth.checkpoint import config_of, load_checkpoint_file
    from sfmdepth.data.folder import VideoFolderDataset
    from sfmdepth.fit_output import frame_names
    from sfmdepth.frame_selection import FrameSelection
    from sfmdepth.poses import _triplet_motions, load_pose_model, poses
    from sfmdepth.predict import load_depth_model
    from sfmdepth.trajectory import _rigid_inverse, motions_from_triplets, step_agreement

    torch.set_num_threads(args.threads)
    rows = []
    for rel, fit, _, frames, calib, ckpt, _ in fit_clips.finished_fits(args):
        cfg = config_of(load_checkpoint_file(ckpt), ckpt)
        dnet, _ = load_depth_model(ckpt, "cpu")
        pnet, _ = load_pose_model(ckpt, "cpu")
        dataset = VideoFolderDataset(frames, fit / "intrinsics.json", cfg.height, cfg.width)
        names = frame_names(dataset)
        imgs = [dataset.frame_uint8(i) for i in range(len(names))]
        used = FrameSelection.from_record(json.loads((fit / "fit.json").read_text())["frame_selection"]).used
        K = dataset._K.astype(np.float64)
        optima = np.array(
            [
                photometric_optimum(dnet, pnet, imgs[k - 1 : k + 2], K)
                for k in range(1, len(names) - 1)
                if used[k - 1] and used[k] and used[k + 1]
            ]
        )
        with torch.no_grad():
            prev, nxt = (np.stack(m) for m in _triplet_motions(pnet, imgs, torch.device("cpu"), 8))
        n = len(names)
        # Pair (k, k+1): t+1 output of the triplet at k (row k−1), inverted t−1 output of the one at k+1 (row k).
        fwd = np.full(n - 1, np.nan)
        bwd = np.full(n - 1, np.nan)
        fwd[1 : n - 1] = np.linalg.norm(nxt[:, :3, 3], axis=1)
        bwd[: n - 2] = np.linalg.norm(_rigid_inverse(prev)[:, :3, 3], axis=1)
        averaged = np.linalg.norm(motions_from_triplets(prev, nxt)[:, :3, 3], axis=1)
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "road.txt"
            poses(ckpt, out, source=frames, device="cpu", camera_height=args.camera_height, intrinsics=calib)
            scale = json.loads(out.with_name("road.txt.json").read_text())["metric_scale"]["clip_scale"]
        true = true_steps(frames, names)
        moving = (true > 0.1 * np.median(true)) & np.isfinite(fwd) & np.isfinite(bwd)

        def ratio(steps: np.ndarray) -> float:
            return float(np.sum(true[moving]) / (scale * np.sum(steps[moving])))

        row = {
            "fit": rel,
            "a_star": {k: float(np.median(optima[:, i])) for i, k in enumerate(("both", "t-1", "t+1"))},
            "a_star_iqr": [float(q) for q in np.percentile(optima[:, 0], [25, 75])],
            "triplets": len(optima),
            "true_over_metric": {"averaged": ratio(averaged), "t+1": ratio(fwd), "t-1": ratio(bwd)},
            "step_agreement": step_agreement(prev, nxt),
            "pairs": int(moving.sum()),
        }
        rows.append(row)
        a, r = row["a_star"], row["true_over_metric"]
        print(
            f"{rel:22s} a* {a['both']:.3f} (t-1 {a['t-1']:.3f}, t+1 {a['t+1']:.3f}; {len(optima)} triplets) | "
            f"true/metric: averaged {r['averaged']:.3f}, t+1 {r['t+1']:.3f}, t-1 {r['t-1']:.3f} | "
            f"|t+1| / |t-1| {row['step_agreement']['length_ratio']:.3f}",
            flush=True,
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
