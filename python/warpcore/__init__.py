"""warpcore: deterministic CPU reference of sfmdepth's image formation and losses.

The functions are implemented in Rust (``crates/warpcore``) and exposed by the private extension
``warpcore._native``; this module is their public face. Formulas and conventions are those of
``docs/design.md`` ("Conventions", "Image formation", "Losses", "Interfaces").

Arrays: ``numpy.ndarray`` of dtype float32, C-contiguous (non-contiguous input is rejected with
a :class:`ShapeError` telling you to use ``np.ascontiguousarray``; nothing is copied behind your
back), with optional leading batch dimensions. Every argument's leading dimensions are either
the call's batch shape or absent (the argument is then shared by every sample, e.g. one ``K``).
Batches run in parallel (rayon); results are bit-identical for any thread count.

Errors: wrong dtype → ``TypeError`` naming float32; wrong or mismatched shapes, or a
non-contiguous array → :class:`ShapeError`; values outside their domain (singular ``K``,
``z_temperature <= 0``, ``height < 1``, an unknown ``reduction``, …) → :class:`InvalidValueError`.
Both subclass ``ValueError``.

NaN: NaN in depth, pose, ``K`` or ``tau`` gives NaN coordinates; ``inverse_warp`` then returns
NaN colours with ``valid = False`` and ``forward_warp`` drops the pixel. NaN colours propagate
to every output that reads them (also through bilinear taps of weight 0, like ``grid_sample``);
SSIM, photometric error, smoothness and resizing follow IEEE arithmetic.

Options beyond the paper (their defaults are the paper): ``tau_form="multiplicative"`` (the
point ``(1 + tau) ⊙ X``) or ``"additive"`` (``X + tau``) on ``project``, ``inverse_warp``,
``forward_warp`` and ``objective``; ``objective``'s ``tau_sparsity="l1" | "sqrt"``
(:func:`sqrt_sparsity`), ``tau_smoothness="paper" | "group"`` (:func:`group_smoothness`) and
``tau_gate`` (the field only where the rigid warp explains a pixel worse than no motion; with
``tau_gate_both``, only where both sources' rigid warps do). An
unknown option name is an :class:`InvalidValueError` naming the option.

Forked processes (torch ``DataLoader`` workers): rayon's thread pool does not survive ``fork``,
so a child switches the native side to serial execution (``os.register_at_fork`` below).
"""

from __future__ import annotations

import os

from . import _native
from ._native import (
    GT_MAX_DEPTH,
    GT_MIN_DEPTH,
    InvalidValueError,
    ShapeError,
    Z_MIN,
    forward_warp,
    group_smoothness,
    inverse_warp,
    mean_normalize,
    objective,
    photometric_error,
    points_from_depth,
    pose_vec_to_mat,
    project,
    resize_bilinear,
    scale_invariant_log_loss,
    smoothness,
    sqrt_sparsity,
    ssim,
    supervised_objective,
)

__all__ = [
    "GT_MAX_DEPTH",
    "GT_MIN_DEPTH",
    "InvalidValueError",
    "ShapeError",
    "Z_MIN",
    "forward_warp",
    "group_smoothness",
    "inverse_warp",
    "mean_normalize",
    "objective",
    "photometric_error",
    "points_from_depth",
    "pose_vec_to_mat",
    "project",
    "resize_bilinear",
    "scale_invariant_log_loss",
    "smoothness",
    "sqrt_sparsity",
    "ssim",
    "supervised_objective",
]


def _serial_after_fork() -> None:
    """In a forked child, never touch rayon's global pool (its threads stayed in the parent)."""
    _native._set_serial(True)


if hasattr(os, "register_at_fork"):  # POSIX; Windows has no fork
    os.register_at_fork(after_in_child=_serial_after_fork)
