"""The supervised ceiling (beyond the paper, docs/recipes.md "Supervised ceiling"): the depth net
trained on the true depth with the scale-invariant log loss (torch twin of
``warpcore.scale_invariant_log_loss`` / ``warpcore.supervised_objective``).

Not self-supervised: it tells a study what the data can teach the same net at the same budget.
"""

from __future__ import annotations

from typing import Sequence

import torch

from ..geometry import mean_normalize, resize_bilinear
from ..geometry.checks import check_tensor, full_precision
from .objective import NUM_SCALES

#: Valid true depth, metres, both exclusive: the evaluation protocol's ``1e-3 < gt < 80``
#: (specs/kitti-eval.md; ``warpcore.GT_MIN_DEPTH`` / ``GT_MAX_DEPTH``).
GT_MIN_DEPTH = 1e-3
GT_MAX_DEPTH = 80.0
TERMS = ("silog",)


def valid_gt(depth_gt: torch.Tensor) -> torch.Tensor:
    """``GT_MIN_DEPTH < depth_gt < GT_MAX_DEPTH`` (0 = no data, the sky, and far points drop out).

    Compared in float64, as kitti-eval compares (``(d as f64) > min``): in float32 the bound 1e-3
    would round up to float32(1e-3) and drop a pixel of exactly that depth, which the evaluator
    keeps.
    """
    wide = depth_gt.to(torch.float64)
    return (wide > GT_MIN_DEPTH) & (wide < GT_MAX_DEPTH)


@full_precision
def scale_invariant_log_loss(depth_pred: torch.Tensor, depth_gt: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Eigen et al. (2014)'s scale-invariant log loss with λ = 1, per sample.

    With ``g = log(depth_pred) − log(depth_gt)`` over the ``valid`` pixels of one sample:
    ``mean(g²) − (mean g)²``, the variance of the log ratio. Multiplying a prediction by any
    ``k > 0`` adds ``log k`` to every ``g`` and leaves the variance as it is, so the loss is
    exactly invariant to a global scale: it asks for depth up to one factor per image, which is
    what a median-scaled evaluation (kitti-eval) measures, and what a monocular net trained on
    mean-normalised disparity can give. (λ < 1 would also reward the right absolute scale, which
    the evaluation does not look at.) Computed as ``mean((g − mean g)²)``, equal in exact
    arithmetic and never negative in floating point (no cancellation of two large squares).

    Args:
        depth_pred: ``(B, 1, H, W)`` predicted depth, ``> 0`` where ``valid``.
        depth_gt: ``(B, 1, H, W)`` true depth (anything where not ``valid``).
        valid: ``(B, 1, H, W)`` bool, the pixels that count (usually :func:`valid_gt`).

    Returns:
        ``(B,)``: the loss of each sample; 0 for a sample without a valid pixel.
    """
    dims = check_tensor("depth_pred", depth_pred, ("B", 1, "H", "W"))
    check_tensor("depth_gt", depth_gt, ("B", 1, "H", "W"), dims)
    check_tensor("valid", valid, ("B", 1, "H", "W"), dims, floating=False)
    if valid.dtype != torch.bool:
        raise TypeError(f"valid: expected a bool tensor, got dtype {valid.dtype}")
    # Invalid pixels take log 1 − log 1 = 0 and a weight of 0, so neither a bad prediction nor a
    # missing truth there (0 → log 0) can reach the value or the gradient.
    one = torch.ones_like(depth_pred)
    g = torch.log(torch.where(valid, depth_pred, one)) - torch.log(torch.where(valid, depth_gt, one))
    weight = valid.to(depth_pred.dtype)
    count = weight.sum(dim=(1, 2, 3))
    n = count.clamp(min=1.0)
    mean = (g * weight).sum(dim=(1, 2, 3)) / n
    var = (((g - mean[:, None, None, None]) * weight) ** 2).sum(dim=(1, 2, 3)) / n
    return torch.where(count > 0, var, torch.zeros_like(var))


@full_precision
def supervised_objective(disps: Sequence[torch.Tensor], depth_gt: torch.Tensor) -> dict[str, torch.Tensor]:
    """The supervised ceiling's objective: the scale-invariant log loss of every scale's depth.

    For every scale ``s``: ``D_s = disp_s / mean(disp_s)`` and ``Z_s = upsample(1 / D_s)``
    (bilinear, ``align_corners=False``, to the size of ``depth_gt``), exactly as the photometric
    objective and the prediction use them; ``silog/s = scale_invariant_log_loss(Z_s, depth_gt,
    valid_gt(depth_gt))`` and ``total = Σ_s silog/s``, per sample, then averaged over the batch.

    Args:
        disps: three raw disparities ``(B, 1, H, W)``, ``(B, 1, H/2, W/2)``, ``(B, 1, H/4, W/4)``.
        depth_gt: ``(B, 1, H, W)`` true depth in metres, 0 (or anything outside
            ``(GT_MIN_DEPTH, GT_MAX_DEPTH)``) where there is none.

    Returns:
        0-dim tensors, batch-averaged: ``total`` and ``silog`` (the same value: one term) and
        ``"<term>/<s>"`` per scale — the keys of ``warpcore.supervised_objective``.
    """
    dims = check_tensor("depth_gt", depth_gt, ("B", 1, "H", "W"))
    if not isinstance(disps, (list, tuple)) or len(disps) != NUM_SCALES:
        raise ValueError(f"supervised_objective: disps must be a list of {NUM_SCALES} tensors")
    h, w = depth_gt.shape[-2:]
    if h % 4 or w % 4:
        raise ValueError(f"supervised_objective: H and W must be divisible by 4 (three scales), got {h}×{w}")
    for s in range(NUM_SCALES):
        check_tensor(f"disps[{s}]", disps[s], ("B", 1, "Hs", "Ws"), {**dims, "Hs": h >> s, "Ws": w >> s})
    valid = valid_gt(depth_gt)
    per_scale = [
        scale_invariant_log_loss(resize_bilinear(1.0 / mean_normalize(disps[s]), h, w), depth_gt, valid)
        for s in range(NUM_SCALES)
    ]
    out: dict[str, torch.Tensor] = {}
    for s, value in enumerate(per_scale):
        out[f"silog/{s}"] = out[f"total/{s}"] = value.mean()
    out["silog"] = out["total"] = sum(per_scale).mean()
    return out
