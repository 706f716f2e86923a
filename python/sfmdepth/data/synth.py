"""Synthetic driving video in the KITTI raw layout (``sfmdepth synth``).

Each drive is a street: a curving textured road with lane markings, buildings (facades with
windows) and walls in two rows on both sides, poles, parked cars, and moving cars (oncoming, and
ahead in the camera's lane), seen by a camera rig that drives forward at ~10 m/s with small
turns, rendered at 10 Hz by vectorised numpy ray casting against planes and axis-aligned boxes.
Textures are procedural (hashed value noise, several octaves, band-limited by each pixel's
footprint so that distant surfaces do not alias), lighting is Lambertian and fixed, so
brightness constancy between frames holds. Everything is deterministic from the seed.

Written (the KITTI raw layout; ``<date>`` defaults to ``2000_01_01``)::

    <out>/<date>/calib_cam_to_cam.txt          KITTI key format: S_/K_/D_/R_/T_/S_rect_/R_rect_/P_rect_0{0..3}
    <out>/<date>/calib_velo_to_cam.txt         R, T (KITTI-like LiDAR→camera transform), delta_f, delta_c
    <out>/<date>/<date>_drive_NNNN_sync/
        image_02/data/%010d.png                left colour camera (image_03 with stereo=True)
        velodyne_points/data/%010d.bin         float32 x, y, z, reflectance in the LiDAR frame
        depth_02/data/%010d.npy                true camera-2 depth z, float32 metres, 0 = sky (depth_03 too)
        poses_02.txt                           per frame T_world_cam2, 12 numbers (3×4 row-major), not KITTI raw
    <out>/train_files.txt, <out>/test_files.txt   monodepth2 format ``<date>/<drive> <frame> l|r``

Geometry of the rig (as in KITTI): the world and camera frames are x right, y down, z forward;
ground is the plane y = 0. The rectified camera 0 (the rig frame C0) is 1.65 m above the ground;
camera 2 sits 6 cm left of it (``P_rect_02 = K [I | t2]``, t2 = (0.06, 0, 0)), camera 3 0.47 m
right; the LiDAR maps to C0 as ``X_c0 = R_rect_00 (R X_velo + T)`` with R a few tenths of a degree
from the axis swap and T = (−0.004, −0.076, −0.272) m (0.27 m behind and 7.6 cm above the camera,
KITTI's values). The LiDAR is a 64-beam scanner (HDL-64E elevations, +2° … −24.3°) sampled every
`lidar_azimuth_step_deg` over the forward `lidar_fov_deg` (default 100°, more than the camera's
81°, so every pixel column is covered; 360 for a full scan), ranges up to 120 m, no return from
the sky; the rendering of the LiDAR uses the same geometry as the images, at the same instant.

Splits: the last `num_test_drives` drives are test drives; every `test_every`-th frame of them
that has both neighbours is a test line (side ``l``), like the Eigen split. Train lines are all
frames with both neighbours of the other drives (``l``, plus ``r`` with stereo). With a single
drive, test frames come from it too and are left out of train.

Default size 416×128 with KITTI's intrinsics scaled to it (fx 241.67, fy 246.28, cx 204.17,
cy 59.0), so a model trained at 128×416 on KITTI sees the same camera. Defaults: 3 drives × 100
frames (300 frames, 196 train and 19 test lines); one core renders 5–7 frames/s (image, depth
and scan), about 45–60 s for the defaults (``bench/bench_data.py`` prints the rate).
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import List, Tuple

import numpy as np

from .images import save_npy_atomic, save_png_atomic, write_atomic

__all__ = ["synthesize", "add_arguments", "run", "rig_calibration", "SynthRig"]

FRAME_RATE_HZ = 10.0  # KITTI raw
CAMERA_HEIGHT_M = 1.65  # KITTI: cameras 1.65 m above the road
# KITTI 2011_09_26 P_rect_02 at its full size 1242×375, scaled to the synthetic size.
KITTI_SIZE = (1242, 375)
KITTI_FX, KITTI_FY, KITTI_CX, KITTI_CY = 721.5377, 721.5377, 609.5593, 172.854
T_C0_C2 = np.array([0.06, 0.0, 0.0])  # X_c2 = X_c0 + t: camera 2 is 6 cm left of camera 0
T_C0_C3 = np.array([-0.47, 0.0, 0.0])  # camera 3 is 0.47 m right of camera 0
T_VELO_CAM = np.array([-4.069766e-03, -7.631618e-02, -2.717806e-01])  # KITTI calib_velo_to_cam T (m)
LIDAR_ELEVATIONS_DEG = np.concatenate(
    [np.linspace(2.0, -8.33, 32), np.linspace(-8.83, -24.33, 32)]
)  # Velodyne HDL-64E: upper block 1/3° spacing, lower block 1/2°
LIDAR_MAX_RANGE_M = 120.0
ROAD_HALF_WIDTH_M = 5.5  # two 3.5 m lanes plus shoulders
LANE_OFFSET_M = 1.75  # the camera drives in the right lane
_SKY = -1  # material id of "no surface"
_GROUND = -2


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.float64)


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)


@dataclass(frozen=True)
class SynthRig:
    """Calibration of the synthetic rig (see module docstring).

    Attributes:
        K: ``(3, 3)`` rectified intrinsics at (width, height), shared by cameras 2 and 3.
        width: image width (px).
        height: image height (px).
        R_rect_00: ``(3, 3)`` rectifying rotation of camera 0.
        R_velo_cam: ``(3, 3)`` LiDAR→(unrectified) camera-0 rotation.
        T_velo_cam: ``(3,)`` LiDAR→camera-0 translation (m).
    """

    K: np.ndarray
    width: int
    height: int
    R_rect_00: np.ndarray
    R_velo_cam: np.ndarray
    T_velo_cam: np.ndarray

    def P_rect(self, cam: int) -> np.ndarray:
        """``(3, 4)`` projection of rectified camera `cam` (0..3): ``K [I | t_cam]``."""
        t = {0: np.zeros(3), 1: np.array([-0.54, 0.0, 0.0]), 2: T_C0_C2, 3: T_C0_C3}[cam]
        return self.K @ np.hstack([np.eye(3), t[:, None]])


def rig_calibration(width: int, height: int) -> SynthRig:
    """The synthetic rig at image size (width, height): KITTI's camera scaled, KITTI-like LiDAR."""
    K = np.array(
        [
            [KITTI_FX * width / KITTI_SIZE[0], 0.0, KITTI_CX * width / KITTI_SIZE[0]],
            [0.0, KITTI_FY * height / KITTI_SIZE[1], KITTI_CY * height / KITTI_SIZE[1]],
            [0.0, 0.0, 1.0],
        ]
    )
    # Axis swap LiDAR (x fwd, y left, z up) -> camera (x right, y down, z fwd), then the small
    # mounting error of a real rig (KITTI's is 0.4–0.85°).
    swap = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    R_velo_cam = _rot_x(math.radians(-0.85)) @ _rot_y(math.radians(0.43)) @ swap @ _rot_z(math.radians(0.04))
    R_rect_00 = _rot_x(math.radians(0.25)) @ _rot_y(math.radians(-0.43)) @ _rot_z(math.radians(0.56))
    return SynthRig(K, int(width), int(height), R_rect_00, R_velo_cam, T_VELO_CAM.copy())


