"""sfmdepth.geometry.ground: the camera height from a depth map's road plane, and a clip's scale.

The truth is independent of the finder: the synthetic world's rendered depth (its camera is
``rig.CAMERA_HEIGHT_M`` above the plane y = 0, its poses in ``poses_02.txt``), and road planes
written out here from the pinhole formula."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sfmdepth.data.synth import CAMERA_HEIGHT_M, synthesize
from sfmdepth.geometry import ground
from sfmdepth.geometry.ground import GroundNotFoundError, camera_height, clip_scale

# KITTI 2011_09_26 P_rect_02 at 1242x375 (the real camera; its rows exceed WORK_ROWS_PX, so the
# finder subsamples).
K_KITTI = np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.854], [0.0, 0.0, 1.0]])

#: The true depth of a flat road is an exact plane, so the only error left is float32 rounding
#: (the depth is stored in float32 and warpcore back-projects in float32: ~1e-7 relative, a few
#: µm at 40 m); measured 4e-5 cm. A bound of 0.01 cm (0.1 mm) still fails for any real fault: a
#: K off by one working pixel moves the height by millimetres, a normal off by 0.1° by centimetres.
TRUE_DEPTH_BOUND_CM = 0.01


@pytest.fixture(scope="module")
def synth_drive(tmp_path_factory):
    """One synthetic drive of 3 frames at 208x64 (0.4 s): its depth maps, K and true poses."""
    from sfmdepth.data.footage import intrinsics_for

    root = synthesize(
        tmp_path_factory.mktemp("ground") / "kitti", seed=1, num_drives=1, frames_per_drive=3, width=208, height=64
    )
    drive = next(root.glob("*/*_sync"))
    depths = [np.load(p) for p in sorted((drive / "depth_02" / "data").glob("*.npy"))]
    K = intrinsics_for(drive.parent / "calib_cam_to_cam.txt", (208, 64), camera=2)
    T_world_cam = np.loadtxt(drive / "poses_02.txt").reshape(-1, 3, 4)
    return depths, K, T_world_cam


def road_depth(K: np.ndarray, size_wh: tuple[int, int], height_m: float, pitch_deg: float = 0.0) -> np.ndarray:
    """Depth of a flat road ``height_m`` below a camera pitched down by ``pitch_deg``; 0 = sky.

    A ray ``r = K⁻¹ (u, v, 1)`` meets the plane ``n · X = −height`` (n the road's up normal in the
    camera frame) at ``X = z r`` with ``z = −height / (n · r)`` where ``n · r < 0``."""
    w, h = size_wh
    a = math.radians(pitch_deg)
    # Pitching the camera down by a turns the world's up (0, −1, 0) towards the camera's −z.
    n = np.array([0.0, -math.cos(a), -math.sin(a)])
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.linalg.inv(K) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    nr = n @ rays
    z = np.where(nr < -1e-9, -height_m / np.where(nr < -1e-9, nr, -1.0), 0.0)
    return z.reshape(h, w).astype(np.float32)


def test_true_synthetic_depth_gives_the_rigs_height_and_the_road_normal(synth_drive):
    depths, K, T_world_cam = synth_drive
    for i, depth in enumerate(depths):
        fit = camera_height(depth, K)
        assert fit.found and fit.reason == "", fit
        assert abs(fit.height - CAMERA_HEIGHT_M) * 100 < TRUE_DEPTH_BOUND_CM, (i, fit.height)
        # The road's normal is the world's up (0, −1, 0) seen from the camera: R_world_camᵀ (0, −1, 0).
        # The rig's pitch wobble (0.1–0.4°) makes it differ from the camera's own up.
        normal_true = T_world_cam[i, :, :3].T @ np.array([0.0, -1.0, 0.0])
        # Measured 2e-6° (float32 points); as a sine, which keeps its precision near 0° (acos does not).
        angle = math.degrees(math.asin(min(1.0, float(np.linalg.norm(np.cross(fit.normal_cam, normal_true))))))
        assert angle < 1e-4, (i, angle)
        # The road fills well over half of the lower image in this street (buildings at its sides).
        assert 0.4 < fit.ground_share <= 1.0 and fit.ground_pixels >= ground.MIN_GROUND_PIXELS


def test_height_scales_with_the_depth(synth_drive):
    # Depth up to scale: depth × c must give height × c, the same plane normal and (up to float32
    # rounding at a rare edge pixel) the same ground pixels: the thresholds are angles and shares.
    depths, K, _ = synth_drive
    ref = camera_height(depths[1], K)
    for factor in (0.037, 3.7, 250.0):
        fit = camera_height(depths[1] * np.float32(factor), K)
        assert fit.found
        assert fit.height == pytest.approx(factor * ref.height, rel=1e-5)
        np.testing.assert_allclose(fit.normal_cam, ref.normal_cam, atol=1e-6)
        assert abs(fit.ground_pixels - ref.ground_pixels) <= 0.01 * ref.ground_pixels


def test_full_size_kitti_frame_is_subsampled_and_a_pitched_camera_is_measured():
    # 375 rows > WORK_ROWS_PX: every 3rd pixel with K / 3. A camera pitched down by 3° (within the
    # 11° cone) still finds the plane: height exact, the normal 3° from the camera's up.
    for pitch in (0.0, 3.0):
        fit = camera_height(road_depth(K_KITTI, (1242, 375), 1.65, pitch), K_KITTI)
        assert fit.step_px == 3
        assert fit.found, fit.reason
        assert abs(fit.height - 1.65) * 100 < TRUE_DEPTH_BOUND_CM
        assert fit.tilt_deg == pytest.approx(pitch, abs=1e-3)


def test_a_frame_without_ground_is_not_found_and_says_why(synth_drive):
    _, K, _ = synth_drive
    # A fronto-parallel wall at constant depth: every normal points at the camera (−z), 90° from up.
    wall = camera_height(np.full((64, 208), 7.5, np.float32), K)
    assert not wall.found and wall.reason == "no ground pixels" and wall.ground_pixels == 0
    assert math.isnan(wall.height)
    # No depth at all in the lower image (0 = no depth, e.g. sky).
    empty = camera_height(np.zeros((64, 208), np.float32), K)
    assert not empty.found and "no valid depth" in empty.reason
    # A road tilted 25° (the camera pitched down hard): the plane is outside the 11° cone.
    steep = camera_height(road_depth(K, (208, 64), 1.65, 25.0), K)
    assert not steep.found
    # A wall with a small corner of road: ground pixels exist but too few to trust.
    corner = np.full((64, 208), 7.5, np.float32)
    road = road_depth(K, (208, 64), 1.65)
    corner[-8:, :24] = road[-8:, :24]
    fit = camera_height(corner, K)
    assert 0 < fit.ground_pixels and fit.ground_share < ground.MIN_GROUND_SHARE
    assert not fit.found and "too little ground" in fit.reason


def test_bad_input_is_a_named_value_error(synth_drive):
    depths, K, _ = synth_drive
    d = depths[0].copy()
    d[40, 10] = np.nan
    with pytest.raises(ValueError, match="non-finite.*row 40, column 10"):
        camera_height(d, K)
    d[40, 10] = -2.0
    with pytest.raises(ValueError, match="negative.*-2"):
        camera_height(d, K)
    with pytest.raises(ValueError, match=r"depth must have shape \(\*, \*\)"):
        camera_height(depths[0][None], K)
    with pytest.raises(ValueError, match=r"K must have shape \(3, 3\)"):
        camera_height(depths[0], K[:2])
    bad_K = K.copy()
    bad_K[0, 0] = -1.0
    with pytest.raises(ValueError, match="fx, fy > 0"):
        camera_height(depths[0], bad_K)
    with pytest.raises(ValueError, match="floating-point"):
        camera_height(depths[0].astype(np.int32), K)
    with pytest.raises(ValueError, match="too small"):
        camera_height(np.ones((3, 3), np.float32), K)


def test_clip_scale_is_the_median_of_the_frames_scales_with_its_spread():
    # Heights 1, 2, 4 (depth units) at 1.65 m give scales 1.65, 0.825, 0.4125 m per unit: median
    # 0.825; numpy's linear quartiles of the three are 0.61875 and 1.2375, so the half-IQR over the
    # median is (1.2375 − 0.61875) / 2 / 0.825 = 0.375. Frame c had no ground: named, not used.
    clip = clip_scale({"a": 1.0, "b": 2.0, "c": None, "d": 4.0}, 1.65)
    assert clip.scale == pytest.approx(0.825)
    assert clip.scales == pytest.approx({"a": 1.65, "b": 0.825, "d": 0.4125})
    assert clip.spread == pytest.approx(0.375)
    assert (clip.scale_min, clip.scale_max) == pytest.approx((0.4125, 1.65))
    assert clip.frames_used == ["a", "b", "d"] and clip.frames_not_found == ["c"]
    one = clip_scale({"x": 0.5}, 1.65)
    assert one.scale == pytest.approx(3.3) and one.spread == 0.0


def test_clip_scale_refuses_bad_heights_and_a_clip_without_ground():
    with pytest.raises(GroundNotFoundError, match="none of the 2 frames.*f0, f1"):
        clip_scale({"f0": None, "f1": None}, 1.65)
    assert issubclass(GroundNotFoundError, ValueError)
    for h_m in (0.0, -1.65, math.nan, math.inf):
        with pytest.raises(ValueError, match="camera height"):
            clip_scale({"f0": 1.0}, h_m)
    with pytest.raises(ValueError, match="'f1' has height -1"):
        clip_scale({"f0": 1.0, "f1": -1.0}, 1.65)
    with pytest.raises(ValueError, match="no frames"):
        clip_scale({}, 1.65)


# --------------------------------------------------------------------------------- the ground bound
def test_ground_depth_is_the_road_along_every_ray_below_the_horizon_and_inf_above():
    # The plane found in an exact road of a pitched camera gives back that road's depth on every
    # pixel below the horizon (the independent pinhole formula of road_depth; float32 depth:
    # 1e-5 relative), and +inf at and above it, where road_depth has 0 (no road).
    for pitch in (0.0, 3.0):
        road = road_depth(K_KITTI, (1242, 375), 1.65, pitch)
        fit = camera_height(road, K_KITTI)
        z_g = ground.ground_depth(fit, K_KITTI, road.shape)
        below = road > 0
        np.testing.assert_allclose(z_g[below], road[below], rtol=1e-5)
        assert np.isinf(z_g[~below]).all() and below.mean() > 0.4
    with pytest.raises(ValueError, match="not found.*no ground pixels"):
        ground.ground_depth(camera_height(np.full((64, 208), 7.5, np.float32), K_KITTI), K_KITTI, (64, 208))


def test_the_bound_puts_a_car_pushed_to_infinity_back_onto_the_road(synth_drive):
    depths, K, _ = synth_drive
    true = depths[1]
    # The rendered world obeys the bound: its road is the plane, and whatever stands on the road is
    # nearer than the road behind it. So the bound leaves it as it is (the road's own pixels to
    # float32 rounding of the plane fit, 1e-5), and no pixel is reported far beyond.
    kept, fit, share = ground.bound_by_ground(true, K)
    assert fit.found and share == 0.0
    np.testing.assert_allclose(kept, true, rtol=1e-5)
    # The failure of a self-supervised net: a car ahead in the lower centre put 100x too far. The
    # bound brings each of its pixels to the road along its ray (road_depth at the rig's height:
    # the synthetic road is y = 0, CAMERA_HEIGHT_M below the camera; the rig's pitch wobble of
    # 0.1–0.4° moves the far rows, so 1 % there), and touches nothing else.
    hole = true.copy()
    rows, cols = slice(44, 56), slice(90, 118)
    hole[rows, cols] *= 100.0
    bounded, fit_h, share = ground.bound_by_ground(hole, K)
    assert fit_h.found
    road = road_depth(K, (208, 64), CAMERA_HEIGHT_M)
    np.testing.assert_allclose(bounded[rows, cols], road[rows, cols], rtol=0.01)
    outside = np.ones_like(true, bool)
    outside[rows, cols] = False
    np.testing.assert_allclose(bounded[outside], true[outside], rtol=1e-4)
    # The share is of the valid pixels (depth > 0): the box's 12 x 28 pixels, all far beyond.
    assert share == pytest.approx(12 * 28 / int((true > 0).sum()))
    # Scale-free: the depth times c gives the bounded depth times c.
    bounded_c, _, share_c = ground.bound_by_ground(hole * 3.0, K)
    np.testing.assert_allclose(bounded_c, bounded * 3.0, rtol=1e-5)
    assert share_c == share


def test_the_bound_leaves_a_frame_without_ground_as_it_is():
    wall = np.full((64, 208), 7.5, np.float32)
    bounded, fit, share = ground.bound_by_ground(wall, K_KITTI)
    assert not fit.found and fit.reason == "no ground pixels" and share == 0.0
    np.testing.assert_array_equal(bounded, wall)
    with pytest.raises(ValueError, match="non-finite"):
        ground.bound_by_ground(np.full((64, 208), np.nan, np.float32), K_KITTI)


def test_a_frame_without_ground_takes_the_nearest_frames_plane():
    # Frames in clip order; b and e see no road. b's nearest found frames are a and c (both one
    # away): the earlier, a. e's nearest is d. Unrelated images keep their own planes only.
    road = road_depth(K_KITTI, (1242, 375), 1.65)
    wall = np.full((375, 1242), 7.5, np.float32)
    fits = {n: camera_height(road if n in "acd" else wall, K_KITTI) for n in "abcde"}
    assert ground.nearest_found(fits) == {"a": "a", "b": "a", "c": "c", "d": "d", "e": "d"}
    assert ground.own_planes(fits) == {"a": "a", "b": None, "c": "c", "d": "d", "e": None}
    none = {n: fits["b"] for n in "xy"}
    assert ground.nearest_found(none) == {"x": None, "y": None}
    record = ground.bound_record(fits, ground.nearest_found(fits), {"a": 0.1, "b": 0.25})
    assert record["frames_without_ground"] == {"b": "no ground pixels", "e": "no ground pixels"}
    assert record["plane_from"] == {"b": "a", "e": "d"} and record["frames_not_bounded"] == []


def _poses(R_world_cam: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Camera-to-world ``(N, 4, 4)`` poses: one rotation per frame (or one for all) and centres."""
    traj = np.tile(np.eye(4), (len(centres), 1, 1))
    traj[:, :3, :3] = R_world_cam
    traj[:, :3, 3] = centres
    return traj


