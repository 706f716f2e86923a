"""``sfmdepth`` command line: synth, prepare, fit, train, predict, infer, poses, export, eval, study, figure.

Every subcommand returns an exit code; bad input prints ``sfmdepth <cmd>: error: <message>`` on
stderr and returns 2 (usage/data) — never a bare traceback.

The subcommands' modules are imported inside the functions that build and run them, not at the
top: ``sfmdepth --help`` and ``sfmdepth eval`` must start without importing torch (seconds).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable, Sequence

from .threads import add_threads_option, apply_threads

EXIT_ERROR = 2


def _add_overwrite(p: argparse.ArgumentParser) -> None:
    from .files import OVERWRITE_HELP

    p.add_argument("--overwrite", action="store_true", help=OVERWRITE_HELP)


def _add_model_options(p: argparse.ArgumentParser, batch: int | None, unit: str = "images") -> None:
    """The options of every command that runs a trained checkpoint (one definition):
    ``--checkpoint``, ``--raw-weights``, and unless ``batch`` is None ``--batch-size`` and ``--device``."""
    p.add_argument("--checkpoint", required=True, help="checkpoint written by sfmdepth train")
    p.add_argument("--raw-weights", action="store_true", help="use the raw weights instead of the EMA")
    if batch is not None:
        p.add_argument("--batch-size", type=int, default=batch, help=f"{unit} per forward pass")
        p.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"), help="compute device")


def _add_camera_height(p: argparse.ArgumentParser, what: str) -> None:
    """``--camera-height`` of ``infer`` and ``poses`` (one definition)."""
    p.add_argument(
        "--camera-height",
        type=float,
        metavar="H",
        help=f"the camera's height above the road in metres (KITTI: 1.65): puts {what} in metres from the road "
        "planes of the net's depth (needs --intrinsics)",
    )


def _add_speed(p: argparse.ArgumentParser, what: str, fps: bool) -> None:
    """``--speed-from``, ``--speed`` (and ``--fps``) of ``poses`` and ``fit`` (one definition)."""
    p.add_argument(
        "--speed-from",
        metavar="PATH",
        help=f"a KITTI oxts folder (data/*.txt, timestamps.txt) or a CSV 'time_s,speed_mps': puts {what} in "
        "metres, the clip scale being the median over the moving pairs of frames of the distance driven over the "
        "pose net's translation",
    )
    p.add_argument("--speed", type=float, metavar="V", help=f"a constant speed in m/s (with --fps): {what} in metres")
    if fps:
        p.add_argument(
            "--fps",
            type=float,
            help="frame rate of the clip, for --speed and a CSV (frame i at i / fps) where no KITTI timestamps.txt "
            "lies beside the frames",
        )


def _add_train(sub: argparse._SubParsersAction) -> None:
    from . import config

    p = sub.add_parser(
        "train",
        help="train DepthNet + PoseNet on video (self-supervised)",
        description="Train a depth model. --resume continues <run-dir> exactly; options given "
        "with --resume override the saved config (e.g. --steps).",
    )
    config.add_arguments(p)
    p.add_argument("--no-progress", action="store_true", help="no tqdm bar")
    add_threads_option(p)
    p.set_defaults(func=_cmd_train)


def _cmd_train(args: argparse.Namespace) -> int:
    from . import config, train

    run_dir = Path(args.run_dir)
    try:
        if args.resume:
            given = config.overrides_from_args(args)
            return train.resume_run(run_dir, given, progress=not args.no_progress)
        cfg = config.config_from_args(args)
        return train.run(cfg, run_dir, progress=not args.no_progress)
    except train.NonFiniteLossError as exc:
        saved = train.existing_checkpoints(run_dir)
        where = f"last checkpoint written before it: {saved[-1]}" if saved else "no checkpoint had been written yet"
        print(f"sfmdepth train: error: {exc}; the run was stopped ({where})", file=sys.stderr)
        return 3


def _add_predict(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "predict",
        help="depth for every line of a KITTI split, for kitti-eval",
        description="Writes <out>/<index:06d>.npy (float32 depth up to scale) per split line, in "
        "split order; evaluate with `kitti-eval eval --pred-kind depth`. A non-empty output folder is "
        "refused unless --overwrite.",
    )
    _add_model_options(p, batch=8)
    p.add_argument("--data", required=True, help="KITTI raw root")
    p.add_argument("--split", required=True, help="split file, lines '<date>/<drive> <frame> l|r'")
    p.add_argument("--out", required=True, help="output folder (--format monodepth2: the .npy file)")
    p.add_argument(
        "--format",
        default="folder",
        choices=("folder", "monodepth2"),
        help="folder: <out>/<index:06d>.npy depth per line; monodepth2: one (N, H, W) float32 disparity stack, "
        "the pred_disps.npy of monodepth2's evaluate_depth.py --ext_disp_to_eval",
    )
    _add_overwrite(p)
    add_threads_option(p)
    p.set_defaults(func=_cmd_predict)


def _cmd_predict(args: argparse.Namespace) -> int:
    from .predict import predict_split

    written = predict_split(
        args.checkpoint,
        args.data,
        args.split,
        args.out,
        batch_size=args.batch_size,
        device=args.device,
        use_ema=not args.raw_weights,
        fmt=args.format,
        overwrite=args.overwrite,
    )
    if args.format == "monodepth2":
        print(f"wrote the disparity stack {args.out} (monodepth2's pred_disps.npy layout)")
    else:
        print(f"wrote {len(written)} depth maps to {args.out}")
    return 0


def _add_infer(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "infer",
        help="depth of your own image, image folder or video",
        description="Writes, per image or video frame <name>, the files of --format, and depth_scale.json saying "
        "which scale they carry (relative, a factor, median-scaled to ground truth, or metres from --camera-height). "
        "Every input is checked before the first file is written; a non-empty output folder is refused unless "
        "--overwrite.",
    )
    from .predict import DEFAULT_INFER_FORMATS, INFER_FORMATS

    p.add_argument("input", help="image file, folder of images, or video file")
    _add_model_options(p, batch=4)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument(
        "--format",
        default=",".join(DEFAULT_INFER_FORMATS),
        help="comma-separated outputs: " + "; ".join(f"{k} = {v}" for k, v in INFER_FORMATS.items()),
    )
    p.add_argument(
        "--intrinsics",
        help="intrinsics JSON (fx fy cx cy at the input resolution, as --dataset video takes) or a KITTI "
        "calib_cam_to_cam.txt; needed for ply",
    )
    p.add_argument("--camera", type=int, default=2, choices=(0, 1, 2, 3), help="KITTI camera of a calib file")
    p.add_argument("--depth-scale", type=float, help="multiply the depth by this factor (e.g. a known metric scale)")
    p.add_argument(
        "--scale-from-gt", help="folder of KITTI depth PNGs <name>.png: median-scale each frame to its ground truth"
    )
    _add_camera_height(p, "the depth")
    p.add_argument(
        "--scale-per-image",
        action="store_true",
        help="with --camera-height: a scale per image, every image showing the road (a folder of unrelated "
        "photos); by default each frame of a clip its own, a frame without ground the nearest found frame's",
    )
    p.add_argument(
        "--scale-per-clip",
        action="store_true",
        help="with --camera-height: one scale for the clip (the median of the frames') instead of one per frame",
    )
    p.add_argument(
        "--ground-bound",
        action="store_true",
        help="no depth beyond the road plane along each pixel's ray (needs --intrinsics; fit's default): near cars "
        "and hedges that the net puts far come back onto the road",
    )
    p.add_argument("--every", type=int, default=1, help="keep every N-th image or video frame")
    p.add_argument("--max-frames", type=int, help="stop after this many images or frames")
    _add_overwrite(p)
    add_threads_option(p)
    p.set_defaults(func=_cmd_infer)


def _cmd_infer(args: argparse.Namespace) -> int:
    from .predict import infer

    formats = [f.strip() for f in args.format.split(",") if f.strip()]
    written = infer(
        args.checkpoint,
        args.input,
        args.out,
        device=args.device,
        batch_size=args.batch_size,
        formats=formats,
        intrinsics=args.intrinsics,
        camera=args.camera,
        depth_scale=args.depth_scale,
        scale_from_gt=args.scale_from_gt,
        every=args.every,
        max_frames=args.max_frames,
        progress=True,
        overwrite=args.overwrite,
        use_ema=not args.raw_weights,
        camera_height=args.camera_height,
        scale_per_image=args.scale_per_image,
        scale_per_clip=args.scale_per_clip,
        ground_bound=args.ground_bound,
    )
    print(f"wrote {len(written) - 1} files ({', '.join(formats)}) and depth_scale.json to {args.out}")
    return 0


def _add_poses(sub: argparse._SubParsersAction) -> None:
    from .poses import DEFAULT_FPS, POSE_FORMATS

    p = sub.add_parser(
        "poses",
        help="camera trajectory of a video, image folder or KITTI split (pose net)",
        description="Runs the pose net (EMA weights) on every triplet of consecutive frames at the training size "
        "and chains the motions into camera-to-world poses, the first being the identity. Translations are up to "
        "an unknown scale (evaluate with `kitti-eval pose`), or in metres with --camera-height (the clip scale of "
        "the depth net's road plane, as sfmdepth infer --camera-height finds it) or with a known speed "
        "(--speed-from, --speed).",
    )
    p.add_argument("input", nargs="?", help="video file or folder of images (name order); or give --data and --split")
    _add_model_options(p, batch=8, unit="triplets")
    p.add_argument("--data", help="KITTI raw root (with --split)")
    p.add_argument("--split", help="split file listing consecutive frames of one drive, in order")
    p.add_argument("--out", required=True, help="trajectory file, e.g. traj.txt")
    p.add_argument(
        "--format",
        default="kitti",
        choices=POSE_FORMATS,
        help="kitti: 12 numbers a line (3x4 camera-to-world, row-major) + <out>.json with the scale note, fps and "
        "frame names; tum: 'timestamp tx ty tz qx qy qz qw' lines after # comments",
    )
    p.add_argument(
        "--fps",
        type=float,
        help=f"frame rate for TUM timestamps (index / fps, default {DEFAULT_FPS:g}) and for --speed and a speed CSV "
        "(frame i at i / fps) where no KITTI timestamps.txt lies beside the frames",
    )
    p.add_argument("--every", type=int, default=1, help="keep every N-th image or video frame")
    p.add_argument("--max-frames", type=int, help="stop after this many images or frames")
    _add_camera_height(p, "the translations")
    _add_speed(p, "the translations", fps=False)
    p.add_argument(
        "--intrinsics",
        help="intrinsics JSON or KITTI calib_cam_to_cam.txt, for --camera-height (default with --data/--split: "
        "the drive's calibration)",
    )
    p.add_argument("--camera", type=int, default=2, choices=(0, 1, 2, 3), help="KITTI camera of a calib file")
    add_threads_option(p)
    p.set_defaults(func=_cmd_poses)


def _cmd_poses(args: argparse.Namespace) -> int:
    from .poses import poses

    written = poses(
        args.checkpoint,
        args.out,
        source=args.input,
        data_root=args.data,
        split_file=args.split,
        fmt=args.format,
        fps=args.fps,
        device=args.device,
        batch_size=args.batch_size,
        use_ema=not args.raw_weights,
        every=args.every,
        max_frames=args.max_frames,
        camera_height=args.camera_height,
        intrinsics=args.intrinsics,
        camera=args.camera,
        speed_from=args.speed_from,
        speed=args.speed,
    )
    scale = "up to scale"
    if args.camera_height is not None:
        scale = f"metres from the camera height {args.camera_height:g} m"
    elif args.speed_from is not None or args.speed is not None:
        scale = "metres from the speed"
    print(
        f"wrote the trajectory {written[0]} ({args.format}, {scale})"
        + (f" and {written[1]}" if len(written) > 1 else "")
    )
    return 0


def _add_export(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export",
        help="export the depth net as ONNX or TorchScript",
        description="Writes a model that maps an RGB batch (B, 3, H, W) in [0, 1] to (depth up to "
        "scale, disparity), batch dynamic, H x W fixed (default: the training size) and "
        "recorded in the file with the preset and commit.",
    )
    _add_model_options(p, batch=None)
    p.add_argument("--format", required=True, choices=("onnx", "torchscript"), help="file format")
    p.add_argument("--out", required=True, help="output file (.onnx / .pt)")
    p.add_argument("--height", type=int, help="input height (multiple of 32; default: the training height)")
    p.add_argument("--width", type=int, help="input width (multiple of 32; default: the training width)")
    p.set_defaults(func=_cmd_export)


def _cmd_export(args: argparse.Namespace) -> int:
    from .export import export_model

    meta = export_model(args.checkpoint, args.format, args.out, args.height, args.width, args.raw_weights)
    print(
        f"wrote {args.out} ({args.format}, input (B, 3, {meta['height']}, {meta['width']}), "
        f"{meta['weights']} weights of preset {meta['preset']})"
    )
    return 0


def _add_fit(sub: argparse._SubParsersAction) -> None:
    from . import fit_cli

    p = sub.add_parser(
        "fit",
        help="depth for every frame of your video, by training on the video itself",
        description="Trains self-supervised on the clip's own frames for --minutes (default 15, the whole job) or "
        "--steps, starting from nets trained on the synthetic world (made once on this machine, --init), then writes depth for every frame (infer's formats) into <out>/depth/, the run into <out>/run/ "
        "and a record into <out>/fit.json. Interrupted: --resume continues. The depth fits this clip; it is not "
        "a model for other footage (README 'Depth for your video').",
    )
    fit_cli.add_arguments(p)
    _add_speed(p, "the depth", fps=True)
    add_threads_option(p)
    p.set_defaults(func=_cmd_fit)


def _cmd_fit(args: argparse.Namespace) -> int:
    from . import fit_cli

    return fit_cli.run_from_args(args)


def _add_study(sub: argparse._SubParsersAction) -> None:
    from . import study

    p = sub.add_parser(
        "study",
        help="ablation study: train variants x seeds, kitti-eval them, write a report",
        description="Trains every (variant, seed) on one dataset, evaluates each run's checkpoints "
        "with kitti-eval and writes <out>/study.{md,json,csv,png}. Re-running the same "
        "command resumes: finished runs are skipped, partly trained ones continue.",
    )
    study.add_arguments(p)
    p.set_defaults(func=_cmd_study)


def _cmd_study(args: argparse.Namespace) -> int:
    from . import study

    return study.run_from_args(args)


def _add_forwarded(
    sub: argparse._SubParsersAction,
    name: str,
    help_text: str,
    add: Callable[[argparse.ArgumentParser], None],
    run: Callable[[argparse.Namespace], int],
) -> None:
    p = sub.add_parser(name, help=help_text)
    add(p)
    p.set_defaults(func=run)


def _add_figure(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "figure",
        help="one synthetic frame through several checkpoints: depth, error, field, residual (PNG)",
        description="The moving-objects diagnosis picture (docs/recipes.md): the frame with its moving "
        "cars outlined and its true depth, then per checkpoint the depth, its error, |tau| and the "
        "photometric residual.",
    )
    p.add_argument(
        "--checkpoint",
        action="append",
        required=True,
        metavar="NAME=PATH",
        help="a checkpoint and its row label (repeatable, one row each)",
    )
    p.add_argument("--data", required=True, type=Path, help="KITTI-layout root made by sfmdepth synth")
    p.add_argument("--split", required=True, type=Path, help="split file of the frame")
    p.add_argument("--line", type=int, default=0, help="0-based split line to show (default: %(default)s)")
    p.add_argument("--out", required=True, type=Path, help="output PNG")
    add_threads_option(p)
    p.set_defaults(func=_cmd_figure)


def _cmd_figure(args: argparse.Namespace) -> int:
    # figures imports torch and matplotlib: only when the command runs (the CLI starts fast).
    from . import figures

    return figures.run(args)


def _add_data_commands(sub: argparse._SubParsersAction) -> None:
    from .data import prepare, synth

    _add_forwarded(sub, "synth", "render a synthetic KITTI-format dataset", synth.add_arguments, synth.run)
    _add_forwarded(sub, "prepare", "cache resized frames for fast loading", prepare.add_arguments, prepare.run)


def build_parser() -> argparse.ArgumentParser:
    """The ``sfmdepth`` parser with all subcommands."""
    parser = argparse.ArgumentParser(prog="sfmdepth", description="Self-supervised monocular depth (Luo 2019).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_data_commands(sub)
    _add_fit(sub)
    _add_train(sub)
    _add_predict(sub)
    _add_infer(sub)
    _add_poses(sub)
    _add_export(sub)
    _add_study(sub)
    _add_figure(sub)
    p = sub.add_parser("eval", help="evaluate predictions with kitti-eval (same options)", add_help=False)
    p.add_argument("rest", nargs=argparse.REMAINDER)
    p.set_defaults(func=None)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``sfmdepth`` console script; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "eval":
        # kitti-eval is the single source of the protocol; `sfmdepth eval ...` = `kitti-eval eval ...`.
        import warpcore.kitti

        return int(warpcore.kitti.main(["eval", *argv[1:]]))
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = argv  # the command line as given, for reports (sfmdepth study)
    try:
        if args.command in ("fit", "train", "predict", "infer", "poses", "figure"):
            apply_threads(getattr(args, "threads", 0) or 0)
        return int(args.func(args))
    except KeyboardInterrupt:
        print(f"sfmdepth {args.command}: interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError) as exc:
        # Data and usage errors from every layer carry a message naming the file/shape/value. A
        # TypeError is not among them: it is a bug (a wrong dtype or argument inside sfmdepth) and
        # keeps its traceback.
        print(f"sfmdepth {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_ERROR


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
