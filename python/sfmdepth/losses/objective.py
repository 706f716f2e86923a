"""The training objective of docs/design.md "Objective" (torch twin of ``warpcore.objective``)."""

from __future__ import annotations

import math
from typing import Optional, Sequence

import torch

from ..geometry import mean_normalize, pose_vec_to_mat, resize_bilinear
from ..geometry.camera import check_tau_form, project_safe
from ..geometry.checks import check_tensor, full_precision
from ..geometry.splat import splat_projected
from ..geometry.warp import sample_projected
from .photometric import photometric_error, ssim_reference
from .smoothness import group_smoothness, smoothness, sqrt_sparsity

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
    return _rigid_gate_projected(img_src, img_tgt, None, depth_tgt, T_src_tgt, K, identity)


def _rigid_gate_projected(
    img_src: torch.Tensor,
    img_tgt: torch.Tensor,
    tgt_reference: Optional[tuple[torch.Tensor, torch.Tensor, torch.Tensor]],
    depth_tgt: torch.Tensor,
    T_src_tgt: torch.Tensor,
    K: torch.Tensor,
    identity: torch.Tensor,
) -> torch.Tensor:
    with torch.no_grad():
        u, v, _, valid_z = project_safe(depth_tgt, T_src_tgt, K, None)
        warped, valid = sample_projected(img_src, u, v, valid_z)
        rigid = photometric_error(warped, img_tgt, y_reference=tgt_reference)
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
    tau_gate_detach_both: bool = False,
    tau_gate_both: bool = False,
    loss_scales: int = NUM_SCALES,
) -> dict[str, torch.Tensor]:
    """Multi-scale photometric objective with forward warping and per-pixel translation.

    For every scale ``s`` (full, 1/2, 1/4): ``D_s = disp_s / mean(disp_s)``, depth
    ``Z_s = upsample(1/D_s)`` and ``tau_s = upsample(taus[s])`` (bilinear, ``align_corners=False``)
    at full size, warped with the full-resolution ``K``:

    - ``inverse``: ``"min"`` → ``2 · mean`` over pixels with a finite minimum of
      ``min_i e_i`` (``e_i`` = photometric error of source ``i`` inverse-warped to the target,
      ``+inf`` where invalid); ``"avg"`` → ``Σ_i`` mean of ``e_i`` over its valid pixels;
    - ``forward``: ``Σ_i`` mean over ``weight > 0`` of the photometric error between the target
      splatted into view ``i`` and image ``i`` (0 when ``forward=False``);
    - ``smooth_disp``: ``w_s · smoothness(D_s)``; ``smooth_tau``: ``w_s · smoothness(taus[s])``;
      ``sparse_tau``: ``w_s · mean|taus[s]|``, ``w_s = 0.01 / 2^s`` (0 when ``taus is None``).

    Every term is computed per sample and then averaged over the batch.

    Args:
        img_tgt: ``(B, 3, H, W)`` target frame in [0, 1].
        img_srcs: ``(B, 2, 3, H, W)`` source frames ``[t−1, t+1]``.
        disps: three raw disparities ``(B, 1, H, W)``, ``(B, 1, H/2, W/2)``, ``(B, 1, H/4, W/4)``.
        poses: ``(B, 2, 6)`` pose vectors of ``T_src_tgt`` for ``[t−1, t+1]``.
        taus: ``None`` or three fields ``(B, 6, H_s, W_s)`` (channels 0–2 for ``t−1``, 3–5 for
            ``t+1``) at the sizes of ``disps``.
        K: ``(B, 3, 3)`` full-resolution intrinsics (used at every scale).
        reduction: ``"min"`` (paper's best, default) or ``"avg"``.
        forward: include the forward-warp (splatting) term.
        z_temperature: soft z-buffer temperature of the splat, or ``None``.
        automask: monodepth2's auto-masking (beyond the paper): the inverse term keeps only the
            pixels where the warped error beats the error of the unwarped source —
            ``"min"``: ``min_i e_i < min_i id_i``; ``"avg"``: ``e_i < id_i`` per source, with
            ``id_i = photometric_error(I_i, I_t)``. Pixels that move with the camera (or a
            static camera) then carry no weight. The forward term is unchanged.
        tau_weight: factor on ``smooth_tau`` and ``sparse_tau`` (1 = the paper).
        smooth_weight: factor on ``smooth_disp`` (1 = the paper).
        tau_form: how ``tau`` moves a point: ``"multiplicative"`` ``(1 + tau) ⊙ X`` (the paper) or
            ``"additive"`` ``X + tau`` (``geometry.camera.TAU_FORMS``).
        tau_sparsity: ``sparse_tau`` as ``"l1"`` ``mean|tau_s|`` (the paper) or ``"sqrt"``
            (``sqrt_sparsity``, Li et al. 2020).
        tau_smoothness: ``smooth_tau`` as ``"paper"`` (``smoothness``) or ``"group"``
            (``group_smoothness`` over each source's 3-vector).
        tau_gate: use the field only where the rigid motion explains a pixel worse than no motion:
            per scale and source, ``tau_i`` is multiplied by the gate
            ``valid_rigid_i & (e_rigid_i > id_i)``, with ``e_rigid_i`` the photometric error of the
            inverse warp without ``tau`` and ``id_i = photometric_error(I_i, I_t)`` (auto-masking's
            test inverted; the gate carries no gradient). The regularisers see the ungated field.
        tau_gate_detach: with ``tau_gate``, no gradient of the warps reaches the depth on gated
            pixels (the values are unchanged). A moving object's depth and its motion can be
            traded against each other without changing any image (docs/recipes.md "Moving
            objects"), so there the photometric loss only drifts the depth; the depth net learns
            such pixels from appearance instead (static objects that look alike).
        tau_gate_detach_both: with ``tau_gate_detach``, stop the depth's gradient only where the
            gates of both sources are on (in both warps); the field is still gated per source. A
            static pixel with little parallax passes one source's test by noise far more often
            than both (docs/studies.md, eleventh round).
        tau_gate_both: with ``tau_gate``, each source's field is multiplied by both sources' gates
            ``g_0 * g_1`` (and, with ``tau_gate_detach``, that is where the depth's gradient stops):
            the field acts only where neither rigid warp explains a pixel better than no motion.
        loss_scales: how many of the scales enter the objective, from the full one (3 = all, the
            paper; 1 = the full-resolution disparity only, Godard et al.'s upsampled scales cut to
            the finest). Every scale is warped at full size, so each costs the same; the terms of
            the scales left out are 0. The net still predicts all three.

    Returns:
        0-dim tensors, batch-averaged: ``total`` and the terms ``inverse``, ``forward``,
        ``smooth_disp``, ``smooth_tau``, ``sparse_tau`` (weighted as they enter ``total``, so
        ``total`` is their sum), each also per scale as ``"<term>/<s>"``.
    """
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
    if tau_gate_detach_both and not tau_gate_detach:
        raise ValueError("objective: tau_gate_detach_both needs tau_gate_detach")
    if tau_gate_both and not tau_gate:
        raise ValueError("objective: tau_gate_both needs tau_gate")
    if type(loss_scales) is not int or not 1 <= loss_scales <= NUM_SCALES:
        raise ValueError(f"objective: loss_scales must be an integer in 1..{NUM_SCALES}, got {loss_scales!r}")
    # Both sources run as one batch of 2B, source-major (row i·B + b is source i of sample b): one
    # projection per scale serves the inverse and the forward warp, and the fixed images' SSIM
    # moments are blurred once per step (docs/design.md "Objective", "Speed").
    n = NUM_SOURCES * b
    T_src_tgt = pose_vec_to_mat(poses.transpose(0, 1).reshape(n, 6))
    K_n = K.repeat(NUM_SOURCES, 1, 1)
    srcs = img_srcs.transpose(0, 1).reshape(n, 3, h, w)
    tgts = img_tgt.repeat(NUM_SOURCES, 1, 1, 1)
    # Not under no_grad: images that require a gradient keep it (training images do not, so no
    # graph is built for these).
    tgt_ref = tuple(t.repeat(NUM_SOURCES, 1, 1, 1) for t in ssim_reference(img_tgt))
    src_ref = ssim_reference(srcs) if forward else None
    identity = None
    if automask or (tau_gate and taus is not None):
        identity = photometric_error(srcs, tgts, y_reference=tgt_ref)
    zero = img_tgt.new_zeros(b)
    per_scale: dict[str, list[torch.Tensor]] = {t: [] for t in TERMS}
    for s in range(loss_scales):
        weight_s = REG_WEIGHT / 2**s
        disp_norm = mean_normalize(disps[s])
        depth = resize_bilinear(1.0 / disp_norm, h, w).repeat(NUM_SOURCES, 1, 1, 1)
        tau = None
        if taus is not None:
            # (B, 6, H, W) → (2B, 3, H, W): channels 3i..3i+2 are source i's field.
            tau = resize_bilinear(taus[s], h, w).view(b, NUM_SOURCES, 3, h, w).transpose(0, 1).reshape(n, 3, h, w)
            if tau_gate:
                gate = _rigid_gate_projected(srcs, tgts, tgt_ref, depth, T_src_tgt, K_n, identity)
                if tau_gate_both:
                    per_source = gate.view(NUM_SOURCES, b, 1, h, w)
                    gate = (per_source[0] * per_source[1]).repeat(NUM_SOURCES, 1, 1, 1)
                tau = tau * gate
                if tau_gate_detach:
                    stop = gate
                    if tau_gate_detach_both:
                        per_source = gate.view(NUM_SOURCES, b, 1, h, w)
                        stop = (per_source[0] * per_source[1]).repeat(NUM_SOURCES, 1, 1, 1)
                    depth = torch.where(stop > 0, depth.detach(), depth)
        u, v, z, valid_z = project_safe(depth, T_src_tgt, K_n, tau, tau_form=tau_form)
        warped, valid = sample_projected(srcs, u, v, valid_z)
        error = photometric_error(warped, tgts, y_reference=tgt_ref)
        errors = torch.where(valid, error, torch.full_like(error, math.inf)).view(NUM_SOURCES, b, 1, h, w)
        fwd = zero
        if forward:
            splat, weight = splat_projected(tgts, u, v, z, valid_z, z_temperature)
            splat_error = photometric_error(splat, srcs, y_reference=src_ref)
            fwd = _masked_mean(splat_error, weight > 0).view(NUM_SOURCES, b).sum(0)
        ident = None if identity is None else identity.view(NUM_SOURCES, b, 1, h, w)
        if reduction == "min":
            best = torch.minimum(errors[0], errors[1])
            keep = torch.isfinite(best)
            # `identity` also exists for the gate alone (tau_gate): mask only when asked.
            if automask:
                keep = keep & (best < torch.minimum(ident[0], ident[1]))
            inv = 2.0 * _masked_mean(best, keep)
        else:
            keeps = torch.isfinite(errors)
            if automask:
                keeps = keeps & (errors < ident)
            inv = _masked_mean(errors.view(n, 1, h, w), keeps.view(n, 1, h, w)).view(NUM_SOURCES, b).sum(0)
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

    for s in range(loss_scales, NUM_SCALES):  # scales left out: 0 (the records keep every key)
        for term in TERMS:
            per_scale[term].append(zero)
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
