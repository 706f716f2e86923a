"""``poses --camera-height``'s metres against independent ones, on finished fits of
``bench/fit_clips.py``: the trajectory's clip scale from the road planes holding its own direction
of travel (``poses``' default since issue 30), from each frame's own plane (what ``infer
--camera-height`` measures on the same frames), and, where the clip has OXTS (drive 0013), from
the distance the car drove (``poses --speed-from``). The depth and the translations share one
scale, so the LiDAR gives a reference too: the clip scale of the depth ``fit`` writes (the ground
and contact bounds, the planes holding the fit's direction of travel) times the median LiDAR /
metric ratio of its scored frames::

    python bench/poses_metres.py --out /tmp/clips --fits 0013/default/seed0 street/default/seed0 --json /tmp/p.json

Each ratio is scale / reference (1 = the metres are right).
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fit_clips  # noqa: E402  (the clips and their splits, one definition)
from fit_ground_bound import contact_masks  # noqa: E402  (the masks as fit computes them)


def main() -> int:
    args = fit_clips.finished_fits_parser(__doc__).parse_args()
    import warpcore.kitti

    from sfmdepth.evaluation import frames_as_predictions
    from sfmdepth.poses import poses
    from sfmdepth.predict import infer

    rows = []
    for rel, fit, root, frames, calib, ckpt, travel in fit_clips.finished_fits(args):
        row: dict = {"fit": rel}
        with tempfile.TemporaryDirectory() as tmp:
            t = Path(tmp)
            poses(ckpt, t / "road.txt", source=frames, device="cpu", camera_height=args.camera_height,
                  intrinsics=calib)  # fmt: skip
            road = json.loads((t / "road.txt.json").read_text())["metric_scale"]
            row["travel"], row["road"] = road["travel"], road["clip_scale"]
            infer(ckpt, frames, t / "own", formats=("npy",), intrinsics=calib, device="cpu",
                  camera_height=args.camera_height, scale_per_clip=True)  # fmt: skip
            row["own"] = json.loads((t / "own" / "depth_scale.json").read_text())["clip_scale"]
            # The reference: the depth fit writes (both bounds, the planes holding the fit's travel), its
            # clip scale times the median LiDAR / metric ratio of the scored frames.
            infer(ckpt, frames, t / "fit", formats=("npy",), intrinsics=calib, ground_bound=True, device="cpu",
                  contact_masks=contact_masks(fit, frames), travel=travel, camera_height=args.camera_height,
                  scale_per_clip=True)  # fmt: skip
            row["depth"] = json.loads((t / "fit" / "depth_scale.json").read_text())["clip_scale"]
            frames_as_predictions(t / "fit", fit.parent / "split.txt", t / "pred")
            rep = warpcore.kitti.evaluate(t / "pred", root, split=fit.parent / "split.txt", pred_kind="depth")
            row["lidar"] = row["depth"] * float(np.median([im["ratio"] for im in rep["per_image"]]))
            oxts = frames.parent.parent / "oxts"
            if oxts.is_dir():
                poses(ckpt, t / "speed.txt", source=frames, device="cpu", speed_from=oxts)
                row["oxts"] = json.loads((t / "speed.txt.json").read_text())["metric_scale"]["clip_scale"]
        rows.append(row)
        refs = [k for k in ("lidar", "oxts") if k in row]
        parts = [
            f"{k} / {ref} {row[k] / row[ref]:.3f}"
            for ref in refs
            for k in ("road", "own", "depth", "oxts")
            if k != ref and k in row
        ]
        print(f"{rel:24s} travel {'used' if row['travel']['used'] else 'not used'} | " + " | ".join(parts), flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