# ---------------------------------------------------------------------------------------------
# Procedural textures


def _hash01(ix: np.ndarray, iy: np.ndarray, seed: int) -> np.ndarray:
    """Integer lattice → pseudo-random float in [0, 1) (xor-shift-multiply hash, int64 math)."""
    h = (ix * 374761393 + iy * 668265263 + (seed * 1274126177 & 0xFFFFFFFF)) & 0xFFFFFFFF
    h = ((h ^ (h >> 13)) * 1274126177) & 0xFFFFFFFF
    h = h ^ (h >> 16)
    return h.astype(np.float32) * np.float32(1.0 / 4294967296.0)


def _value_noise(a: np.ndarray, b: np.ndarray, seed: int) -> np.ndarray:
    """Smooth value noise with unit lattice spacing, values in [−0.5, 0.5)."""
    fa, fb = np.floor(a), np.floor(b)
    ia, ib = fa.astype(np.int64), fb.astype(np.int64)
    ta, tb = (a - fa).astype(np.float32), (b - fb).astype(np.float32)
    ta = ta * ta * (3 - 2 * ta)
    tb = tb * tb * (3 - 2 * tb)
    n00 = _hash01(ia, ib, seed)
    n10 = _hash01(ia + 1, ib, seed)
    n01 = _hash01(ia, ib + 1, seed)
    n11 = _hash01(ia + 1, ib + 1, seed)
    return (n00 + (n10 - n00) * ta) * (1 - tb) + (n01 + (n11 - n01) * ta) * tb - 0.5


