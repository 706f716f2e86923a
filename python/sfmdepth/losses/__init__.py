"""Photometric and regularisation losses and the objective (docs/design.md "Losses", "Objective"), and
the supervised ceiling's scale-invariant log loss (docs/recipes.md "Supervised ceiling")."""

from .objective import objective
from .photometric import photometric_error, ssim
from .smoothness import group_smoothness, smoothness, sqrt_sparsity
from .supervised import scale_invariant_log_loss, supervised_objective

__all__ = [
    "group_smoothness",
    "objective",
    "photometric_error",
    "scale_invariant_log_loss",
    "smoothness",
    "sqrt_sparsity",
    "ssim",
    "supervised_objective",
]
