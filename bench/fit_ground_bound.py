"""The ground bound (``infer --ground-bound``, ``fit``'s default) against the net's depth as it is,
and the contact bound on top of it (``fit``'s default too), on finished fits of
``bench/fit_clips.py``: the same checkpoint, depth written three times, scored alike.

For every ``<out>/<clip>/<name>/seed<N>`` given (a fit folder with ``run/checkpoints/last.pt``
and the ``split.txt`` of its variant one level up), the depth of the split's frames is written by
``infer`` from the fit's checkpoint without the bound, with it, and with it and the contact bound
(the masks of ``fit_confidence`` on the fit's frames, as ``fit`` computes them), and each is
scored as ``fit_clips.py`` scores a fit (kitti-eval, per-frame median scaling; the moving/static
regions on the synthetic world). Each step adds one thing, so each difference is its own::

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


def contact_masks(fit: Path, frames: Path) -> dict:
    """The fit's unexplained pixels per frame name, as ``fit`` computes them (``contact_masks_of``:
    a frame not trained on takes the mask of the used frame before it)."""
    from sfmdepth.checkpoint import config_of, load_checkpoint_file
    from sfmdepth.data.folder import VideoFolderDataset
    from sfmdepth.fit_confidence import contact_masks_of, frame_confidence
    from sfmdepth.fit_output import frame_names
    from sfmdepth.frame_selection import FrameSelection

    ckpt = fit / "run" / "checkpoints" / "last.pt"
    cfg = config_of(load_checkpoint_file(ckpt), ckpt)
    dataset = VideoFolderDataset(frames, fit / "intrinsics.json", cfg.height, cfg.width)
    record = json.loads((fit / "fit.json").read_text())
    used = (FrameSelection.from_record(record["frame_selection"]).used if "frame_selection" in record
            else [True] * dataset.num_frames)  # fmt: skip
    _, _, masks = frame_confidence(ckpt, [dataset.frame_uint8(i) for i in range(dataset.num_frames)], dataset.K, used)
    return contact_masks_of(frame_names(dataset), masks, used)  # as fit.py


def score(ckpt: Path, frames: Path, calib: Path, root: Path, split: Path, tag: str, tmp: Path, masks=None) -> dict:
    """AbsRel (and the regions') of the depth ``infer`` writes from ``ckpt``: ``tag`` "raw" the
    net's, "bound" with the ground bound, "contact" with the contact bound of ``masks`` too."""
    import warpcore.kitti

    from sfmdepth.evaluation import frames_as_predictions, regions_root
    from sfmdepth.predict import infer

    bound = tag != "raw"
    infer(ckpt, frames, tmp / tag, formats=("npy",), intrinsics=calib, ground_bound=bound, device="cpu",
          contact_masks=masks if tag == "contact" else None)  # fmt: skip
    frames_as_predictions(tmp / tag, split, tmp / f"{tag}-pred")
    regions = regions_root(root, split)
    report = warpcore.kitti.evaluate(tmp / f"{tag}-pred", root, split=split, pred_kind="depth", regions=regions)
    row = {
        "abs_rel": report["abs_rel"],
        "a1": report["a1"],
        "per_frame": [img["abs_rel"] for img in report["per_image"]],
    }
    if regions is not None:
        row["moving"] = report["regions"]["moving"]["abs_rel"]
        row["static"] = report["regions"]["static"]["abs_rel"]
    if bound:
        doc = json.loads((tmp / tag / "depth_scale.json").read_text())["ground_bound"]
        row["beyond_share_median"] = float(np.median(list(doc["beyond_share"].values()) or [0.0]))
        row["frames_without_ground"] = len(doc["frames_without_ground"])
        if "contact" in doc:
            row["contact_lowered_median"] = float(np.median(list(doc["contact"]["lowered_share"].values()) or [0.0]))
    return row


def figure(png: Path, frames: Path, tmp: Path, names: list[str], tags: tuple[str, ...]) -> None:
    """Rows of image | the disparity of each of ``tags`` (one colour scale per row)."""
    from PIL import Image

    from sfmdepth.viz import rgb_from_disp

    rows = []
    for name in names:
        rgb = np.asarray(Image.open(frames / f"{name}.png").convert("RGB"))
        depths = [np.load(tmp / tag / f"{name}_depth.npy") for tag in tags]
        maps = rgb_from_disp(np.concatenate([1.0 / d for d in depths], axis=1))  # one colour scale for all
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
                    "the net's disparity, the bounded one (and with --contact the contact-bounded one)")  # fmt: skip
    ap.add_argument("--contact", action="store_true", help="score the contact bound on top of the ground bound too")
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
        split = fit.parent / "split.txt"
        with tempfile.TemporaryDirectory() as tmp:
            raw = score(ckpt, frames, calib, root, split, "raw", Path(tmp))
            bound = score(ckpt, frames, calib, root, split, "bound", Path(tmp))
            touch = (
                score(ckpt, frames, calib, root, split, "contact", Path(tmp), contact_masks(fit, frames))
                if args.contact
                else None
            )
            if args.figure and not rows:
                tags = ("raw", "bound", "contact") if args.contact else ("raw", "bound")
                figure(args.figure, frames, Path(tmp), args.figure_frames.split(","), tags)
        steps = json.loads((fit / "fit.json").read_text()).get("steps")
        rows.append({"fit": rel, "steps": steps, "raw": raw, "bound": bound, **({"contact": touch} if touch else {})})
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
        if touch is not None:
            regions = f"  moving {touch['moving']:.3f}  static {touch['static']:.3f}" if "moving" in touch else ""
            print(
                f"{'':32s}   + contact bound: AbsRel {touch['abs_rel']:.4f} ({touch['abs_rel'] - bound['abs_rel']:+.4f})"
                f"  d<1.25 {touch['a1']:.3f}{regions}  lowered {100 * touch['contact_lowered_median']:.1f} %",
                flush=True,
            )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
