"""Prediction with a trained model: split predictions for ``kitti-eval`` and ``infer`` on user footage.

The exported model is the EMA depth net of a checkpoint (DESIGN.md "Training"). Depth is the
paper's fusion (``sfmdepth.models.depth_from_disps``): the mean over scales of the upsampled
normalised depths ``1 / D_s`` — metres up to an unknown scale, which ``kitti-eval`` fixes by
per-image median scaling (``--pred-kind depth``).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np
import torch

from .checkpoint import load_checkpoint_file
from .config import TrainConfig
from .data.images import save_npy_atomic
from .distributed import resolve_device
from .viz import rgb_from_disp  # noqa: F401 (re-exported: predict.rgb_from_disp)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".tif", ".tiff", ".webp")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".gif")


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
    from .models import DepthNet

    ckpt = load_checkpoint_file(checkpoint, map_location="cpu")
    cfg = TrainConfig.from_dict(ckpt["config"])
    net = DepthNet(encoder=cfg.encoder, width=cfg.width_mult)
    net.load_state_dict(ckpt["ema_depth" if use_ema else "depth_net"])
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
    from .models import depth_from_disps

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
) -> list[Path]:
    """Write ``<out_dir>/<index:06d>.npy`` (float32 ``(H, W)`` depth) for every split line, in order.

    Every image is checked to exist before the net runs, so a bad split fails before any work.

    Args:
        checkpoint: Checkpoint of ``sfmdepth train``.
        data_root: KITTI raw root the split refers to.
        split_file: monodepth2-format split (``<date>/<drive> <frame> l|r``).
        out_dir: Output folder (created).
        batch_size: Images per forward pass.
        device: ``auto``, ``cpu`` or ``cuda``.
        use_ema: Predict with the EMA weights (default).

    Returns:
        The written paths, in split order.
    """
    from .data.images import load_rgb
    from .data.kitti import read_split

    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    entries = read_split(split_file)
    if not entries:
        raise ValueError(f"split file {split_file} has no entries")
    paths = [e.image_path(data_root) for e in entries]
    for e, p in zip(entries, paths):
        if not Path(p).is_file():
            raise FileNotFoundError(f"{split_file}:{e.line_no}: image {p} not found")
    dev = resolve_device(device)
    net, cfg = load_depth_model(checkpoint, dev, use_ema)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # kitti-eval reads every NNNNNN.npy of the folder: files of an earlier, longer prediction
    # would be scored with this one, so the ones this run does not write are removed (and said).
    stale = sorted(
        p for p in out.glob("[0-9][0-9][0-9][0-9][0-9][0-9].npy") if not p.stem.isdigit() or int(p.stem) >= len(paths)
    )
    for p in stale:
        p.unlink()
    if stale:
        print(
            f"predict: removed {len(stale)} older prediction files from {out} ({stale[0].name} …) that this "
            f"split of {len(paths)} lines does not write",
            file=sys.stderr,
        )
    written = []
    for idx in _chunks(list(range(len(paths))), batch_size):
        imgs = torch.from_numpy(np.stack([load_rgb(paths[i], cfg.height, cfg.width) for i in idx])).to(dev)
        depth = depth_from_images(net, imgs).cpu().numpy()
        for i, d in zip(idx, depth):
            target = out / f"{i:06d}.npy"
            save_npy_atomic(target, np.ascontiguousarray(d[0], dtype=np.float32))
            written.append(target)
    return written


def _iter_inputs(source: Path) -> Iterator[tuple[str, np.ndarray]]:
    """(name, uint8 (3, H, W)) for an image file, a folder of images or a video file."""
    from .data.images import read_rgb_uint8

    if source.is_dir():
        files = sorted(p for p in source.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise ValueError(f"folder {source} contains no images ({', '.join(IMAGE_SUFFIXES)})")
        for p in files:
            yield p.stem, read_rgb_uint8(p)[0]
    elif source.suffix.lower() in VIDEO_SUFFIXES:
        import imageio.v3 as iio

        n = 0
        try:
            for n, frame in enumerate(iio.imiter(source)):
                frame = np.asarray(frame)
                if frame.ndim == 2:
                    frame = np.repeat(frame[..., None], 3, axis=2)
                yield f"frame_{n:06d}", np.ascontiguousarray(frame[..., :3].transpose(2, 0, 1).astype(np.uint8))
        except (OSError, ValueError, RuntimeError) as exc:
            raise ValueError(f"cannot read video {source} (frame {n}): {exc}") from exc
    elif source.suffix.lower() in IMAGE_SUFFIXES:
        yield source.stem, read_rgb_uint8(source)[0]
    elif not source.exists():
        raise FileNotFoundError(f"input {source} not found")
    else:
        raise ValueError(
            f"input {source}: not an image ({', '.join(IMAGE_SUFFIXES)}), a video "
            f"({', '.join(VIDEO_SUFFIXES)}) or a folder"
        )


def infer(
    checkpoint: str | os.PathLike,
    source: str | os.PathLike,
    out_dir: str | os.PathLike,
    device: str = "auto",
    batch_size: int = 4,
) -> list[Path]:
    """Depth of a user's image, image folder or video.

    Writes, per image or frame ``<name>``, ``<name>_disp.png`` (colour-mapped disparity, near =
    bright) and ``<name>_depth.npy`` (float32 ``(H, W)`` depth up to scale), both at the input's
    resolution (the net runs at its training size; depth is resized bilinearly).

    Returns:
        The written PNG paths.
    """
    from .data.images import resize_rgb_uint8, save_png_atomic

    dev = resolve_device(device)
    net, cfg = load_depth_model(checkpoint, dev)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    def flush(pending: list[tuple[str, tuple[int, int], np.ndarray]]) -> None:
        imgs = torch.from_numpy(np.stack([p[2] for p in pending]).astype(np.float32) / 255.0).to(dev)
        depth = depth_from_images(net, imgs)
        for (name, size, _), d in zip(pending, depth):
            d_full = torch.nn.functional.interpolate(d[None], size=size, mode="bilinear", align_corners=False)
            d_np = np.ascontiguousarray(d_full[0, 0].cpu().numpy(), dtype=np.float32)
            save_npy_atomic(out / f"{name}_depth.npy", d_np)
            png = out / f"{name}_disp.png"
            save_png_atomic(png, np.ascontiguousarray(rgb_from_disp(1.0 / d_np).transpose(2, 0, 1)))
            written.append(png)

    pending: list[tuple[str, tuple[int, int], np.ndarray]] = []
    for name, img in _iter_inputs(Path(source)):
        pending.append((name, img.shape[1:], resize_rgb_uint8(img, cfg.height, cfg.width)))
        if len(pending) == batch_size:
            flush(pending)
            pending = []
    if pending:
        flush(pending)
    if not written:
        raise ValueError(f"input {source} yielded no frames")
    return written
