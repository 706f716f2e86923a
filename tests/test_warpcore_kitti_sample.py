"""warpcore on real KITTI data: project a LiDAR scan of drive 0013 with the official calibration.

Checks (specs/kitti-eval.md §4.1): the composed matrix ``M = P_rect_02 · R_rect_00 · Tv`` and its
sanity points (velo (10, 0, −1) → u = 614.753067, v = 249.235863, w = 9.719616, col 614, row 248;
(20, 2, −1.5) → col 538, row 232), warpcore's projection of the whole scan against ``M`` in
float64, the ~0.27 m LiDAR-to-camera offset behind the legacy ``vel_depth`` flag, and the
stereo geometry: a sparse depth map in camera 2 projected by warpcore into camera 3 reproduces
the direct ``P_rect_03`` projection of the same points.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import warpcore as wc

DRIVE = "2011_09_26/2011_09_26_drive_0013_sync"


def read_calib(path: Path) -> dict[str, np.ndarray]:
    """KITTI calibration text: ``key: floats``; non-numeric values (calib_time) are skipped."""
    out = {}
    for line in path.read_text().splitlines():
        key, _, value = line.partition(":")
        try:
            out[key] = np.array([float(x) for x in value.split()])
        except ValueError:
            continue
    return out


@pytest.fixture(scope="module")
def calib(kitti_sample):
    c2c = read_calib(kitti_sample / "2011_09_26" / "calib_cam_to_cam.txt")
    v2c = read_calib(kitti_sample / "2011_09_26" / "calib_velo_to_cam.txt")
    Tv = np.eye(4)
    Tv[:3, :3] = v2c["R"].reshape(3, 3)
    Tv[:3, 3] = v2c["T"]
    Rr = np.eye(4)
    Rr[:3, :3] = c2c["R_rect_00"].reshape(3, 3)
    P2 = c2c["P_rect_02"].reshape(3, 4)
    P3 = c2c["P_rect_03"].reshape(3, 4)
    width, height = (int(x) for x in c2c["S_rect_02"])
    return dict(Tv=Tv, Rr=Rr, P2=P2, P3=P3, width=width, height=height)


def cam_from_velo(P: np.ndarray, Rr: np.ndarray, Tv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``P = K [I | K⁻¹ p₄]``, so ``P · Rr · Tv = K · T_cam_velo`` with a rigid 4×4 ``T_cam_velo``."""
    K = P[:, :3]
    T_shift = np.eye(4)
    T_shift[:3, 3] = np.linalg.solve(K, P[:, 3])
    return K, T_shift @ Rr @ Tv


def warpcore_project_points(points_velo: np.ndarray, K: np.ndarray, T_cam_velo: np.ndarray):
    """Projects arbitrary 3-D points with ``warpcore.project``.

    warpcore projects pixels of a depth map, so each point becomes a 1×1 "image": pixel (0, 0)
    with depth 1 back-projects to ``X₀ = K⁻¹ (0, 0, 1)``, and the per-point rigid motion
    ``T_n = T_cam_velo · translate(p_n − X₀)`` carries it to ``T_cam_velo · p_n``. The batch of
    N samples shares one ``K``.
    """
    n = len(points_velo)
    X0 = np.linalg.solve(K, [0.0, 0.0, 1.0])
    T = np.repeat(T_cam_velo[None], n, axis=0)
    T[:, :3, 3] = (T_cam_velo[:3, :3] @ (points_velo - X0).T).T + T_cam_velo[:3, 3]
    depth = np.ones((n, 1, 1), np.float32)
    u, v, z = wc.project(depth, T.astype(np.float32), K.astype(np.float32))
    return u[:, 0, 0].astype(np.float64), v[:, 0, 0].astype(np.float64), z[:, 0, 0].astype(np.float64)


def test_composed_matrix_and_sanity_points_of_the_spec(calib):
    M = calib["P2"] @ calib["Rr"] @ calib["Tv"]
    M_spec = np.array(
        [
            [6.09695409e02, -7.21421597e02, -1.25125855e00, -1.23041806e02],
            [1.80384202e02, 7.64479802e00, -7.19651474e02, -1.01016688e02],
            [9.99945389e-01, 1.24365378e-04, 1.04513030e-02, -2.69386912e-01],
        ]
    )
    np.testing.assert_allclose(M, M_spec, rtol=1e-8, atol=1e-9)
    K, T_cam_velo = cam_from_velo(calib["P2"], calib["Rr"], calib["Tv"])
    pts = np.array([[10.0, 0.0, -1.0], [20.0, 2.0, -1.5]])
    u, v, z = warpcore_project_points(pts, K, T_cam_velo)
    # float32 inputs (pose translation, K) limit the agreement to ~1e-4 px.
    np.testing.assert_allclose([u[0], v[0], z[0]], [614.753067, 249.235863, 9.719616], atol=5e-4)
    # §4.1 step 7: col = round_half_even(u) − 1, row = round_half_even(v) − 1.
    assert (np.round(u) - 1).astype(int).tolist() == [614, 538]
    assert (np.round(v) - 1).astype(int).tolist() == [248, 232]


