"""The contact bound: what the fitted motion cannot explain stands on the road, no farther than
where it touches it (docs/design.md "The contact bound").

A car that keeps pace with the camera (overtaking it, or ahead of it in a queue) hardly moves in
the image. The photometric loss explains it best as far away, so a self-supervised net pushes it
towards infinity, or paints it with the road's row profile behind it, and nothing in its own depth
says it is wrong. The frames around it do: after a fit, the rigid warp of a neighbour with the
fitted depth and motion rebuilds such a pixel *worse* than the unwarped neighbour does
(``sfmdepth.fit_confidence``'s per-pixel test). Those pixels are *unexplained*.

What is unexplained below the horizon is, most of the time, an object standing on the road (a
car, a truck, a post), and an object standing on the road is no farther than the road where it
touches it. A vertical surface has one depth along an image column (for a camera that looks
along the road), so in each column a vertical run of unexplained pixels is bounded by the road
plane's depth at its lowest pixel, the foot of the run:

``z ← min(z, z_g(v_foot, u))`` for every pixel ``(v, u)`` of the run,

with ``z_g`` the ray's depth on the frame's road plane (``ground.ground_depth``). Two guards:

* gaps of up to :data:`CLOSE_ROWS_SHARE` of the image height inside a column's unexplained
  pixels are closed first: a car's dark or uniform panels are explained by any depth (warped or
  not, they look the same), so one object's run comes out in pieces, and each upper piece would
  otherwise take its own, farther foot;
* a run is bounded only up to :data:`MAX_HEIGHT_CAMERA_HEIGHTS` camera heights above its foot
  (``(v_foot − v) · z_foot / f_y``, in the depth's own units as the camera height ``h`` is):
  a truck is at most 4 m tall, and what stands above that in the column (trees, a facade) is not
  the object at its foot.

It is a bound, not a fill: a pixel already nearer than its foot's road keeps its depth. Like the
road plane it is scale-free (``z_g`` and ``h`` come from the depth itself), and it needs the
clip (neighbours and the fitted motion), so it is ``fit``'s, not a single image's.
"""

from __future__ import annotations

import numpy as np

from ..data.image_io import check_shape
from . import ground

#: A pixel is unexplained when the warp's photometric error exceeds the unwarped neighbour's by more
#: than this (2 % of the [0, 1] error range; ``fit_confidence``): on a uniform surface both errors
#: are near 0 and their sign is chance. Chosen with :data:`CLOSE_ROWS_SHARE` on 300-step fits of
#: three clips, 3 seeds each (docs/studies.md "The contact bound": 0.01–0.03 × 1/32–1/8).
UNEXPLAINED_MARGIN = 0.02
#: Gaps inside a column's unexplained pixels of at most this share of the image height are closed
#: before the runs are taken (8 rows of a 64-row fit, 47 of KITTI's 375; a car 10 m away is about
#: a fifth of the image high).
CLOSE_ROWS_SHARE = 1.0 / 8.0
#: Pixels more than this many camera heights above their run's foot keep their depth: 2.5 × 1.65 m
#: is 4.1 m, the tallest road vehicle (4 m in the EU).
MAX_HEIGHT_CAMERA_HEIGHTS = 2.5


def close_columns(mask: np.ndarray, gap_rows: int) -> np.ndarray:
    """``mask`` with every vertical gap of at most ``gap_rows`` rows between two set pixels of a
    column filled (longer gaps, and the rows beyond a column's first and last set pixels, stay)."""
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise ValueError(f"close_columns: mask must be (H, W), got shape {mask.shape}")
    if gap_rows < 0:
        raise ValueError(f"close_columns: gap_rows must be >= 0, got {gap_rows}")
    h = mask.shape[0]
    far = h + 1  # farther than any gap
    above = np.empty(mask.shape, np.int64)  # rows up to the nearest set pixel above (0 on one)
    below = np.empty(mask.shape, np.int64)
    above[0] = np.where(mask[0], 0, far)
    for v in range(1, h):
        above[v] = np.where(mask[v], 0, np.minimum(above[v - 1] + 1, far))
    below[h - 1] = np.where(mask[h - 1], 0, far)
    for v in range(h - 2, -1, -1):
        below[v] = np.where(mask[v], 0, np.minimum(below[v + 1] + 1, far))
    # An unset pixel d_a rows below one set pixel and d_b above the next lies in a gap of d_a + d_b - 1.
    return mask | ((above < far) & (below < far) & (above + below - 1 <= gap_rows))


