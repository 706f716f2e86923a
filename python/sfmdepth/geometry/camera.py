"""Pinhole camera, pose vectors and projection (docs/design.md "Conventions", "Image formation").

Pixel centres are at integer coordinates, ``u`` = column, ``v`` = row. ``T_src_tgt`` maps
target-camera points to source-camera points, ``X_s = R X_t + t``.
"""

from __future__ import annotations

import math
from typing import Optional

import torch

from .checks import check_tensor, full_precision

#: A projected point with source depth ``z <= Z_MIN`` is invalid (docs/design.md, unit: depth units).
Z_MIN = 1e-3
#: How the per-pixel translation ``tau`` moves a back-projected point ``X`` (docs/design.md
#: "Image formation"): ``"multiplicative"`` ``(1 + tau) ⊙ X`` (the paper), ``"additive"``
#: ``X + tau`` (a displacement in depth units, whose size does not grow with the depth).
TAU_FORMS = ("multiplicative", "additive")


def check_tau_form(tau_form: str) -> None:
    """Refuse a ``tau_form`` that is not one of :data:`TAU_FORMS`, naming it."""
    if tau_form not in TAU_FORMS:
        raise ValueError(f"tau_form must be one of {TAU_FORMS}, got {tau_form!r}")


@full_precision
def pose_vec_to_mat(vec: torch.Tensor) -> torch.Tensor:
    """4×4 rigid transforms from pose vectors ``(tx, ty, tz, rx, ry, rz)``.

    Angles are radians, clamped to [-π, π]; ``R = Rx(rx) · Ry(ry) · Rz(rz)`` (``Rz`` applies first).

    Args:
        vec: ``(B, 6)`` pose vectors.

    Returns:
        ``(B, 4, 4)`` transforms ``[[R, t], [0, 0, 0, 1]]``.
    """
    check_tensor("vec", vec, ("B", 6))
    t = vec[:, :3]
    angles = vec[:, 3:].clamp(-math.pi, math.pi)
    cos, sin = torch.cos(angles), torch.sin(angles)
    one, zero = torch.ones_like(cos[:, 0]), torch.zeros_like(cos[:, 0])
    cx, cy, cz = cos.unbind(1)
    sx, sy, sz = sin.unbind(1)
    rot_x = torch.stack([one, zero, zero, zero, cx, -sx, zero, sx, cx], 1).view(-1, 3, 3)
    rot_y = torch.stack([cy, zero, sy, zero, one, zero, -sy, zero, cy], 1).view(-1, 3, 3)
    rot_z = torch.stack([cz, -sz, zero, sz, cz, zero, zero, zero, one], 1).view(-1, 3, 3)
    rot = rot_x @ rot_y @ rot_z
    top = torch.cat([rot, t.unsqueeze(2)], 2)
    bottom = torch.cat([torch.zeros_like(t), torch.ones_like(t[:, :1])], 1).unsqueeze(1)
    return torch.cat([top, bottom], 1)


def _pixel_grid(height: int, width: int, like: torch.Tensor) -> torch.Tensor:
    """``(3, H·W)`` homogeneous pixel coordinates ``(u, v, 1)``, row-major, centres at integers."""
    v, u = torch.meshgrid(
        torch.arange(height, dtype=like.dtype, device=like.device),
        torch.arange(width, dtype=like.dtype, device=like.device),
        indexing="ij",
    )
    return torch.stack([u.reshape(-1), v.reshape(-1), torch.ones_like(u).reshape(-1)], 0)


