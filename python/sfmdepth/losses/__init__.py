"""Photometric and regularisation losses and the objective (docs/design.md "Losses", "Objective")."""

from .objective import objective
from .photometric import photometric_error, ssim
from .smoothness import smoothness

__all__ = ["objective", "photometric_error", "smoothness", "ssim"]
