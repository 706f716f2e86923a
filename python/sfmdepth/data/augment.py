"""Training augmentation (docs/design.md "Training"), one draw per sample shared by its three frames.

Order: brightness ×U(5/6, 1.2), per-channel gain ×U(0.8, 1.2), contrast ×U(0.5, 1.5) about the
per-channel mean, horizontal flip with p = 0.5 (K corrected: ``cx → W − 1 − cx``), clamp to [0, 1].

The contrast mean is taken over the three frames together, so the very same affine colour map
is applied to each frame and brightness constancy between them (what the photometric loss
relies on) is kept exactly, up to the final clamp. Draws come from ``rng_for(seed, index, epoch)``:
the same (seed, epoch, index) always gives the same augmentation, whatever the worker or order,
so a resumed run sees the same data.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Tuple

import numpy as np
import torch

from .image_io import check_shape

__all__ = [
    "BRIGHTNESS_RANGE",
    "GAIN_RANGE",
    "CONTRAST_RANGE",
    "FLIP_PROBABILITY",
    "AugmentParams",
    "rng_for",
    "draw_params",
    "flip_intrinsics",
    "flip_horizontal",
    "augment_sample",
]

# docs/design.md "Training" (after the paper's code, which draws brightness from U(1/1.2, 1/0.8)).
BRIGHTNESS_RANGE = (5.0 / 6.0, 1.2)
GAIN_RANGE = (0.8, 1.2)
CONTRAST_RANGE = (0.5, 1.5)
FLIP_PROBABILITY = 0.5


@dataclass(frozen=True)
class AugmentParams:
    """One sample's augmentation draw.

    Attributes:
        brightness: global intensity factor.
        gains: per-channel (R, G, B) factors.
        contrast: contrast factor about the per-channel mean of the three frames.
        flip: whether to mirror the frames left-right.
    """

    brightness: float
    gains: Tuple[float, float, float]
    contrast: float
    flip: bool


def rng_for(seed: int, index: int, epoch: int = 0) -> np.random.Generator:
    """The generator of sample `index` in `epoch` of a run seeded with `seed` (all ≥ 0)."""
    if min(seed, index, epoch) < 0:
        raise ValueError(f"seed, index and epoch must be ≥ 0, got {seed}, {index}, {epoch}")
    return np.random.default_rng([int(seed), int(epoch), int(index)])


def draw_params(rng: np.random.Generator) -> AugmentParams:
    """Draw one sample's augmentation."""
    brightness = float(rng.uniform(*BRIGHTNESS_RANGE))
    gains = tuple(float(g) for g in rng.uniform(*GAIN_RANGE, size=3))
    contrast = float(rng.uniform(*CONTRAST_RANGE))
    flip = bool(rng.uniform() < FLIP_PROBABILITY)
    return AugmentParams(brightness, gains, contrast, flip)  # type: ignore[arg-type]


def flip_intrinsics(K: np.ndarray, width: int) -> np.ndarray:
    """K of the mirrored image: ``u → W − 1 − u`` (pixel centres at integers).

    Args:
        K: ``(3, 3)`` pinhole matrix for images `width` pixels wide.
        width: image width W.

    Returns:
        A new ``(3, 3)`` matrix with ``cx → W − 1 − cx`` and the skew negated (0 for KITTI).
    """
    check_shape(np.asarray(K), (3, 3), "K")
    K_flip = np.array(K, copy=True)
    K_flip[0, 2] = (width - 1) - K_flip[0, 2]
    K_flip[0, 1] = -K_flip[0, 1]
    return K_flip


