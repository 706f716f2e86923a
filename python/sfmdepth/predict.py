"""Prediction with a trained model: split predictions for ``kitti-eval`` and ``infer`` on user footage.

The exported model is the EMA depth net of a checkpoint (docs/design.md "Training"). Depth is the
paper's fusion (``sfmdepth.models.depth_from_disps``): the mean over scales of the upsampled
normalised depths ``1 / D_s`` — metres up to an unknown scale, which ``kitti-eval`` fixes by
per-image median scaling (``--pred-kind depth``).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence, TypeVar

import numpy as np
import torch
import warpcore.kitti
from tqdm import tqdm

from .checkpoint import config_of, load_checkpoint_file, load_weights
from .config import TrainConfig
from .data.footage import image_inputs, image_size, iter_inputs, read_intrinsics
from .data.image_io import load_rgb, resize_rgb_uint8, save_npy_atomic, save_png_atomic, scale_intrinsics
from .data.kitti import read_split
from .depth_formats import point_cloud, save_kitti_depth_png, save_ply
from .distributed import resolve_device
from .files import lock_folder, new_folder_removed_if_left_empty, prepare_output_folder, write_text_atomic
from .geometry import contact, ground
from .metric_scale import check_camera_height, metric_scale_doc
from .geometry.ground import GroundFit
from .models import depth_from_disps, depth_net_for
from .viz import rgb_from_disp  # noqa: F401 (re-exported: predict.rgb_from_disp)

_T = TypeVar("_T")

#: ``sfmdepth predict --format``: a folder of per-line depth maps, or monodepth2's disparity stack.
PREDICT_FORMATS = ("folder", "monodepth2")


def load_depth_model(
    checkpoint: str | os.PathLike, device: torch.device | str = "cpu", use_ema: bool = True
) -> tuple[torch.nn.Module, TrainConfig]:
    """The depth net of a checkpoint, in eval mode.

    Args:
        checkpoint: A file written by ``sfmdepth train`` (``checkpoints/*.pt``).
        device: Where to put the net.
        use_ema: Load the EMA weights (the exported model; default) instead of the raw ones.

    Returns:
        ``(depth_net, config)``.
    """

    ckpt = load_checkpoint_file(checkpoint, map_location="cpu")
    cfg = config_of(ckpt, checkpoint)
    net = depth_net_for(cfg)
    load_weights(net, ckpt, "ema_depth" if use_ema else "depth_net", checkpoint)
    return net.to(device).eval(), cfg


@torch.no_grad()
def depth_from_images(net: torch.nn.Module, imgs: torch.Tensor) -> torch.Tensor:
    """Fused depth (up to scale) of images at the net's training size.

    Args:
        net: A DepthNet in eval mode.
        imgs: ``(B, 3, H, W)`` in [0, 1].

    Returns:
        ``(B, 1, H, W)`` float32 depth.
    """

    disps = net(imgs)
    return depth_from_disps(disps, imgs.shape[-2], imgs.shape[-1]).float()


def _chunks(items: Sequence, size: int) -> Iterator[Sequence]:
    for i in range(0, len(items), size):
        yield items[i : i + size]


def predict_split(
    checkpoint: str | os.PathLike,
    data_root: str | os.PathLike,
    split_file: str | os.PathLike,
    out_dir: str | os.PathLike,
    batch_size: int = 8,
    device: str = "auto",
    use_ema: bool = True,
    fmt: str = "folder",
    overwrite: bool = False,
) -> list[Path]:
    """Depth for every split line, in order, in one of two layouts.

    * ``fmt="folder"``: ``<out_dir>/<index:06d>.npy``, float32 ``(H, W)`` depth (up to scale) per
      line, for ``kitti-eval eval --pred-kind depth``;
    * ``fmt="monodepth2"``: ``out_dir`` is a file, one float32 ``(N, H, W)`` stack of
      *disparities* ``1 / depth`` — the ``pred_disps.npy`` that monodepth2's
      ``evaluate_depth.py --ext_disp_to_eval`` takes (and ``kitti-eval eval --pred`` as well).

    Every image is checked to exist before the net runs, so a bad split fails before any work.

    Args:
        checkpoint: Checkpoint of ``sfmdepth train``.
        data_root: KITTI raw root the split refers to.
        split_file: monodepth2-format split (``<date>/<drive> <frame> l|r``).
        out_dir: Output folder (created).
        batch_size: Images per forward pass.
        device: ``auto``, ``cpu`` or ``cuda``.
        use_ema: Predict with the EMA weights (default).
        fmt: ``folder`` or ``monodepth2`` (above).
        overwrite: Write into a non-empty ``out_dir`` (``fmt="folder"``), removing its
            ``NNNNNN.npy`` files first (``sfmdepth.files.prepare_output_folder``); without it a
            non-empty folder is refused, so no prediction of an earlier split is scored with this one.

    Returns:
        The written paths, in split order.
    """

    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    if fmt not in PREDICT_FORMATS:
        raise ValueError(f"--format must be one of {', '.join(PREDICT_FORMATS)}, got {fmt!r}")
    out = Path(out_dir)
    if fmt == "monodepth2" and (out.suffix != ".npy" or out.is_dir()):
        raise ValueError(f"--format monodepth2 writes one .npy file (e.g. pred_disps.npy); --out {out} is not one")
    entries = read_split(split_file)
    if not entries:
        raise ValueError(f"split file {split_file} has no entries")
    paths = [e.image_path(data_root) for e in entries]
    for e, p in zip(entries, paths):
        if not Path(p).is_file():
            raise FileNotFoundError(f"{split_file}:{e.line_no}: image {p} not found")
    with contextlib.ExitStack() as held:
        if fmt == "folder":  # the folder is checked (and locked) before the checkpoint is read
            held.enter_context(output_folder(out, overwrite, _is_prediction_file, "sfmdepth predict"))
        dev = resolve_device(device)
        net, cfg = load_depth_model(checkpoint, dev, use_ema)

        def depths() -> Iterator[tuple[Sequence[int], np.ndarray]]:
            """(split indices, depth (n, H, W)) batch by batch, in split order."""
            for idx in _chunks(list(range(len(paths))), batch_size):
                imgs = torch.from_numpy(np.stack([load_rgb(paths[i], cfg.height, cfg.width) for i in idx])).to(dev)
                yield idx, depth_from_images(net, imgs).cpu().numpy()[:, 0]

        if fmt == "monodepth2":
            disps = [np.float32(1.0) / d for _, d in depths()]
            out.parent.mkdir(parents=True, exist_ok=True)
            return [save_npy_atomic(out, np.ascontiguousarray(np.concatenate(disps), dtype=np.float32))]
        written = []
        for idx, depth in depths():
            for i, d in zip(idx, depth):
                written.append(save_npy_atomic(out / f"{i:06d}.npy", np.ascontiguousarray(d, dtype=np.float32)))
        return written


def _is_prediction_file(p: Path) -> bool:
    """A file of ``predict``'s folder layout (what kitti-eval reads: ``NNNNNN.npy``)."""
    return p.suffix == ".npy" and len(p.stem) == 6 and p.stem.isdigit()


@contextlib.contextmanager
def output_folder(
    out: Path, overwrite: bool, owned: Callable[[Path], bool], what: str, clear_later: bool = False
) -> Iterator[Callable[[], None]]:
    """The output folder of ``predict`` and ``infer``, held for the block: locked against a second
    command (``files.lock_folder``), then the output-folder policy (``files.prepare_output_folder``).

    Yields ``clear``, which removes the earlier run's files (``--overwrite``) once. It has run on
    entry unless ``clear_later``: then a non-empty folder without ``overwrite`` is still refused on
    entry, but the old files go only when the block calls ``clear()`` (``infer --camera-height``,
    whose refusal after its first pass leaves an earlier run's files as they were)."""

    if out.exists() and not out.is_dir():
        raise FileExistsError(f"--out {out} is a file, not a folder")
    # A command refused after the folder was made (a missing checkpoint) leaves no empty folder.
    with new_folder_removed_if_left_empty(out), lock_folder(out, what):
        done = False

        def clear() -> None:
            nonlocal done
            if done:
                return
            done = True
            removed = prepare_output_folder(out, overwrite, owned)
            if removed:
                print(
                    f"{what}: --overwrite removed {len(removed)} files of an earlier run from {out} "
                    f"({removed[0].name} …)",
                    file=sys.stderr,
                )

        if clear_later:
            prepare_output_folder(out, overwrite, None)  # the refusal only: removes nothing
        else:
            clear()
        yield clear


#: ``sfmdepth infer --format`` choices: what each writes per image or frame ``<name>``.
INFER_FORMATS = {
    "disp": "<name>_disp.png: colour-mapped disparity (near = bright)",
    "npy": "<name>_depth.npy: float32 (H, W) depth",
    "kitti": "<name>_depth.png: KITTI 16-bit depth PNG (uint16, depth x 256, 0 = none)",
    "ply": "<name>.ply: coloured point cloud, binary little-endian, camera frame (needs --intrinsics)",
}
DEFAULT_INFER_FORMATS = ("disp", "npy")
SCALE_FILE = "depth_scale.json"
#: Name endings of the files ``infer`` writes (what ``--overwrite`` removes).
_INFER_OUTPUTS = ("_disp.png", "_depth.npy", "_depth.png", ".ply")


def is_infer_output(p: Path) -> bool:
    return p.name == SCALE_FILE or p.name.endswith(_INFER_OUTPUTS)


def _gt_path(gt_dir: Path, name: str) -> Path:
    path = gt_dir / f"{name}.png"
    if not path.is_file():
        raise FileNotFoundError(f"--scale-from-gt: no ground truth {path} for input {name!r}")
    return path


def _gt_scale(gt_dir: Path, name: str, depth: np.ndarray) -> float:
    """Median scale ``median(gt) / median(pred)`` over the pixels with ground truth (KITTI PNG)."""
    path = _gt_path(gt_dir, name)
    gt = warpcore.kitti.gt_depth_from_png(path)
    if gt.shape != depth.shape:
        raise ValueError(
            f"--scale-from-gt: {path} is {gt.shape[1]}x{gt.shape[0]}, the input {name!r} is "
            f"{depth.shape[1]}x{depth.shape[0]}"
        )
    valid = (gt > 0) & np.isfinite(depth) & (depth > 0)
    if not valid.any():
        raise ValueError(f"--scale-from-gt: {path} has no pixel with depth where the prediction has one")
    return float(np.median(gt[valid]) / np.median(depth[valid]))


def _check_infer_inputs(
    images: list[tuple[str, Path]],
    K_for: Callable[[tuple[int, int]], np.ndarray] | None,
    scale_from_gt: Path | None,
) -> None:
    """Every check ``infer`` can make before its first write, for image inputs (a video's frames
    are checked batch by batch, before each batch is written): one output name per input, each
    image's size within the cap, the intrinsics at each size, each frame's ground truth present
    and of its image's size."""
    by_name: dict[str, Path] = {}
    for name, p in images:
        if name in by_name:
            raise ValueError(
                f"inputs {by_name[name].name} and {p.name} of {p.parent} share the name {name!r}: their outputs "
                f"({name}_depth.npy, …) would overwrite each other; rename one"
            )
        by_name[name] = p
    sizes = {name: image_size(p) for name, p in images}
    if K_for is not None:
        for size in sorted(set(sizes.values())):
            K_for(size)
    if scale_from_gt is not None:
        for name, size in sizes.items():
            gt_size = image_size(_gt_path(scale_from_gt, name))
            if gt_size != size:
                raise ValueError(
                    f"--scale-from-gt: {scale_from_gt / (name + '.png')} is {gt_size[0]}x{gt_size[1]}, the input "
                    f"{name!r} is {size[0]}x{size[1]}"
                )


def infer(
    checkpoint: str | os.PathLike,
    source: str | os.PathLike,
    out_dir: str | os.PathLike,
    device: str = "auto",
    batch_size: int = 4,
    formats: Sequence[str] = DEFAULT_INFER_FORMATS,
    intrinsics: str | os.PathLike | None = None,
    camera: int = 2,
    depth_scale: float | None = None,
    scale_from_gt: str | os.PathLike | None = None,
    every: int = 1,
    max_frames: int | None = None,
    progress: bool = False,
    overwrite: bool = False,
    bar: Any = None,
    use_ema: bool = True,
    camera_height: float | None = None,
    scale_per_image: bool = False,
    scale_per_clip: bool = False,
    ground_bound: bool = False,
    contact_masks: dict[str, np.ndarray] | None = None,
    travel: ground.Travel | None = None,
) -> list[Path]:
    """Depth of a user's image, image folder or video, in the chosen file formats.

    Per image or frame ``<name>`` (video frames in order, ``frame_000000`` …) it writes the files of
    :data:`INFER_FORMATS` at the input's resolution (the net runs at its training size; depth is
    resized bilinearly), and ``depth_scale.json`` with the scale the files carry:

    * ``relative`` — the net's depth, up to an unknown scale (the default);
    * ``factor`` — times ``depth_scale``;
    * ``median-gt`` — each frame median-scaled to its KITTI-format ground truth
      ``<scale_from_gt>/<name>.png`` (the per-frame factors are listed);
    * ``camera-height`` — metres, from the camera's height above the road (``camera_height``, in
      metres; needs ``intrinsics``): the road plane of each frame's depth gives the camera height
      in the net's units (``sfmdepth.geometry.ground``), and every frame of a video or a folder
      gets its own scale ``camera_height / h_f`` (the net's depth is normalised per frame, so its
      scale varies from frame to frame), a frame without ground in view the nearest found frame's
      (named); with ``scale_per_clip`` one scale, the median over the frames; a single image, or
      every image with ``scale_per_image`` (a folder of unrelated photos), gets its own, and every
      image must show the ground. The net runs over every
      input first, the files are written after (a video is decoded twice when ``ply`` needs the
      colours); a clip without ground anywhere, or an image without ground with
      ``scale_per_image``, is refused before anything is written or removed.

    With ``ground_bound`` (needs ``intrinsics``) no pixel's depth is beyond the road plane of its
    frame along its ray (``sfmdepth.geometry.ground.bound_by_ground``, at the net's size, before
    any scale): the near cars and hedges that a self-supervised net pushes towards infinity come
    back onto the road. In a clip, a frame whose ground is not found takes the nearest such frame's
    plane; a single image (or each with ``scale_per_image``) only its own. ``depth_scale.json``'s
    ``ground_bound`` (``ground.bound_record``) lists per frame the share of pixels that were far
    beyond the plane, the frames without ground and the plane each took. ``contact_masks`` (from
    ``sfmdepth fit``, which has a clip's fitted motion) adds the contact bound on top
    (``sfmdepth.geometry.contact``: each column's run of pixels that the fitted motion cannot
    explain is no farther than the road at its foot), with its share of lowered pixels per frame.

    Every input is checked before the first file is written (options, intrinsics, image names and
    sizes, ground truth; a video's frames batch by batch). The output folder follows the policy of
    ``sfmdepth.files.prepare_output_folder``: a non-empty folder is refused unless ``overwrite``,
    which removes the files ``infer`` writes (any format) and keeps the others.

    Args:
        checkpoint: A checkpoint of ``sfmdepth train`` (EMA weights are used).
        source: Image file, folder of images, or video file.
        out_dir: Output folder.
        device: ``auto``, ``cpu`` or ``cuda``.
        batch_size: Images per forward pass (≥ 1).
        formats: Any of :data:`INFER_FORMATS`.
        intrinsics: Intrinsics JSON (``fx fy cx cy`` at the input resolution, or normalised; the
            file ``--dataset video`` takes) or a KITTI ``calib_cam_to_cam.txt``; required for ``ply``
            and ``camera_height``, checked whenever given.
        camera: KITTI camera (2 or 3) when ``intrinsics`` is a calibration file.
        depth_scale: Factor on the depth (> 0), or None.
        scale_from_gt: Folder of KITTI depth PNGs named like the inputs, or None.
        every: Keep every N-th image or frame.
        max_frames: Stop after this many kept images or frames.
        progress: Show a progress bar over the frames.
        overwrite: Write into a non-empty ``out_dir`` (above).
        use_ema: The checkpoint's EMA weights (the exported model; default) or its raw ones.
        bar: A tqdm bar of a larger job (``sfmdepth fit``) to advance by one per frame instead
            of an own one (``progress`` is then ignored).
        camera_height: The camera's height above the road in metres (> 0), or None (above).
        scale_per_image: With ``camera_height``: a scale per image instead of one per clip.
        scale_per_clip: With ``camera_height``: one scale for a clip instead of one per frame.
        ground_bound: Bound the depth by the road plane (above).
        contact_masks: With ``ground_bound``: per input name, its unexplained pixels at the net's
            size (``fit_confidence``); those inputs get the contact bound too (above).
        travel: The clip's direction of travel (``ground.travel_direction``; ``fit`` gives it from
            its pose net): where it is used, every road plane (the scale's and the bound's) has its
            normal perpendicular to it; ``depth_scale.json`` records it as ``travel``.

    Returns:
        Every file written, in order (``depth_scale.json`` last).

    Raises:
        GroundNotFoundError: ``camera_height`` and no ground (above); a ``ValueError``.
    """
    formats = tuple(dict.fromkeys(formats))
    unknown = [f for f in formats if f not in INFER_FORMATS]
    if unknown or not formats:
        raise ValueError(f"--format: unknown {unknown or 'empty list'}; choose from {', '.join(INFER_FORMATS)}")
    if "ply" in formats and intrinsics is None:
        raise ValueError(
            "--format ply needs the camera's intrinsics (--intrinsics: a JSON with fx, fy, cx, cy, or a KITTI "
            "calib_cam_to_cam.txt); a point cloud with a made-up focal length would be silently wrong"
        )
    given = [
        flag
        for flag, v in (
            ("--depth-scale", depth_scale),
            ("--scale-from-gt", scale_from_gt),
            ("--camera-height", camera_height),
        )
        if v is not None
    ]
    if len(given) > 1:
        raise ValueError(f"{' and '.join(given)} are {len(given)} scales; give one")
    if depth_scale is not None and not (math.isfinite(depth_scale) and depth_scale > 0):
        raise ValueError(f"--depth-scale must be a finite number > 0, got {depth_scale}")
    if ground_bound and intrinsics is None:
        raise ValueError(
            "--ground-bound needs the camera's intrinsics (--intrinsics): the road plane's depth along each ray "
            "depends on the focal length"
        )
    if contact_masks is not None and not ground_bound:
        raise ValueError("the contact bound stands on the road plane: contact_masks needs ground_bound")
    if camera_height is not None:
        check_camera_height(camera_height, intrinsics)
    elif scale_per_image or scale_per_clip:
        flag = "--scale-per-image" if scale_per_image else "--scale-per-clip"
        raise ValueError(f"{flag} chooses how --camera-height scales a folder; give --camera-height")
    if scale_per_image and scale_per_clip:
        raise ValueError("--scale-per-image and --scale-per-clip are two ways to scale a folder; give one")
    if scale_from_gt is not None and not Path(scale_from_gt).is_dir():
        raise FileNotFoundError(f"--scale-from-gt: {scale_from_gt} is not a folder")
    if batch_size < 1:
        raise ValueError(f"--batch-size must be >= 1, got {batch_size}")
    if every < 1:
        raise ValueError(f"--every must be >= 1, got {every}")
    if max_frames is not None and max_frames < 1:
        raise ValueError(f"--max-frames must be >= 1, got {max_frames}")
    source, out = Path(source), Path(out_dir)
    gt_dir = None if scale_from_gt is None else Path(scale_from_gt)
    for flag, folder in (("the input", source), ("--scale-from-gt", gt_dir)):
        if folder is not None and folder.is_dir() and out.resolve() == folder.resolve():
            raise ValueError(f"--out {out} is {flag} folder; write the results into another folder")
    # Every input is checked before the first write (and before the checkpoint is read).
    K_for = read_intrinsics(Path(intrinsics), camera) if intrinsics is not None else None
    images = image_inputs(source, every, max_frames)
    if images is not None:
        _check_infer_inputs(images, K_for, gt_dir)
    # A video or a folder is a clip (a scale per frame, or with --scale-per-clip one); a single image,
    # or --scale-per-image, one scale each.
    if scale_per_image or (images is not None and source.is_file()):
        per = "image"
    else:
        per = "clip" if scale_per_clip else "frame"

    factors: dict[str, float] = {}
    if gt_dir is not None:
        scale_doc: dict = {"scale": "median-gt", "gt": str(gt_dir.resolve())}
        scale_note = f"median-scaled per frame to the ground truth in {gt_dir.resolve()}"
    elif depth_scale is not None:
        scale_doc = {"scale": "factor", "depth_scale": depth_scale}
        scale_note = f"the net's depth times {depth_scale} (metric only if that factor is)"
    else:
        scale_doc = {"scale": "relative"}
        scale_note = "relative: the net's depth up to an unknown scale (not metres)"

    metric = camera_height is not None
    travel_cam = None if travel is None else travel.direction_cam
    # The camera height and the bound need every frame's road plane before the first file is written.
    two_pass = metric or ground_bound
    with output_folder(out, overwrite, is_infer_output, "sfmdepth infer", clear_later=metric) as clear:
        dev = resolve_device(device)
        net, cfg = load_depth_model(checkpoint, dev, use_ema=use_ema)
        written: list[Path] = []
        Ks: dict[tuple[int, int], np.ndarray] = {}
        own_bar = bar is None
        bar = bar or tqdm(desc="infer", unit="frame", disable=not progress, dynamic_ncols=True)
        per_pass = 0.5 if two_pass else 1  # the bar moves by one per frame in all, over the passes

        def K_at(size_wh: tuple[int, int]) -> np.ndarray:
            if size_wh not in Ks:
                Ks[size_wh] = K_for(size_wh)  # type: ignore[misc]
            return Ks[size_wh]

        def net_depths() -> Iterator[tuple[str, np.ndarray, torch.Tensor]]:
            """``(name, rgb (3, H, W) uint8, depth (1, h, w) at the net's size)`` per input, in order."""
            pending: list[tuple[str, np.ndarray, np.ndarray]] = []

            def run() -> Iterator[tuple[str, np.ndarray, torch.Tensor]]:
                imgs = torch.from_numpy(np.stack([p[2] for p in pending]).astype(np.float32) / 255.0).to(dev)
                for (name, rgb, _), d in zip(pending, depth_from_images(net, imgs).cpu()):
                    yield name, rgb, d

            for name, img in iter_inputs(source, every, max_frames):
                pending.append((name, img, resize_rgb_uint8(img, cfg.height, cfg.width)))
                if len(pending) == batch_size:
                    yield from run()
                    pending = []
            if pending:
                yield from run()

        bounds: dict[str, float] = {}  # --ground-bound: per frame, the share of pixels far beyond the road
        contacts: dict[str, float] = {}  # the contact bound: per frame, the share of pixels it lowered

        def full_size(d: torch.Tensor, size_hw: tuple[int, int]) -> np.ndarray:
            d_full = torch.nn.functional.interpolate(d[None], size=size_hw, mode="bilinear", align_corners=False)
            return np.ascontiguousarray(d_full[0, 0].numpy(), dtype=np.float32)

        def write(name: str, rgb: np.ndarray | None, d_np: np.ndarray) -> None:
            if "disp" in formats:
                disp_rgb = np.ascontiguousarray(rgb_from_disp(1.0 / d_np).transpose(2, 0, 1))
                written.append(save_png_atomic(out / f"{name}_disp.png", disp_rgb))
            if "npy" in formats:
                written.append(save_npy_atomic(out / f"{name}_depth.npy", d_np))
            if "kitti" in formats:
                written.append(save_kitti_depth_png(out / f"{name}_depth.png", d_np))
            if "ply" in formats:
                points, colours = point_cloud(d_np, K_at((d_np.shape[1], d_np.shape[0])), rgb)
                comments = (
                    # A file name may hold a newline; the PLY header is line-based.
                    f"sfmdepth infer of {json.dumps(name)}",
                    f"scale: {scale_note}",
                    "frame: camera, x right, y down, z forward",
                )
                written.append(save_ply(out / f"{name}.ply", points, colours, comments))
            bar.update(per_pass)

        def scaled(name: str, d_np: np.ndarray) -> np.ndarray:
            """A full-size depth map times its frame's scale (ground truth, factor, metres)."""
            if gt_dir is not None:
                factors[name] = _gt_scale(gt_dir, name, d_np)
            elif depth_scale is not None:
                return d_np * np.float32(depth_scale)
            return d_np * np.float32(factors[name]) if name in factors else d_np

        try:
            if not two_pass:
                batch: list[tuple[str, np.ndarray, np.ndarray]] = []

                def flush() -> None:
                    for name, rgb, d_np in batch:
                        write(name, rgb, d_np)
                    batch.clear()

                # The whole batch is computed and checked (scale, intrinsics) before any of it is written.
                for name, rgb, d in net_depths():
                    d_np = scaled(name, full_size(d, rgb.shape[1:]))
                    if K_for is not None:
                        K_at((d_np.shape[1], d_np.shape[0]))
                    batch.append((name, rgb, d_np))
                    if len(batch) == batch_size:
                        flush()
                flush()
            else:
                # First pass: the net's depth of every input (kept at the net's size) and its ground.
                kept: list[tuple[str, tuple[int, int], torch.Tensor]] = []
                fits: dict[str, GroundFit] = {}
                for name, rgb, d in net_depths():
                    size_wh = (rgb.shape[2], rgb.shape[1])
                    K_net = scale_intrinsics(K_at(size_wh), size_wh, (cfg.width, cfg.height))
                    try:
                        fits[name] = ground.camera_height(d[0].numpy(), K_net, travel_cam=travel_cam)
                    except ValueError as exc:
                        flag = "--camera-height" if metric else "--ground-bound"
                        raise ValueError(f"{flag}: frame {name!r}: {exc}") from None
                    kept.append((name, size_wh, d))
                    bar.update(per_pass)
                if not kept:
                    raise ValueError(f"input {source} yielded no frames")
                if metric:
                    factors, scale_doc, scale_note = metric_scale_doc(fits, camera_height, per, (cfg.height, cfg.width))
                # A frame without ground in a clip takes the plane of the nearest frame with it: the road
                # is where the camera's mount puts it, the same in every frame but for pitch and bumps.
                plane_of = ground.own_planes(fits) if per == "image" else ground.nearest_found(fits)
                clear()  # --overwrite: the earlier run's files go now, not before the scale was known
                # Second pass: the files (the colours of a point cloud decoded again).
                again = iter_inputs(source, every, max_frames) if "ply" in formats else None
                for name, (w, h), d in kept:
                    rgb = None
                    if again is not None:
                        name_again, rgb = next(again, (None, None))
                        if name_again != name or rgb.shape[1:] != (h, w):  # type: ignore[union-attr]
                            raise ValueError(f"input {source} changed while infer ran (frame {name!r})")
                    if ground_bound and plane_of[name] is not None:
                        K_net = scale_intrinsics(K_at((w, h)), (w, h), (cfg.width, cfg.height))
                        plane = fits[plane_of[name]]  # type: ignore[index]
                        bounded, _, bounds[name] = ground.bound_by_ground(d[0].numpy(), K_net, plane)
                        if contact_masks is not None and name in contact_masks:
                            bounded, contacts[name] = contact.bound_by_contact(
                                bounded, K_net, plane, contact_masks[name]
                            )
                        d = torch.from_numpy(bounded)[None]
                    write(name, rgb, scaled(name, full_size(d, (h, w))))
        finally:
            if own_bar:
                bar.close()
        if not written:
            raise ValueError(f"input {source} yielded no frames")
        if factors and not metric:
            scale_doc["frames"] = factors
        if ground_bound:
            scale_doc["ground_bound"] = ground.bound_record(fits, plane_of, bounds)
            if contact_masks is not None:
                scale_doc["ground_bound"]["contact"] = contact.contact_record(contacts)
        if travel is not None and two_pass:
            scale_doc["travel"] = travel.to_dict()
        scale_doc.update(note=scale_note, formats=list(formats))
        written.append(write_text_atomic(out / SCALE_FILE, json.dumps(scale_doc, indent=1, sort_keys=True) + "\n"))
        return written