def _band(freq: float, footprint: np.ndarray) -> np.ndarray:
    """Attenuation of a pattern of `freq` cycles/m seen with `footprint` m/pixel (≈0.37 at Nyquist)."""
    x = freq * footprint
    return np.exp(-4.0 * x * x).astype(np.float32)


def _fbm(a, b, footprint, seed: int, base_freq: float, octaves: int) -> np.ndarray:
    """Band-limited fractal noise, roughly in [−0.5, 0.5]."""
    out = np.zeros(a.shape, np.float32)
    amp, freq, total = 1.0, base_freq, 0.0
    for o in range(octaves):
        w = _band(freq, footprint)
        out += amp * w * _value_noise(a * freq, b * freq, seed + 7919 * o)
        total += amp
        amp *= 0.75  # slow decay: detail down to the pixel scale, for photometric matching
        freq *= 2.0
    return out / np.float32(total * 0.5)


def _soft_pulse(x: np.ndarray, period: float, duty: float, footprint: np.ndarray) -> np.ndarray:
    """Periodic 0/1 pattern (1 on a `duty` fraction of each period) with edges about one pixel
    wide, fading to its mean `duty` where the period spans under a few pixels."""
    phase = np.mod(x / period, 1.0)
    edge = np.maximum(footprint / period, 1e-4)
    inside = np.clip((duty / 2 - np.abs(phase - 0.5)) / edge + 0.5, 0.0, 1.0)
    fade = _band(1.0 / period, footprint * 0.5)
    return (duty + (inside - duty) * fade).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# The scene

# Material kinds.
_FACADE, _WALL, _CAR, _POLE = 0, 1, 2, 3


