"""The ground bound (``infer --ground-bound``, ``fit``'s default) against the net's depth as it is,
on finished fits of ``bench/fit_clips.py``: the same checkpoint, depth written twice, scored alike.

For every ``<out>/<clip>/<name>/seed<N>`` given (a fit folder with ``run/checkpoints/last.pt``
and the ``split.txt`` of its variant one level up), the depth of the split's frames is written by
``infer`` from the fit's checkpoint once without and once with the bound, and each is scored as
``fit_clips.py`` scores a fit (kitti-eval, per-frame median scaling; the moving/static regions on
the synthetic world). The pairs differ only in the bound, so the difference is the bound's::

    python bench/fit_ground_bound.py --out /tmp/clips --fits 0013/default/seed0 street/default/seed0 \\
        stopgo/default/seed0 --stopgo-world /tmp/clips/world --json /tmp/gb.json

Frames trained on are scored (``fit`` gives depth of its own clip; README "Depth for your video").
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fit_clips  # noqa: E402  (the clips and their splits, one definition)


def score(ckpt: Path, frames: Path, calib: Path, root: Path, split: Path, bound: bool, tmp: Path) -> dict:
    """AbsRel (and the regions') of the depth ``infer`` writes from ``ckpt``, with or without the bound."""
    import warpcore.kitti

    from sfmdepth.evaluation import frames_as_predictions, regions_root
    from sfmdepth.predict import infer

    tag = "bound" if bound else "raw"
    infer(ckpt, frames, tmp / tag, formats=("npy",), intrinsics=calib, ground_bound=bound, device="cpu")
    frames_as_predictions(tmp / tag, split, tmp / f"{tag}-pred")
    regions = regions_root(root, split)
    report = warpcore.kitti.evaluate(tmp / f"{tag}-pred", root, split=split, pred_kind="depth", regions=regions)
    row = {"abs_rel": report["abs_rel"], "a1": report["a1"]}
    if regions is not None:
        row["moving"] = report["regions"]["moving"]["abs_rel"]
        row["static"] = report["regions"]["static"]["abs_rel"]
    if bound:
        doc = json.loads((tmp / tag / "depth_scale.json").read_text())["ground_bound"]
        row["beyond_share_median"] = float(np.median(list(doc["beyond_share"].values()) or [0.0]))
        row["frames_without_ground"] = len(doc["frames_without_ground"])
    return row


def figure(png: Path, frames: Path, tmp: Path, names: list[str]) -> None:
    """Rows of image | the net's disparity | the bounded disparity (one colour scale per row)."""
    from PIL import Image

    from sfmdepth.viz import rgb_from_disp

    rows = []
    for name in names:
        rgb = np.asarray(Image.open(frames / f"{name}.png").convert("RGB"))
        raw, bound = (np.load(tmp / tag / f"{name}_depth.npy") for tag in ("raw", "bound"))
        maps = rgb_from_disp(np.concatenate([1.0 / raw, 1.0 / bound], axis=1))  # one colour scale for both
        rows.append(np.concatenate([rgb, maps], axis=1))
    img = Image.fromarray(np.concatenate(rows, axis=0))
    img.resize((img.width // 2, img.height // 2)).save(png)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="the --out of bench/fit_clips.py")
    ap.add_argument("--fits", nargs="+", required=True, help="<clip>/<name>/seed<N> under --out")
    ap.add_argument("--stopgo-seed", type=int, default=5)
    ap.add_argument("--stopgo-frames", type=int, default=80)
    ap.add_argument("--stopgo-world", type=Path, help="the rendered stop-and-go world (default <out>/world)")
    ap.add_argument("--json", type=Path, help="write the rows here too")
    ap.add_argument("--figure", type=Path, help="PNG: per --figure-frames frame of the first fit, the image, "
                    "the net's disparity and the bounded one")  # fmt: skip
    ap.add_argument("--figure-frames", default="", help="comma-separated frame names for --figure")
    args = ap.parse_args()
    rows = []
    for rel in args.fits:
        fit = args.out / rel
        clip = Path(rel).parts[0]
        root, frames, calib, _ = fit_clips.clip_of(clip, args.out, args)
        ckpt = fit / "run" / "checkpoints" / "last.pt"
        if not ckpt.is_file():
            print(f"fit_ground_bound: {fit} has no {ckpt.name}; run bench/fit_clips.py first", file=sys.stderr)
            return 2
        with tempfile.TemporaryDirectory() as tmp:
            raw = score(ckpt, frames, calib, root, fit.parent / "split.txt", False, Path(tmp))
            bound = score(ckpt, frames, calib, root, fit.parent / "split.txt", True, Path(tmp))
            if args.figure and not rows:
                figure(args.figure, frames, Path(tmp), args.figure_frames.split(","))
        steps = json.loads((fit / "fit.json").read_text()).get("steps")
        rows.append({"fit": rel, "steps": steps, "raw": raw, "bound": bound})
        regions = (
            f"  moving {raw['moving']:.3f} -> {bound['moving']:.3f}  static {raw['static']:.3f} -> {bound['static']:.3f}"
            if "moving" in raw
            else ""
        )
        print(
            f"{rel:32s} {steps:>5} steps  AbsRel {raw['abs_rel']:.4f} -> {bound['abs_rel']:.4f} "
            f"({bound['abs_rel'] - raw['abs_rel']:+.4f})  d<1.25 {raw['a1']:.3f} -> {bound['a1']:.3f}{regions}  "
            f"far beyond {100 * bound['beyond_share_median']:.1f} %, no ground in {bound['frames_without_ground']}",
            flush=True,
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
