"""The LiDAR scans, cast against the same scene at the same instant as the images."""

from __future__ import annotations

import math

import numpy as np

from .camera import _cast
from .rig import LIDAR_ELEVATIONS_DEG, LIDAR_MAX_RANGE_M, SynthRig, _rot_y
from .textures import _hash01
from .scene import _Scene


#: Most rays a scan may cast (beams × azimuth steps): 32× a real HDL-64E 360° scan (~130 k), a
#: 64 MiB file a frame; beyond it ``--lidar-step`` would run out of memory in the ray caster.
MAX_LIDAR_RAYS = 1 << 22


def check_lidar_sampling(fov_deg: float, step_deg: float) -> None:
    """Refuse a LiDAR sampling of more than :data:`MAX_LIDAR_RAYS` rays a scan, naming the options.

    Raises:
        ValueError: beams × (fov / step) beyond the cap.
    """
    rays = len(LIDAR_ELEVATIONS_DEG) * (fov_deg / step_deg)
    if not rays <= MAX_LIDAR_RAYS:
        raise ValueError(
            f"--lidar-step {step_deg:g}° over --lidar-fov {fov_deg:g}° casts {rays:.3g} rays a scan "
            f"({len(LIDAR_ELEVATIONS_DEG)} beams), beyond synth's cap of {MAX_LIDAR_RAYS} "
            f"(the smallest step over {fov_deg:g}° is {len(LIDAR_ELEVATIONS_DEG) * fov_deg / MAX_LIDAR_RAYS:.3g}°)"
        )


def _render_lidar(
    scene: _Scene, rig: SynthRig, R_w_c0: np.ndarray, p_w_c0: np.ndarray, boxes, fov_deg: float, step_deg: float
) -> np.ndarray:
    """One LiDAR scan: float32 (N, 4) x, y, z, reflectance in the LiDAR frame."""
    n_az = max(1, int(round(fov_deg / step_deg)))
    az = np.radians((np.arange(n_az) + 0.5) * (fov_deg / n_az) - fov_deg / 2)
    el = np.radians(LIDAR_ELEVATIONS_DEG)
    EL, AZ = np.meshgrid(el, az, indexing="ij")
    d_velo = np.stack([np.cos(EL) * np.cos(AZ), np.cos(EL) * np.sin(AZ), np.sin(EL)], -1).reshape(-1, 3)
    R_w_velo = R_w_c0 @ rig.R_rect_00 @ rig.R_velo_cam
    o_w = p_w_c0 + R_w_c0 @ (rig.R_rect_00 @ rig.T_velo_cam)
    dirs = d_velo @ R_w_velo.T
    # Cast in sectors of at most 120° of azimuth, each in a frame looking at its centre.
    az_flat = np.broadcast_to(AZ, EL.shape).reshape(-1)
    n_sectors = int(math.ceil(fov_deg / 120.0))
    edges = np.linspace(-math.radians(fov_deg) / 2, math.radians(fov_deg) / 2, n_sectors + 1)
    sector = np.clip(np.searchsorted(edges, az_flat, side="right") - 1, 0, n_sectors - 1)
    t = np.empty(dirs.shape[0])
    m = np.empty(dirs.shape[0], np.int64)
    ax = np.empty(dirs.shape[0], np.int64)
    for k in range(n_sectors):
        sel = np.nonzero(sector == k)[0]
        centre_az = 0.5 * (edges[k] + edges[k + 1])
        R_w_f = R_w_c0 @ _rot_y(-centre_az)  # velo azimuth +a is camera direction (−sin a, 0, cos a)
        t[sel], m[sel], ax[sel] = _cast(o_w, dirs[sel], R_w_f, *boxes)
    keep = np.isfinite(t) & (t < LIDAR_MAX_RANGE_M)
    t, m, ax, d_velo, dirs = t[keep], m[keep], ax[keep], d_velo[keep], dirs[keep]
    # Reflectance: the material's luminance with some speckle (in [0, 1] like KITTI's).
    base = np.where((m >= 0)[:, None], scene.mat_colour[np.maximum(m, 0)], np.float32(0.3)) @ np.array(
        [0.3, 0.6, 0.1], np.float32
    )
    speckle = _hash01(np.arange(t.size, dtype=np.int64), np.full(t.size, 3, np.int64), int(m.sum()) & 0xFFFF)
    refl = np.clip(0.1 + 0.6 * base + 0.2 * (speckle - 0.5), 0.0, 1.0)
    xyz = d_velo * t[:, None]
    return np.concatenate([xyz, refl[:, None]], axis=1).astype("<f4")


# ---------------------------------------------------------------------------------------------
# Files
