"""Operations on depth and disparity maps of the objective (docs/design.md "Objective"): the
bilinear resize to full size and the mean normalisation of a disparity map (twins of warpcore's
``resize_bilinear`` and ``mean_normalize``)."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from .checks import check_tensor, full_precision


@full_precision
def resize_bilinear(x: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Bilinear resize, ``align_corners=False``, no antialias (twin of ``warpcore.resize_bilinear``).

    Args:
        x: ``(B, C, H, W)``.
        height: output height.
        width: output width.

    Returns:
        ``(B, C, height, width)``; ``x`` itself when the size is unchanged.
    """
    check_tensor("x", x, ("B", "C", "H", "W"))
    if height < 1 or width < 1:
        raise ValueError(f"resize_bilinear: output size must be positive, got {height}×{width}")
    if x.shape[-2:] == (height, width):
        return x
    return F.interpolate(x, size=(height, width), mode="bilinear", align_corners=False)


@full_precision
def mean_normalize(disp: torch.Tensor) -> torch.Tensor:
    """``disp / mean(disp)`` per sample (mean over channels and pixels), Wang et al. 2018.

    Args:
        disp: ``(B, 1, H, W)`` positive disparity.

    Returns:
        ``(B, 1, H, W)`` with mean 1 per sample. The gradient flows through the mean.
    """
    check_tensor("disp", disp, ("B", 1, "H", "W"))
    return disp / disp.mean(dim=(1, 2, 3), keepdim=True)
