"""Measure ``sfmdepth fit`` on the real KITTI clip of ``../shared/data/kitti_sample`` (README "Depth
for your video"): fit the drive's frames as a user with a clip would (a plain image folder and the
KITTI calibration), then score with kitti-eval (LiDAR, Garg crop, 80 m, per-frame median scaling).

Cases (``--case``):

* ``fitted``: fit all frames of the drive, score its Eigen test frames — frames the fit trained
  on. This is what ``fit`` is for (depth of the clip itself), not generalisation.
* ``unseen``: fit the frames up to ``--train-last`` only, score the Eigen frames after it —
  frames of the same drive the fit never saw.

Each seed is one fit in ``<out>/<case>/seed<N>/``; a finished fit is scored again, not refitted.
Prints one row per seed, the mean ± sample std, and a constant-depth row (the floor), and writes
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
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO.parent / "shared" / "data" / "kitti_sample"
DRIVE = "2011_09_26/2011_09_26_drive_0013_sync"


def eigen_lines(sample: Path, drive: str, first: int, last: int) -> list[str]:
    """The Eigen test lines of ``drive`` whose frame is in ``[first, last]``."""
    lines = (sample / "splits" / "eigen" / "test_files.txt").read_text().splitlines()
    out = []
    for line in lines:
        parts = line.split()
        if len(parts) == 3 and parts[0] == drive and first <= int(parts[1]) <= last:
            out.append(line)
    return out


def frame_folder(sample: Path, drive: str, last: int, out: Path) -> Path:
    """A folder of links to the drive's frames 0..last (the clip a user would have)."""
    src = sample / drive / "image_02" / "data"
    out.mkdir(parents=True, exist_ok=True)
    for p in sorted(src.glob("*.png")):
        if int(p.stem) <= last and not (out / p.name).exists():
            (out / p.name).symlink_to(p.resolve())
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--case", choices=("fitted", "unseen"), default="fitted")
    ap.add_argument("--sample", type=Path, default=SAMPLE, help="the kitti_sample folder")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--minutes", type=float, default=15.0)
    ap.add_argument("--train-last", type=int, default=45, help="unseen: last frame the fit trains on")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--fit-args", default="", help="more options of sfmdepth fit, e.g. '--set lr=0.001'")
    args = ap.parse_args()

    import numpy as np
    import warpcore.kitti

    from sfmdepth.evaluation import frames_as_predictions, write_constant

    sample = args.sample.resolve()
    frames = sorted((sample / DRIVE / "image_02" / "data").glob("*.png"))
    last_frame = int(frames[-1].stem)
    case_dir = args.out / args.case
    case_dir.mkdir(parents=True, exist_ok=True)
    if args.case == "fitted":
        clip = sample / DRIVE / "image_02" / "data"
        lines = eigen_lines(sample, DRIVE, 0, last_frame)
    else:
        clip = frame_folder(sample, DRIVE, args.train_last, case_dir / "clip")
        lines = eigen_lines(sample, DRIVE, args.train_last + 1, last_frame)
    split = case_dir / "split.txt"
    split.write_text("\n".join(lines) + "\n")
    rows = []
    for seed in args.seeds:
        out = case_dir / f"seed{seed}"
        record = out / "fit.json"
        done = record.is_file() and json.loads(record.read_text()).get("status") == "done"
        if not done:
            cmd = [sys.executable, "-m", "sfmdepth", "fit", str(clip), "--out", str(out), "--no-progress"]
            cmd += ["--intrinsics", str(sample / "2011_09_26" / "calib_cam_to_cam.txt"), "--seed", str(seed)]
            cmd += ["--minutes", str(args.minutes), "--threads", str(args.threads), *args.fit_args.split()]
            if record.is_file():
                cmd = [sys.executable, "-m", "sfmdepth", "fit", "--resume", "--out", str(out), "--no-progress"]
            print("$", " ".join(cmd), flush=True)
            subprocess.run(cmd, check=True)
        fit = json.loads(record.read_text())
        with tempfile.TemporaryDirectory() as tmp:
            pred = Path(tmp) / "pred"
            frames_as_predictions(out / "depth", split, pred)
            report = warpcore.kitti.evaluate(pred, sample, split=split, pred_kind="depth")
            if not rows:
                const = Path(tmp) / "const"
                write_constant(pred, const)
                constant = warpcore.kitti.evaluate(const, sample, split=split, pred_kind="depth")
        rows.append(
            {
                "seed": seed,
                "abs_rel": report["abs_rel"],
                "a1": report["a1"],
                "steps": fit["steps"],
                "seconds_total": fit.get("seconds_total"),
            }
        )
        r = rows[-1]
        print(
            f"seed {seed}: AbsRel {r['abs_rel']:.4f}  d<1.25 {r['a1']:.4f}  {r['steps']} steps  {r['seconds_total']} s"
        )
    absrel = [r["abs_rel"] for r in rows]
    a1 = [r["a1"] for r in rows]
    std = statistics.stdev if len(rows) > 1 else (lambda _: float("nan"))
    summary = {
        "case": args.case,
        "split_lines": len(lines),
        "minutes": args.minutes,
        "fit_args": args.fit_args,
        "seeds": rows,
        "abs_rel_mean": float(np.mean(absrel)),
        "abs_rel_std": std(absrel),
        "a1_mean": float(np.mean(a1)),
        "a1_std": std(a1),
        "constant": {"abs_rel": constant["abs_rel"], "a1": constant["a1"]},
    }
    print(
        f"{args.case} ({len(lines)} Eigen frames, {len(rows)} seeds, {args.minutes:g} min): AbsRel "
        f"{summary['abs_rel_mean']:.3f} ± {summary['abs_rel_std']:.3f}, d<1.25 {summary['a1_mean']:.3f} ± "
        f"{summary['a1_std']:.3f}; constant depth {constant['abs_rel']:.3f} / {constant['a1']:.3f}"
    )
    (case_dir / "fit_kitti.json").write_text(json.dumps(summary, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
