"""The road plane with and without the direction of travel in it (``fit``'s default since issue
30), on finished fits of ``bench/fit_clips.py``: the same checkpoint and contact masks, depth
written by ``infer`` as ``fit`` writes it (ground bound, contact bound) twice, with each frame's
own road normal and with the normal perpendicular to the pose net's direction of travel over the
used frames, each relative (scored with per-frame median scaling) and in metres from
``--camera-height`` (scored without it; LiDAR / metric is the median over frames of the
per-frame ratio, 1 = the metres are right)::

    python bench/fit_travel_plane.py --out /tmp/clips --fits 0013/default/seed0 street/default/seed0 \\
        stopgo/default/seed0 --json /tmp/travel.json

Frames trained on are scored (``fit`` gives depth of its own clip; README "Depth for your video").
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


def scored(ckpt: Path, frames: Path, calib: Path, root: Path, split: Path, out: Path, masks, travel, height) -> dict:
    """AbsRel of ``infer``'s depth (median-scaled, and without median scaling if ``height``)."""
    import warpcore.kitti

    from sfmdepth.evaluation import frames_as_predictions, regions_root
    from sfmdepth.predict import infer

    infer(ckpt, frames, out, formats=("npy",), intrinsics=calib, ground_bound=True, device="cpu",
          contact_masks=masks, travel=travel, camera_height=height, scale_per_clip=True)  # fmt: skip
    frames_as_predictions(out, split, out.with_name(out.name + "-pred"))
    regions = regions_root(root, split)
    row = {}
    for median in (True, False) if height else (True,):
        rep = warpcore.kitti.evaluate(out.with_name(out.name + "-pred"), root, split=split, pred_kind="depth",
                                      regions=regions, median=median)  # fmt: skip
        key = "relative" if median else "metric"
        row[key] = {"abs_rel": rep["abs_rel"], "a1": rep["a1"]}
        if regions is not None:
            row[key]["moving"] = rep["regions"]["moving"]["abs_rel"]
        if median:
            row["lidar_over_pred"] = float(np.median([im["ratio"] for im in rep["per_image"]]))
    doc = json.loads((out / "depth_scale.json").read_text())
    if height:
        row["clip_scale"], row["spread"] = doc["clip_scale"], doc["spread"]
        row["warning"] = "warning" in doc
    return row


def main() -> int:
    args = fit_clips.finished_fits_parser(__doc__).parse_args()
    rows = []
    for rel, fit, root, frames, calib, ckpt, travel in fit_clips.finished_fits(args):
        record = json.loads((fit / "fit.json").read_text())
        masks = contact_masks(fit, frames)
        row = {"fit": rel, "steps": record.get("steps"), "direction_of_travel": travel.to_dict()}
        with tempfile.TemporaryDirectory() as tmp:
            for tag, tr in (("own", None), ("travel", travel)):
                row[tag] = scored(ckpt, frames, calib, root, fit.parent / "split.txt", Path(tmp) / tag, masks, tr,
                                  args.camera_height)  # fmt: skip
        rows.append(row)
        parts = []
        for tag in ("own", "travel"):
            r = row[tag]
            err = r["lidar_over_pred"]  # the depth is in metres: LiDAR / metric
            parts.append(f"{tag}: AbsRel {r['relative']['abs_rel']:.4f}  metric {r['metric']['abs_rel']:.4f} "
                         f"({r['metric']['abs_rel'] / r['relative']['abs_rel']:.2f}x)  LiDAR/metric {err:.3f}"
                         f"  spread {100 * r['spread']:.1f} %{' WARNED' if r['warning'] else ''}")  # fmt: skip
        t = travel.to_dict()
        print(f"{rel:24s} travel {'used' if t['used'] else 'not used: ' + t['reason']}, spread {t['spread_deg']:.1f} deg, "
              f"{t['from_horizontal_deg']:.1f} deg from horizontal | " + " | ".join(parts), flush=True)  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
