"""SSIM and the photometric error (docs/design.md "Losses")."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..geometry.checks import check_tensor, full_precision

#: SSIM stabilisers for images in [0, 1]: C1 = (0.01·L)², C2 = (0.03·L)², L = 1.
SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2
#: Standard deviation (pixels) of the 3×3 Gaussian SSIM window.
SSIM_SIGMA = 1.5


def _gaussian_window(dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """Normalised 3×3 Gaussian, σ = 1.5: centre 0.1478, edge 0.1183, corner 0.0947."""
    offsets = torch.tensor([-1.0, 0.0, 1.0], dtype=torch.float64)
    g = torch.exp(-(offsets**2) / (2 * SSIM_SIGMA**2))
    window = torch.outer(g, g)
    return (window / window.sum()).to(dtype=dtype, device=device)


@full_precision
def ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Per-pixel, per-channel SSIM with a 3×3 Gaussian window and reflect padding.

    Args:
        x: ``(B, C, H, W)`` image in [0, 1].
        y: ``(B, C, H, W)`` image in [0, 1].

    Returns:
        ``(B, C, H, W)`` SSIM map (1 where the images agree).
    """
    dims = check_tensor("x", x, ("B", "C", "H", "W"))
    check_tensor("y", y, ("B", "C", "H", "W"), dims)
    b, c, h, w = x.shape
    if h < 2 or w < 2:
        raise ValueError(f"ssim: reflect padding needs images of at least 2×2, got {h}×{w}")
    window = _gaussian_window(x.dtype, x.device).expand(5 * c, 1, 3, 3)
    # (Co)variances are shift invariant: computing E[x²] − μ² on x − ½ (values in [−½, ½]) rather
    # than on x cuts the float32 cancellation error by ~4×, which matters because it is divided
    # by σ² + C2 ≥ 9e-4 in flat regions.
    xc, yc = x - 0.5, y - 0.5
    stack = torch.cat([xc, yc, xc * xc, yc * yc, xc * yc], 1)
    filtered = F.conv2d(F.pad(stack, (1, 1, 1, 1), mode="reflect"), window, groups=5 * c)
    mu_xc, mu_yc, xx, yy, xy = filtered.split(c, 1)
    var_x = xx - mu_xc * mu_xc
    var_y = yy - mu_yc * mu_yc
    cov_xy = xy - mu_xc * mu_yc
    mu_x, mu_y = mu_xc + 0.5, mu_yc + 0.5
    num = (2 * mu_x * mu_y + SSIM_C1) * (2 * cov_xy + SSIM_C2)
    den = (mu_x * mu_x + mu_y * mu_y + SSIM_C1) * (var_x + var_y + SSIM_C2)
    return num / den


@full_precision
def photometric_error(x: torch.Tensor, y: torch.Tensor, ssim_weight: float = 0.85) -> torch.Tensor:
    """``mean_c [ssim_weight · clamp((1 − SSIM)/2, 0, 1) + (1 − ssim_weight) · |x − y|]``.

    Args:
        x: ``(B, C, H, W)`` image in [0, 1].
        y: ``(B, C, H, W)`` image in [0, 1].
        ssim_weight: weight of the SSIM term (0.85, as in the paper's code and Monodepth).

    Returns:
        ``(B, 1, H, W)`` error map.
    """
    if not 0.0 <= ssim_weight <= 1.0:
        raise ValueError(f"photometric_error: ssim_weight must be in [0, 1], got {ssim_weight}")
    dssim = ((1.0 - ssim(x, y)) / 2.0).clamp(0.0, 1.0)
    error = ssim_weight * dssim + (1.0 - ssim_weight) * (x - y).abs()
    return error.mean(1, keepdim=True)
