"""Measure ``sfmdepth fit`` on the real KITTI clip of ``../shared/data/kitti_sample`` (README "Depth
for your video"): fit the drive's frames as a user with a clip would (a plain image folder and the
KITTI calibration), then score with kitti-eval (LiDAR, Garg crop, 80 m, per-frame median scaling).

Cases (``--case``):

* ``fitted``: fit all frames of the drive, score its Eigen test frames — frames the fit trained
  on. This is what ``fit`` is for (depth of the clip itself), not generalisation.
* ``unseen``: fit the frames up to ``--train-last`` only, score the Eigen frames after it —
  frames of the same drive the fit never saw.
* Both also score each fit's model on the one frame of another drive that the sample has LiDAR
  for (drive 0001, frame 5): another drive, one frame.
* ``ceiling``: not a fit — the same net trained on the LiDAR depth (``--supervision depth``) of
  the frames that the ``--ceiling-of`` case (fitted or unseen) trains on and that have a scan,
  for ``--steps``; scored like that case. What the clip could teach with labels.

A fit starts from the synthetic start (``fit``'s default ``--init synthetic``), which ``fit`` builds
into its cache the first time: pass ``--fit-args "--init synthetic --cache DIR"`` with an empty DIR
for each seed to measure the whole job as a first fit on a machine pays it (docs/studies.md does),
or ``--fit-args "--init none"`` for random weights.

Each seed is one fit in ``<out>/<case>/seed<N>/``; a finished fit is scored again, not refitted.
Prints one row per seed, the mean ± sample std and a constant-depth row (the floor), and writes
``<out>/<case>/fit_kitti.json``. Run one at a time on an otherwise idle machine: the budget is
wall-clock minutes.

    python bench/fit_kitti.py --case fitted --seeds 0 1 2 --minutes 15 --out /tmp/fit_kitti
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO.parent / "shared" / "data" / "kitti_sample"
DRIVE = "2011_09_26/2011_09_26_drive_0013_sync"
OTHER_LINE = "2011_09_26/2011_09_26_drive_0001_sync 0000000005 l"


def eigen_lines(sample: Path, drive: str, first: int, last: int) -> list[str]:
    """The Eigen test lines of ``drive`` whose frame is in ``[first, last]``."""
    lines = (sample / "splits" / "eigen" / "test_files.txt").read_text().splitlines()
    return [
        ln for ln in lines if len(ln.split()) == 3 and ln.split()[0] == drive and first <= int(ln.split()[1]) <= last
    ]


def frame_folder(sample: Path, drive: str, last: int, out: Path) -> Path:
    """A folder of links to the drive's frames 0..last (the clip a user would have)."""
    out.mkdir(parents=True, exist_ok=True)
    for p in sorted((sample / drive / "image_02" / "data").glob("*.png")):
        if int(p.stem) <= last and not (out / p.name).exists():
            (out / p.name).symlink_to(p.resolve())
    return out


def sfmdepth(argv: list[str], quiet: bool = False) -> None:
    if not quiet:
        print("$ sfmdepth", " ".join(argv), flush=True)
    subprocess.run([sys.executable, "-m", "sfmdepth", *argv], check=True, capture_output=quiet)


