"""Colour maps for display: disparity images (``infer``) and TensorBoard panels (``train``)."""

from __future__ import annotations

import numpy as np

# Anchors of a magma-like colour map (dark = far, bright = near), RGB 0..255, evenly spaced in t.
_CMAP_ANCHORS = np.array(
    [
        (0, 0, 4),
        (28, 16, 68),
        (79, 18, 123),
        (129, 37, 129),
        (181, 54, 122),
        (229, 80, 100),
        (251, 135, 97),
        (254, 194, 135),
        (252, 253, 191),
    ],
    dtype=np.float64,
)
# Percentile of the disparity mapped to the brightest colour: a few near pixels must not wash out the rest.
_CMAP_PERCENTILE = 95.0


def rgb_from_disp(disp: np.ndarray, where: np.ndarray | None = None) -> np.ndarray:
    """Colour-map a disparity map (near = bright) for display.

    Args:
        disp: ``(H, W)`` disparity, any positive scale.
        where: ``(H, W)`` bool, the pixels the percentile is taken over (default: all). A sparse
            map (projected LiDAR, a few % of the pixels) passes its points: over all pixels the
            95th percentile would be 0 and the whole map the darkest colour.

    Returns:
        ``(H, W, 3)`` uint8 RGB; 0 maps to the darkest colour, the 95th percentile and above to
        the brightest.
    """
    if disp.ndim != 2:
        raise ValueError(f"disp must have shape (H, W), got {disp.shape}")
    d = np.nan_to_num(disp.astype(np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    if where is not None and where.shape != d.shape:
        raise ValueError(f"where must have the shape of disp {d.shape}, got {where.shape}")
    top = np.percentile(d[where] if where is not None and where.any() else d, _CMAP_PERCENTILE)
    t = np.clip(d / top, 0.0, 1.0) if top > 0 else np.zeros_like(d)
    pos = t * (len(_CMAP_ANCHORS) - 1)
    i0 = np.minimum(np.floor(pos).astype(np.int64), len(_CMAP_ANCHORS) - 2)
    frac = (pos - i0)[..., None]
    rgb = _CMAP_ANCHORS[i0] * (1.0 - frac) + _CMAP_ANCHORS[i0 + 1] * frac
    return np.round(rgb).astype(np.uint8)


def colormap_disparity(disp) -> "torch.Tensor":  # noqa: F821 (torch is imported lazily)
    """A torch disparity map ``(H, W)`` as a ``(3, H, W)`` float32 RGB tensor in [0, 1]."""
    import torch  # here: the numpy helpers above serve callers that never load torch

    rgb = rgb_from_disp(disp.detach().float().cpu().numpy())
    return torch.from_numpy(rgb).permute(2, 0, 1).float() / 255.0
