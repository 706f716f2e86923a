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
    # Stop-and-go (`synthesize(stop_and_go=True)`): the ego speed follows `speed_factor` over a
    # drive of `duration_s`, and the movers flagged in `mover_follows` keep their gap to the
    # camera (traffic that moves with it); None / all False: constant speed, as before.
    duration_s: float = 0.0
    stop_and_go: bool = False
    mover_follows: np.ndarray | None = None

    def travel(self, time_s: float) -> float:
        """Distance (m) the camera has driven at `time_s` (`cam_speed` × the integral of
        :func:`stop_and_go_factor` with stop-and-go, else `cam_speed` × t)."""
        if not self.stop_and_go:
            return self.cam_speed * time_s
        return self.cam_speed * stop_and_go_travel_s(time_s, self.duration_s)

    def speed(self, time_s: float) -> float:
        """The camera's speed (m/s) at `time_s`."""
        if not self.stop_and_go:
            return self.cam_speed
        return self.cam_speed * stop_and_go_factor(time_s, self.duration_s)

    def mover_z(self, time_s: float) -> np.ndarray:
        """``(Q,)`` z of every mover at `time_s`: `z0 + speed·t`, or `z0 + travel(t)` for a follower."""
        z = self.mover_z0 + self.mover_speed * time_s
        if self.mover_follows is not None and self.mover_follows.any():
            z = np.where(self.mover_follows, self.mover_z0 + self.travel(time_s), z)
        return z

    def mover_vz(self, time_s: float) -> np.ndarray:
        """``(Q,)`` speed along the road (m/s) of every mover at `time_s`."""
        vz = self.mover_speed.astype(np.float64)
        if self.mover_follows is not None and self.mover_follows.any():
            vz = np.where(self.mover_follows, self.speed(time_s), vz)
        return vz

    def centre(self, z: np.ndarray) -> np.ndarray:
        """Lateral position x of the road centre line at depth z (world)."""
        k = 2 * np.pi / self.road_wavelength
        return (self.road_amp * np.sin(np.multiply.outer(z, k) + self.road_phase)).sum(-1)

    def centre_slope(self, z: float) -> float:
        k = 2 * np.pi / self.road_wavelength
        return float((self.road_amp * k * np.cos(z * k + self.road_phase)).sum())

    def boxes_at(self, time_s: float) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All boxes (static and moving) at `time_s`."""
        z = self.mover_z(time_s)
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
        z = self.travel(t)
        if self.stop_and_go:  # the wobble (steering, suspension) follows the driving, so it rests when the car does
            t = stop_and_go_travel_s(t, self.duration_s)
        x = float(self.centre(np.array(z))) + LANE_OFFSET_M
        yaw = math.atan(self.centre_slope(z)) + self.cam_yaw_wobble[0] * math.sin(self.cam_yaw_wobble[1] * t)
        pitch = self.cam_pitch_wobble[0] * math.sin(self.cam_pitch_wobble[1] * t)
        R = _rot_y(yaw) @ _rot_x(pitch)
        return R, np.array([x, -CAMERA_HEIGHT_M, z])


#: The stop-and-go profile, in fractions of the drive's duration: cruise, brake (a half-cosine
#: ramp to standstill), stand still, pull away (the same ramp up), cruise. A car that queues at
#: a light; the standstill is a third of the drive, as in the real clip where the camera barely
#: moves for the second half.
STOP_AND_GO_PHASES = (0.25, 0.15, 0.35, 0.15)


def stop_and_go_factor(time_s: float, duration_s: float) -> float:
    """The ego speed as a fraction of its cruise speed at `time_s` of a drive of `duration_s`
    (:data:`STOP_AND_GO_PHASES`): 1, a half-cosine ramp down to 0, 0, a ramp up to 1, 1."""
    cruise, brake, stand, pull = (f * duration_s for f in STOP_AND_GO_PHASES)
    t = float(time_s)
    if t < cruise:
        return 1.0
    if t < cruise + brake:
        return 0.5 * (1.0 + math.cos(math.pi * (t - cruise) / brake))
    if t < cruise + brake + stand:
        return 0.0
    if t < cruise + brake + stand + pull:
        return 0.5 * (1.0 - math.cos(math.pi * (t - cruise - brake - stand) / pull))
    return 1.0


def stop_and_go_travel_s(time_s: float, duration_s: float) -> float:
    """∫₀ᵗ :func:`stop_and_go_factor` dt in seconds (closed form: each half-cosine ramp of
    length L covers L/2), so that travel / cruise speed is exact at every frame."""
    cruise, brake, stand, pull = (f * duration_s for f in STOP_AND_GO_PHASES)
    t = float(time_s)
    if t <= cruise:
        return t
    done = cruise
    if t <= cruise + brake:
        u = t - cruise
        return done + 0.5 * u + brake / (2.0 * math.pi) * math.sin(math.pi * u / brake)
    done += 0.5 * brake
    if t <= cruise + brake + stand:
        return done
    if t <= cruise + brake + stand + pull:
        u = t - cruise - brake - stand
        return done + 0.5 * u - pull / (2.0 * math.pi) * math.sin(math.pi * u / pull)
    done += 0.5 * pull
    return done + (t - cruise - brake - stand - pull)


def _add_followers(scene: _Scene, rng: np.random.Generator) -> None:
    """Stop-and-go traffic that moves with the camera: a car ahead in its lane (6–10 m gap) and a
    truck beside it in the other lane (its rear 2–6 m ahead of the camera, 2.5 × 3.2 × 10 m), both
    keeping their gap (they brake, stand and pull away with the camera). The street becomes one
    way (the oncoming cars, which would drive through the truck, are removed) and the scene's cars
    ahead start 15 m further on (they are faster than the camera, so they never reach the car in
    front). Drawn from a generator of their own, so the street itself is the same world."""
    keep = scene.mover_speed > 0
    for name in ("mover_size", "mover_lane", "mover_z0", "mover_speed", "mover_mat"):
        setattr(scene, name, getattr(scene, name)[keep])
    scene.mover_z0 = scene.mover_z0 + 15.0
    size, lane, z0, mats = [], [], [], []
    for kind, lane_x, gap, dims in (
        ("car", LANE_OFFSET_M, rng.uniform(6.0, 10.0), (1.8, rng.uniform(1.3, 1.6), rng.uniform(3.8, 4.6))),
        ("truck", -LANE_OFFSET_M, rng.uniform(2.0, 6.0), (2.5, 3.2, 10.0)),
    ):
        size.append(dims)
        lane.append(lane_x)
        z0.append(gap + dims[2] / 2.0)  # the box centre; the gap is to its rear
        mats.append(len(scene.mat_kind) + len(mats))
    n = len(size)
    scene.mover_size = np.concatenate([scene.mover_size, np.asarray(size, np.float64)])
    scene.mover_lane = np.concatenate([scene.mover_lane, np.asarray(lane, np.float64)])
    scene.mover_z0 = np.concatenate([scene.mover_z0, np.asarray(z0, np.float64)])
    scene.mover_speed = np.concatenate([scene.mover_speed, np.full(n, scene.cam_speed)])
    scene.mover_mat = np.concatenate([scene.mover_mat, np.asarray(mats, np.int64)])
    follows = np.zeros(len(scene.mover_speed), bool)
    follows[-n:] = True
    scene.mover_follows = follows
    scene.mat_kind = np.concatenate([scene.mat_kind, np.full(n, _CAR, np.int64)])
    scene.mat_colour = np.concatenate([scene.mat_colour, rng.uniform(0.1, 0.95, size=(n, 3)).astype(np.float32)])
    scene.mat_seed = np.concatenate([scene.mat_seed, rng.integers(1, 2**20, size=n)])
    scene.mat_period = np.concatenate([scene.mat_period, np.full((n, 2), 3.0)])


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