def flip_horizontal(img: np.ndarray, K: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Mirror images left-right and correct their K.

    Args:
        img: ``(…, H, W)`` images of one camera.
        K: ``(3, 3)`` for that size.

    Returns:
        ``(img_flipped (…, H, W), K_flipped (3, 3))``; applying it twice gives the inputs back.
    """
    return np.ascontiguousarray(img[..., ::-1]), flip_intrinsics(K, img.shape[-1])


def augment_sample(
    img_tgt: np.ndarray, img_srcs: np.ndarray, K: np.ndarray, params: AugmentParams
) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Apply one draw identically to a sample's three frames.

    Args:
        img_tgt: float32 ``(3, H, W)`` in [0, 1].
        img_srcs: float32 ``(2, 3, H, W)`` in [0, 1], ordered [t−1, t+1].
        K: ``(3, 3)`` for (H, W).
        params: the draw (see `draw_params`).

    Returns:
        ``(img_tgt, img_srcs, K)`` augmented, float32, clamped to [0, 1]; K flipped if needed.
    """
    check_shape(img_tgt, (3, None, None), "img_tgt")
    check_shape(img_srcs, (2, 3) + img_tgt.shape[1:], "img_srcs")
    frames = np.concatenate([img_tgt[None], img_srcs], axis=0).astype(np.float32, copy=False)  # (3, 3, H, W)
    # ((x · s) − m) · c + m with m = s · mean(x), per channel c: one fused affine map x · a + b.
    scale = params.brightness * np.asarray(params.gains, np.float64)
    mean = scale * frames.mean(axis=(0, 2, 3), dtype=np.float64)
    a = (scale * params.contrast).astype(np.float32)[:, None, None]
    b = (mean * (1.0 - params.contrast)).astype(np.float32)[:, None, None]
    frames = frames * a
    frames += b
    np.clip(frames, 0.0, 1.0, out=frames)
    K_out = np.array(K, copy=True)
    if params.flip:
        frames, K_out = flip_horizontal(frames, K_out)
    frames = frames.astype(np.float32, copy=False)
    return np.ascontiguousarray(frames[0]), np.ascontiguousarray(frames[1:]), K_out


def build_sample(
    frames_uint8,
    K: np.ndarray,
    index: int,
    augment: bool,
    seed: int,
    epoch: int,
    depth_gt: np.ndarray | None = None,
    flip: bool = True,
) -> dict:
    """One training sample in the schema of `sfmdepth.data` (the one place every loader builds it).

    Args:
        frames_uint8: three planar uint8 frames ``(3, H, W)`` in the order ``[t−1, t, t+1]``.
        K: ``(3, 3)`` intrinsics for ``(H, W)``.
        index: the sample's position in its dataset.
        augment: apply `augment_sample` with parameters drawn from ``(seed, index, epoch)``.
        seed: augmentation seed.
        epoch: current epoch (``set_epoch``).
        depth_gt: the target frame's true depth ``(H, W)`` float32 (``supervision=depth``), or
            None. It is mirrored with the frames when the draw flips; colour changes do not touch
            it.
        flip: with `augment`, let the draw mirror the sample; False keeps every frame as it was
            shot and the colour draws unchanged (the flip's draw is still taken, never applied).

    Returns:
        ``{"img_tgt", "img_srcs", "K", "index"}`` as documented in `sfmdepth.data`, plus
        ``"depth_gt"`` ``(1, H, W)`` when `depth_gt` is given.
    """
    prev, tgt, nxt = (f.astype(np.float32) / np.float32(255.0) for f in frames_uint8)
    img_srcs = np.stack([prev, nxt])
    K = np.array(K, copy=True)
    if depth_gt is not None:
        check_shape(depth_gt, tgt.shape[1:], "depth_gt")
    if augment:
        params = draw_params(rng_for(seed, index, epoch))
        if not flip:
            params = dataclasses.replace(params, flip=False)
        tgt, img_srcs, K = augment_sample(tgt, img_srcs, K, params)
        if depth_gt is not None and params.flip:
            depth_gt = depth_gt[:, ::-1]
    sample = {
        "img_tgt": torch.from_numpy(np.ascontiguousarray(tgt)),
        "img_srcs": torch.from_numpy(np.ascontiguousarray(img_srcs)),
        "K": torch.from_numpy(np.ascontiguousarray(K, dtype=np.float32)),
        "index": int(index),
    }
    if depth_gt is not None:
        # A copy: the loader's map may be the read-only one it keeps in memory.
        sample["depth_gt"] = torch.from_numpy(np.array(depth_gt[None], dtype=np.float32, order="C"))
    return sample
