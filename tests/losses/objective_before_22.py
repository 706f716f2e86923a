"""The objective as it stood before issue 22's rewrite (commit 8389172), frozen as a test fixture.

``tests/losses/test_objective_rewrite.py`` holds the rewritten ``sfmdepth.losses.objective`` (both
sources as one batch, one projection shared by the two warps, the separable SSIM blur with its
written-out adjoint, the fixed images' SSIM moments blurred once) to this straightforward version
in float64 with every option, values and gradients. The independent oracle stays warpcore
(tests/parity); this copy only pins that the rewrite is the same computation.
"""

# ruff: noqa: E501
from __future__ import annotations

import math
from typing import Optional, Sequence

import torch
import torch.nn.functional as F

from sfmdepth.geometry import forward_warp, inverse_warp, mean_normalize, pose_vec_to_mat, resize_bilinear
from sfmdepth.geometry.camera import check_tau_form
from sfmdepth.geometry.checks import check_tensor, full_precision
from sfmdepth.losses.smoothness import group_smoothness, smoothness, sqrt_sparsity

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


#: Number of scales (full, 1/2, 1/4) and sources ([t−1, t+1]).
NUM_SCALES = 3
NUM_SOURCES = 2
#: Regulariser weight at scale s: ``REG_WEIGHT / 2**s`` (smooth_weight = explain_reg_weight = 0.01).
REG_WEIGHT = 0.01
TERMS = ("inverse", "forward", "smooth_disp", "smooth_tau", "sparse_tau")
#: Sparsity penalties of the translation field: the paper's ``mean|tau|`` and Li et al. (2020)'s
#: L1/2-like :func:`~sfmdepth.losses.smoothness.sqrt_sparsity`.
TAU_SPARSITIES = ("l1", "sqrt")
#: Smoothness penalties of the translation field: the paper's second-order
#: :func:`~sfmdepth.losses.smoothness.smoothness` and the grouped total variation
#: :func:`~sfmdepth.losses.smoothness.group_smoothness` (piecewise-constant, one motion per object).
TAU_SMOOTHNESSES = ("paper", "group")


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Per-sample mean of ``values`` over ``mask`` ``(B, 1, H, W)``; 0 for a sample with no pixel."""
    total = torch.where(mask, values, torch.zeros_like(values)).sum(dim=(1, 2, 3))
    count = mask.sum(dim=(1, 2, 3))
    return torch.where(count > 0, total / count.clamp(min=1).to(values.dtype), torch.zeros_like(total))


def rigid_gate(
    img_src: torch.Tensor,
    img_tgt: torch.Tensor,
    depth_tgt: torch.Tensor,
    T_src_tgt: torch.Tensor,
    K: torch.Tensor,
    identity: torch.Tensor,
) -> torch.Tensor:
    """``(B, 1, H, W)`` 0/1 gate of ``objective(tau_gate=True)``: where the rigid warp (no ``tau``)
    is valid and explains the target worse than the unwarped source. No gradient."""
    with torch.no_grad():
        warped, valid = inverse_warp(img_src, depth_tgt, T_src_tgt, K)
        rigid = photometric_error(warped, img_tgt)
        return (valid & (rigid > identity)).to(depth_tgt.dtype)


@full_precision
def objective(
    img_tgt: torch.Tensor,
    img_srcs: torch.Tensor,
    disps: Sequence[torch.Tensor],
    poses: torch.Tensor,
    taus: Optional[Sequence[torch.Tensor]],
    K: torch.Tensor,
    reduction: str = "min",
    forward: bool = True,
    z_temperature: Optional[float] = None,
    automask: bool = False,
    tau_weight: float = 1.0,
    smooth_weight: float = 1.0,
    tau_form: str = "multiplicative",
    tau_sparsity: str = "l1",
    tau_smoothness: str = "paper",
    tau_gate: bool = False,
    tau_gate_detach: bool = False,
) -> dict[str, torch.Tensor]:
    """The old objective; arguments and result as ``sfmdepth.losses.objective``."""
    if reduction not in ("min", "avg"):
        raise ValueError(f"objective: reduction must be 'min' or 'avg', got {reduction!r}")
    dims = check_tensor("img_tgt", img_tgt, ("B", 3, "H", "W"))
    check_tensor("img_srcs", img_srcs, ("B", NUM_SOURCES, 3, "H", "W"), dims)
    check_tensor("poses", poses, ("B", NUM_SOURCES, 6), dims)
    check_tensor("K", K, ("B", 3, 3), dims)
    if not isinstance(disps, (list, tuple)) or len(disps) != NUM_SCALES:
        raise ValueError(
            f"objective: disps must be a list of {NUM_SCALES} tensors, got {type(disps).__name__}"
            f"{'' if not isinstance(disps, (list, tuple)) else f' of length {len(disps)}'}"
        )
    if taus is not None and (not isinstance(taus, (list, tuple)) or len(taus) != NUM_SCALES):
        raise ValueError(f"objective: taus must be None or a list of {NUM_SCALES} tensors")
    b, _, h, w = img_tgt.shape
    if h % 4 or w % 4:
        raise ValueError(f"objective: H and W must be divisible by 4 (three scales), got {h}×{w}")
    for s in range(NUM_SCALES):
        scale_dims = {**dims, "Hs": h >> s, "Ws": w >> s}
        check_tensor(f"disps[{s}]", disps[s], ("B", 1, "Hs", "Ws"), scale_dims)
        if taus is not None:
            check_tensor(f"taus[{s}]", taus[s], ("B", 3 * NUM_SOURCES, "Hs", "Ws"), scale_dims)

    for name, value in (("tau_weight", tau_weight), ("smooth_weight", smooth_weight)):
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"objective: {name} must be a finite number >= 0, got {value}")
    check_tau_form(tau_form)
    if tau_sparsity not in TAU_SPARSITIES:
        raise ValueError(f"objective: tau_sparsity must be one of {TAU_SPARSITIES}, got {tau_sparsity!r}")
    if tau_smoothness not in TAU_SMOOTHNESSES:
        raise ValueError(f"objective: tau_smoothness must be one of {TAU_SMOOTHNESSES}, got {tau_smoothness!r}")
    if tau_gate_detach and not tau_gate:
        raise ValueError("objective: tau_gate_detach needs tau_gate")
    T_src_tgt = [pose_vec_to_mat(poses[:, i]) for i in range(NUM_SOURCES)]
    identity = None
    if automask or (tau_gate and taus is not None):
        identity = [photometric_error(img_srcs[:, i], img_tgt) for i in range(NUM_SOURCES)]
    zero = img_tgt.new_zeros(b)
    per_scale: dict[str, list[torch.Tensor]] = {t: [] for t in TERMS}
    for s in range(NUM_SCALES):
        weight_s = REG_WEIGHT / 2**s
        disp_norm = mean_normalize(disps[s])
        depth_tgt = resize_bilinear(1.0 / disp_norm, h, w)
        tau_full = None if taus is None else resize_bilinear(taus[s], h, w)

        errors, fwd = [], zero
        for i in range(NUM_SOURCES):
            tau_i = None if tau_full is None else tau_full[:, 3 * i : 3 * i + 3]
            depth_i = depth_tgt
            if tau_i is not None and tau_gate:
                gate = rigid_gate(img_srcs[:, i], img_tgt, depth_tgt, T_src_tgt[i], K, identity[i])
                tau_i = tau_i * gate
                if tau_gate_detach:
                    depth_i = torch.where(gate > 0, depth_tgt.detach(), depth_tgt)
            warped, valid = inverse_warp(img_srcs[:, i], depth_i, T_src_tgt[i], K, tau_i, tau_form)
            error = photometric_error(warped, img_tgt)
            errors.append(torch.where(valid, error, torch.full_like(error, math.inf)))
            if forward:
                splat, weight = forward_warp(img_tgt, depth_i, T_src_tgt[i], K, tau_i, z_temperature, tau_form)
                fwd = fwd + _masked_mean(photometric_error(splat, img_srcs[:, i]), weight > 0)
        if reduction == "min":
            best = torch.minimum(errors[0], errors[1])
            keep = torch.isfinite(best)
            # `identity` also exists for the gate alone (tau_gate): mask only when asked.
            if automask:
                keep = keep & (best < torch.minimum(identity[0], identity[1]))
            inv = 2.0 * _masked_mean(best, keep)
        else:
            keeps = [torch.isfinite(e) for e in errors]
            if automask:
                keeps = [k & (e < ident) for k, e, ident in zip(keeps, errors, identity)]
            inv = sum(_masked_mean(e, k) for e, k in zip(errors, keeps))
        per_scale["inverse"].append(inv)
        per_scale["forward"].append(fwd)
        per_scale["smooth_disp"].append(smooth_weight * weight_s * smoothness(disp_norm))
        if taus is None:
            per_scale["smooth_tau"].append(zero)
            per_scale["sparse_tau"].append(zero)
        else:
            smooth = group_smoothness(taus[s]) if tau_smoothness == "group" else smoothness(taus[s])
            sparse = sqrt_sparsity(taus[s]) if tau_sparsity == "sqrt" else taus[s].abs().mean(dim=(1, 2, 3))
            per_scale["smooth_tau"].append(tau_weight * weight_s * smooth)
            per_scale["sparse_tau"].append(tau_weight * weight_s * sparse)

    out: dict[str, torch.Tensor] = {}
    total = zero
    for term in TERMS:
        for s, value in enumerate(per_scale[term]):
            out[f"{term}/{s}"] = value.mean()
        term_sum = sum(per_scale[term])
        out[term] = term_sum.mean()
        total = total + term_sum
    out["total"] = total.mean()
    for s in range(NUM_SCALES):
        out[f"total/{s}"] = sum(per_scale[t][s] for t in TERMS).mean()
    return out
