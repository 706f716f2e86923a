"""SSIM and the photometric error (docs/design.md "Losses").

The 3×3 Gaussian window is separable (``outer(g, g)``), so SSIM's five local means are two 1-D
passes of ``g = (a, b, a)`` with the border reflected (``x[-1] = x[1]``, ``x[W] = x[W−2]``). The
passes run in :class:`_GaussianBlur`, whose backward is the exact adjoint written out, because
autograd through ``pad(reflect)`` + a depthwise ``conv2d`` spent ~4× longer on the same numbers
(``make bench``, issue 22). The objective blurs the fixed image's moments once per step
(:func:`ssim_reference`), not once per warp.
"""

from __future__ import annotations

import torch

from ..geometry.checks import check_tensor, full_precision

#: SSIM stabilisers for images in [0, 1]: C1 = (0.01·L)², C2 = (0.03·L)², L = 1.
SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2
#: Standard deviation (pixels) of the 3×3 Gaussian SSIM window.
SSIM_SIGMA = 1.5
#: Weight of the SSIM term in the photometric error (the paper's code and Monodepth).
SSIM_WEIGHT = 0.85


def _gaussian_taps() -> tuple[float, float]:
    """``(edge, centre)`` of the normalised 1-D Gaussian ``(a, b, a)``, σ = 1.5 (a = 0.3078, b = 0.3844)."""
    edge = float(torch.exp(torch.tensor(-1.0 / (2 * SSIM_SIGMA**2), dtype=torch.float64)))
    return edge / (1.0 + 2.0 * edge), 1.0 / (1.0 + 2.0 * edge)


_EDGE, _CENTRE = _gaussian_taps()


def _gaussian_window(dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """The 3×3 window ``outer(g, g)``: centre 0.1478, edge 0.1183, corner 0.0947 (docs/design.md)."""
    g = torch.tensor([_EDGE, _CENTRE, _EDGE], dtype=torch.float64)
    return torch.outer(g, g).to(dtype=dtype, device=device)


def _blur_1d(x: torch.Tensor, dim: int, adjoint: bool = False) -> torch.Tensor:
    """``(a, b, a)`` along ``dim`` with the border reflected (``x[-1] = x[1]``, ``x[n] = x[n−2]``),
    or its adjoint: the same taps with zeros outside, and the two reflected taps (``x[1]`` read
    for ``y[0]``, ``x[n−2]`` for ``y[n−1]``) folded back onto ``x[1]`` and ``x[n−2]``."""
    n = x.shape[dim]
    out = _CENTRE * x
    out.narrow(dim, 1, n - 1).add_(x.narrow(dim, 0, n - 1), alpha=_EDGE)
    out.narrow(dim, 0, n - 1).add_(x.narrow(dim, 1, n - 1), alpha=_EDGE)
    first, last = (1, n - 2) if adjoint else (0, n - 1)
    out.narrow(dim, first, 1).add_(x.narrow(dim, 1 - first, 1), alpha=_EDGE)
    out.narrow(dim, last, 1).add_(x.narrow(dim, 2 * n - 3 - last, 1), alpha=_EDGE)
    return out


class _GaussianBlur(torch.autograd.Function):
    """The 3×3 Gaussian mean of every channel, reflect-padded, ``(B, C, H, W) → (B, C, H, W)``."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:  # noqa: D102
        return _blur_1d(_blur_1d(x, 3), 2)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:  # noqa: D102
        return _blur_1d(_blur_1d(grad, 2, adjoint=True), 3, adjoint=True)


def gaussian_blur(x: torch.Tensor) -> torch.Tensor:
    """SSIM's local mean: the 3×3 Gaussian (σ = 1.5) of every channel with reflect padding.

    Args:
        x: ``(B, C, H, W)``, ``H, W ≥ 2``.
    """
    check_tensor("x", x, ("B", "C", "H", "W"))
    h, w = x.shape[-2:]
    if h < 2 or w < 2:
        raise ValueError(f"ssim: reflect padding needs images of at least 2×2, got {h}×{w}")
    return _GaussianBlur.apply(x.contiguous())


@full_precision
def ssim_reference(y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The moments of SSIM's second image that do not depend on the first: ``(y − ½, μ(y − ½),
    μ((y − ½)²))``. Computed once, they serve every :func:`ssim` against the same ``y``."""
    check_tensor("y", y, ("B", "C", "H", "W"))
    yc = y - 0.5
    mu_yc, yy = gaussian_blur(torch.cat([yc, yc * yc], 1)).chunk(2, 1)
    return yc, mu_yc, yy


@full_precision
def ssim(x: torch.Tensor, y: torch.Tensor | tuple[torch.Tensor, torch.Tensor, torch.Tensor]) -> torch.Tensor:
    """Per-pixel, per-channel SSIM with a 3×3 Gaussian window and reflect padding.

    Args:
        x: ``(B, C, H, W)`` image in [0, 1].
        y: ``(B, C, H, W)`` image in [0, 1], or its :func:`ssim_reference`.

    Returns:
        ``(B, C, H, W)`` SSIM map (1 where the images agree).
    """
    dims = check_tensor("x", x, ("B", "C", "H", "W"))
    yc, mu_yc, yy = ssim_reference(y) if isinstance(y, torch.Tensor) else y
    check_tensor("y", yc, ("B", "C", "H", "W"), dims)
    c = x.shape[1]
    # (Co)variances are shift invariant: computing E[x²] − μ² on x − ½ (values in [−½, ½]) rather
    # than on x cuts the float32 cancellation error by ~4×, which matters because it is divided
    # by σ² + C2 ≥ 9e-4 in flat regions.
    xc = x - 0.5
    mu_xc, xx, xy = gaussian_blur(torch.cat([xc, xc * xc, xc * yc], 1)).split(c, 1)
    var_x = xx - mu_xc * mu_xc
    var_y = yy - mu_yc * mu_yc
    cov_xy = xy - mu_xc * mu_yc
    mu_x, mu_y = mu_xc + 0.5, mu_yc + 0.5
    num = (2 * mu_x * mu_y + SSIM_C1) * (2 * cov_xy + SSIM_C2)
    den = (mu_x * mu_x + mu_y * mu_y + SSIM_C1) * (var_x + var_y + SSIM_C2)
    return num / den


@full_precision
def photometric_error(
    x: torch.Tensor,
    y: torch.Tensor,
    ssim_weight: float = SSIM_WEIGHT,
    y_reference: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
) -> torch.Tensor:
    """``mean_c [ssim_weight · clamp((1 − SSIM)/2, 0, 1) + (1 − ssim_weight) · |x − y|]``.

    Args:
        x: ``(B, C, H, W)`` image in [0, 1].
        y: ``(B, C, H, W)`` image in [0, 1].
        ssim_weight: weight of the SSIM term (0.85, as in the paper's code and Monodepth).
        y_reference: ``ssim_reference(y)``, when the caller has it already (same result).

    Returns:
        ``(B, 1, H, W)`` error map.
    """
    if not 0.0 <= ssim_weight <= 1.0:
        raise ValueError(f"photometric_error: ssim_weight must be in [0, 1], got {ssim_weight}")
    check_tensor("y", y, ("B", "C", "H", "W"), check_tensor("x", x, ("B", "C", "H", "W")))
    dssim = ((1.0 - ssim(x, y if y_reference is None else y_reference)) / 2.0).clamp(0.0, 1.0)
    error = ssim_weight * dssim + (1.0 - ssim_weight) * (x - y).abs()
    return error.mean(1, keepdim=True)