@dataclass
class _Scene:
    road_amp: np.ndarray  # (2,) lateral amplitude of the road centre line (m)
    road_wavelength: np.ndarray  # (2,) (m)
    road_phase: np.ndarray  # (2,)
    ground_seed: int
    lo: np.ndarray  # (M, 3) static boxes
    hi: np.ndarray
    mat: np.ndarray  # (M,) material index
    mover_size: np.ndarray  # (Q, 3) moving cars: size, lane offset, z at t=0, speed
    mover_lane: np.ndarray
    mover_z0: np.ndarray
    mover_speed: np.ndarray
    mover_mat: np.ndarray
    mat_kind: np.ndarray  # (Mt,)
    mat_colour: np.ndarray  # (Mt, 3)
    mat_seed: np.ndarray  # (Mt,)
    mat_period: np.ndarray  # (Mt, 2) window grid (m): along the facade, floor height
    cam_speed: float
    cam_yaw_wobble: Tuple[float, float]
    cam_pitch_wobble: Tuple[float, float]
    texture_grain: float = 0.0  # amplitude of the fine-grain texture (see `synthesize`)

    def centre(self, z: np.ndarray) -> np.ndarray:
        """Lateral position x of the road centre line at depth z (world)."""
        k = 2 * np.pi / self.road_wavelength
        return (self.road_amp * np.sin(np.multiply.outer(z, k) + self.road_phase)).sum(-1)

    def centre_slope(self, z: float) -> float:
        k = 2 * np.pi / self.road_wavelength
        return float((self.road_amp * k * np.cos(z * k + self.road_phase)).sum())

    def boxes_at(self, time_s: float) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All boxes (static and moving) at `time_s`."""
        z = self.mover_z0 + self.mover_speed * time_s
        x = self.centre(z) + self.mover_lane
        centre = np.stack([x, -self.mover_size[:, 1] / 2 - 0.25, z], axis=1)  # 0.25 m ground clearance
        lo = centre - self.mover_size / 2
        hi = centre + self.mover_size / 2
        return (
            np.concatenate([self.lo, lo]),
            np.concatenate([self.hi, hi]),
            np.concatenate([self.mat, self.mover_mat]),
        )

    def camera_pose(self, frame: int) -> Tuple[np.ndarray, np.ndarray]:
        """``(R_w_c0 (3, 3), p_w_c0 (3,))`` of the rig at `frame`: ``X_w = R X_c0 + p``."""
        t = frame / FRAME_RATE_HZ
        z = self.cam_speed * t
        x = float(self.centre(np.array(z))) + LANE_OFFSET_M
        yaw = math.atan(self.centre_slope(z)) + self.cam_yaw_wobble[0] * math.sin(self.cam_yaw_wobble[1] * t)
        pitch = self.cam_pitch_wobble[0] * math.sin(self.cam_pitch_wobble[1] * t)
        R = _rot_y(yaw) @ _rot_x(pitch)
        return R, np.array([x, -CAMERA_HEIGHT_M, z])


def _make_scene(rng: np.random.Generator, length_m: float) -> _Scene:
    mats_kind: List[int] = []
    mats_colour: List[np.ndarray] = []
    mats_period: List[Tuple[float, float]] = []

    def material(kind: int, colour, period=(3.0, 3.0)) -> int:
        mats_kind.append(kind)
        mats_colour.append(np.asarray(colour, np.float32))
        mats_period.append(period)
        return len(mats_kind) - 1

    amp = rng.uniform(1.5, 4.0, size=2)
    wavelength = rng.uniform(150.0, 400.0, size=2)
    phase = rng.uniform(0, 2 * np.pi, size=2)
    k = 2 * np.pi / wavelength

    def centre(z):
        return float((amp * np.sin(z * k + phase)).sum())

    lo, hi, mat = [], [], []

    def box(x0, x1, y0, y1, z0, z1, m):
        lo.append((x0, y0, z0))
        hi.append((x1, y1, z1))
        mat.append(m)

    z_start, z_end = -30.0, length_m + 160.0
    for side in (-1.0, 1.0):
        # Front row: buildings (facades with windows) or walls, with gaps.
        z = z_start
        while z < z_end:
            length = rng.uniform(8.0, 28.0)
            setback = rng.uniform(2.0, 5.0)
            depth = rng.uniform(6.0, 14.0)
            if rng.uniform() < 0.75:
                colour = rng.uniform(0.25, 0.85, size=3)
                m = material(_FACADE, colour, (rng.uniform(2.0, 3.5), rng.uniform(2.8, 3.5)))
                height = rng.uniform(5.0, 22.0)
            else:
                m = material(_WALL, rng.uniform(0.3, 0.7, size=3) * np.array([1.0, 0.95, 0.85]))
                height = rng.uniform(1.5, 3.5)
            near = ROAD_HALF_WIDTH_M + setback
            xc = centre(z + length / 2)
            x_near, x_far = xc + side * near, xc + side * (near + depth)
            box(min(x_near, x_far), max(x_near, x_far), -height, 0.0, z, z + length, m)
            z += length + (rng.uniform(0.5, 8.0) if rng.uniform() < 0.5 else 0.0)
        # Back row: taller blocks that fill the gaps above and between the front row.
        z = z_start
        while z < z_end:
            length = rng.uniform(15.0, 40.0)
            near = ROAD_HALF_WIDTH_M + rng.uniform(18.0, 30.0)
            xc = centre(z + length / 2)
            m = material(_FACADE, rng.uniform(0.3, 0.8, size=3), (rng.uniform(2.0, 3.5), 3.2))
            x_near, x_far = xc + side * near, xc + side * (near + 15.0)
            box(min(x_near, x_far), max(x_near, x_far), -rng.uniform(12.0, 35.0), 0.0, z, z + length, m)
            z += length
        # Poles along the kerb.
        pole = material(_POLE, (0.45, 0.45, 0.48))
        for zp in np.arange(z_start + rng.uniform(0, 20), z_end, rng.uniform(18.0, 30.0)):
            xp = centre(zp) + side * (ROAD_HALF_WIDTH_M + 0.6)
            box(xp - 0.12, xp + 0.12, -rng.uniform(4.0, 6.0), 0.0, zp - 0.12, zp + 0.12, pole)
        # Parked cars on the shoulder.
        for zc in np.arange(z_start + rng.uniform(0, 15), z_end, rng.uniform(9.0, 25.0)):
            if rng.uniform() < 0.4:
                continue
            m = material(_CAR, rng.uniform(0.1, 0.95, size=3))
            xc = centre(zc) + side * (ROAD_HALF_WIDTH_M - 1.0)
            box(xc - 0.9, xc + 0.9, -rng.uniform(1.4, 1.7), -0.15, zc - 2.1, zc + 2.1, m)

    # Moving cars: oncoming (left lane, towards the camera) and ahead in the camera's lane
    # (faster than the camera, so never reached).
    cam_speed = float(rng.uniform(8.0, 12.0))
    sizes, lanes, z0s, speeds, mmat = [], [], [], [], []
    n_oncoming = int(rng.integers(2, 5))
    for _ in range(n_oncoming):
        sizes.append((1.8, rng.uniform(1.3, 1.6), rng.uniform(3.8, 4.6)))
        lanes.append(-LANE_OFFSET_M)
        speed = -rng.uniform(6.0, 12.0)
        z0s.append(rng.uniform(40.0, length_m + 120.0) + 0.5 * abs(speed) * length_m / cam_speed)
        speeds.append(speed)
        mmat.append(material(_CAR, rng.uniform(0.1, 0.95, size=3)))
    for i in range(int(rng.integers(1, 3))):
        sizes.append((1.8, rng.uniform(1.3, 1.6), rng.uniform(3.8, 4.6)))
        lanes.append(LANE_OFFSET_M)
        z0s.append(rng.uniform(15.0, 45.0) + 25.0 * i)
        speeds.append(cam_speed * rng.uniform(1.05, 1.2))
        mmat.append(material(_CAR, rng.uniform(0.1, 0.95, size=3)))

    n_mats = len(mats_kind)
    return _Scene(
        road_amp=amp,
        road_wavelength=wavelength,
        road_phase=phase,
        ground_seed=int(rng.integers(1, 2**20)),
        lo=np.asarray(lo, np.float64),
        hi=np.asarray(hi, np.float64),
        mat=np.asarray(mat, np.int64),
        mover_size=np.asarray(sizes, np.float64),
        mover_lane=np.asarray(lanes, np.float64),
        mover_z0=np.asarray(z0s, np.float64),
        mover_speed=np.asarray(speeds, np.float64),
        mover_mat=np.asarray(mmat, np.int64),
        mat_kind=np.asarray(mats_kind, np.int64),
        mat_colour=np.asarray(mats_colour, np.float32),
        mat_seed=rng.integers(1, 2**20, size=n_mats),
        mat_period=np.asarray(mats_period, np.float64),
        cam_speed=cam_speed,
        cam_yaw_wobble=(math.radians(rng.uniform(0.3, 1.0)), rng.uniform(0.3, 0.8)),
        cam_pitch_wobble=(math.radians(rng.uniform(0.1, 0.4)), rng.uniform(1.0, 2.0)),
    )


# ---------------------------------------------------------------------------------------------
# Ray casting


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


def _cast(origin: np.ndarray, dirs: np.ndarray, R_w_f: np.ndarray, lo: np.ndarray, hi: np.ndarray,
          mat: np.ndarray):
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


def _shade(scene: _Scene, points: np.ndarray, dirs: np.ndarray, t: np.ndarray, mat: np.ndarray,
           axis: np.ndarray, metres_per_px: np.ndarray) -> np.ndarray:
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
        lum = np.where(road, asphalt, tiles) + 0.4 * scene.texture_grain * _fbm(X, Z, g_fp, seed + 29, 1.5, 5)
        centre_line = np.clip((0.08 - np.abs(lateral)) / np.maximum(g_fp, 1e-3) + 0.5, 0, 1) * _soft_pulse(Z, 6.0, 0.5, g_fp)
        edge_line = np.clip((0.07 - np.abs(np.abs(lateral) - (ROAD_HALF_WIDTH_M - 0.3))) / np.maximum(g_fp, 1e-3) + 0.5, 0, 1)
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
        lum = 1.0 + 0.5 * noise + scene.texture_grain * _fbm(a + off, b + off, fpb, 131, 1.5, 5)
        c = base * lum[:, None]
        facade = (kind == _FACADE) & (axb != 1)
        if facade.any():
            per = scene.mat_period[mb[facade]]
            fa, fb, ff = a[facade], b[facade], fpb[facade]
            win = np.zeros(fa.shape, np.float32)
            for p_a in np.unique(per[:, 0]):
                sel = per[:, 0] == p_a
                win[sel] = _soft_pulse(fa[sel], p_a, 0.5, ff[sel]) * _soft_pulse(fb[sel], per[sel, 1][0], 0.45, ff[sel])
            win *= (fb > 1.0)  # no windows at street level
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
                a[wall] + 0.2 * (np.floor(b[wall] / 0.25) % 2), 0.5, 0.92, fpb[wall])
            c[wall] = c[wall] * (0.7 + 0.3 * bricks[:, None])
        col[boxes] = c
    rgb[surface] = np.clip(col * shade[:, None], 0, 1)
    return rgb


def _render_camera(scene: _Scene, K: np.ndarray, width: int, height: int, R_w_c: np.ndarray,
                   p_w_c: np.ndarray, boxes) -> Tuple[np.ndarray, np.ndarray]:
    """Image (uint8 (3, H, W)) and depth z (float32 (H, W), 0 = sky) of one camera."""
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
    return np.ascontiguousarray(img), depth


def _render_lidar(scene: _Scene, rig: SynthRig, R_w_c0: np.ndarray, p_w_c0: np.ndarray, boxes,
                  fov_deg: float, step_deg: float) -> np.ndarray:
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
    base = np.where(
        (m >= 0)[:, None], scene.mat_colour[np.maximum(m, 0)], np.float32(0.3)
    ) @ np.array([0.3, 0.6, 0.1], np.float32)
    speckle = _hash01(np.arange(t.size, dtype=np.int64), np.full(t.size, 3, np.int64), int(m.sum()) & 0xFFFF)
    refl = np.clip(0.1 + 0.6 * base + 0.2 * (speckle - 0.5), 0.0, 1.0)
    xyz = d_velo * t[:, None]
    return np.concatenate([xyz, refl[:, None]], axis=1).astype("<f4")


# ---------------------------------------------------------------------------------------------
# Files


def _fmt(values) -> str:
    return " ".join(f"{float(x):.6e}" for x in np.asarray(values).ravel())


def _calib_cam_to_cam_text(rig: SynthRig) -> str:
    lines = ["calib_time: 01-Jan-2000 00:00:00 (sfmdepth synth)", "corner_dist: 9.950000e-02"]
    size = (rig.width, rig.height)
    for cam in range(4):
        P = rig.P_rect(cam)
        t_cam = np.linalg.solve(rig.K, P[:, 3])
        lines += [
            f"S_0{cam}: {_fmt(size)}",
            f"K_0{cam}: {_fmt(rig.K)}",
            f"D_0{cam}: {_fmt(np.zeros(5))}",
            f"R_0{cam}: {_fmt(np.eye(3))}",
            f"T_0{cam}: {_fmt(t_cam)}",
            f"S_rect_0{cam}: {_fmt(size)}",
            f"R_rect_0{cam}: {_fmt(rig.R_rect_00)}",
            f"P_rect_0{cam}: {_fmt(P)}",
        ]
    return "\n".join(lines) + "\n"


def _calib_velo_to_cam_text(rig: SynthRig) -> str:
    return (
        "calib_time: 01-Jan-2000 00:00:00 (sfmdepth synth)\n"
        f"R: {_fmt(rig.R_velo_cam)}\n"
        f"T: {_fmt(rig.T_velo_cam)}\n"
        "delta_f: 0.000000e+00 0.000000e+00\n"
        "delta_c: 0.000000e+00 0.000000e+00\n"
    )


def _write_text(path: Path, text: str) -> None:
    write_atomic(path, lambda f: f.write(text.encode()))


def synthesize(
    out_dir,
    seed: int = 0,
    num_drives: int = 3,
    frames_per_drive: int = 100,
    width: int = 416,
    height: int = 128,
    stereo: bool = False,
    num_test_drives: int = 1,
    test_every: int = 5,
    date: str = "2000_01_01",
    lidar_fov_deg: float = 100.0,
    lidar_azimuth_step_deg: float = 0.2,
    overwrite: bool = False,
    progress: bool = False,
    texture_grain: float = 0.0,
) -> Path:
    """Render synthetic drives in the KITTI raw layout (see module docstring).

    Args:
        out_dir: output root (created; must be empty unless `overwrite`).
        seed: everything is a deterministic function of it.
        num_drives: number of drives (``<date>_drive_0001_sync`` …).
        frames_per_drive: frames per drive (≥ 3), at 10 Hz.
        width: image width (px).
        height: image height (px).
        stereo: also render camera 3 (image_03, depth_03, ``r`` train lines).
        num_test_drives: how many of the last drives form the test split (0 … num_drives).
        test_every: test lines every this many frames.
        date: the date folder name, ``YYYY_MM_DD``.
        lidar_fov_deg: horizontal field of the saved scan, centred forward (360 for all).
        lidar_azimuth_step_deg: azimuth spacing of the LiDAR samples.
        overwrite: allow a non-empty out_dir (files are replaced).
        progress: print one line per drive to stderr.

    Returns:
        The output root.

    Raises:
        ValueError: bad argument values, or a non-empty out_dir without `overwrite`.
    """
    out = Path(out_dir)
    if frames_per_drive < 3:
        raise ValueError(f"frames_per_drive must be ≥ 3 (a triplet), got {frames_per_drive}")
    if num_drives < 1:
        raise ValueError(f"num_drives must be ≥ 1, got {num_drives}")
    if not 0 <= num_test_drives <= num_drives:
        raise ValueError(f"num_test_drives must be in [0, {num_drives}], got {num_test_drives}")
    if width < 8 or height < 8:
        raise ValueError(f"image size must be at least 8×8, got {width}×{height}")
    if test_every < 1:
        raise ValueError(f"test_every must be ≥ 1, got {test_every}")
    if not (0 < lidar_fov_deg <= 360 and lidar_azimuth_step_deg > 0):
        raise ValueError(f"bad LiDAR sampling: fov {lidar_fov_deg}°, step {lidar_azimuth_step_deg}°")
    parts = date.split("_")
    if len(parts) != 3 or not all(p.isdigit() for p in parts):
        raise ValueError(f"date must look like YYYY_MM_DD, got {date!r}")
    if seed < 0:
        raise ValueError(f"seed must be ≥ 0, got {seed}")
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise ValueError(f"output folder {out} is not empty (pass overwrite=True / --overwrite)")
    out.mkdir(parents=True, exist_ok=True)
    rig = rig_calibration(width, height)
    _write_text(out / date / "calib_cam_to_cam.txt", _calib_cam_to_cam_text(rig))
    _write_text(out / date / "calib_velo_to_cam.txt", _calib_velo_to_cam_text(rig))
    train_lines: List[str] = []
    test_lines: List[str] = []
    cams = (2, 3) if stereo else (2,)
    for d in range(num_drives):
        started = time.perf_counter()
        drive = f"{date}/{date}_drive_{d + 1:04d}_sync"
        folder = out / drive
        scene = _make_scene(np.random.default_rng([seed, d]), length_m=12.0 * frames_per_drive / FRAME_RATE_HZ)
        scene.texture_grain = float(texture_grain)
        poses = []
        for f in range(frames_per_drive):
            R, p = scene.camera_pose(f)
            boxes = scene.boxes_at(f / FRAME_RATE_HZ)
            for cam in cams:
                t_cam = T_C0_C2 if cam == 2 else T_C0_C3
                centre = p - R @ t_cam  # X_c = X_c0 + t_cam  ⇒  camera centre at X_c0 = −t_cam
                img, depth = _render_camera(scene, rig.K, width, height, R, centre, boxes)
                save_png_atomic(folder / f"image_0{cam}" / "data" / f"{f:010d}.png", img)
                save_npy_atomic(folder / f"depth_0{cam}" / "data" / f"{f:010d}.npy", depth)
                if cam == 2:
                    poses.append(np.hstack([R, centre[:, None]]).ravel())
            scan = _render_lidar(scene, rig, R, p, boxes, lidar_fov_deg, lidar_azimuth_step_deg)
            write_atomic(folder / "velodyne_points" / "data" / f"{f:010d}.bin", lambda fh: fh.write(scan.tobytes()))
        _write_text(folder / "poses_02.txt", "".join(_fmt(row) + "\n" for row in poses))
        inner = range(1, frames_per_drive - 1)
        is_test_drive = d >= num_drives - num_test_drives
        test_frames = [f for f in inner if f % test_every == 0] if is_test_drive else []
        test_lines += [f"{drive} {f:010d} l" for f in test_frames]
        if not is_test_drive or num_drives == 1:
            held_out = set(test_frames)
            for f in inner:
                if f not in held_out:
                    train_lines += [f"{drive} {f:010d} {'l' if cam == 2 else 'r'}" for cam in cams]
        if progress:
            n = frames_per_drive * len(cams)
            dt = time.perf_counter() - started
            print(f"synth: {drive}: {n} images in {dt:.1f} s ({n / dt:.1f} images/s)", file=sys.stderr)
    _write_text(out / "train_files.txt", "".join(line + "\n" for line in train_lines))
    _write_text(out / "test_files.txt", "".join(line + "\n" for line in test_lines))
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``sfmdepth synth``."""
    parser.add_argument("--out", required=True, type=Path, help="output root (KITTI raw layout)")
    parser.add_argument("--seed", type=int, default=0, help="random seed: same seed, same data set")
    parser.add_argument("--drives", type=int, default=3, help="number of drives")
    parser.add_argument("--frames", type=int, default=100, help="frames per drive (10 Hz)")
    parser.add_argument("--width", type=int, default=416, help="image width in pixels")
    parser.add_argument("--height", type=int, default=128, help="image height in pixels")
    parser.add_argument("--stereo", action="store_true", help="also render the right camera (image_03)")
    parser.add_argument("--test-drives", type=int, default=1, help="how many of the last drives are test drives")
    parser.add_argument("--test-every", type=int, default=5, help="a test line every N frames")
    parser.add_argument("--date", default="2000_01_01", help="date folder name YYYY_MM_DD")
    parser.add_argument("--lidar-fov", type=float, default=100.0, help="horizontal LiDAR field saved (degrees)")
    parser.add_argument("--lidar-step", type=float, default=0.2, help="LiDAR azimuth step (degrees)")
    parser.add_argument("--overwrite", action="store_true", help="write into a non-empty folder")


