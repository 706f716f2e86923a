"""The street: road, buildings, walls, poles, parked and moving cars, and the camera's path."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import List, Tuple

import numpy as np

from .rig import CAMERA_HEIGHT_M, FRAME_RATE_HZ, _rot_x, _rot_y

ROAD_HALF_WIDTH_M = 5.5  # two 3.5 m lanes plus shoulders
LANE_OFFSET_M = 1.75  # the camera drives in the right lane
_SKY = -1  # material id of "no surface"
_GROUND = -2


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
