"""Inverse warp: sample the source image at the projected target pixels (docs/design.md)."""

from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F

from .camera import project_safe
from .checks import check_tensor, full_precision


@full_precision
def inverse_warp(
    img_src: torch.Tensor,
    depth_tgt: torch.Tensor,
    T_src_tgt: torch.Tensor,
    K: torch.Tensor,
    tau: Optional[torch.Tensor] = None,
    tau_form: str = "multiplicative",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Synthesise the target view from the source image.

    Each target pixel is projected to ``(u', v')`` in the source camera and ``img_src`` is sampled
    bilinearly there; neighbours outside the image contribute 0 (``grid_sample`` with
    ``padding_mode="zeros"``, ``align_corners=True``, ``x = 2u'/(W−1) − 1``).

    Args:
        img_src: ``(B, C, H, W)`` source image.
        depth_tgt: ``(B, 1, H, W)`` target depth.
        T_src_tgt: ``(B, 4, 4)`` target → source transform.
        K: ``(B, 3, 3)`` intrinsics at this size.
        tau: optional ``(B, 3, H, W)`` per-pixel relative translation of the target points.
        tau_form: how `tau` moves a point (``geometry.camera.TAU_FORMS``).

    Returns:
        ``warped`` ``(B, C, H, W)`` and ``valid`` ``(B, 1, H, W)`` bool:
        ``z > Z_MIN and 0 ≤ u' ≤ W−1 and 0 ≤ v' ≤ H−1``. Where ``z <= Z_MIN`` ``warped`` is 0.
    """
    dims = check_tensor("img_src", img_src, ("B", "C", "H", "W"))
    _, _, h, w = img_src.shape
    if h < 2 or w < 2:
        raise ValueError(f"inverse_warp: image must be at least 2×2, got {h}×{w}")
    u, v, _, valid_z = project_safe(depth_tgt, T_src_tgt, K, tau, dims=dims, tau_form=tau_form)
    return sample_projected(img_src, u, v, valid_z)


def sample_projected(
    img_src: torch.Tensor, u: torch.Tensor, v: torch.Tensor, valid_z: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The sampling half of :func:`inverse_warp`, for a projection ``project_safe`` already made
    (the objective shares one projection between the inverse and the forward warp).

    Args:
        img_src: ``(B, C, H, W)`` source image.
        u, v, valid_z: ``(B, 1, H, W)`` from ``geometry.camera.project_safe``.

    Returns:
        ``warped`` and ``valid`` as :func:`inverse_warp` returns them.
    """
    _, _, h, w = img_src.shape
    grid = torch.cat([2.0 * u / (w - 1) - 1.0, 2.0 * v / (h - 1) - 1.0], 1).permute(0, 2, 3, 1)
    # Beyond ±(1 + 2/(W−1)) every bilinear neighbour is outside (sample 0, gradient 0); clamping to
    # ±3 changes nothing there and keeps grid_sample's integer indices far from overflow.
    grid = grid.clamp(-3.0, 3.0)
    warped = F.grid_sample(img_src, grid.to(img_src.dtype), mode="bilinear", padding_mode="zeros", align_corners=True)
    warped = torch.where(valid_z, warped, torch.zeros_like(warped))
    valid = valid_z & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    return warped, valid