@full_precision
def points_from_depth(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Back-project every pixel: ``X = d · K⁻¹ (u, v, 1)ᵀ``.

    Args:
        depth: ``(B, 1, H, W)`` depth (z along the optical axis).
        K: ``(B, 3, 3)`` intrinsics for this image size.

    Returns:
        ``(B, 3, H, W)`` camera-frame points (X, Y, Z).
    """
    dims = check_tensor("depth", depth, ("B", 1, "H", "W"))
    check_tensor("K", K, ("B", 3, 3), dims)
    b, _, h, w = depth.shape
    rays = torch.linalg.inv(K) @ _pixel_grid(h, w, depth)  # (B, 3, H·W)
    return rays.view(b, 3, h, w) * depth


def _project_coords(
    depth_tgt: torch.Tensor,
    T_src_tgt: torch.Tensor,
    K: torch.Tensor,
    tau: Optional[torch.Tensor],
    names: tuple[str, str, str, str] = ("depth_tgt", "T_src_tgt", "K", "tau"),
    dims: Optional[dict[str, int]] = None,
    tau_form: str = "multiplicative",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Source-camera homogeneous image coordinates ``(a, b, z) = K (R X_tau + t)``, with
    ``X_tau = (1+tau)⊙X`` (multiplicative) or ``X + tau`` (additive).

    Returns:
        ``abz`` ``(B, 3, H, W)`` and the validity of the depth, ``z > Z_MIN``, ``(B, 1, H, W)``.
    """
    dims = check_tensor(names[0], depth_tgt, ("B", 1, "H", "W"), dims)
    check_tensor(names[1], T_src_tgt, ("B", 4, 4), dims)
    check_tensor(names[2], K, ("B", 3, 3), dims)
    # Also without tau: a misspelt option must not pass silently until a field is given (warpcore
    # refuses it either way).
    check_tau_form(tau_form)
    points = points_from_depth(depth_tgt, K)
    if tau is not None:
        check_tensor(names[3], tau, ("B", 3, "H", "W"), dims)
        points = points * (1.0 + tau) if tau_form == "multiplicative" else points + tau
    b, _, h, w = points.shape
    flat = points.reshape(b, 3, h * w)
    moved = T_src_tgt[:, :3, :3] @ flat + T_src_tgt[:, :3, 3:]
    abz = (K @ moved).view(b, 3, h, w)
    return abz, abz[:, 2:3] > Z_MIN


@full_precision
def project(
    depth: torch.Tensor,
    T_src_tgt: torch.Tensor,
    K: torch.Tensor,
    tau: Optional[torch.Tensor] = None,
    tau_form: str = "multiplicative",
) -> torch.Tensor:
    """Project target pixels into the source camera: ``u' = a/z``, ``v' = b/z``.

    Args:
        depth: ``(B, 1, H, W)`` target depth.
        T_src_tgt: ``(B, 4, 4)`` target → source transform.
        K: ``(B, 3, 3)`` intrinsics.
        tau: optional ``(B, 3, H, W)`` per-pixel relative translation; the point becomes
            ``(1 + tau) ⊙ X`` (or ``X + tau``, see `tau_form`) before the rigid motion.
        tau_form: one of :data:`TAU_FORMS`.

    Returns:
        ``(B, 3, H, W)``: rows ``u'``, ``v'`` (pixels) and ``z`` (source-camera depth). Where
        ``z <= Z_MIN`` the point is invalid and ``u'``, ``v'`` are the plain quotient (they may be
        huge, infinite or NaN there).
    """
    abz, _ = _project_coords(depth, T_src_tgt, K, tau, names=("depth", "T_src_tgt", "K", "tau"), tau_form=tau_form)
    z = abz[:, 2:3]
    return torch.cat([abz[:, :2] / z, z], 1)


def project_safe(
    depth_tgt: torch.Tensor,
    T_src_tgt: torch.Tensor,
    K: torch.Tensor,
    tau: Optional[torch.Tensor],
    dims: Optional[dict[str, int]] = None,
    tau_form: str = "multiplicative",
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """``project`` for the warps: ``(u', v', z, valid_z)``, each ``(B, 1, H, W)``.

    Where ``z <= Z_MIN`` the division uses ``z = 1`` instead, so that neither the values nor the
    gradients become infinite/NaN; the callers mask those pixels with ``valid_z``.
    """
    abz, valid_z = _project_coords(depth_tgt, T_src_tgt, K, tau, dims=dims, tau_form=tau_form)
    z = abz[:, 2:3]
    z_safe = torch.where(valid_z, z, torch.ones_like(z))
    return abz[:, 0:1] / z_safe, abz[:, 1:2] / z_safe, z, valid_z
