"""sfmdepth.geometry camera functions: pose vectors, back-projection, projection, resize."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from sfmdepth.geometry import (
    Z_MIN,
    mean_normalize,
    points_from_depth,
    pose_vec_to_mat,
    project,
    resize_bilinear,
)


def small_K(h: int, w: int, dtype=torch.float64) -> torch.Tensor:
    return torch.tensor([[0.9 * w, 0.0, 0.47 * w], [0.0, 0.95 * w, 0.52 * h], [0.0, 0.0, 1.0]], dtype=dtype)


def test_pose_vec_to_mat_matches_scipy_intrinsic_xyz():
    # R = Rx·Ry·Rz is scipy's intrinsic "XYZ" Euler convention: an independent implementation.
    gen = torch.Generator().manual_seed(0)
    vec = (torch.rand(5, 6, generator=gen, dtype=torch.float64) - 0.5) * 4.0
    T = pose_vec_to_mat(vec)
    R_ref = Rotation.from_euler("XYZ", vec[:, 3:].numpy()).as_matrix()
    np.testing.assert_allclose(T[:, :3, :3].numpy(), R_ref, atol=1e-12)
    np.testing.assert_allclose(T[:, :3, 3].numpy(), vec[:, :3].numpy(), atol=0)
    np.testing.assert_array_equal(T[:, 3].numpy(), np.tile([0.0, 0.0, 0.0, 1.0], (5, 1)))


def test_pose_vec_to_mat_clamps_angles_to_pi():
    # DESIGN: angles clamped to [−π, π]; 4 rad must give the rotation of exactly π, not of 4.
    vec = torch.tensor([[0.0, 0.0, 0.0, 4.0, -5.0, 0.0]], dtype=torch.float64)
    clamped = torch.tensor([[0.0, 0.0, 0.0, math.pi, -math.pi, 0.0]], dtype=torch.float64)
    torch.testing.assert_close(pose_vec_to_mat(vec), pose_vec_to_mat(clamped), atol=0, rtol=0)


def test_points_from_depth_reprojects_to_the_pixel_grid():
    # K X / z must give back (u, v) with pixel centres at integers, and Z = depth.
    h, w = 4, 6
    K = small_K(h, w).unsqueeze(0)
    depth = torch.rand(1, 1, h, w, dtype=torch.float64) + 0.5
    X = points_from_depth(depth, K)
    torch.testing.assert_close(X[:, 2:3], depth)
    uvz = torch.einsum("ij,bjhw->bihw", K[0], X)
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    torch.testing.assert_close(uvz[0, 0] / uvz[0, 2], u)
    torch.testing.assert_close(uvz[0, 1] / uvz[0, 2], v)


def test_project_identity_and_pure_translation():
    # Identity pose: (u', v', z) = (u, v, d). Translation tx along x with tz = 0: u' = u + fx·tx/d.
    h, w = 3, 5
    K = small_K(h, w).unsqueeze(0)
    depth = torch.rand(1, 1, h, w, dtype=torch.float64) + 1.0
    T = torch.eye(4, dtype=torch.float64).unsqueeze(0)
    out = project(depth, T, K)
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    torch.testing.assert_close(out[0, 0], u)
    torch.testing.assert_close(out[0, 1], v)
    torch.testing.assert_close(out[0, 2], depth[0, 0])
    T[0, 0, 3] = 0.3
    out = project(depth, T, K)
    torch.testing.assert_close(out[0, 0], u + K[0, 0, 0] * 0.3 / depth[0, 0])
    torch.testing.assert_close(out[0, 1], v)


def test_project_tau_scales_the_point_before_the_motion():
    # (1 + tau) ⊙ X with the same c on all axes is X scaled by (1 + c): the pixel stays, z·(1+c);
    # with a translation t after it the shift becomes fx·tx / (d (1 + c)) (motion after tau).
    h, w = 3, 4
    K = small_K(h, w).unsqueeze(0)
    depth = torch.full((1, 1, h, w), 2.0, dtype=torch.float64)
    tau = torch.full((1, 3, h, w), 0.25, dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64).unsqueeze(0)
    T[0, 0, 3] = 0.1
    out = project(depth, T, K, tau)
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    torch.testing.assert_close(out[0, 2], torch.full((h, w), 2.5, dtype=torch.float64))
    torch.testing.assert_close(out[0, 0], u + K[0, 0, 0] * 0.1 / 2.5)


def test_project_reports_z_for_points_behind_the_camera():
    # A negative depth puts the point behind the camera: z < Z_MIN, which the warps treat as invalid.
    K = small_K(2, 2).unsqueeze(0)
    depth = torch.tensor([[[[1.0, -1.0], [Z_MIN / 2, 2.0]]]], dtype=torch.float64)
    z = project(depth, torch.eye(4, dtype=torch.float64).unsqueeze(0), K)[0, 2]
    assert (z > Z_MIN).tolist() == [[True, False], [False, True]]


def test_resize_bilinear_matches_an_independent_half_pixel_formula():
    # align_corners=False: output pixel i samples input at (i + 0.5)·in/out − 0.5, clamped at 0.
    x = torch.rand(1, 1, 4, 6, dtype=torch.float64)
    out = resize_bilinear(x, 8, 12)
    ref = np.empty((8, 12))
    xn = x[0, 0].numpy()
    for i in range(8):
        for j in range(12):
            sy, sx = max((i + 0.5) * 0.5 - 0.5, 0.0), max((j + 0.5) * 0.5 - 0.5, 0.0)
            y0, x0 = int(sy), int(sx)
            y1, x1 = min(y0 + 1, 3), min(x0 + 1, 5)
            fy, fx = sy - y0, sx - x0
            ref[i, j] = (1 - fy) * ((1 - fx) * xn[y0, x0] + fx * xn[y0, x1]) + fy * (
                (1 - fx) * xn[y1, x0] + fx * xn[y1, x1]
            )
    np.testing.assert_allclose(out[0, 0].numpy(), ref, atol=1e-12)
    assert resize_bilinear(x, 4, 6) is x  # same size: exactly the input


def test_mean_normalize_has_unit_mean_per_sample():
    disp = torch.rand(3, 1, 4, 5, dtype=torch.float64) * torch.tensor([1.0, 10.0, 0.1], dtype=torch.float64).view(
        3, 1, 1, 1
    )
    out = mean_normalize(disp)
    torch.testing.assert_close(out.mean(dim=(1, 2, 3)), torch.ones(3, dtype=torch.float64))
    torch.testing.assert_close(out * disp.mean(dim=(1, 2, 3), keepdim=True), disp)


@pytest.mark.parametrize(
    "call, kind, words",
    [
        (lambda: pose_vec_to_mat(torch.zeros(2, 5)), ValueError, "vec"),
        (lambda: pose_vec_to_mat(torch.zeros(2, 6, dtype=torch.int64)), TypeError, "dtype"),
        (lambda: points_from_depth(torch.ones(1, 1, 3, 4), torch.eye(3).expand(2, 3, 3)), ValueError, "K"),
        (lambda: project(torch.ones(1, 2, 3, 4), torch.eye(4)[None], torch.eye(3)[None]), ValueError, "depth"),
        (
            lambda: project(torch.ones(1, 1, 3, 4), torch.eye(4)[None], torch.eye(3)[None], torch.zeros(1, 3, 3, 5)),
            ValueError,
            "tau",
        ),
        (lambda: project(np.ones((1, 1, 3, 4)), torch.eye(4)[None], torch.eye(3)[None]), TypeError, "depth"),
    ],
)
def test_bad_input_names_the_argument(call, kind, words):
    with pytest.raises(kind, match=words):
        call()
