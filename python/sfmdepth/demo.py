"""``python -m sfmdepth.demo`` (``make demo``): synthetic video in, evaluated depth model out, on CPU.

1. render a small synthetic KITTI-format dataset (``sfmdepth.data.synth``);
2. train the ``cpu-synth`` preset on its training split (the untrained net is kept as step 0);
3. predict the test split with the EMA model, the untrained net, and a constant depth;
4. evaluate all of them with ``kitti-eval`` (LiDAR ground truth of the synthetic scans) and print
   the metric table side by side, with the true depth as the ceiling.

Everything lands in ``--out`` (default ``demo_out/``, git-ignored).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from . import config, predict, train
from .data import synth
from .evaluation import format_table, kitti_eval, regions_root, write_constant, write_true_depth
from .files import write_text_atomic
from .threads import add_threads_option, apply_threads

DEFAULT_STEPS = 300
# A small dataset renders in well under a minute: 2 training drives + 1 test drive of 50 frames.
DEFAULT_DRIVES = 3
DEFAULT_FRAMES = 50
# The fine texture grain of the synthetic world (``sfmdepth synth --texture-grain``). At 4 the
# image gradients come close to real KITTI's (docs/recipes.md: median |grad I| 0.036 vs 0.046,
# nearly flat pixels 21 % vs 19 %; without the grain 0.0075 and 63 %), so the demo's road and
# walls carry texture as real ones do.
DEFAULT_TEXTURE_GRAIN = 4.0
#: The demo's world as ``synth.synthesize`` keywords (seed 0): also the study's default data set
#: and the world of ``fit``'s synthetic start.
DEMO_WORLD: dict[str, Any] = {
    "seed": 0,
    "num_drives": DEFAULT_DRIVES,
    "frames_per_drive": DEFAULT_FRAMES,
    "texture_grain": DEFAULT_TEXTURE_GRAIN,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the demo; returns 0 when the trained model beats the untrained net and a constant depth on AbsRel."""
    parser = argparse.ArgumentParser(prog="python -m sfmdepth.demo", description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="demo_out", help="work folder (recreated)")
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS, help="training steps")
    parser.add_argument("--preset", default="cpu-synth", choices=sorted(config.PRESETS), help="training preset")
    parser.add_argument("--seed", type=int, default=0, help="seed of the data and the run")
    parser.add_argument("--drives", type=int, default=DEFAULT_DRIVES, help="synthetic drives (the last one is test)")
    parser.add_argument("--frames", type=int, default=DEFAULT_FRAMES, help="frames per synthetic drive")
    parser.add_argument(
        "--texture-grain",
        type=float,
        default=DEFAULT_TEXTURE_GRAIN,
        help="fine texture grain of the synthetic world (sfmdepth synth --texture-grain; default %(default)s)",
    )
    add_threads_option(parser)
    args = parser.parse_args(argv)

    try:
        apply_threads(args.threads)
    except ValueError as exc:
        parser.error(str(exc))
    t0 = time.perf_counter()
    out = Path(args.out)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)

    print(f"[1/4] synthesising a KITTI-format dataset in {out / 'data'}", flush=True)
    data_root = Path(
        synth.synthesize(
            out / "data",
            seed=args.seed,
            num_drives=args.drives,
            frames_per_drive=args.frames,
            texture_grain=args.texture_grain,
        )
    )
    train_split, test_split = data_root / "train_files.txt", data_root / "test_files.txt"
    n_train, n_test = (len(p.read_text().splitlines()) for p in (train_split, test_split))
    print(f"      {n_train} training and {n_test} test frames in {time.perf_counter() - t0:.0f} s", flush=True)

    print(f"[2/4] training preset {args.preset} for {args.steps} steps", flush=True)
    cfg = config.config_from_preset(
        args.preset,
        dataset="kitti",
        data=str(data_root),
        split=str(train_split),
        steps=args.steps,
        seed=args.seed,
        device="cpu",
        image_every=0,
        checkpoint_every=max(1, args.steps // 4),
    )
    t1 = time.perf_counter()
    trainer = train.Trainer(cfg, out / "run")
    untrained = trainer.save_checkpoint("untrained.pt")
    rc = trainer.train()
    if rc != 0:
        return rc
    train_s = time.perf_counter() - t1
    print(f"      {train_s:.0f} s ({1000 * train_s / args.steps:.0f} ms/step)", flush=True)

    print("[3/4] predicting the test split", flush=True)
    trained = out / "run" / train.CHECKPOINT_DIR / train.LAST_CHECKPOINT
    preds = {"trained (EMA)": out / "pred_trained", "untrained": out / "pred_untrained"}
    # The demo owns its --out folder: a second demo replaces the first one's predictions.
    predict.predict_split(trained, data_root, test_split, preds["trained (EMA)"], device="cpu", overwrite=True)
    predict.predict_split(untrained, data_root, test_split, preds["untrained"], device="cpu", overwrite=True)
    preds["constant depth"] = out / "pred_constant"
    write_constant(preds["trained (EMA)"], preds["constant depth"])
    if write_true_depth(data_root, test_split, out / "pred_true"):
        preds["true depth (ceiling)"] = out / "pred_true"

    print("[4/4] kitti-eval (median scaling, Garg crop, cap 80 m, LiDAR ground truth)", flush=True)
    regions = regions_root(data_root, test_split)
    rows = []
    for name, d in preds.items():
        report = kitti_eval(d, data_root, test_split, regions)
        write_text_atomic(out / f"metrics_{d.name}.json", json.dumps(report, indent=1))
        rows.append((name, report))
    print()
    print(format_table(rows))
    if regions is not None:
        print(
            "(moving / static: LiDAR pixels on / off the moving cars, each frame's median scale taken on all "
            "its pixels; pred/true > 1 means too far)"
        )
    metrics = dict(rows)
    trained, untrained, constant = (metrics[k]["abs_rel"] for k in ("trained (EMA)", "untrained", "constant depth"))
    print(
        f"\nAbsRel: trained {trained:.4f}, untrained {untrained:.4f}, constant depth {constant:.4f} "
        f"after {args.steps} steps; total {time.perf_counter() - t0:.0f} s"
    )
    if trained >= min(untrained, constant):
        print("demo: the trained model does not beat the baselines", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
