"""``sfmdepth study``'s command line."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path


from ..config import parse_overrides
from .. import config
from ..demo import DEFAULT_DRIVES, DEFAULT_FRAMES, DEFAULT_STEPS, DEFAULT_TEXTURE_GRAIN
from ..threads import add_threads_option, check_threads
from .runner import StudyStopped, run_study
from .variants import DEFAULT_SEEDS, DEFAULT_VARIANTS, RESERVED_KEYS, VARIANTS, split_list


# --------------------------------------------------------------------------------- command line
def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``sfmdepth study`` options."""
    p.add_argument("--out", required=True, help="study folder (an existing one is resumed)")
    p.add_argument(
        "--variants",
        action="append",
        default=None,
        metavar="LIST",
        help=f"comma-separated variants (repeatable): {', '.join(VARIANTS)}, or ad hoc "
        f"'name:key=value;key=value' (default: {','.join(DEFAULT_VARIANTS)})",
    )
    p.add_argument(
        "--seeds",
        default=",".join(map(str, DEFAULT_SEEDS)),
        help="comma-separated training seeds (default: %(default)s)",
    )
    p.add_argument(
        "--steps",
        type=int,
        default=None,
        help=f"training steps per run (default: {DEFAULT_STEPS}; with --minutes: unbounded)",
    )
    p.add_argument(
        "--minutes",
        type=float,
        default=None,
        metavar="M",
        help="training minutes per run: its steps' own time, not the evaluation nor the checkpoint writes. "
        "With --steps a run stops at whichever comes first; alone the steps are unbounded and --eval-every "
        "is required. A minutes run is not reproducible step for step on another machine (its length "
        "follows the clock); an interrupted one resumes with the minutes it has left",
    )
    p.add_argument(
        "--eval-every",
        type=int,
        default=None,
        help="steps between evaluated checkpoints, a divisor of --steps (default: steps/4 when "
        "4 divides steps, else steps); step 0 (untrained) is always evaluated, and the step a "
        "--minutes run ended at",
    )
    p.add_argument("--preset", default="cpu-small", choices=sorted(config.PRESETS), help="training preset")
    g = p.add_argument_group("data (default: a synthetic set rendered into <out>/data)")
    g.add_argument("--data", help="KITTI-layout root (e.g. KITTI raw)")
    g.add_argument("--train-split", help="training split file (with --data)")
    g.add_argument("--test-split", help="test split file (with --data)")
    g.add_argument("--synth-drives", type=int, help=f"synthetic drives, the last is test (default {DEFAULT_DRIVES})")
    g.add_argument("--synth-frames", type=int, help=f"frames per synthetic drive (default {DEFAULT_FRAMES})")
    g.add_argument("--synth-seed", type=int, help="seed of the synthetic set (default 0)")
    g.add_argument(
        "--synth-texture-grain",
        type=float,
        help=f"fine texture grain of the synthetic world (sfmdepth synth --texture-grain; default {DEFAULT_TEXTURE_GRAIN})",
    )
    h = p.add_argument_group("held-out split (scored apart: frames the study neither trains nor is tuned on)")
    h.add_argument("--heldout-split", help="split file scored with every run's final checkpoint")
    h.add_argument("--heldout-data", help="KITTI-layout root of --heldout-split (default: the study's data)")
    add_threads_option(p)
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override for every variant (repeatable; value parsed as JSON, else a string)",
    )
    p.add_argument(
        "--keep-checkpoints",
        action="store_true",
        help="keep every numbered checkpoint (default: after evaluation only last.pt and the final "
        "step_<steps>.pt stay; each is ~190 MB)",
    )
    p.add_argument(
        "--report-only",
        action="store_true",
        help="train and score no run: write the report (study.md|json|csv, study.png, minutes.png) of the "
        "runs already finished in --out, with the study's other options as given when it ran",
    )
    p.add_argument("--no-progress", action="store_true", help="no tqdm bar")


def run_from_args(args: argparse.Namespace) -> int:
    """The body of ``sfmdepth study``."""
    specs = [s for item in (args.variants or [",".join(DEFAULT_VARIANTS)]) for s in split_list(item)]
    try:
        seeds = [int(s) for s in split_list(args.seeds)]
    except ValueError as exc:
        raise ValueError(f"--seeds must be comma-separated integers; got {args.seeds!r}") from exc
    synth = {
        k: v
        for k, v in (
            ("num_drives", args.synth_drives),
            ("frames_per_drive", args.synth_frames),
            ("seed", args.synth_seed),
            ("texture_grain", args.synth_texture_grain),
        )
        if v is not None
    }
    if args.data is None and (args.train_split or args.test_split):
        raise ValueError("--train-split / --test-split need --data")
    if args.data is not None and synth:
        raise ValueError("--synth-* options cannot be combined with --data")
    if args.heldout_data is not None and args.heldout_split is None:
        raise ValueError("--heldout-data needs --heldout-split")
    if args.data is not None and not (args.train_split and args.test_split):
        raise ValueError("--data needs both --train-split and --test-split")
    argv = getattr(args, "argv", None)
    command = "sfmdepth " + shlex.join(argv) if argv is not None else None
    try:
        doc = run_study(
            args.out,
            specs,
            seeds,
            args.steps if args.steps is not None or args.minutes is not None else DEFAULT_STEPS,
            args.eval_every,
            preset=args.preset,
            data=args.data,
            train_split=args.train_split,
            test_split=args.test_split,
            synth=synth or None,
            overrides=parse_overrides(args.overrides, reserved=RESERVED_KEYS, owner="the study"),
            threads=check_threads(args.threads),
            progress=not args.no_progress,
            command=command,
            keep_checkpoints=args.keep_checkpoints,
            heldout_split=args.heldout_split,
            heldout_data=args.heldout_data,
            minutes=args.minutes,
            report_only=args.report_only,
        )
    except StudyStopped as exc:
        print(f"sfmdepth study: {exc}", file=sys.stderr)
        return exc.rc
    out = Path(args.out)
    print((out / "study.md").read_text())
    figures = "".join(f", {name}" for name in ("study.png", "minutes.png") if (out / name).exists())
    print(f"wrote {out / 'study.md'}, study.json, study.csv{figures}")
    return 0 if doc["complete"] else 1