def foot_rows(mask: np.ndarray) -> np.ndarray:
    """Per pixel of ``mask`` (``(H, W)`` bool), the row of the lowest pixel of its vertical run
    (rows grow downwards); ``-1`` off the mask."""
    mask = np.asarray(mask, dtype=bool)
    h = mask.shape[0]
    foot = np.full(mask.shape, -1, dtype=np.int64)
    foot[h - 1] = np.where(mask[h - 1], h - 1, -1)
    for v in range(h - 2, -1, -1):
        foot[v] = np.where(mask[v], np.where(mask[v + 1], foot[v + 1], v), -1)
    return foot


def bound_by_contact(
    depth: np.ndarray,
    K: np.ndarray,
    fit: ground.GroundFit,
    unexplained: np.ndarray,
    close_share: float = CLOSE_ROWS_SHARE,
    max_height: float = MAX_HEIGHT_CAMERA_HEIGHTS,
) -> tuple[np.ndarray, float]:
    """``depth`` with each column's runs of ``unexplained`` pixels no farther than the road at
    their foot (module docstring).

    Args:
        depth: ``(H, W)`` depth at the resolution of ``K`` (the net's size; any scale).
        K: ``(3, 3)`` pixel intrinsics of that resolution.
        fit: The frame's found road plane (``ground.camera_height`` of ``depth`` or of a
            neighbour's depth at the same scale).
        unexplained: ``(H, W)`` bool, the pixels the fitted rigid geometry explains worse than no
            motion (``fit_confidence``).
        close_share: Gaps closed first, as a share of ``H``.
        max_height: Pixels more than this many camera heights above their foot are left.

    Returns:
        ``(bounded depth (float32), share of the valid pixels the bound lowered)``.

    Raises:
        ValueError: a mask whose shape is not the depth's, a ground ``fit`` that was not found, or
            the depth/intrinsics checks of ``ground``.
    """
    depth = np.asarray(depth, dtype=np.float32)
    unexplained = np.asarray(unexplained)
    check_shape(depth, (None, None), "contact bound: depth")
    if unexplained.shape != depth.shape:
        raise ValueError(f"contact bound: the unexplained mask is {unexplained.shape}, the depth {depth.shape}")
    z_g = ground.ground_depth(fit, K, depth.shape)  # refuses a fit that was not found
    h_rows = depth.shape[0]
    mask = close_columns(unexplained.astype(bool), int(round(close_share * h_rows)))
    foot = foot_rows(mask)
    rows = np.arange(h_rows)[:, None]
    cols = np.broadcast_to(np.arange(depth.shape[1])[None, :], depth.shape)
    z_foot = np.where(foot >= 0, z_g[np.maximum(foot, 0), cols], np.inf)
    on_road = np.isfinite(z_foot)  # a run whose foot is below the horizon
    z_foot = np.where(on_road, z_foot, 0.0)
    height_above_foot = (foot - rows) * z_foot / float(np.asarray(K)[1, 1])  # depth units, as fit.height
    in_reach = on_road & (height_above_foot <= max_height * fit.height)
    z_foot = z_foot.astype(np.float32)  # compared as written: a road pixel already at z_g is not lowered again
    valid = depth > 0
    lower = valid & in_reach & (depth > z_foot)
    bounded = np.where(lower, z_foot, depth)
    return bounded, float(lower.sum() / max(int(valid.sum()), 1))


def contact_record(lowered: dict[str, float]) -> dict:
    """``depth_scale.json``'s ``ground_bound.contact``: the rule and, per frame it was applied to,
    the share of valid pixels it lowered."""
    return {
        "method": "each column's run of pixels that the fitted motion explains worse than no motion is no farther "
        "than the road plane at the run's lowest pixel",
        "unexplained_margin": UNEXPLAINED_MARGIN,
        "close_rows_share": CLOSE_ROWS_SHARE,
        "max_height_camera_heights": MAX_HEIGHT_CAMERA_HEIGHTS,
        "lowered_share": {n: round(v, 4) for n, v in lowered.items()},
    }
