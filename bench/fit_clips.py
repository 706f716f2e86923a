"""``sfmdepth fit`` on every clip we have, as a user with a clip would call it, scored per frame.

The clips (issue 29: a default of ``fit`` is chosen on at least two real clips and a synthetic
stop-and-go world, never on one):

* ``0013``: drive 0013 of ``../shared/data/kitti_sample``, frames 0–71 (72 frames), scored on its
  Eigen test frames (12, LiDAR);
* ``street``: ``../shared/data/kitti_clips`` (another 2011_09_26 street, 31 frames), scored on the
  even frames 2–28 (LiDAR on every even frame);
* ``stopgo``: the synthetic stop-and-go world (``sfmdepth synth --stop-and-go``, one drive of
  ``--stopgo-frames`` at 416×128, texture grain 4, world seed ``--stopgo-seed``), rendered into
  ``<out>/world``, scored on every second frame against its LiDAR, with the moving/static rows
  (the truck and the car that move with the camera are "moving").

Metres (issue 30): every fit is also scored without median scaling after ``infer --camera-height``
(``--camera-height``, default 1.65 m: KITTI's colour cameras and the synthetic rig), with the
clip scale against the LiDAR median ratio (kitti-eval's scale report: 1.0 = right). With
``--speed-from oxts`` the clips that have OXTS records (``0013``) are also scored in metres from
the speed: ``sfmdepth poses --speed-from <drive>/oxts`` on the fit's checkpoint gives the clip
scale (the pose net's translations against the distance driven), the depth is written with it
(``infer --depth-scale``) and scored without median scaling.

Every fit gets a frame folder and the calibration (``--intrinsics``), ``--threads`` and a
``--steps`` budget (reproducible) or ``--minutes``; ``--fit-args`` adds options (e.g.
``"--min-motion 0"``). Scores: kitti-eval, LiDAR, Garg crop, 80 m, per-frame median scaling.
For every fit the per-frame AbsRel is printed beside fit's own per-frame confidence and whether
the frame was trained on, and ``<out>/<clip>/<name>/seed<N>/scored.json`` keeps them; a finished
fit is scored again, not refitted.

    python bench/fit_clips.py --out /tmp/clips --clips stopgo 0013 street --seeds 0 1 2 \\
        --fit-steps 300 --threads 1 --name default
    python bench/fit_clips.py ... --name all-frames --fit-args "--min-motion 0"
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
DRIVE_0013 = "2011_09_26/2011_09_26_drive_0013_sync"
STREET = "2011_09_26/2011_09_26_tracking_0001_sync"
SYNTH_DRIVE = "2000_01_01/2000_01_01_drive_0001_sync"


def sfmdepth(argv: list[str]) -> None:
    print("$ sfmdepth", " ".join(argv), flush=True)
    subprocess.run([sys.executable, "-m", "sfmdepth", *argv], check=True)


def clip_of(name: str, out: Path, args: argparse.Namespace) -> tuple[Path, Path, Path, list[str]]:
    """``(data root, frame folder, calibration, split lines)`` of a clip."""
    if name == "0013":
        root = SHARED / "kitti_sample"
        eigen = (root / "splits" / "eigen" / "test_files.txt").read_text().splitlines()
        have = {int(f.stem) for f in (root / DRIVE_0013 / "image_02" / "data").glob("*.png")}
        # The sample holds frames 0-71 of the drive, with LiDAR for the Eigen frames among them.
        lines = [ln for ln in eigen if ln.split()[0] == DRIVE_0013 and int(ln.split()[1]) in have]
        return root, root / DRIVE_0013 / "image_02" / "data", root / "2011_09_26" / "calib_cam_to_cam.txt", lines
    if name == "street":
        root = SHARED / "kitti_clips"
        lines = [f"{STREET} {f:010d} l" for f in range(2, 29, 2)]
        return root, root / STREET / "image_02" / "data", root / "2011_09_26" / "calib_cam_to_cam.txt", lines
    if name == "stopgo":
        root = args.stopgo_world or out / "world"
        if not (root / SYNTH_DRIVE / "moving_objects.json").is_file():
            sfmdepth(["synth", "--out", str(root), "--seed", str(args.stopgo_seed), "--drives", "1", "--frames",
                      str(args.stopgo_frames), "--stop-and-go", "--texture-grain", "4", "--test-drives", "0",
                      "--overwrite"])  # fmt: skip
        lines = [f"{SYNTH_DRIVE} {f:010d} l" for f in range(2, args.stopgo_frames - 1, 2)]
        return root, root / SYNTH_DRIVE / "image_02" / "data", root / "2000_01_01" / "calib_cam_to_cam.txt", lines
    raise ValueError(f"unknown clip {name!r}")


def finished_fits_parser(doc: str) -> argparse.ArgumentParser:
    """The options of the scripts that score finished fits of this one (``--out``, ``--fits``, the
    stop-and-go world's, ``--camera-height``, ``--json``)."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="the --out of bench/fit_clips.py")
    ap.add_argument("--fits", nargs="+", required=True, help="<clip>/<name>/seed<N> under --out")
    ap.add_argument("--camera-height", type=float, default=1.65, help="metres (KITTI and the synthetic rig)")
    ap.add_argument("--stopgo-seed", type=int, default=5)
    ap.add_argument("--stopgo-frames", type=int, default=80)
    ap.add_argument("--stopgo-world", type=Path, help="the rendered stop-and-go world (default <out>/world)")
    ap.add_argument("--json", type=Path, help="write the rows here too")
    return ap


def finished_fit(fit: Path, frames: Path):
    """``(checkpoint, the fit's direction of travel)`` of a finished fit: ``ground.travel_direction``
    of the pose net's trajectory over the used frames, as ``fit`` measures it; None if the fit has
    no ``last.pt``."""
    from sfmdepth.checkpoint import config_of, load_checkpoint_file
    from sfmdepth.data.folder import VideoFolderDataset
    from sfmdepth.fit_output import trajectory_of_fit
    from sfmdepth.frame_selection import FrameSelection
    from sfmdepth.geometry.ground import travel_direction

    ckpt = fit / "run" / "checkpoints" / "last.pt"
    if not ckpt.is_file():
        print(f"{fit} has no {ckpt.name}; run bench/fit_clips.py first", file=sys.stderr)
        return None
    cfg = config_of(load_checkpoint_file(ckpt), ckpt)
    dataset = VideoFolderDataset(frames, fit / "intrinsics.json", cfg.height, cfg.width)
    used = FrameSelection.from_record(json.loads((fit / "fit.json").read_text())["frame_selection"]).used
    return ckpt, travel_direction(trajectory_of_fit(ckpt, dataset, [i for i, u in enumerate(used) if u], "cpu"))


def finished_fits(args: argparse.Namespace):
    """Per ``--fits`` entry of :func:`finished_fits_parser`'s arguments: ``(rel, fit folder, data
    root, frame folder, calibration, checkpoint, direction of travel)``; a fit without its
    checkpoint ends the script with status 2 (named on stderr)."""
    for rel in args.fits:
        fit = args.out / rel
        root, frames, calib, _ = clip_of(Path(rel).parts[0], args.out, args)
        found = finished_fit(fit, frames)
        if found is None:
            raise SystemExit(2)
        yield (rel, fit, root, frames, calib, *found)


def plot_confidence(out: Path, png: Path, variants: list[str]) -> None:
    """Per-frame confidence against per-frame AbsRel, one colour per clip and one marker per
    variant, every ``scored.json`` under ``out/<clip>/<variant>/`` (frames not trained on hollow)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    for colour, clip in zip(("tab:blue", "tab:orange", "tab:green"), ("0013", "street", "stopgo")):
        for marker, variant in zip("o^sD", variants):
            pts = [(p["confidence"], p["abs_rel"], p["used"]) for f in sorted((out / clip / variant).glob("seed*/scored.json"))
                   for p in json.loads(f.read_text())["per_frame"] if p["confidence"] is not None]  # fmt: skip
            if not pts:
                continue
            c, a, used = (np.array(v) for v in zip(*pts))
            corr = np.corrcoef(c, a)[0, 1] if len(c) > 2 else float("nan")
            label = f"{clip} {variant} ({len(c)} frames, r = {corr:+.2f})"
            ax.scatter(c[used], a[used], s=14, marker=marker, color=colour, label=label)
            ax.scatter(c[~used], a[~used], s=14, marker=marker, facecolors="none", edgecolors=colour)
    ax.axvline(0.3, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("fit's confidence (share of pixels explained better than no motion)")
    ax.set_ylabel("AbsRel of the frame (LiDAR, median-scaled)")
    ax.set_title("sfmdepth fit: confidence against the true error, per frame (hollow: not trained on)", fontsize=8)
    ax.legend(fontsize=6)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png)
    print(f"wrote {png}")


def score_speed(fit_dir: Path, frames: Path, oxts: Path, root: Path, split: Path, tmp: Path, threads: int) -> dict:
    """Metres from the OXTS speed: the clip scale of ``poses --speed-from`` on the fit's checkpoint,
    the depth written with it and scored without median scaling (the LiDAR ratio: 1 = right)."""
    import warpcore.kitti

    from sfmdepth.evaluation import frames_as_predictions
    from sfmdepth.predict import infer

    ckpt = fit_dir / "run" / "checkpoints" / "last.pt"
    traj = tmp / "speed_traj.txt"
    sfmdepth(["poses", str(frames), "--checkpoint", str(ckpt), "--out", str(traj), "--speed-from", str(oxts),
              "--device", "cpu", "--threads", str(threads)])  # fmt: skip
    doc = json.loads((tmp / "speed_traj.txt.json").read_text())["metric_scale"]
    infer(ckpt, frames, tmp / "speed_metres", formats=("npy",), depth_scale=doc["clip_scale"], device="cpu")
    frames_as_predictions(tmp / "speed_metres", split, tmp / "spred")
    report = warpcore.kitti.evaluate(tmp / "spred", root, split=split, pred_kind="depth", median=False)
    ratios = report.get("scale_ratios") or {}
    return {
        "speed_clip_scale": doc["clip_scale"],
        "speed_spread": doc["spread"],
        "speed_pairs_used": len(doc["pairs_used"]),
        "speed_abs_rel": report["abs_rel"],
        "speed_scale_ratio_median": ratios.get("median"),
        "speed_scale_ratio_spread": ratios.get("std_over_median"),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--clips", nargs="+", default=["stopgo", "0013", "street"])
    ap.add_argument("--name", default="default", help="the variant's name (its folder)")
    ap.add_argument("--fit-args", default="", help="more options of sfmdepth fit")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--fit-steps", type=int, help="fit for this many steps (reproducible)")
    ap.add_argument("--minutes", type=float, default=15.0)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--stopgo-seed", type=int, default=5)
    ap.add_argument("--stopgo-frames", type=int, default=80)
    ap.add_argument("--stopgo-world", type=Path, help="a synthetic world already rendered, instead of <out>/world")
    ap.add_argument("--camera-height", type=float, default=1.65, help="metres; 0: no metric scoring")
    ap.add_argument("--speed-from", choices=("none", "oxts"), default="none",
                    help="oxts: also score metres from the OXTS speed on the clips that have it (0013)")  # fmt: skip
    ap.add_argument("--plot", type=Path, help="only draw the confidence plot of the fits under --out into PNG")
    ap.add_argument("--plot-variants", nargs="+", default=["default"], help="the variants (--name) the plot shows")
    args = ap.parse_args()
    if args.plot:
        plot_confidence(args.out, args.plot, args.plot_variants)
        return 0

    import warpcore.kitti

    from sfmdepth.evaluation import frames_as_predictions, regions_root, write_constant
    from sfmdepth.predict import infer

    summary: dict = {"name": args.name, "fit_args": args.fit_args, "clips": {}}
    for clip in args.clips:
        root, frames, calib, lines = clip_of(clip, args.out, args)
        case = args.out / clip / args.name
        case.mkdir(parents=True, exist_ok=True)
        split = case / "split.txt"
        split.write_text("\n".join(lines) + "\n")
        regions = regions_root(root, split)
        rows = []
        for seed in args.seeds:
            out = case / f"seed{seed}"
            record = out / "fit.json"
            if not (record.is_file() and json.loads(record.read_text()).get("status") == "done"):
                argv = ["fit", str(frames), "--out", str(out), "--intrinsics", str(calib), "--no-progress"]
                argv += ["--seed", str(seed), "--threads", str(args.threads)]
                argv += ["--steps", str(args.fit_steps)] if args.fit_steps else ["--minutes", str(args.minutes)]
                sfmdepth(["fit", "--resume", "--out", str(out), "--no-progress"] if record.is_file() else
                         [*argv, *args.fit_args.split()])  # fmt: skip
            fit = json.loads(record.read_text())
            with tempfile.TemporaryDirectory() as tmp:
                pred = Path(tmp) / "pred"
                frames_as_predictions(out / "depth", split, pred)
                report = warpcore.kitti.evaluate(pred, root, split=split, pred_kind="depth", regions=regions)
                write_constant(pred, Path(tmp) / "const")
                constant = warpcore.kitti.evaluate(Path(tmp) / "const", root, split=split, pred_kind="depth")
                metric = None
                if args.camera_height > 0:
                    ckpt = out / "run" / "checkpoints" / "last.pt"
                    bound = bool(fit.get("ground_bound", False))  # the metres as fit writes them
                    try:
                        infer(ckpt, frames, Path(tmp) / "metres", formats=("npy",), intrinsics=calib,
                              camera_height=args.camera_height, ground_bound=bound, device="cpu")  # fmt: skip
                        frames_as_predictions(Path(tmp) / "metres", split, Path(tmp) / "mpred")
                        metric = warpcore.kitti.evaluate(Path(tmp) / "mpred", root, split=split, pred_kind="depth",
                                                         median=False)  # fmt: skip
                    except ValueError as exc:  # no ground found: reported as such
                        metric = {"error": str(exc)}
                    try:  # single images: a scale per image (--scale-per-image), each frame's LiDAR ratio
                        infer(ckpt, frames, Path(tmp) / "per_image", formats=("npy",), intrinsics=calib,
                              camera_height=args.camera_height, scale_per_image=True, ground_bound=bound,
                              device="cpu")  # fmt: skip
                        frames_as_predictions(Path(tmp) / "per_image", split, Path(tmp) / "ipred")
                        single = warpcore.kitti.evaluate(Path(tmp) / "ipred", root, split=split, pred_kind="depth",
                                                         median=False)  # fmt: skip
                        r = [img["scale_ratio"] for img in single["per_image"] if img.get("scale_ratio")]
                        metric["per_image_abs_error_median"] = float(np.median(np.abs(np.array(r) - 1.0)))
                    except ValueError as exc:
                        metric["per_image_error"] = str(exc)
                    if (Path(tmp) / "metres" / "depth_scale.json").is_file():
                        metric["clip_scale"] = json.loads((Path(tmp) / "metres" / "depth_scale.json").read_text())[
                            "clip_scale"
                        ]
                oxts = frames.parent.parent / "oxts"
                if args.speed_from == "oxts" and oxts.is_dir():
                    speed = score_speed(out, frames, oxts, root, split, Path(tmp), args.threads)
            conf = {r["frame"]: r["confidence"] for r in fit.get("confidence", {}).get("per_frame", [])}
            sel = fit.get("frame_selection", {}).get("per_frame")
            per_frame = []
            for line, img in zip(lines, report["per_image"]):
                f = int(line.split()[1])
                per_frame.append({"frame": f, "abs_rel": img["abs_rel"], "confidence": conf.get(f),
                                  "used": sel[f]["used"] if sel else True})  # fmt: skip
            row = {"seed": seed, "abs_rel": report["abs_rel"], "a1": report["a1"], "steps": fit["steps"]}
            if regions is not None:
                row["moving"] = report["regions"]["moving"]["abs_rel"]
                row["static"] = report["regions"]["static"]["abs_rel"]
                row["moving_pred_over_gt"] = report["regions"]["moving"]["pred_over_gt"]
            pairs = [(p["confidence"], p["abs_rel"]) for p in per_frame if p["confidence"] is not None]
            if len(pairs) > 2:
                row["conf_abs_rel_corr"] = float(np.corrcoef(np.array(pairs).T)[0, 1])
            row["unused_frames"] = fit.get("frame_selection", {}).get("unused_ranges")
            if metric is not None and "clip_scale" in metric:
                row["camera_height_clip_scale"] = metric["clip_scale"]
            if args.speed_from == "oxts" and oxts.is_dir():
                row.update(speed)
            if metric is not None and "error" not in metric:
                ratios = metric.get("scale_ratios") or {}
                row["metric_abs_rel"] = metric["abs_rel"]
                row["metric_over_median"] = metric["abs_rel"] / report["abs_rel"]
                # LiDAR median ratio of the metric depth: 1 = the clip scale is right.
                row["scale_ratio_median"] = ratios.get("median")
                row["scale_ratio_spread"] = ratios.get("std_over_median")
                row["per_image_scale_error_median"] = metric.get("per_image_abs_error_median")
            elif metric is not None:
                row["metric_error"] = metric["error"]
            (out / "scored.json").write_text(json.dumps({**row, "per_frame": per_frame}, indent=1) + "\n")
            rows.append(row)
            extra = (
                f"  moving {row['moving']:.3f} (pred/gt {row['moving_pred_over_gt']:.2f})" if "moving" in row else ""
            )
            if "metric_abs_rel" in row:
                extra += (f"  metres: AbsRel {row['metric_abs_rel']:.4f} ({row['metric_over_median']:.3f}x), LiDAR/pred "
                          f"{row['scale_ratio_median']}")  # fmt: skip
            elif "metric_error" in row:
                extra += f"  metres: {row['metric_error'][:80]}"
            if "speed_clip_scale" in row:
                extra += (f"  speed: scale {row['speed_clip_scale']:.4g} (camera height "
                          f"{row.get('camera_height_clip_scale', float('nan')):.4g}), AbsRel {row['speed_abs_rel']:.4f}, "
                          f"LiDAR/pred {row['speed_scale_ratio_median']:.4f}")  # fmt: skip
            print(f"{clip} {args.name} seed {seed}: AbsRel {row['abs_rel']:.4f}  d<1.25 {row['a1']:.3f}{extra}  "
                  f"{row['steps']} steps  unused {row['unused_frames']}  corr(conf, AbsRel) "
                  f"{row.get('conf_abs_rel_corr', float('nan')):+.2f}", flush=True)  # fmt: skip
            for p in per_frame:
                c = "-" if p["confidence"] is None else f"{p['confidence']:.2f}"
                print(f"    frame {p['frame']:4d}  AbsRel {p['abs_rel']:.3f}  confidence {c}  used {p['used']}")
        values = [r["abs_rel"] for r in rows]
        sd = statistics.stdev(values) if len(values) > 1 else float("nan")
        summary["clips"][clip] = {"seeds": rows, "abs_rel_mean": float(np.mean(values)), "abs_rel_std": sd,
                                  "constant_abs_rel": constant["abs_rel"]}  # fmt: skip
        print(f"== {clip} {args.name}: AbsRel {np.mean(values):.3f} ± {sd:.3f} over {len(rows)} seeds "
              f"(constant {constant['abs_rel']:.3f})", flush=True)  # fmt: skip
    (args.out / f"summary-{args.name}.json").write_text(json.dumps(summary, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
