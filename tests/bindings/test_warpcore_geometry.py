"""warpcore geometry (pose, back-projection, projection, inverse and forward warp) against
independent formulations written here: scipy rotations, numpy projection, torch ``grid_sample``
and a numpy scatter."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from scipy.spatial.transform import Rotation

import warpcore as wc

RNG = np.random.default_rng(20261213)


def small_K(h: int, w: int) -> np.ndarray:
    return np.array([[0.9 * w, 0.0, 0.47 * w], [0.0, 0.95 * w, 0.52 * h], [0.0, 0.0, 1.0]], np.float32)


def random_pose_vec(n: int, t_max: float = 0.3, r_max: float = 0.1) -> np.ndarray:
    v = RNG.uniform(-1, 1, (n, 6))
    v[:, :3] *= t_max
    v[:, 3:] *= r_max
    return v.astype(np.float32)


def np_project(depth, T, K, tau=None):
    """docs/design.md "Image formation" in float64 numpy: X = d K⁻¹ p, (1+tau)⊙X, R X + t, K X'."""
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    pix = np.stack([u, v, np.ones_like(u)]).reshape(3, -1)
    X = np.linalg.inv(K.astype(np.float64)) @ pix * depth.reshape(1, -1).astype(np.float64)
    if tau is not None:
        X = X * (1.0 + tau.reshape(3, -1).astype(np.float64))
    T = T.astype(np.float64)
    Xs = T[:3, :3] @ X + T[:3, 3:4]
    abz = K.astype(np.float64) @ Xs
    z = abz[2]
    return (abz[0] / z).reshape(h, w), (abz[1] / z).reshape(h, w), z.reshape(h, w)


def test_pose_vec_to_mat_matches_scipy_intrinsic_xyz_euler():
    # R = Rx(rx)·Ry(ry)·Rz(rz) is scipy's intrinsic "XYZ" convention: an independent implementation.
    vec = random_pose_vec(16, t_max=2.0, r_max=3.0)
    T = wc.pose_vec_to_mat(vec)
    assert T.shape == (16, 4, 4) and T.dtype == np.float32
    R_ref = Rotation.from_euler("XYZ", vec[:, 3:].astype(np.float64)).as_matrix()
    np.testing.assert_allclose(T[:, :3, :3], R_ref, atol=1e-6)
    np.testing.assert_array_equal(T[:, :3, 3], vec[:, :3])
    np.testing.assert_array_equal(T[:, 3], np.tile([0, 0, 0, 1], (16, 1)))
    # Leading dims are kept: (2, 8, 6) → (2, 8, 4, 4) with the same values.
    np.testing.assert_array_equal(wc.pose_vec_to_mat(vec.reshape(2, 8, 6)), T.reshape(2, 8, 4, 4))