def ceiling(sample: Path, out: Path, seed: int, last_trained: int, args: argparse.Namespace) -> None:
    """The supervised ceiling in ``out/run`` and its depth of every frame in ``out/depth``, with a
    ``fit.json``-like record, so that it is scored like a fit."""
    if (out / "fit.json").is_file():
        return
    scans = sorted(int(p.stem) for p in (sample / DRIVE / "velodyne_points" / "data").glob("*.bin"))
    last_frame = max(int(p.stem) for p in (sample / DRIVE / "image_02" / "data").glob("*.png"))
    train_lines = [f"{DRIVE} {f:010d} l" for f in scans if 1 <= f <= min(last_trained, last_frame - 1)]
    out.mkdir(parents=True, exist_ok=True)
    (out / "train_files.txt").write_text("\n".join(train_lines) + "\n")
    started = time.monotonic()
    argv = ["train", "--preset", "cpu-real", "--supervision", "depth", "--dataset", "kitti", "--data", str(sample)]
    argv += ["--split", str(out / "train_files.txt"), "--steps", str(args.steps), "--seed", str(seed)]
    sfmdepth([*argv, "--run-dir", str(out / "run"), "--no-progress", "--threads", str(args.threads)])
    frames = sample / DRIVE / "image_02" / "data"
    sfmdepth(["infer", str(frames), "--checkpoint", str(out / "run/checkpoints/last.pt"), "--out", str(out / "depth")])
    doc = {"status": "done", "steps": args.steps, "seconds_total": round(time.monotonic() - started, 1)}
    (out / "fit.json").write_text(json.dumps({**doc, "trained_on": train_lines}, indent=1) + "\n")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--case", choices=("fitted", "unseen", "ceiling"), default="fitted")
    ap.add_argument("--ceiling-of", choices=("fitted", "unseen"), default="fitted")
    ap.add_argument("--steps", type=int, default=1000, help="ceiling: training steps")
    ap.add_argument("--sample", type=Path, default=SAMPLE, help="the kitti_sample folder")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--minutes", type=float, default=15.0)
    ap.add_argument("--fit-steps", type=int, help="fit for this many steps instead of --minutes (reproducible)")
    ap.add_argument("--train-last", type=int, default=45, help="unseen: last frame the fit trains on")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--fit-args", default="", help="more options of sfmdepth fit, e.g. '--set lr=0.001'")
    args = ap.parse_args()

    import numpy as np
    import warpcore.kitti

    from sfmdepth.evaluation import frames_as_predictions, write_constant

    def score(pred: Path, split: Path) -> dict:
        return warpcore.kitti.evaluate(pred, sample, split=split, pred_kind="depth")

    sample = args.sample.resolve()
    last_frame = max(int(p.stem) for p in (sample / DRIVE / "image_02" / "data").glob("*.png"))
    scored = args.ceiling_of if args.case == "ceiling" else args.case
    case_dir = args.out / (f"ceiling-{scored}" if args.case == "ceiling" else scored)
    case_dir.mkdir(parents=True, exist_ok=True)
    if scored == "fitted":
        clip, last_trained = sample / DRIVE / "image_02" / "data", last_frame
        lines = eigen_lines(sample, DRIVE, 0, last_frame)
    else:
        clip, last_trained = frame_folder(sample, DRIVE, args.train_last, case_dir / "clip"), args.train_last
        lines = eigen_lines(sample, DRIVE, args.train_last + 1, last_frame)
    split, other_split = case_dir / "split.txt", case_dir / "other_drive.txt"
    split.write_text("\n".join(lines) + "\n")
    other_split.write_text(OTHER_LINE + "\n")
    other_frames = sample / OTHER_LINE.split()[0] / "image_02" / "data"
    rows, constant, other_constant = [], None, None
    for seed in args.seeds:
        out = case_dir / f"seed{seed}"
        record = out / "fit.json"
        if args.case == "ceiling":
            ceiling(sample, out, seed, last_trained, args)
        elif not (record.is_file() and json.loads(record.read_text()).get("status") == "done"):
            argv = ["fit", str(clip), "--out", str(out), "--no-progress", "--seed", str(seed)]
            argv += ["--intrinsics", str(sample / "2011_09_26" / "calib_cam_to_cam.txt")]
            argv += ["--steps", str(args.fit_steps)] if args.fit_steps else ["--minutes", str(args.minutes)]
            argv += ["--threads", str(args.threads), *args.fit_args.split()]
            sfmdepth(["fit", "--resume", "--out", str(out), "--no-progress"] if record.is_file() else argv)
        fit = json.loads(record.read_text())
        with tempfile.TemporaryDirectory() as tmp:
            t = Path(tmp)
            ckpt = out / "run" / "checkpoints" / "last.pt"
            depth_dir = out / "depth"
            if scored == "unseen" and args.case != "ceiling":  # the scored frames are not in the fitted clip
                depth_dir = t / "drive"
                drive_frames = sample / DRIVE / "image_02" / "data"
                sfmdepth(
                    ["infer", str(drive_frames), "--checkpoint", str(ckpt), "--out", str(depth_dir), "--format", "npy"],
                    True,
                )
            frames_as_predictions(depth_dir, split, t / "pred")
            sfmdepth(
                ["infer", str(other_frames), "--checkpoint", str(ckpt), "--out", str(t / "o"), "--format", "npy"], True
            )
            frames_as_predictions(t / "o", other_split, t / "other")
            report, other = score(t / "pred", split), score(t / "other", other_split)
            if constant is None:
                write_constant(t / "pred", t / "const")
                write_constant(t / "other", t / "other_const")
                constant, other_constant = score(t / "const", split), score(t / "other_const", other_split)
        r = {"seed": seed, "abs_rel": report["abs_rel"], "a1": report["a1"], "other_drive_abs_rel": other["abs_rel"]}
        r.update(steps=fit["steps"], seconds_total=fit.get("seconds_total"))
        rows.append(r)
        print(
            f"seed {seed}: AbsRel {r['abs_rel']:.4f}  d<1.25 {r['a1']:.4f}  other drive {r['other_drive_abs_rel']:.4f}  "
            f"{r['steps']} steps  {r['seconds_total']} s",
            flush=True,
        )

    def mean_std(key: str) -> tuple[float, float]:
        values = [r[key] for r in rows]
        return float(np.mean(values)), (statistics.stdev(values) if len(values) > 1 else float("nan"))

    summary = {"case": case_dir.name, "split_lines": len(lines), "minutes": args.minutes, "fit_args": args.fit_args}
    summary.update(seeds=rows, constant={"abs_rel": constant["abs_rel"], "a1": constant["a1"]})
    summary.update(other_drive_constant={"abs_rel": other_constant["abs_rel"]})
    for key in ("abs_rel", "a1", "other_drive_abs_rel"):
        summary[key + "_mean"], summary[key + "_std"] = mean_std(key)
    print(
        f"{case_dir.name} ({len(lines)} Eigen frames, {len(rows)} seeds): AbsRel {summary['abs_rel_mean']:.3f} ± "
        f"{summary['abs_rel_std']:.3f}, d<1.25 {summary['a1_mean']:.3f} ± {summary['a1_std']:.3f} (constant "
        f"{constant['abs_rel']:.3f} / {constant['a1']:.3f}); other drive {summary['other_drive_abs_rel_mean']:.3f} ± "
        f"{summary['other_drive_abs_rel_std']:.3f} (constant {other_constant['abs_rel']:.3f})"
    )
    (case_dir / "fit_kitti.json").write_text(json.dumps(summary, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
