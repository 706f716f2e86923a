"""Ray casting and shading of the camera images and true depth maps."""

from __future__ import annotations

from typing import Tuple

import numpy as np

from .scene import _CAR, _FACADE, _GROUND, _SKY, _WALL, ROAD_HALF_WIDTH_M, _Scene
from .textures import _band, _fbm, _soft_pulse

_EDGES = np.array(
    [(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1], dtype=np.int64
)  # the 12 edges of a box, as pairs of corner indices (corners indexed by their x, y, z bits)
_Z_CLIP = 1e-3


def _box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``(M, 8, 3)`` corners; corner ``i`` takes x, y, z from hi where bit 2, 1, 0 of i is set."""
    bits = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], bool)
    return np.where(bits[None], hi[:, None, :], lo[:, None, :])


def _projected_bounds(corners_f: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Bounds of the pinhole projection ``(x/z, y/z)`` of each box clipped to z ≥ _Z_CLIP.

    The clipped box is convex, so its projection lies in the rectangle spanned by the
    projections of its vertices: the corners in front and the points where edges cross the
    clipping plane.

    Returns:
        ``(q_min (M, 2), q_max (M, 2))``; NaN for boxes entirely behind.
    """
    z = corners_f[..., 2]
    front = np.where((z >= _Z_CLIP)[..., None], corners_f, np.nan)
    a, b = corners_f[:, _EDGES[:, 0]], corners_f[:, _EDGES[:, 1]]
    za, zb = a[..., 2], b[..., 2]
    crosses = (za - _Z_CLIP) * (zb - _Z_CLIP) < 0
    s = np.where(crosses, (_Z_CLIP - za) / np.where(crosses, zb - za, 1.0), np.nan)
    cut = a + s[..., None] * (b - a)
    cut[..., 2] = np.where(crosses, _Z_CLIP, np.nan)
    verts = np.concatenate([front, cut], axis=1)  # (M, 20, 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = verts[..., :2] / verts[..., 2:3]
    all_nan = np.all(np.isnan(q[..., 0]), axis=1)
    q[all_nan] = 0.0
    q_min, q_max = np.nanmin(q, axis=1), np.nanmax(q, axis=1)
    q_min[all_nan] = np.nan
    q_max[all_nan] = np.nan
    return q_min, q_max


def _cast(origin: np.ndarray, dirs: np.ndarray, R_w_f: np.ndarray, lo: np.ndarray, hi: np.ndarray, mat: np.ndarray):
    """Nearest hit of rays ``origin + t · dirs`` (t > 0) with the ground y = 0 and the boxes.

    Each box is tested only against the rays whose pinhole coordinates, in the frame `R_w_f`
    (along whose +z every ray must point), fall in the box's projected bounds: exact, and far
    less work than testing every ray against every box.

    Args:
        origin: ``(3,)`` world position of the rays' origin.
        dirs: ``(N, 3)`` world directions, each with a positive z in frame `R_w_f`.
        R_w_f: ``(3, 3)`` rotation frame → world.
        lo: ``(M, 3)`` lower box corners (world).
        hi: ``(M, 3)`` upper box corners.
        mat: ``(M,)`` box materials.

    Returns:
        ``(t (N,), material (N,) int (_SKY, _GROUND or box material), axis (N,) int)``: the hit
        face's normal axis (1 for the ground); t = inf where nothing is hit.
    """
    n = dirs.shape[0]
    t_best = np.full(n, np.inf)
    mat_best = np.full(n, _SKY, np.int64)
    axis_best = np.ones(n, np.int64)
    down = dirs[:, 1] > 1e-12
    t_ground = np.where(down, -origin[1] / np.where(down, dirs[:, 1], 1.0), np.inf)
    hit = (t_ground > 0) & np.isfinite(t_ground)
    t_best[hit] = t_ground[hit]
    mat_best[hit] = _GROUND
    if lo.shape[0] == 0:
        return t_best, mat_best, axis_best
    d_f = dirs @ R_w_f
    if np.any(d_f[:, 2] <= 0):
        raise ValueError("every ray must point along +z of the casting frame")
    qx, qy = d_f[:, 0] / d_f[:, 2], d_f[:, 1] / d_f[:, 2]
    order = np.argsort(qx, kind="stable")
    qx_sorted = qx[order]
    corners_f = (_box_corners(lo, hi) - origin) @ R_w_f
    q_min, q_max = _projected_bounds(corners_f)
    safe = np.where(np.abs(dirs) < 1e-12, 1e-12, dirs)
    inv = 1.0 / safe
    for m in np.nonzero(~np.isnan(q_min[:, 0]))[0]:
        i0 = np.searchsorted(qx_sorted, q_min[m, 0], side="left")
        i1 = np.searchsorted(qx_sorted, q_max[m, 0], side="right")
        cand = order[i0:i1]
        cand = cand[(qy[cand] >= q_min[m, 1]) & (qy[cand] <= q_max[m, 1])]
        if cand.size == 0:
            continue
        t1 = (lo[m] - origin) * inv[cand]
        t2 = (hi[m] - origin) * inv[cand]
        t_min = np.minimum(t1, t2)
        t_near = t_min.max(-1)
        t_far = np.maximum(t1, t2).min(-1)
        better = (t_near <= t_far) & (t_near > 1e-3) & (t_near < t_best[cand])
        idx = cand[better]
        t_best[idx] = t_near[better]
        mat_best[idx] = mat[m]
        axis_best[idx] = t_min[better].argmax(-1)
    return t_best, mat_best, axis_best


def _shade(
    scene: _Scene,
    points: np.ndarray,
    dirs: np.ndarray,
    t: np.ndarray,
    mat: np.ndarray,
    axis: np.ndarray,
    metres_per_px: np.ndarray,
) -> np.ndarray:
    """Colour (N, 3) of the hits (procedural texture × Lambertian shading); sky where mat = _SKY."""
    n = points.shape[0]
    rgb = np.zeros((n, 3), np.float32)
    dnorm = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    # Sky: gradient plus clouds as a function of direction only (correct at infinity).
    sky = mat == _SKY
    if sky.any():
        d = dnorm[sky]
        elev = np.arcsin(np.clip(-d[:, 1], -1, 1))
        azim = np.arctan2(d[:, 0], d[:, 2])
        grad = np.clip(elev / 0.6, 0, 1)[:, None].astype(np.float32)
        base = (1 - grad) * np.array([0.80, 0.84, 0.88], np.float32) + grad * np.array([0.35, 0.52, 0.85], np.float32)
        fp = metres_per_px[sky]  # radians per pixel here
        cloud = _fbm(azim * 40.0, elev * 40.0, fp * 40.0, 17, 0.25, 4)
        rgb[sky] = np.clip(base + 0.12 * cloud[:, None], 0, 1)
    surface = ~sky
    if not surface.any():
        return rgb
    P = points[surface]
    m = mat[surface]
    ax = axis[surface]
    fp = metres_per_px[surface]
    d = dnorm[surface]
    normal = np.zeros_like(P)
    rows = np.arange(P.shape[0])
    normal[rows, ax] = -np.sign(d[rows, ax])
    sun = np.array([-0.45, -0.8, 0.4])
    sun /= np.linalg.norm(sun)
    shade = (0.55 + 0.45 * np.clip(normal @ sun, 0, 1)).astype(np.float32)
    col = np.zeros((P.shape[0], 3), np.float32)

    ground = m == _GROUND
    if ground.any():
        X, Z, g_fp = P[ground, 0], P[ground, 2], fp[ground]
        lateral = X - scene.centre(Z)
        seed = scene.ground_seed
        noise = _fbm(X, Z, g_fp, seed, 0.7, 7)
        patches = _fbm(X, Z, g_fp, seed + 11, 0.08, 2)
        road = np.abs(lateral) < ROAD_HALF_WIDTH_M
        asphalt = 0.33 + 0.22 * noise + 0.12 * patches
        # Kerb-side pavement tiles, grass-ish beyond.
        tiles = 0.55 + 0.12 * noise - 0.12 * (1 - _soft_pulse(lateral, 0.6, 0.9, g_fp) * _soft_pulse(Z, 0.6, 0.9, g_fp))
        lum = np.where(road, asphalt, tiles)
        if scene.texture_grain:
            lum = lum + 0.4 * scene.texture_grain * _fbm(X, Z, g_fp, seed + 29, 1.5, 5)
        centre_line = np.clip((0.08 - np.abs(lateral)) / np.maximum(g_fp, 1e-3) + 0.5, 0, 1) * _soft_pulse(
            Z, 6.0, 0.5, g_fp
        )
        edge_line = np.clip(
            (0.07 - np.abs(np.abs(lateral) - (ROAD_HALF_WIDTH_M - 0.3))) / np.maximum(g_fp, 1e-3) + 0.5, 0, 1
        )
        paint = np.maximum(centre_line, edge_line) * _band(3.0, g_fp)
        lum = lum + (0.9 - lum) * paint
        tint = np.where(road[:, None], np.array([1.0, 1.0, 1.02], np.float32), np.array([1.02, 0.98, 0.9], np.float32))
        col[ground] = lum[:, None] * tint * (1 + 0.08 * _fbm(X, Z, g_fp, seed + 3, 0.05, 3))[:, None]

    boxes = ~ground
    if boxes.any():
        Pb, mb, axb, fpb = P[boxes], m[boxes], ax[boxes], fp[boxes]
        # Face coordinates (a along the face, b = height), in metres.
        a = np.where(axb == 0, Pb[:, 2], Pb[:, 0])
        b = np.where(axb == 1, Pb[:, 2], -Pb[:, 1])
        kind = scene.mat_kind[mb]
        base = scene.mat_colour[mb]
        seeds = scene.mat_seed[mb]
        # One noise field per material: offset the coordinates by the material seed.
        off = (seeds % 1000).astype(np.float64) * 37.0
        noise = _fbm(a + off, b + off, fpb, 101, 0.8, 7)
        lum = 1.0 + 0.5 * noise
        if scene.texture_grain:
            lum = lum + scene.texture_grain * _fbm(a + off, b + off, fpb, 131, 1.5, 5)
        c = base * lum[:, None]
        facade = (kind == _FACADE) & (axb != 1)
        if facade.any():
            per = scene.mat_period[mb[facade]]
            fa, fb, ff = a[facade], b[facade], fpb[facade]
            win = np.zeros(fa.shape, np.float32)
            for p_a in np.unique(per[:, 0]):
                sel = per[:, 0] == p_a
                win[sel] = _soft_pulse(fa[sel], p_a, 0.5, ff[sel]) * _soft_pulse(fb[sel], per[sel, 1][0], 0.45, ff[sel])
            win *= fb > 1.0  # no windows at street level
            glass = np.array([0.18, 0.24, 0.32], np.float32) * (1 + 0.5 * noise[facade])[:, None]
            c[facade] = c[facade] * (1 - win[:, None]) + glass * win[:, None]
        car = (kind == _CAR) & (axb != 1)
        if car.any():
            # Darker glass band on the upper part of the car body.
            yb = b[car]
            band = np.clip((yb - 1.0) / 0.05, 0, 1) * np.clip((1.45 - yb) / 0.05, 0, 1)
            c[car] = c[car] * (1 - 0.7 * band[:, None])
        wall = kind == _WALL
        if wall.any():
            bricks = _soft_pulse(b[wall], 0.25, 0.85, fpb[wall]) * _soft_pulse(
                a[wall] + 0.2 * (np.floor(b[wall] / 0.25) % 2), 0.5, 0.92, fpb[wall]
            )
            c[wall] = c[wall] * (0.7 + 0.3 * bricks[:, None])
        col[boxes] = c
    rgb[surface] = np.clip(col * shade[:, None], 0, 1)
    return rgb


def _render_camera(
    scene: _Scene, K: np.ndarray, width: int, height: int, R_w_c: np.ndarray, p_w_c: np.ndarray, boxes
) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Image (uint8 (3, H, W)), depth z (float32 (H, W), 0 = sky) and moving-object ids of one camera.

    The ids are uint16 ``(H, W)``: ``k + 1`` where the pixel sees moving car ``k`` of the scene
    (``scene.mover_mat[k]``: every mover has a material of its own), 0 elsewhere.
    """
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1).reshape(-1, 3)
    dirs = rays_cam @ R_w_c.T  # world directions with camera-z component 1: t is the depth z
    t, m, ax = _cast(p_w_c, dirs, R_w_c, *boxes)
    sky = ~np.isfinite(t)
    t_safe = np.where(sky, 0.0, t)
    points = p_w_c + dirs * t_safe[:, None]
    ray_len = np.linalg.norm(rays_cam, axis=1)
    dist = t_safe * ray_len
    # Metres per pixel: distance / focal, widened by the obliquity of the surface.
    dn = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    cos_incidence = np.where(m == _GROUND, np.abs(dn[:, 1]), np.abs(dn[np.arange(dn.shape[0]), ax]))
    m_per_px = dist / K[0, 0] / np.maximum(cos_incidence, 0.05)
    m_per_px = np.where(sky, 1.0 / K[0, 0], m_per_px)
    rgb = _shade(scene, points, dirs, t_safe, m, ax, m_per_px)
    img = np.round(rgb.reshape(height, width, 3) * 255).astype(np.uint8).transpose(2, 0, 1)
    depth = t_safe.reshape(height, width).astype(np.float32)
    return np.ascontiguousarray(img), depth, _mover_ids(scene, m).reshape(height, width)


def _mover_ids(scene: _Scene, mat: np.ndarray) -> np.ndarray:
    """uint16 instance ids (moving car ``k`` → ``k + 1``, anything else 0) of hit materials `mat`."""
    ids = np.zeros(mat.shape, np.uint16)
    for k, m in enumerate(scene.mover_mat):
        ids[mat == m] = k + 1
    return ids
