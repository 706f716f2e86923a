"""One metric scale per clip against one per frame, on finished fits of ``bench/fit_clips.py``.

The net's depth is mean-normalised per frame (``models.fusion``: each scale's disparity over its
mean), so a frame's scale depends on what it shows, and one clip scale from the camera height
carries that per-frame variation into the metres. Each frame's own road plane measures its scale
too (``s_f = H / h_f``, ``depth_scale.json`` ``scales``). This scores the depth ``fit`` writes
(``infer`` with the ground bound, the contact masks and the planes holding the direction of
travel) in metres three ways, without median scaling: the clip scale (``fit``'s today), each
frame's ``s_f`` (a frame without ground the nearest found frame's: ``infer --camera-height``), and
the median of ``s_f`` over a window of neighbouring frames::

    python bench/fit_scale_per_frame.py --out /tmp/clips --fits 0013/default/seed0 street/default/seed0 \\
        --json /tmp/per-frame.json

Frames trained on are scored (``fit`` gives depth of its own clip; README "Depth for your video").
``--gt-depth camera`` scores against the camera's depth instead of the legacy LiDAR forward
distance, which is about 0.27 m deeper (the velodyne sits behind the cameras): the reference for
metres (``docs/studies.md``, "The LiDAR's depth is not the camera's").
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

#: Half-widths of the windows (frames either side) whose median of ``s_f`` scales a frame.
WINDOWS = (2, 5)


def frame_factors(doc: dict, window: int | None) -> dict[str, float]:
    """Per frame, the factor that takes the clip-scaled depth to the scheme's: ``None`` window =
    the frame's own ``s_f``, a frame without ground the nearest found frame's (``infer
    --camera-height``'s default, ``metric_scale.metric_scale_doc``), else the median of ``s_f`` over the
    frames found within ``window`` of it in the clip's order (none: the clip scale, factor 1)."""
    names = list(doc["heights"])
    clip, scales = doc["clip_scale"], doc["scales"]
    found = [k for k, n in enumerate(names) if n in scales]
    out = {}
    for k, name in enumerate(names):
        if window is None:
            out[name] = scales[names[min(found, key=lambda j: (abs(j - k), j))]] / clip
            continue
        near = [scales[n] for n in names[max(0, k - window) : k + window + 1] if n in scales]
        out[name] = float(np.median(near)) / clip if near else 1.0
    return out


def main() -> int:
    ap = fit_clips.finished_fits_parser(__doc__)
    ap.add_argument("--gt-depth", choices=("lidar", "camera"), default="lidar", help="kitti-eval's --gt-depth")
    args = ap.parse_args()
    import warpcore.kitti

    from sfmdepth.evaluation import frames_as_predictions, regions_root
    from sfmdepth.predict import infer

    rows = []
    for rel, fit, root, frames, calib, ckpt, travel in fit_clips.finished_fits(args):
        record = json.loads((fit / "fit.json").read_text())
        split = fit.parent / "split.txt"
        regions = regions_root(root, split)
        row: dict = {"fit": rel, "steps": record.get("steps")}
        with tempfile.TemporaryDirectory() as tmp:
            depth = Path(tmp) / "depth"
            infer(ckpt, frames, depth, formats=("npy",), intrinsics=calib, ground_bound=True, device="cpu",
                  contact_masks=contact_masks(fit, frames), travel=travel, camera_height=args.camera_height,
                  scale_per_clip=True)  # fmt: skip
            doc = json.loads((depth / "depth_scale.json").read_text())

            def score(kind: str, factors: dict[str, float] | None, median: bool = False) -> dict:
                scaled = Path(tmp) / kind
                scaled.mkdir()
                for name, factor in (factors or {n: 1.0 for n in doc["heights"]}).items():
                    d = np.load(depth / f"{name}_depth.npy")
                    np.save(scaled / f"{name}_depth.npy", (d * np.float32(factor)).astype(d.dtype))
                frames_as_predictions(scaled, split, Path(tmp) / f"{kind}-pred")
                rep = warpcore.kitti.evaluate(Path(tmp) / f"{kind}-pred", root, split=split, pred_kind="depth",
                                              regions=regions, median=median, gt_depth=args.gt_depth)  # fmt: skip
                ratios = [im["ratio"] for im in warpcore.kitti.evaluate(
                    Path(tmp) / f"{kind}-pred", root, split=split, pred_kind="depth", median=True, gt_depth=args.gt_depth)["per_image"]]  # fmt: skip
                return {"abs_rel": rep["abs_rel"], "a1": rep["a1"], "lidar_over_pred": float(np.median(ratios)),
                        "ratio_spread": float(np.std(ratios) / np.mean(ratios))}  # fmt: skip

            row["relative"] = score("relative", None, median=True)
            row["clip"] = score("clip", None)
            row["frame"] = score("frame", frame_factors(doc, None))
            for w in WINDOWS:
                row[f"window{w}"] = score(f"window{w}", frame_factors(doc, w))
        rows.append(row)
        rel_abs = row["relative"]["abs_rel"]
        parts = [f"relative {rel_abs:.4f}"] + [
            f"{k} {row[k]['abs_rel']:.4f} ({row[k]['abs_rel'] / rel_abs:.3f}x, LiDAR/metric {row[k]['lidar_over_pred']:.3f}"
            f" +/- {100 * row[k]['ratio_spread']:.1f} %)"
            for k in ("clip", "frame", *(f"window{w}" for w in WINDOWS))
        ]
        print(f"{rel:24s} " + " | ".join(parts), flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
