"""Second-order smoothness (docs/design.md "Losses"; paper eq. 8, not edge-aware)."""

from __future__ import annotations

import torch

from ..geometry.checks import check_tensor, full_precision


def _dx(f: torch.Tensor) -> torch.Tensor:
    return f[..., :, 1:] - f[..., :, :-1]


def _dy(f: torch.Tensor) -> torch.Tensor:
    return f[..., 1:, :] - f[..., :-1, :]


@full_precision
def smoothness(f: torch.Tensor, beta: float = 0.25) -> torch.Tensor:
    """``β (mean|∂x f| + mean|∂y f|) + (1 − β)(mean|∂xx f| + mean|∂xy f| + mean|∂yx f| + mean|∂yy f|)``.

    Forward differences; every mean is over that term's own elements (channels included) and over
    one sample.

    Args:
        f: ``(B, C, H, W)`` field (normalised disparity or translation), ``H, W ≥ 3``.
        beta: weight of the first-order terms (0.25 in the paper).

    Returns:
        ``(B,)`` per-sample smoothness.
    """
    check_tensor("f", f, ("B", "C", "H", "W"))
    if f.shape[-2] < 3 or f.shape[-1] < 3:
        raise ValueError(f"smoothness: second differences need H, W ≥ 3, got {tuple(f.shape)}")

    def mean_abs(t: torch.Tensor) -> torch.Tensor:
        return t.abs().mean(dim=(1, 2, 3))

    dx, dy = _dx(f), _dy(f)
    first = mean_abs(dx) + mean_abs(dy)
    second = mean_abs(_dx(dx)) + mean_abs(_dy(dx)) + mean_abs(_dx(dy)) + mean_abs(_dy(dy))
    return beta * first + (1.0 - beta) * second


#: Inside the square roots of the group smoothness and the sqrt sparsity, so that their gradients
#: stay finite at 0 (Li et al. 2020 use the same constant).
SQRT_EPS = 1e-24


@full_precision
def group_smoothness(f: torch.Tensor, group: int = 3) -> torch.Tensor:
    """Isotropic total variation of vector fields: mean of ``sqrt(Σ_c (∂x f_c)² + (∂y f_c)² + ε)``.

    The channels come in groups of ``group`` (a 3-vector translation per source); the norm is taken
    over a group's channels and both directions at once, so a field that is constant over an
    object and jumps at its border costs only the border (Li et al. 2020, "Unsupervised monocular
    depth learning in dynamic scenes", their ``l1smoothness``, here without wrap-around and
    grouped over the vector's components: one translation per object). Forward differences on the
    ``(H − 1) × (W − 1)`` pixels that have both; ``ε`` = :data:`SQRT_EPS`.

    Args:
        f: ``(B, C, H, W)`` field, ``C`` a multiple of ``group``, ``H, W ≥ 2``.
        group: channels per vector.

    Returns:
        ``(B,)`` per-sample mean over groups and pixels.
    """
    check_tensor("f", f, ("B", "C", "H", "W"))
    b, c, h, w = f.shape
    if group < 1 or c == 0 or c % group or h < 2 or w < 2:
        raise ValueError(
            f"group_smoothness: need group ≥ 1, C a positive multiple of group and H, W ≥ 2, "
            f"got group = {group} and f of shape {tuple(f.shape)}"
        )
    dx = (f[..., :-1, 1:] - f[..., :-1, :-1]).reshape(b, c // group, group, h - 1, w - 1)
    dy = (f[..., 1:, :-1] - f[..., :-1, :-1]).reshape(b, c // group, group, h - 1, w - 1)
    norm = torch.sqrt((dx * dx + dy * dy).sum(dim=2) + SQRT_EPS)
    return norm.mean(dim=(1, 2, 3))


@full_precision
def sqrt_sparsity(f: torch.Tensor) -> torch.Tensor:
    """Li et al. (2020)'s L1/2-like sparsity: mean of ``2 m_c sqrt(|f_c| / m_c + 1)``, ``m_c = mean|f_c|``.

    ``m_c`` is the per-sample, per-channel mean over pixels, held constant for the gradient
    (``detach``), so the gradient is ``1 / sqrt(|f| / m + 1)``: 1 at zero, like L1, and falling for
    the large values, so a field that is exactly zero on most pixels and large on a few (the movers)
    is cheaper than the same total spread thinly. ``m_c + ε`` in the denominator
    (:data:`SQRT_EPS`) makes an all-zero channel cost 0.

    Args:
        f: ``(B, C, H, W)`` field.

    Returns:
        ``(B,)`` per-sample mean over channels and pixels.
    """
    check_tensor("f", f, ("B", "C", "H", "W"))
    magnitude = f.abs()
    m = magnitude.mean(dim=(2, 3), keepdim=True).detach()
    return (2.0 * m * torch.sqrt(magnitude / (m + SQRT_EPS) + 1.0)).mean(dim=(1, 2, 3))