@pytest.fixture(scope="module")
def scan(kitti_sample, calib):
    pts = np.fromfile(kitti_sample / DRIVE / "velodyne_points" / "data" / "0000000000.bin", np.float32).reshape(-1, 4)
    pts = pts[pts[:, 0] >= 0, :3].astype(np.float64)  # §4.1 step 5: keep x_velo ≥ 0
    return pts


def test_whole_scan_projection_matches_the_calibration_matrix(scan, calib):
    K, T_cam_velo = cam_from_velo(calib["P2"], calib["Rr"], calib["Tv"])
    u, v, z = warpcore_project_points(scan, K, T_cam_velo)
    abw = calib["P2"] @ calib["Rr"] @ calib["Tv"] @ np.c_[scan, np.ones(len(scan))].T
    u_ref, v_ref = abw[0] / abw[2], abw[1] / abw[2]
    W, H = calib["width"], calib["height"]
    inside = (abw[2] > 1.0) & (u_ref >= 0) & (u_ref <= W - 1) & (v_ref >= 0) & (v_ref <= H - 1)
    np.testing.assert_allclose(z, abw[2], rtol=0, atol=2e-5 * np.abs(abw[2]).max())
    # In the image the float32 inputs (K, per-point translation) cost at most ~2e-4 px.
    np.testing.assert_allclose(u[inside], u_ref[inside], rtol=0, atol=5e-4)
    np.testing.assert_allclose(v[inside], v_ref[inside], rtol=0, atol=5e-4)
    # A 64-beam scan covers the lower part of the image with tens of thousands of points.
    assert 10_000 < inside.sum() < 40_000, inside.sum()
    assert v[inside].min() > 100, "no LiDAR returns near the top of the image (the sky)"
    # The legacy vel_depth flag stores x_velo instead of the camera depth: the cameras sit about
    # 0.27 m in front of the LiDAR (calib_velo_to_cam T_z = −0.2718), so x_velo − z ≈ 0.27 m.
    offset = np.median(scan[inside, 0] - z[inside])
    assert 0.26 < offset < 0.30, offset


def test_stereo_projection_of_a_sparse_depth_map_matches_p_rect_03(scan, calib):
    K2, T_c2_velo = cam_from_velo(calib["P2"], calib["Rr"], calib["Tv"])
    K3, T_c3_velo = cam_from_velo(calib["P3"], calib["Rr"], calib["Tv"])
    np.testing.assert_array_equal(K2, K3)  # rectified cameras share K
    W, H = calib["width"], calib["height"]
    u2, v2, z2 = warpcore_project_points(scan, K2, T_c2_velo)
    ok = (z2 > 1.0) & (u2 >= 0) & (u2 <= W - 1) & (v2 >= 0) & (v2 <= H - 1)
    col, row = np.round(u2[ok]).astype(int), np.round(v2[ok]).astype(int)
    # Sparse depth map in camera 2 (one point per pixel: keep the nearest, like the protocol).
    depth = np.zeros((H, W), np.float32)
    order = np.argsort(-z2[ok])
    depth[row[order], col[order]] = z2[ok][order]
    hit = depth[row, col] == z2[ok].astype(np.float32)
    T_c3_c2 = (T_c3_velo @ np.linalg.inv(T_c2_velo)).astype(np.float32)
    u3_map, v3_map, z3_map = wc.project(depth, T_c3_c2, K2.astype(np.float32))
    # Direct projection of the same points with P_rect_03.
    abw3 = calib["P3"] @ calib["Rr"] @ calib["Tv"] @ np.c_[scan[ok], np.ones(ok.sum())].T
    u3, v3 = abw3[0] / abw3[2], abw3[1] / abw3[2]
    # warpcore evaluates the point's depth at the pixel centre (col, row) instead of (u2, v2);
    # the rectified baseline is a pure x-translation to within 0.3 %, so the displacement
    # (u3 − u2, v3 − v2) depends on depth only (measured: within 2e-4 px).
    du_wc = u3_map[row, col][hit] - col[hit]
    dv_wc = v3_map[row, col][hit] - row[hit]
    assert hit.sum() > 10_000
    np.testing.assert_allclose(du_wc, (u3 - u2[ok])[hit], rtol=0, atol=1e-3)
    np.testing.assert_allclose(dv_wc, (v3 - v2[ok])[hit], rtol=0, atol=1e-3)
    # Disparity = fx · b / z, with the baseline b = (P2[0,3] − P3[0,3]) / fx = 0.5327 m of the
    # calibration (KITTI's nominal 0.54 m): −du · z / fx recovers it.
    baseline = np.median(-du_wc * z2[ok][hit] / K2[0, 0])
    b_calib = (calib["P2"][0, 3] - calib["P3"][0, 3]) / K2[0, 0]
    assert abs(baseline - b_calib) < 1e-3, (baseline, b_calib)
