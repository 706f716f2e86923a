"""The command line of ``sfmdepth fit`` (its options, and the call of :func:`sfmdepth.fit.fit`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from .config import PRESETS, parse_overrides
from .fit import (
    DEFAULT_FORMATS,
    DEFAULT_MINUTES,
    DEFAULT_PRESET,
    FIT_FORMATS,
    RESERVED,
    SCRATCH,
    SYNTHETIC,
    fit,
)
from .frame_selection import MIN_MOTION_GREY
from .synthetic_start import CACHE_ENV


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``sfmdepth fit``."""

    p.add_argument("input", nargs="?", help="video file, folder of frames, or KITTI drive folder (…_drive_NNNN_sync)")
    p.add_argument("--out", required=True, help="fit folder: fit.json, intrinsics.json, run/, depth/")
    p.add_argument(
        "--intrinsics",
        help="intrinsics JSON (fx fy cx cy, as --dataset video takes) or KITTI calib_cam_to_cam.txt; a KITTI "
        "drive folder's own calibration by default",
    )
    p.add_argument(
        "--camera", type=int, choices=(0, 1, 2, 3), help="KITTI camera (drive folder, calib file; default 2)"
    )
    budget = p.add_mutually_exclusive_group()
    budget.add_argument("--minutes", type=float, help=f"budget of the whole job (default {DEFAULT_MINUTES:g})")
    budget.add_argument("--steps", type=int, help="training steps instead of a time budget (reproducible)")
    p.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        help=f"training preset (default {DEFAULT_PRESET} with a cosine learning rate over the budget)",
    )
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="a training option on top of the preset, e.g. lr=0.001 (repeatable)")  # fmt: skip
    p.add_argument("--seed", type=int, help="seed of weights, data order and augmentation (default 0)")
    p.add_argument(
        "--init",
        help=f"'{SYNTHETIC}' (the default): start from nets trained on the synthetic world, made on this machine "
        f"the first time (about 2 minutes of the budget on 2 cores) and kept in --cache; '{SCRATCH}': random "
        "weights; or a checkpoint of the preset's architecture (its weights)",
    )
    p.add_argument(
        "--cache",
        type=Path,
        help=f"folder of the synthetic start (default ${CACHE_ENV} or ~/.cache/sfmdepth)",
    )
    p.add_argument(
        "--format",
        help=f"comma-separated outputs (default {','.join(DEFAULT_FORMATS)}): "
        + "; ".join(f"{k} = {v}" for k, v in FIT_FORMATS.items()),
    )
    p.add_argument(
        "--min-motion",
        type=float,
        help="frames whose image changes by less than this many grey levels (median, at the training size) from "
        "the last used frame are not trained on: a standing camera has no parallax, a creeping one little (default: "
        f"the clip's own, half its typical change between frames and at least {MIN_MOTION_GREY:g}; 0 trains on "
        "every frame)",
    )
    p.add_argument(
        "--camera-height",
        type=float,
        metavar="H",
        help="the camera's height above the road in metres (KITTI: 1.65): depth in metres, each frame's scale from "
        "the road plane of its fitted depth (depth/depth_scale.json lists them)",
    )
    p.add_argument(
        "--scale-per-clip",
        action="store_true",
        help="with --camera-height: one scale for the whole clip (the median of the frames') instead of one per frame",
    )
    p.add_argument(
        "--no-ground-bound",
        action="store_true",
        help="write the net's depth as it is, beyond the road plane where it puts it there (by default no pixel is "
        "farther than the road along its ray: infer --ground-bound)",
    )
    p.add_argument(
        "--no-contact-bound",
        action="store_true",
        help="keep the ground bound but not its contact bound (by default what the fitted motion cannot explain, "
        "such as a car that moves with the camera, is no farther than the road where it stands)",
    )
    p.add_argument("--resume", action="store_true", help="continue the interrupted fit in --out")
    p.add_argument("--force", action="store_true", help="replace a fit already in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run_from_args(args: argparse.Namespace) -> int:
    """``sfmdepth fit`` from parsed arguments."""
    return fit(
        args.input,
        args.out,
        intrinsics=args.intrinsics,
        camera=args.camera,
        preset=args.preset,
        overrides=parse_overrides(args.overrides, reserved=RESERVED, owner="fit"),
        steps=args.steps,
        minutes=args.minutes,
        seed=args.seed,
        init=args.init,
        formats=None if args.format is None else tuple(f.strip() for f in args.format.split(",") if f.strip()),
        resume=args.resume,
        force=args.force,
        progress=not args.no_progress,
        cache=args.cache,
        min_motion=args.min_motion,
        camera_height=args.camera_height,
        scale_per_clip=args.scale_per_clip,
        speed_from=args.speed_from,
        speed=args.speed,
        fps=args.fps,
        ground_bound=False if args.no_ground_bound else None,
        contact_bound=False if args.no_contact_bound else None,
    )