def run(args: argparse.Namespace) -> int:
    """Run ``sfmdepth synth`` with parsed `args`; returns the exit code."""
    started = time.perf_counter()
    try:
        out = synthesize(
            args.out,
            seed=args.seed,
            num_drives=args.drives,
            frames_per_drive=args.frames,
            width=args.width,
            height=args.height,
            stereo=args.stereo,
            num_test_drives=args.test_drives,
            test_every=args.test_every,
            date=args.date,
            lidar_fov_deg=args.lidar_fov,
            lidar_azimuth_step_deg=args.lidar_step,
            overwrite=args.overwrite,
            progress=True,
        )
    except (ValueError, OSError) as exc:
        print(f"sfmdepth synth: error: {exc}", file=sys.stderr)
        return 2
    n = args.drives * args.frames * (2 if args.stereo else 1)
    dt = time.perf_counter() - started
    print(f"synth: wrote {n} images of {args.width}x{args.height} to {out} in {dt:.1f} s ({n / dt:.1f} images/s)")
    return 0


if __name__ == "__main__":  # pragma: no cover - convenience
    _parser = argparse.ArgumentParser(prog="python -m sfmdepth.data.synth", description=__doc__.splitlines()[0])
    add_arguments(_parser)
    raise SystemExit(run(_parser.parse_args()))
