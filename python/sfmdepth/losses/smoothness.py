"""Second-order smoothness (DESIGN.md "Losses"; paper eq. 8, not edge-aware)."""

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