def test_points_from_depth_is_depth_times_inverse_K_of_the_pixel_grid():
    h, w = 5, 7
    K = small_K(h, w)
    depth = RNG.uniform(0.5, 10, (h, w)).astype(np.float32)
    v, u = np.mgrid[0:h, 0:w]
    ref = np.linalg.inv(K.astype(np.float64)) @ np.stack([u, v, np.ones_like(u)]).reshape(3, -1) * depth.reshape(-1)
    got = wc.points_from_depth(depth, K)
    assert got.shape == (3, h, w)
    np.testing.assert_allclose(got.reshape(3, -1), ref, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("with_tau", [False, True])
def test_project_matches_numpy(with_tau):
    h, w = 6, 9
    K = small_K(h, w)
    depth = RNG.uniform(1, 20, (h, w)).astype(np.float32)
    T = wc.pose_vec_to_mat(random_pose_vec(1)[0])
    tau = RNG.uniform(-0.2, 0.2, (3, h, w)).astype(np.float32) if with_tau else None
    u, v, z = wc.project(depth, T, K, tau)
    ur, vr, zr = np_project(depth, T, K, tau)
    np.testing.assert_allclose(u, ur, rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(v, vr, rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(z, zr, rtol=1e-6, atol=1e-6)


def grid_sample_reference(img, u, v):
    """``grid_sample(bilinear, zeros, align_corners=True)`` in float64 at pixel coords (u, v)."""
    c, h, w = img.shape
    grid = np.stack([2 * u / (w - 1) - 1, 2 * v / (h - 1) - 1], axis=-1)[None]
    out = F.grid_sample(
        torch.from_numpy(img.astype(np.float64))[None],
        torch.from_numpy(grid),
        mode="bilinear",
        padding_mode="zeros",
        align_corners=True,
    )
    return out[0].numpy()


@pytest.mark.parametrize("with_tau", [False, True])
def test_inverse_warp_matches_grid_sample_align_corners_true(with_tau):
    c, h, w = 3, 12, 17
    K = small_K(h, w)
    img = RNG.uniform(0, 1, (c, h, w)).astype(np.float32)
    depth = RNG.uniform(2, 20, (h, w)).astype(np.float32)
    # Large enough motion that many points leave the image (zeros padding is exercised).
    T = wc.pose_vec_to_mat(random_pose_vec(1, t_max=1.0, r_max=0.1)[0])
    tau = RNG.uniform(-0.2, 0.2, (3, h, w)).astype(np.float32) if with_tau else None
    warped, valid = wc.inverse_warp(img, depth, T, K, tau)
    assert warped.shape == (c, h, w) and valid.shape == (h, w) and valid.dtype == np.bool_
    u, v, z = np_project(depth, T, K, tau)
    np.testing.assert_allclose(warped, grid_sample_reference(img, u, v), atol=1e-5)
    ref_valid = (z > wc.Z_MIN) & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    assert 0 < ref_valid.sum() < h * w, "the test should have both valid and invalid pixels"
    np.testing.assert_array_equal(valid, ref_valid)


def numpy_splat(img, u, v, z, z_temperature=None):
    """docs/design.md "Forward warp" as a numpy scatter (np.add.at), float64."""
    c, h, w = img.shape
    ok = (z > wc.Z_MIN) & np.isfinite(u) & np.isfinite(v)
    src = np.flatnonzero(ok)
    uu, vv, zz = u.reshape(-1)[src], v.reshape(-1)[src], z.reshape(-1)[src]
    g = np.ones_like(zz) if z_temperature is None else np.exp(-np.clip(zz / z_temperature, 0, 10))
    num = np.zeros((c, h * w))
    den = np.zeros(h * w)
    x0, y0 = np.floor(uu), np.floor(vv)
    for dy in (0, 1):
        for dx in (0, 1):
            x, y = x0 + dx, y0 + dy
            inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
            wt = np.exp(-((x - uu) ** 2 + (y - vv) ** 2) / 2) * g
            dst = (y * w + x)[inside].astype(np.int64)
            np.add.at(den, dst, wt[inside])
            for ch in range(c):
                np.add.at(num[ch], dst, (wt * img[ch].reshape(-1)[src])[inside])
    splat = np.where(den > 0, num / np.where(den > 0, den, 1), 0)
    return splat.reshape(c, h, w), den.reshape(h, w)


@pytest.mark.parametrize("with_tau,z_temperature", [(False, None), (True, None), (True, 4.0)])
def test_forward_warp_matches_a_numpy_scatter(with_tau, z_temperature):
    c, h, w = 3, 14, 19
    K = small_K(h, w)
    img = RNG.uniform(0, 1, (c, h, w)).astype(np.float32)
    depth = RNG.uniform(1, 8, (h, w)).astype(np.float32)
    T = wc.pose_vec_to_mat(random_pose_vec(1, t_max=0.4)[0])
    tau = RNG.uniform(-0.2, 0.2, (3, h, w)).astype(np.float32) if with_tau else None
    splat, weight = wc.forward_warp(img, depth, T, K, tau, z_temperature)
    u, v, z = np_project(depth, T, K, tau)
    ref_splat, ref_weight = numpy_splat(img, u, v, z, z_temperature)
    np.testing.assert_allclose(weight, ref_weight, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(splat, ref_splat, atol=1e-5)
    assert (weight == 0).any() and (weight > 0).any(), "holes and hits should both occur"


def test_batched_calls_equal_per_sample_calls_and_share_unbatched_arguments():
    # One K shared by the batch (no leading dims), per-sample poses, depths and images.
    n, c, h, w = 3, 2, 8, 10
    K = small_K(h, w)
    img = RNG.uniform(0, 1, (n, c, h, w)).astype(np.float32)
    depth = RNG.uniform(1, 8, (n, h, w)).astype(np.float32)
    T = wc.pose_vec_to_mat(random_pose_vec(n))
    tau = RNG.uniform(-0.1, 0.1, (n, 3, h, w)).astype(np.float32)
    warped, valid = wc.inverse_warp(img, depth, T, K, tau)
    splat, weight = wc.forward_warp(img, depth, T, K, tau, 2.0)
    u, v, z = wc.project(depth, T, K, tau)
    for b in range(n):
        wb, vb = wc.inverse_warp(img[b], depth[b], T[b], K, tau[b])
        sb, gb = wc.forward_warp(img[b], depth[b], T[b], K, tau[b], 2.0)
        ub, _, _ = wc.project(depth[b], T[b], K, tau[b])
        np.testing.assert_array_equal(warped[b], wb)
        np.testing.assert_array_equal(valid[b], vb)
        np.testing.assert_array_equal(splat[b], sb)
        np.testing.assert_array_equal(weight[b], gb)
        np.testing.assert_array_equal(u[b], ub)
    # Two leading dims work the same way.
    w2, _ = wc.inverse_warp(img.reshape(1, n, c, h, w), depth.reshape(1, n, h, w), T.reshape(1, n, 4, 4), K)
    np.testing.assert_array_equal(w2[0], wc.inverse_warp(img, depth, T, K)[0])


def test_identity_pose_returns_the_image_and_splats_with_the_fixed_taps():
    c, h, w = 3, 6, 8
    K = small_K(h, w)
    img = RNG.uniform(0, 1, (c, h, w)).astype(np.float32)
    depth = RNG.uniform(1, 8, (h, w)).astype(np.float32)
    eye = np.eye(4, dtype=np.float32)
    warped, valid = wc.inverse_warp(img, depth, eye, K)
    # u' = u exactly, so every pixel samples itself with weight 1 (also the last row/column).
    np.testing.assert_array_equal(warped, img)
    assert valid.all()
    _, weight = wc.forward_warp(img, depth, eye, K)
    # An interior destination receives taps at squared distances 0, 1, 1, 2 from its four
    # upper-left neighbours: 1 + 2e^-0.5 + e^-1; the top-left corner only its own tap, 1.
    np.testing.assert_allclose(weight[3, 4], 1 + 2 * np.exp(-0.5) + np.exp(-1), rtol=1e-6)
    np.testing.assert_allclose(weight[0, 0], 1.0, rtol=1e-6)
