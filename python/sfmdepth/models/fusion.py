"""Prediction fusion (docs/design.md "Prediction"): mean over scales of upsampled normalised depth."""

from __future__ import annotations

from typing import Sequence

import torch

from ..geometry import mean_normalize, resize_bilinear
from ..geometry.checks import check_tensor, full_precision


@full_precision
def depth_from_disps(disps: Sequence[torch.Tensor], height: int, width: int) -> torch.Tensor:
    """Fuse the disparity pyramid into one depth map.

    ``depth = mean_s upsample(1 / D_s)``, ``D_s = disp_s / mean(disp_s)``, bilinear,
    ``align_corners=False``. The result is scale-free (the evaluator median-scales it).

    Args:
        disps: raw disparities ``(B, 1, H_s, W_s)`` (any number of scales, finest first).
        height: output height.
        width: output width.

    Returns:
        ``(B, 1, height, width)`` depth.
    """
    if not isinstance(disps, (list, tuple)) or not disps:
        raise ValueError("depth_from_disps: disps must be a non-empty list of (B, 1, H_s, W_s) tensors")
    dims: dict[str, int] = {}
    for s, disp in enumerate(disps):
        check_tensor(f"disps[{s}]", disp, ("B", 1, f"H{s}", f"W{s}"), dims)
    return fuse(disps, height, width)


def fuse(disps: Sequence[torch.Tensor], height: int, width: int) -> torch.Tensor:
    """The fusion formula of :func:`depth_from_disps` without its input checks: the one place of
    the formula, also traced by ``sfmdepth export`` (ONNX / TorchScript have no Python checks)."""
    depths = [resize_bilinear(1.0 / mean_normalize(disp), height, width) for disp in disps]
    return torch.stack(depths, 0).mean(0)
