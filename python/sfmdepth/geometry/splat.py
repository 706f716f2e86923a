"""Forward warp (splatting), the paper's eq. 6 as docs/design.md fixes it.

Every valid target pixel ``p`` (source depth ``z > Z_MIN``) is projected to ``(u', v')`` in the
source camera and scatters its colour to the 2×2 integer pixels ``(⌊u'⌋ + i, ⌊v'⌋ + j)``,
``i, j ∈ {0, 1}``, that lie inside the image, with the weight

    w = exp(−((x − u')² + (y − v')²) / 2) · g(z),   g = 1  or  exp(−clamp(z / z_temperature, 0, 10))

and every destination pixel is the weighted mean of what reached it:
``splat = Σ w·colour / Σ w``, ``weight = Σ w`` (``splat = 0`` where nothing arrived).
Out-of-image taps are dropped, never clamped to the border.

The accumulation is one ``scatter_add`` over the flattened ``(H·W)`` destination grid of each sample
(colour numerators and the normaliser as ``C + 1`` rows), so gradients reach the image through the
colours and depth, pose and ``tau`` through the weights (``⌊·⌋`` is piecewise constant). On
CUDA ``scatter_add`` uses atomics: sums are not bitwise reproducible there.
"""

from __future__ import annotations

import math
from typing import Optional

import torch

from .camera import project_safe
from .checks import check_tensor, full_precision

#: Upper clamp of ``z / z_temperature`` in the soft z-buffer (paper's code): ``g ≥ e^−10``.
Z_WEIGHT_CLAMP = 10.0


@full_precision
def forward_warp(
    img_tgt: torch.Tensor,
    depth_tgt: torch.Tensor,
    T_src_tgt: torch.Tensor,
    K: torch.Tensor,
    tau: Optional[torch.Tensor] = None,
    z_temperature: Optional[float] = None,
    tau_form: str = "multiplicative",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Splat the target image into the source view.

    Args:
        img_tgt: ``(B, C, H, W)`` target image (the pixels that move).
        depth_tgt: ``(B, 1, H, W)`` target depth.
        T_src_tgt: ``(B, 4, 4)`` target → source transform.
        K: ``(B, 3, 3)`` intrinsics at this size.
        tau: optional ``(B, 3, H, W)`` per-pixel relative translation of the target points.
        tau_form: how `tau` moves a point (``geometry.camera.TAU_FORMS``).
        z_temperature: ``None`` (``g = 1``, the paper) or a positive temperature of the soft
            z-buffer ``g(z) = exp(−clamp(z / z_temperature, 0, 10))`` (nearer points win).

    Returns:
        ``splat`` ``(B, C, H, W)`` in the source view and ``weight`` ``(B, 1, H, W)`` = Σ w per
        destination pixel; a destination pixel is valid where ``weight > 0``.
    """
    dims = check_tensor("img_tgt", img_tgt, ("B", "C", "H", "W"))
    u, v, z, valid_z = project_safe(depth_tgt, T_src_tgt, K, tau, dims=dims, tau_form=tau_form)
    return splat_projected(img_tgt, u, v, z, valid_z, z_temperature)


def splat_projected(
    img_tgt: torch.Tensor,
    u: torch.Tensor,
    v: torch.Tensor,
    z: torch.Tensor,
    valid_z: torch.Tensor,
    z_temperature: Optional[float] = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The splatting half of :func:`forward_warp`, for a projection ``project_safe`` already made.

    Args:
        img_tgt: ``(B, C, H, W)`` target image.
        u, v, z, valid_z: ``(B, 1, H, W)`` from ``geometry.camera.project_safe``.
        z_temperature: as in :func:`forward_warp`.

    Returns:
        ``splat`` and ``weight`` as :func:`forward_warp` returns them.
    """
    if z_temperature is not None and not (math.isfinite(z_temperature) and z_temperature > 0):
        raise ValueError(f"forward_warp: z_temperature must be a finite number > 0 or None, got {z_temperature}")
    b, c, h, w = img_tgt.shape
    u, v, z, valid_z = u.reshape(b, -1), v.reshape(b, -1), z.reshape(b, -1), valid_z.reshape(b, -1)
    x0, y0 = torch.floor(u).detach(), torch.floor(v).detach()
    fx, fy = u - x0, v - y0  # offsets to the floor taps, in [0, 1); differentiable
    # The Gaussian factorises: exp(−(dx² + dy²)/2) = exp(−dx²/2) · exp(−dy²/2), dx ∈ {−fx, 1 − fx}.
    gauss_x = torch.stack([torch.exp(-fx * fx / 2.0), torch.exp(-((1.0 - fx) ** 2) / 2.0)])  # (2, B, HW)
    gauss_y = torch.stack([torch.exp(-fy * fy / 2.0), torch.exp(-((1.0 - fy) ** 2) / 2.0)])
    inside_x = torch.stack([(x0 >= 0) & (x0 <= w - 1), (x0 >= -1) & (x0 <= w - 2)])
    inside_y = torch.stack([(y0 >= 0) & (y0 <= h - 1), (y0 >= -1) & (y0 <= h - 2)])
    if z_temperature is None:
        g = torch.ones_like(z)
    else:
        g = torch.exp(-(z / z_temperature).clamp(0.0, Z_WEIGHT_CLAMP))
    # Taps ordered (y0, x0), (y0, x0+1), (y0+1, x0), (y0+1, x0+1): (2, 2, B, HW) → (B, 4, HW).
    taps = (gauss_y[:, None] * gauss_x[None, :] * g).reshape(4, b, -1).transpose(0, 1)
    inside = (inside_y[:, None] & inside_x[None, :] & valid_z).reshape(4, b, -1).transpose(0, 1)
    taps = torch.where(inside, taps, torch.zeros_like(taps))
    # Flat destination index; clamping first keeps huge coordinates finite. Dropped taps add 0 at
    # pixel 0 of their own image: harmless, and it keeps the shapes static.
    base = y0.clamp(-1, h) * w + x0.clamp(-1, w)
    offsets = torch.tensor([0, 1, w, w + 1], dtype=base.dtype, device=base.device).view(1, 4, 1)
    index = torch.where(inside, base.unsqueeze(1) + offsets, torch.zeros_like(taps)).long()
    colours = torch.cat([img_tgt.reshape(b, c, -1), torch.ones_like(z).unsqueeze(1)], 1)  # (B, C+1, HW)
    values = (taps.unsqueeze(1) * colours.unsqueeze(2)).reshape(b, c + 1, -1)  # (B, C+1, 4·HW)
    sums = torch.zeros(b, c + 1, h * w, dtype=values.dtype, device=values.device).scatter_add(
        2, index.reshape(b, 1, -1).expand(b, c + 1, -1), values
    )
    sums = sums.view(b, c + 1, h, w)
    numer, weight = sums[:, :c], sums[:, c:]
    has = weight > 0
    safe = torch.where(has, weight, torch.ones_like(weight))
    splat = torch.where(has, numer / safe, torch.zeros_like(numer))
    return splat, weight
