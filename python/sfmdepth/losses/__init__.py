"""Photometric and regularisation losses and the objective (DESIGN.md "Losses", "Objective")."""

from .objective import objective
from .photometric import photometric_error, ssim
from .smoothness import group_smoothness, smoothness, sqrt_sparsity

__all__ = ["group_smoothness", "objective", "photometric_error", "smoothness", "sqrt_sparsity", "ssim"]
