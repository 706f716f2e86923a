"""Are the moving cars too near, or is everything that far too near? (issue 31, item 4)

A study's regions table gives the movers' ``pred/true`` (the median over their pixels of the
scaled prediction over the truth, after the frame's median scaling). Moving cars are mostly
farther than a frame's median pixel, so a depth that compresses the far range puts them "too
near" even when it treats them like the static scene. This tool separates the two, for the runs
of a synthetic study (``sfmdepth study --out DIR``, the world ``synth`` rendered into ``DIR/data``):

1. **pred / true by true-depth bin**, static and moving pixels apart, from the dense true depth
   of every frame of the test split's drives (held out of training; ``depth_02``, 1e-3–80 m, each frame median-scaled on all its valid pixels
   as kitti-eval does; the EMA depth net, as the study scores it): the mean over frames of the
   per-frame median in the bin, and moving / static in the same bin (1: the movers are placed like
   static things at their distance; > 1 too far, < 1 too near for their distance).
2. **Where the gate is on** (``tau_gate`` runs): the share of pixels whose rigid warp explains them
   worse than no motion (``objective``'s gate, the raw nets at scale 0 as training sees them), per
   source and for both sources at once, by true-depth bin, static and moving.

    python bench/movers_by_depth.py --study /tmp/w0 --variants no-field,field-gate-detach --seeds 0 1 2 3

Prints the tables (mean ± std over seeds); asserts nothing (a study tool). One torch thread.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

BINS_M = (0.0, 10.0, 20.0, 40.0, 80.0)
MIN_DEPTH, MAX_DEPTH = 1e-3, 80.0
REGIONS = ("static", "moving")


def _frames(study: Path) -> list[tuple[Path, str]]:
    """Every frame with both neighbours of the drives of the test split (held out of training;
    all their frames, not only the split's every fifth, for more moving pixels per bin)."""
    drives = sorted(
        {line.split()[0] for line in (study / "data" / "test_files.txt").read_text().split("\n") if line.strip()}
    )
    out = []
    for drive in drives:
        d = study / "data" / drive
        names = sorted(p.stem for p in (d / "image_02" / "data").glob("*.png"))
        out += [(d, f) for f in names[1:-1]]
    if not out:
        raise SystemExit(f"movers_by_depth: no test frame with two neighbours in {study / 'data'}")
    return out


def _image(drive: Path, n: int, h: int, w: int):
    import torch
    from PIL import Image

    from sfmdepth.data.image_io import resize_rgb_uint8

    img = np.asarray(Image.open(drive / "image_02" / "data" / f"{n:010d}.png").convert("RGB"))
    small = resize_rgb_uint8(img.transpose(2, 0, 1), h, w).astype(np.float32) / 255.0
    return img.shape[:2], torch.from_numpy(small)[None]


def _bin_of(z: np.ndarray) -> np.ndarray:
    """Bin index of each true depth (-1 outside the scored range)."""
    k = np.digitize(z, BINS_M) - 1
    return np.where((z > MIN_DEPTH) & (z < MAX_DEPTH), k, -1)


def analyse_run(run: Path, frames: list[tuple[Path, str]]) -> dict:
    import torch
    import torch.nn.functional as F
    from PIL import Image

    from sfmdepth.checkpoint import load_checkpoint_file, load_weights
    from sfmdepth.data.footage import read_intrinsics
    from sfmdepth.data.image_io import scale_intrinsics
    from sfmdepth.geometry import mean_normalize, pose_vec_to_mat, resize_bilinear
    from sfmdepth.losses import photometric_error
    from sfmdepth.losses.objective import rigid_gate
    from sfmdepth.models.build import depth_net_for, pose_net_for
    from sfmdepth.predict import depth_from_images, load_depth_model

    path = run / "checkpoints" / "last.pt"
    ema, cfg = load_depth_model(path, "cpu")
    ckpt = load_checkpoint_file(path)
    raw, pose = depth_net_for(cfg), pose_net_for(cfg)
    load_weights(raw, ckpt, "depth_net", path)
    load_weights(pose, ckpt, "pose_net", path)
    raw.eval(), pose.eval()
    nb = len(BINS_M) - 1
    ratios = {r: [[] for _ in range(nb)] for r in REGIONS}
    gate = {r: {"each": np.zeros(nb), "both": np.zeros(nb), "pixels": np.zeros(nb)} for r in REGIONS}
    with torch.no_grad():
        for drive, frame in frames:
            n = int(frame)
            (H, W), tgt = _image(drive, n, cfg.height, cfg.width)
            z = np.load(drive / "depth_02" / "data" / f"{frame}.npy").astype(np.float64)
            moving = np.array(Image.open(drive / "moving_02" / "data" / f"{frame}.png")) > 0
            pred = F.interpolate(depth_from_images(ema, tgt), size=(H, W), mode="bilinear", align_corners=False)
            pred = pred[0, 0].double().numpy()
            k = _bin_of(z)
            ok = k >= 0
            ratio = pred * (np.median(z[ok]) / np.median(pred[ok])) / np.where(ok, z, 1.0)
            for r, sel in (("static", ~moving), ("moving", moving)):
                for b in range(nb):
                    px = ok & sel & (k == b)
                    if px.any():
                        ratios[r][b].append(float(np.median(ratio[px])))
            if not cfg.tau_gate:
                continue
            srcs = [_image(drive, n + d, cfg.height, cfg.width)[1] for d in (-1, 1)]
            K = scale_intrinsics(
                read_intrinsics(drive.parent / "calib_cam_to_cam.txt", 2)((W, H)), (W, H), (cfg.width, cfg.height)
            )
            K = torch.from_numpy(K.astype(np.float32))[None]
            # The objective's depth at scale 0 (losses/objective.py).
            depth = resize_bilinear(1.0 / mean_normalize(raw(tgt)[0]), cfg.height, cfg.width)
            poses, _ = pose(tgt, torch.stack(srcs, 1))
            g = [
                rigid_gate(src, tgt, depth, pose_vec_to_mat(poses[:, i]), K, photometric_error(src, tgt))[0, 0].numpy()
                for i, src in enumerate(srcs)
            ]
            small = lambda a, mode: np.asarray(Image.fromarray(a).resize((cfg.width, cfg.height), mode))  # noqa: E731
            ks = _bin_of(small(z.astype(np.float32), Image.NEAREST).astype(np.float64))
            ms = small(moving.astype(np.uint8), Image.NEAREST) > 0
            for r, sel in (("static", ~ms), ("moving", ms)):
                for b in range(nb):
                    px = sel & (ks == b)
                    gate[r]["each"][b] += (g[0][px] + g[1][px]).sum() / 2
                    gate[r]["both"][b] += (g[0][px] * g[1][px]).sum()
                    gate[r]["pixels"][b] += px.sum()
    out = {"ratio": {r: [float(np.mean(v)) if v else None for v in ratios[r]] for r in REGIONS}}
    if cfg.tau_gate:
        out["gate"] = {
            r: {
                m: [float(x / p) if p else None for x, p in zip(gate[r][m], gate[r]["pixels"])]
                for m in ("each", "both")
            }
            for r in REGIONS
        }
    return out


def _cell(values: list) -> str:
    v = [x for x in values if x is not None]
    if not v:
        return "–"
    return f"{np.mean(v):.2f}" if len(v) == 1 else f"{np.mean(v):.2f} ± {np.std(v, ddof=1):.2f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--study", type=Path, required=True, help="a synthetic study's --out folder")
    ap.add_argument("--variants", required=True, help="comma-separated variant names")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--json", type=Path, default=None, help="write the per-run numbers here")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "python"))
    import torch

    torch.set_num_threads(1)
    frames = _frames(args.study)
    results: dict[str, dict[int, dict]] = {}
    for variant in args.variants.split(","):
        for seed in args.seeds:
            run = args.study / "runs" / variant / f"seed{seed}"
            if not (run / "checkpoints" / "last.pt").is_file():
                raise SystemExit(f"movers_by_depth: no checkpoint {run / 'checkpoints' / 'last.pt'}")
            results.setdefault(variant, {})[seed] = analyse_run(run, frames)
    bins = [f"{a:g}–{b:g} m" for a, b in zip(BINS_M[:-1], BINS_M[1:])]
    print(f"{args.study}: {len(frames)} test frames; mean ± std over seeds {args.seeds}\n")
    print("| variant | pixels | " + " | ".join(bins) + " |")
    print("|---|---|" + "---|" * len(bins))
    for variant, runs in results.items():
        rows = {r: [[runs[s]["ratio"][r][b] for s in runs] for b in range(len(bins))] for r in REGIONS}
        rel = [
            [
                m / st if m is not None and st is not None else None
                for m, st in zip(rows["moving"][b], rows["static"][b])
            ]
            for b in range(len(bins))
        ]
        for label, table in (
            ("static pred/true", rows["static"]),
            ("moving pred/true", rows["moving"]),
            ("moving / static", rel),
        ):
            print(f"| {variant} | {label} | " + " | ".join(_cell(c) for c in table) + " |")
    gated = {v: runs for v, runs in results.items() if all("gate" in x for x in runs.values())}
    if gated:
        print("\n| variant | gate on | " + " | ".join(bins) + " |")
        print("|---|---|" + "---|" * len(bins))
        for variant, runs in gated.items():
            for r in REGIONS:
                for m in ("each", "both"):
                    cells = [_cell([runs[s]["gate"][r][m][b] for s in runs]) for b in range(len(bins))]
                    what = "per source" if m == "each" else "both sources"
                    print(f"| {variant} | {r}, {what} | " + " | ".join(cells) + " |")
    if args.json:
        args.json.write_text(json.dumps({v: {str(s): x for s, x in r.items()} for v, r in results.items()}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