def _rot_x(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


def _rot_y(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def test_travel_direction_of_a_straight_drive_and_of_a_curve_is_the_heading_in_the_camera_frame():
    # A camera mounted pitched by 2° and yawed by 1° on a car: whatever the path, the car moves
    # along its own heading, which the camera sees as R_car_cam^T (0, 0, 1).
    mount = _rot_y(1.0) @ _rot_x(2.0)  # R_car_cam
    want = mount.T @ np.array([0.0, 0.0, 1.0])
    straight = _poses(mount, np.outer(np.arange(12), [0.0, 0.0, 1.3]))
    # A circle of radius 40 at 2° of heading per frame: the chord from k−1 to k+1 is parallel to
    # the tangent at k (the arc is symmetric about k), so every frame gives the heading exactly.
    yaw = np.radians(2.0 * np.arange(12))
    centres = np.stack([40 * (1 - np.cos(yaw)), np.zeros(12), 40 * np.sin(yaw)], 1)
    curve = _poses(np.stack([_rot_y(math.degrees(y)) @ mount for y in yaw]), centres)
    for traj in (straight, curve):
        travel = ground.travel_direction(traj)
        assert travel.reason == "" and travel.frames_moving == 10
        np.testing.assert_allclose(travel.direction_cam, want, atol=1e-12)
        # The heading's angle to the camera's x–z plane: asin(|t_y|) = asin(sin 2° cos 1°), just under 2°.
        horizontal = math.degrees(math.asin(math.sin(math.radians(2.0)) * math.cos(math.radians(1.0))))
        assert travel.spread_deg < 1e-6 and travel.from_horizontal_deg == pytest.approx(horizontal, abs=1e-9)
    # Scale-free: a trajectory up to scale has the same direction.
    scaled = straight.copy()
    scaled[:, :3, 3] *= 0.013
    np.testing.assert_allclose(ground.travel_direction(scaled).direction_cam, want, atol=1e-12)


def test_travel_direction_leaves_out_standing_frames_and_refuses_what_is_no_drive():
    forward = np.array([0.0, 0.0, 1.0])
    # Stop-and-go: 18 frames, 6 standing in the middle. Of the 16 inner frames' displacements
    # across them, 4 are 0 (under 0.3 × the median, 2: left out), 2 are half a step at the ends
    # of the stop (kept) and 10 a full step: 12 count, all along the heading.
    z = np.concatenate([np.arange(6), np.full(6, 6.0), 6 + np.arange(1, 7)])
    travel = ground.travel_direction(_poses(np.eye(3), np.outer(z, forward)))
    assert travel.reason == "" and travel.frames_moving == 12
    np.testing.assert_allclose(travel.direction_cam, forward, atol=1e-12)
    # A camera that stands: nothing moves.
    standing = ground.travel_direction(_poses(np.eye(3), np.zeros((8, 3))))
    assert standing.direction_cam is None and "0 frame(s) move (at least 3 needed)" in standing.reason
    # A camera lowered along its own y axis (down): no road plane within 10° of level holds that.
    down = ground.travel_direction(_poses(np.eye(3), np.outer(np.arange(8), [0.0, 1.0, 0.2])))
    assert down.direction_cam is None and "from the camera's horizontal plane" in down.reason
    assert down.from_horizontal_deg == pytest.approx(math.degrees(math.atan2(1.0, 0.2)), abs=1e-9)
    # A camera carried around: directions all over the place.
    rng = np.random.default_rng(0)
    walk = ground.travel_direction(_poses(np.eye(3), np.cumsum(rng.normal(size=(30, 3)), axis=0)))
    assert walk.direction_cam is None and "spread by" in walk.reason and walk.spread_deg > 10
    assert walk.to_dict()["used"] is False and walk.to_dict()["direction_cam"] is None
    for bad in (np.zeros((2, 4, 4)), np.zeros((5, 3, 4)), np.full((5, 4, 4), np.nan)):
        with pytest.raises(ValueError, match=r"travel_direction: a trajectory must be \(N >= 3, 4, 4\)"):
            ground.travel_direction(bad)


def test_the_travel_in_the_road_plane_leaves_an_exact_road_exact_and_levels_a_tilted_normal():
    # A camera pitched down by 3° over a flat road travels along the road: t = (0, −sin 3°, cos 3°)
    # is perpendicular to the road's normal (0, −cos 3°, −sin 3°), so the constraint changes
    # nothing: the height stays exact and the normal 3° from the camera's up.
    a = math.radians(3.0)
    depth = road_depth(K_KITTI, (1242, 375), 1.65, 3.0)
    free = camera_height(depth, K_KITTI)
    held = camera_height(depth, K_KITTI, travel_cam=np.array([0.0, -math.sin(a), math.cos(a)]))
    assert held.found and held.travel_in_plane and not free.travel_in_plane
    assert abs(held.height - 1.65) * 100 < TRUE_DEPTH_BOUND_CM
    np.testing.assert_allclose(held.normal_cam, free.normal_cam, atol=1e-9)
    # Told that it travels level, (0, 0, 1), the normal becomes the nearest one perpendicular to
    # it: the level up (0, −1, 0), and the height the median of the road points' −y. The road of a
    # 3°-pitched camera is not level in its frame, so that height is not 1.65 m: the travel is
    # trusted over the depth's own tilt (the pose net's direction is the better-measured one).
    level = camera_height(depth, K_KITTI, travel_cam=np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(level.normal_cam, [0.0, -1.0, 0.0], atol=1e-12)
    assert level.tilt_deg == pytest.approx(0.0, abs=1e-9) and level.to_dict()["travel_in_plane"] is True
    np.testing.assert_allclose(
        ground.perpendicular_to(free.normal_cam, np.array([0.0, 0.0, 1.0])),
        free.normal_cam * [1, 1, 0] / np.linalg.norm(free.normal_cam * [1, 1, 0]),
        atol=1e-12,
    )
    for bad in ([0.0, 0.0, 2.0], [0.0, 1.0], [np.nan, 0.0, 1.0]):
        with pytest.raises(ValueError, match="travel_cam must be a unit 3-vector"):
            camera_height(depth, K_KITTI, travel_cam=np.array(bad))
