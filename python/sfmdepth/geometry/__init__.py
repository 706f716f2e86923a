"""Differentiable image formation (torch twins of ``warpcore``; docs/design.md "Image formation").

All functions take batched tensors ``(B, …)``, run in float32 or float64 (never lower: autocast is
disabled inside them) and are device-agnostic.
"""

from .camera import TAU_FORMS, Z_MIN, points_from_depth, pose_vec_to_mat, project
from .checks import check_tensor
from .maps import mean_normalize, resize_bilinear
from .splat import forward_warp
from .warp import inverse_warp

__all__ = [
    "TAU_FORMS",
    "Z_MIN",
    "check_tensor",
    "forward_warp",
    "inverse_warp",
    "mean_normalize",
    "points_from_depth",
    "pose_vec_to_mat",
    "project",
    "resize_bilinear",
]
