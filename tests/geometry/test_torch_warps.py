"""sfmdepth.geometry inverse_warp and forward_warp against the formulas of docs/design.md, with the
translation field in both forms (``tau_form``: ``(1 + tau) ⊙ X``, the paper, or ``X + tau``).

The forward warp (the paper's eq. 6) is the piece no other implementation has, so it is checked
from every side: an independent per-pixel loop implementation (numpy, float64) on random scenes;
closed-form cases for the 2×2 taps and their Gaussian weights, the per-destination normaliser,
holes, dropped out-of-image taps and the soft z-buffer; and float64 gradcheck.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from sfmdepth.geometry import TAU_FORMS, Z_MIN, forward_warp, inverse_warp, pose_vec_to_mat, project

F64 = torch.float64


def make_K(h: int, w: int, dtype=F64) -> torch.Tensor:
    return torch.tensor([[0.9 * w, 0.0, 0.47 * w], [0.0, 0.95 * w, 0.52 * h], [0.0, 0.0, 1.0]], dtype=dtype)


def exact_K(b: int = 1) -> torch.Tensor:
    """Intrinsics with power-of-two entries: K⁻¹ and the projection are exact in floating point,
    so identity/integer-shift scenes land exactly on pixel centres (also on the border)."""
    return torch.tensor([[4.0, 0.0, 2.0], [0.0, 8.0, 1.0], [0.0, 0.0, 1.0]], dtype=F64).expand(b, 3, 3)


def identity(b: int = 1) -> torch.Tensor:
    return torch.eye(4, dtype=F64).expand(b, 4, 4).clone()


def shift_pose(tx: float, ty: float = 0.0) -> torch.Tensor:
    T = identity()
    T[0, 0, 3], T[0, 1, 3] = tx, ty
    return T


def np_project(depth, T, K, tau=None, tau_form="multiplicative"):
    """Independent numpy projection: (u', v', z), each (H, W), float64."""
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.linalg.solve(K, np.stack([u.ravel(), v.ravel(), np.ones(h * w)]))
    X = rays * depth.ravel()
    if tau is not None:
        X = X * (1.0 + tau.reshape(3, -1)) if tau_form == "multiplicative" else X + tau.reshape(3, -1)
    Xs = T[:3, :3] @ X + T[:3, 3:]
    a, b, z = K @ Xs
    return (a / z).reshape(h, w), (b / z).reshape(h, w), z.reshape(h, w)


def np_splat(img, u, v, z, z_temperature=None):
    """Eq. 6 as docs/design.md states it, one source pixel at a time (no vectorisation)."""
    c, h, w = img.shape
    num = np.zeros((c, h, w))
    den = np.zeros((h, w))
    for py in range(h):
        for px in range(w):
            if not z[py, px] > Z_MIN:
                continue
            g = 1.0 if z_temperature is None else math.exp(-min(max(z[py, px] / z_temperature, 0.0), 10.0))
            x0, y0 = math.floor(u[py, px]), math.floor(v[py, px])
            for x in (x0, x0 + 1):
                for y in (y0, y0 + 1):
                    if 0 <= x < w and 0 <= y < h:
                        wt = math.exp(-((x - u[py, px]) ** 2 + (y - v[py, px]) ** 2) / 2) * g
                        den[y, x] += wt
                        num[:, y, x] += wt * img[:, py, px]
    splat = np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)
    return splat, den


def np_bilinear_zeros(img, u, v):
    """Bilinear sample with zero outside (neighbours outside contribute 0)."""
    c, h, w = img.shape
    out = np.zeros((c,) + u.shape)
    for idx in np.ndindex(u.shape):
        x0, y0 = math.floor(u[idx]), math.floor(v[idx])
        fx, fy = u[idx] - x0, v[idx] - y0
        for x, wx in ((x0, 1 - fx), (x0 + 1, fx)):
            for y, wy in ((y0, 1 - fy), (y0 + 1, fy)):
                if 0 <= x < w and 0 <= y < h:
                    out[(slice(None),) + idx] += wx * wy * img[:, y, x]
    return out


def random_scene(seed: int, h: int, w: int, c: int = 3, motion: float = 0.05, tau_scale: float = 0.05):
    gen = torch.Generator().manual_seed(seed)
    img = torch.rand(1, c, h, w, generator=gen, dtype=F64)
    depth = 0.8 + 3.0 * torch.rand(1, 1, h, w, generator=gen, dtype=F64)
    vec = (torch.rand(1, 6, generator=gen, dtype=F64) - 0.5) * torch.tensor([motion] * 3 + [motion / 3] * 3, dtype=F64)
    tau = (torch.rand(1, 3, h, w, generator=gen, dtype=F64) - 0.5) * tau_scale
    return img, depth, pose_vec_to_mat(vec), make_K(h, w).unsqueeze(0), tau


# ----------------------------------------------------------------------------- inverse warp


def test_inverse_warp_identity_returns_the_image_including_the_last_row_and_column():
    # u' = u exactly: bilinear sampling at integer centres is the pixel itself, also at u' = W−1
    # (the paper's sampler returns 0 there; docs/design.md calls that a bug).
    img = torch.rand(2, 3, 5, 7, dtype=F64)
    depth = torch.rand(2, 1, 5, 7, dtype=F64) + 1
    depth = torch.full((2, 1, 5, 7), 2.0, dtype=F64)
    warped, valid = inverse_warp(img, depth, identity(2), exact_K(2), None)
    torch.testing.assert_close(warped, img, atol=1e-12, rtol=0)
    assert valid.all() and valid.shape == (2, 1, 5, 7) and valid.dtype == torch.bool


def test_inverse_warp_one_pixel_shift_and_border_validity():
    # tx = d/fx moves every point by exactly +1 px: warped[:, :, :, x] = img[..., x+1]; the last
    # column samples u' = W (outside): the in-image neighbour x = W−1 has weight 0 → 0, invalid.
    h, w = 4, 6
    K = exact_K()
    depth = torch.full((1, 1, h, w), 2.0, dtype=F64)
    img = torch.rand(1, 2, h, w, dtype=F64)
    warped, valid = inverse_warp(img, depth, shift_pose(2.0 / K[0, 0, 0].item()), K)
    torch.testing.assert_close(warped[..., :-1], img[..., 1:], atol=1e-12, rtol=0)
    assert torch.all(warped[..., -1].abs() < 1e-12)
    assert valid[..., :-1].all() and not valid[..., -1].any()


@pytest.mark.parametrize("tau_form", TAU_FORMS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_inverse_warp_matches_independent_bilinear_sampler(seed, tau_form):
    # Large motion so that many points fall partly or wholly outside the image.
    img, depth, T, K, tau = random_scene(seed, 6, 9, motion=0.6, tau_scale=0.3)
    warped, valid = inverse_warp(img, depth, T, K, tau, tau_form)
    u, v, z = np_project(depth[0, 0].numpy(), T[0].numpy(), K[0].numpy(), tau[0].numpy(), tau_form)
    ref = np_bilinear_zeros(img[0].numpy(), u, v)
    ok = z > Z_MIN
    np.testing.assert_allclose(warped[0].numpy()[:, ok], ref[:, ok], atol=1e-10)
    ref_valid = ok & (u >= 0) & (u <= 8) & (v >= 0) & (v <= 5)
    np.testing.assert_array_equal(valid[0, 0].numpy(), ref_valid)
    assert 0 < ref_valid.sum() < ref_valid.size  # the scene exercises both cases


def test_inverse_warp_is_grid_sample_with_align_corners_true():
    # docs/design.md: identical to grid_sample(zeros, align_corners=True) at x = 2u'/(W−1) − 1.
    img, depth, T, K, tau = random_scene(3, 8, 10, motion=0.4)
    warped, _ = inverse_warp(img, depth, T, K, tau)
    u, v, _ = np_project(depth[0, 0].numpy(), T[0].numpy(), K[0].numpy(), tau[0].numpy())
    grid = torch.from_numpy(np.stack([2 * u / 9 - 1, 2 * v / 7 - 1], -1))[None]
    ref = F.grid_sample(img, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    torch.testing.assert_close(warped, ref, atol=1e-12, rtol=0)


def test_inverse_warp_points_behind_the_camera_are_invalid_and_zero():
    img = torch.rand(1, 3, 3, 4, dtype=F64)
    depth = torch.ones(1, 1, 3, 4, dtype=F64)
    depth[0, 0, 1, 2] = -1.0
    depth[0, 0, 0, 0] = Z_MIN / 2
    warped, valid = inverse_warp(img, depth, identity(), exact_K())
    assert not valid[0, 0, 1, 2] and not valid[0, 0, 0, 0] and valid.sum() == 10
    assert warped[0, :, 1, 2].abs().max() == 0 and warped[0, :, 0, 0].abs().max() == 0


@pytest.mark.parametrize("tau_form", TAU_FORMS)
def test_inverse_warp_gradcheck(tau_form):
    # Smooth in every argument except where a coordinate crosses an integer (bilinear kinks)
    # or the border: the scene is drawn until every u', v' is ≥ 0.02 px from an integer.
    img, depth, T, K, tau = scene_away_from_kinks(h=4, w=5, motion=0.4, tau_form=tau_form)
    vec = torch.tensor([[0.02, -0.01, 0.03, 0.01, -0.02, 0.015]], dtype=F64, requires_grad=True)
    for x in (img, depth, tau):
        x.requires_grad_(True)

    def fn(img, depth, vec, tau):
        return inverse_warp(img, depth, pose_vec_to_mat(vec), K, tau, tau_form)[0]

    assert torch.autograd.gradcheck(fn, (img, depth, vec, tau), eps=1e-6, atol=1e-6)


# ----------------------------------------------------------------------------- forward warp


@pytest.mark.parametrize("tau_form", TAU_FORMS)
@pytest.mark.parametrize("z_temperature", [None, 4.0, 0.5])
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_forward_warp_matches_per_pixel_reference(seed, z_temperature, tau_form):
    # Big motion + tau: overlapping landings (normaliser), holes and out-of-image taps all occur.
    img, depth, T, K, tau = random_scene(seed, 7, 9, motion=0.5, tau_scale=0.4)
    splat, weight = forward_warp(img, depth, T, K, tau, z_temperature, tau_form)
    u, v, z = np_project(depth[0, 0].numpy(), T[0].numpy(), K[0].numpy(), tau[0].numpy(), tau_form)
    ref_splat, ref_weight = np_splat(img[0].numpy(), u, v, z, z_temperature)
    np.testing.assert_allclose(weight[0, 0].numpy(), ref_weight, atol=1e-12)
    np.testing.assert_allclose(splat[0].numpy(), ref_splat, atol=1e-12)


def test_forward_warp_reference_scenes_exercise_holes_and_overlaps():
    # Guard for the test above: its scenes contain holes and multiply-hit destinations.
    holes = overlaps = 0
    for seed in range(4):
        img, depth, T, K, tau = random_scene(seed, 7, 9, motion=0.5, tau_scale=0.4)
        _, weight = forward_warp(img, depth, T, K, tau)
        holes += int((weight == 0).sum())
        overlaps += int((weight > 1.0).sum())  # one source pixel gives at most 1 per destination
    assert holes > 0 and overlaps > 0


def test_forward_warp_identity_weights_are_the_gaussian_taps():
    # Every pixel lands on itself: destination (y, x) receives w = 1 from itself, e^−½ from
    # (y, x−1) and (y−1, x) and e^−1 from (y−1, x−1) (floor taps go right/down only); a constant
    # image splats to itself. Not bilinear: a point on a pixel still feeds three neighbours.
    h, w = 4, 5
    img = torch.full((1, 3, h, w), 0.7, dtype=F64)
    splat, weight = forward_warp(img, torch.ones(1, 1, h, w, dtype=F64), identity(), exact_K())
    e = math.exp(-0.5)
    ref = np.full((h, w), 1 + 2 * e + e * e)
    ref[0, :] = 1 + e
    ref[:, 0] = 1 + e
    ref[0, 0] = 1.0
    np.testing.assert_allclose(weight[0, 0].numpy(), ref, atol=1e-12)
    torch.testing.assert_close(splat, img, atol=1e-12, rtol=0)


def single_point_scene(h: int, w: int, target_uv: tuple[float, float], z: float = 2.0, c: int = 2):
    """One valid target pixel (centre of the image, depth z) moved to target_uv; the others are
    behind the camera (negative depth), so they scatter nothing."""
    K = make_K(h, w).unsqueeze(0)
    py, px = h // 2, w // 2
    depth = torch.full((1, 1, h, w), -1.0, dtype=F64)
    depth[0, 0, py, px] = z
    fx, fy = K[0, 0, 0].item(), K[0, 1, 1].item()
    T = shift_pose((target_uv[0] - px) * z / fx, (target_uv[1] - py) * z / fy)
    img = torch.rand(1, c, h, w, dtype=F64)
    return img, depth, T, K, img[0, :, py, px]


def test_forward_warp_single_point_feeds_exactly_its_2x2_floor_neighbours():
    # u' = 2.3, v' = 1.6: taps (2,1), (3,1), (2,2), (3,2) with exp(−(dx² + dy²)/2), nothing else;
    # a lone contribution is its own normaliser, so the splat is the colour itself there.
    img, depth, T, K, colour = single_point_scene(5, 6, (2.3, 1.6))
    splat, weight = forward_warp(img, depth, T, K)
    ref = np.zeros((5, 6))
    for x in (2, 3):
        for y in (1, 2):
            ref[y, x] = math.exp(-((x - 2.3) ** 2 + (y - 1.6) ** 2) / 2)
    np.testing.assert_allclose(weight[0, 0].numpy(), ref, atol=1e-12)
    hit = torch.from_numpy(ref > 0)
    torch.testing.assert_close(splat[0][:, hit], colour[:, None].expand(-1, 4), atol=1e-12, rtol=0)
    assert splat[0][:, ~hit].abs().max() == 0  # holes: weight 0 and splat 0
    # seed-code-notes test vectors: 1-D tap factors for offsets 0.3 and 0.7.
    assert math.isclose(math.exp(-(0.3**2) / 2), 0.956, abs_tol=1e-3)
    assert math.isclose(math.exp(-(0.7**2) / 2), 0.783, abs_tol=1e-3)


@pytest.mark.parametrize(
    "uv, taps",
    [
        ((-0.5, 1.25), [(0, 1), (0, 2)]),  # x0 = −1 is outside: only the x = 0 column remains
        ((5.5, 1.25), [(5, 1), (5, 2)]),  # x0 + 1 = 6 = W is outside
        ((-1.5, 1.25), []),  # both columns outside: the point is dropped, not clamped
        ((2.25, -0.75), [(2, 0), (3, 0)]),
    ],
)
def test_forward_warp_drops_out_of_image_taps_without_clamping(uv, taps):
    img, depth, T, K, _ = single_point_scene(5, 6, uv)
    _, weight = forward_warp(img, depth, T, K)
    ref = np.zeros((5, 6))
    for x, y in taps:  # the weight is that of the true (unclamped) distance
        ref[y, x] = math.exp(-((x - uv[0]) ** 2 + (y - uv[1]) ** 2) / 2)
    np.testing.assert_allclose(weight[0, 0].numpy(), ref, atol=1e-12)


def two_points_scene(z1: float, z2: float):
    """Two target pixels of different depth landing on the same source position (2.4, 1.3):
    each gets its own pure translation via tau, which keeps the scene exact and simple."""
    h, w = 4, 6
    K = make_K(h, w).unsqueeze(0)
    fx, fy, cx, cy = K[0, 0, 0].item(), K[0, 1, 1].item(), K[0, 0, 2].item(), K[0, 1, 2].item()
    depth = torch.full((1, 1, h, w), -1.0, dtype=F64)
    tau = torch.zeros(1, 3, h, w, dtype=F64)
    target = (2.4, 1.3)
    for (py, px), z in (((1, 1), z1), ((2, 4), z2)):
        depth[0, 0, py, px] = z
        # (1 + tau) ⊙ X = the point seen at `target` with the same depth z.
        X = ((px - cx) / fx * z, (py - cy) / fy * z)
        Xt = ((target[0] - cx) / fx * z, (target[1] - cy) / fy * z)
        tau[0, 0, py, px] = Xt[0] / X[0] - 1
        tau[0, 1, py, px] = Xt[1] / X[1] - 1
    img = torch.rand(1, 3, h, w, dtype=F64)
    return img, depth, identity(), K, tau, img[0, :, 1, 1], img[0, :, 2, 4]


def test_forward_warp_normaliser_is_per_destination():
    # Same landing position and g = 1: equal tap weights, so every hit pixel is the plain mean of
    # the two colours and carries twice the weight of one point.
    img, depth, T, K, tau, c1, c2 = two_points_scene(2.0, 3.0)
    splat, weight = forward_warp(img, depth, T, K, tau)
    hit = weight[0, 0] > 0
    assert int(hit.sum()) == 4
    ref_w = torch.tensor(
        [math.exp(-((x - 2.4) ** 2 + (y - 1.3) ** 2) / 2) * 2 for y in (1, 2) for x in (2, 3)], dtype=F64
    )
    torch.testing.assert_close(weight[0, 0][hit], ref_w, atol=1e-12, rtol=0)
    torch.testing.assert_close(splat[0][:, hit], ((c1 + c2) / 2)[:, None].expand(-1, 4), atol=1e-12, rtol=0)


@pytest.mark.parametrize("z1, z2, temperature", [(1.0, 3.0, 4.0), (2.0, 50.0, 4.0), (1.0, 60.0, 4.0), (0.5, 2.0, 0.25)])
def test_forward_warp_soft_z_buffer_weights_nearer_points(z1, z2, temperature):
    # g(z) = exp(−clamp(z/T, 0, 10)): the mix is (g1 c1 + g2 c2)/(g1 + g2) at each hit pixel.
    img, depth, T, K, tau, c1, c2 = two_points_scene(z1, z2)
    splat, _ = forward_warp(img, depth, T, K, tau, z_temperature=temperature)
    g1, g2 = (math.exp(-min(max(z / temperature, 0), 10)) for z in (z1, z2))
    mix = (g1 * c1 + g2 * c2) / (g1 + g2)
    hit = splat[0, 0] != 0
    torch.testing.assert_close(splat[0][:, hit], mix[:, None].expand(-1, 4), atol=1e-12, rtol=0)
    if z1 / temperature >= 10 and z2 / temperature >= 10:  # both clamped: equal weights
        torch.testing.assert_close(mix, (c1 + c2) / 2)


def test_forward_warp_z_temperature_clamp_value():
    # seed-code-notes test vectors: g(1) = 0.7788, g(4) = 0.3679, g(z ≥ 40) = e^−10 (T = 4).
    img, depth, T, K, _ = single_point_scene(4, 5, (2.5, 1.5), z=1.0)
    for z, g in ((1.0, 0.7788), (4.0, 0.3679), (40.0, 4.54e-5), (400.0, 4.54e-5)):
        img, depth, T, K, _ = single_point_scene(4, 5, (2.5, 1.5), z=z)
        _, weight = forward_warp(img, depth, T, K, z_temperature=4.0)
        # four taps at distance² = 0.5 each: Σw = 4 · e^−¼ · g
        assert math.isclose(weight.sum().item() / (4 * math.exp(-0.25)), g, rel_tol=1e-3)


def test_forward_warp_batches_are_independent():
    # Batched indices must not leak between samples: batch result = per-sample results.
    scenes = [random_scene(s, 5, 6, motion=0.5) for s in (10, 11)]
    cat = [torch.cat(parts, 0) for parts in zip(*scenes)]
    splat, weight = forward_warp(*cat, z_temperature=4.0)
    for b, scene in enumerate(scenes):
        s1, w1 = forward_warp(*scene, z_temperature=4.0)
        torch.testing.assert_close(splat[b : b + 1], s1, atol=1e-12, rtol=0)
        torch.testing.assert_close(weight[b : b + 1], w1, atol=1e-12, rtol=0)


def scene_away_from_kinks(h: int, w: int, motion: float, margin: float = 0.02, tau_form: str = "multiplicative"):
    """First random scene whose projected u', v' are all ≥ margin px from an integer (so no floor
    or border is crossed by gradcheck's 1e-6 perturbations, whose coordinate effect is < 1e-4 px),
    and whose z / 4 stays inside the (0, 10) z-buffer clamp."""
    for seed in range(1000):
        img, depth, T, K, tau = random_scene(100 + seed, h, w, motion=motion, tau_scale=0.2)
        vec = torch.tensor([[0.02, -0.01, 0.03, 0.01, -0.02, 0.015]], dtype=F64)
        T = pose_vec_to_mat(vec)
        u, v, z = np_project(depth[0, 0].numpy(), T[0].numpy(), K[0].numpy(), tau[0].numpy(), tau_form)
        frac = np.concatenate([u.ravel(), v.ravel()]) % 1.0
        if np.all((frac > margin) & (frac < 1 - margin)) and np.all((z > 0.1) & (z < 39)):
            return img, depth, T, K, tau
    raise AssertionError("no scene away from the floor discontinuities found")


@pytest.mark.parametrize("tau_form", TAU_FORMS)
@pytest.mark.parametrize("z_temperature", [None, 4.0])
def test_forward_warp_gradcheck(z_temperature, tau_form):
    # Gradients w.r.t. image, depth, pose vector and tau (through the weights); points chosen
    # away from the floor/border discontinuities (scene_away_from_kinks).
    img, depth, _, K, tau = scene_away_from_kinks(h=4, w=5, motion=0.4, tau_form=tau_form)
    vec = torch.tensor([[0.02, -0.01, 0.03, 0.01, -0.02, 0.015]], dtype=F64, requires_grad=True)
    for x in (img, depth, tau):
        x.requires_grad_(True)

    def fn(img, depth, vec, tau):
        splat, weight = forward_warp(img, depth, pose_vec_to_mat(vec), K, tau, z_temperature, tau_form)
        return splat, weight

    assert torch.autograd.gradcheck(fn, (img, depth, vec, tau), eps=1e-6, atol=1e-6)


def test_forward_warp_gradients_reach_depth_pose_and_tau():
    img, depth, T, K, tau = random_scene(5, 6, 8, motion=0.3)
    vec = torch.tensor([[0.05, 0.01, 0.02, 0.01, 0.02, 0.0]], dtype=F64, requires_grad=True)
    depth.requires_grad_(True)
    tau.requires_grad_(True)
    img.requires_grad_(True)
    target = torch.rand_like(img)
    splat, weight = forward_warp(img, depth, pose_vec_to_mat(vec), K, tau, 4.0)
    ((splat - target) ** 2 * (weight > 0)).sum().backward()
    for name, t in (("img", img), ("depth", depth), ("pose", vec), ("tau", tau)):
        assert t.grad is not None and t.grad.abs().sum() > 0, name


def test_forward_warp_float32_and_bad_input():
    img, depth, T, K, tau = (x.float() for x in random_scene(0, 4, 5))
    splat, weight = forward_warp(img, depth, T, K, tau)
    assert splat.dtype == weight.dtype == torch.float32 and weight.shape == (1, 1, 4, 5)
    with pytest.raises(ValueError, match="z_temperature"):
        forward_warp(img, depth, T, K, tau, z_temperature=0.0)
    with pytest.raises(ValueError, match="depth_tgt"):
        forward_warp(img, depth[..., :4], T, K, tau)
    with pytest.raises(ValueError, match="tau"):
        forward_warp(img, depth, T, K, tau[:, :2])


def test_extreme_coordinates_give_finite_values_and_gradients():
    # A point just in front of the camera (z barely above Z_MIN) and a huge translation send
    # u' to ~1e23 px: both warps must drop it cleanly (no overflowed indices, no NaN/inf
    # gradients), not wrap it back into the image.
    K = exact_K()
    depth = torch.full((1, 1, 3, 4), 1.0, dtype=F64)
    depth[0, 0, 0, 0] = 1e30
    T = identity()
    T[0, 0, 3], T[0, 2, 3] = 1e20, -1 + 1.5e-3  # z = d − 1 + 1.5e-3: 1.5e-3 > Z_MIN at d = 1
    depth.requires_grad_(True)
    img = torch.rand(1, 3, 3, 4, dtype=F64)
    warped, valid = inverse_warp(img, depth, T, K)
    splat, weight = forward_warp(img, depth, T, K)
    # Pixel (0, 0) at depth 1e30 is at infinity: the translation is negligible and it lands on
    # itself (u' = v' = 0); every other pixel is thrown ~1e23 px away and must vanish.
    expected = torch.zeros(1, 1, 3, 4, dtype=torch.bool)
    expected[0, 0, 0, 0] = True
    assert torch.equal(valid, expected)
    e = math.exp(-0.5)  # its splat: the identity taps 1, e^−½, e^−½, e^−1 on the top-left 2×2
    ref_w = torch.tensor([[1.0, e, 0, 0], [e, e * e, 0, 0], [0, 0, 0, 0]], dtype=F64)
    torch.testing.assert_close(weight[0, 0].detach(), ref_w, atol=1e-8, rtol=0)  # t/d = 1e-10 px off
    (warped.sum() + splat.sum()).backward()
    assert torch.isfinite(warped).all() and torch.isfinite(depth.grad).all()


# ----------------------------------------------------------------------------- translation forms


def test_tau_zero_is_the_same_warp_in_both_forms():
    # (1 + 0) ⊙ X = X + 0 = X exactly (a product by 1 and a sum with 0 round nothing), so both
    # warps agree bit for bit, and with the warp without any field.
    img, depth, T, K, tau = random_scene(4, 6, 9, motion=0.5)
    zero = torch.zeros_like(tau)
    for form in TAU_FORMS:
        torch.testing.assert_close(
            inverse_warp(img, depth, T, K, zero, form), inverse_warp(img, depth, T, K), atol=0, rtol=0
        )
        torch.testing.assert_close(
            forward_warp(img, depth, T, K, zero, 4.0, form), forward_warp(img, depth, T, K, None, 4.0), atol=0, rtol=0
        )
    # A nonzero field tells the forms apart (so the test above is not about a switch that does nothing).
    assert (
        inverse_warp(img, depth, T, K, tau, "additive")[0] - inverse_warp(img, depth, T, K, tau)[0]
    ).abs().max() > 1e-3


@pytest.mark.parametrize("seed", [0, 1])
def test_constant_additive_tau_is_a_rigid_translation(seed):
    # With the same tau at every pixel, X' = R (X + tau) + t = R X + (t + R tau): the rigid warp of
    # the pose [R | t + R tau]. Seen from the scene, adding tau to every target point is moving the
    # target camera by −tau (X is in target-camera coordinates: the camera at −tau sees X + tau);
    # expressed in the source frame, that shifts the translation by R tau, not by tau (only for R = I
    # would it be t + tau). Both sides are the same float64 arithmetic up to the order of the
    # additions: 1e-12.
    img, depth, T, K, _ = random_scene(seed, 6, 9, motion=0.5)
    tau_vec = torch.tensor([0.07, -0.04, 0.1], dtype=F64)
    tau = tau_vec[None, :, None, None].expand(1, 3, 6, 9)
    T_moved = T.clone()
    T_moved[0, :3, 3] = T[0, :3, 3] + T[0, :3, :3] @ tau_vec
    torch.testing.assert_close(project(depth, T, K, tau, "additive"), project(depth, T_moved, K), atol=1e-12, rtol=0)
    warped, valid = inverse_warp(img, depth, T, K, tau, "additive")
    warped_rigid, valid_rigid = inverse_warp(img, depth, T_moved, K)
    torch.testing.assert_close(warped, warped_rigid, atol=1e-12, rtol=0)
    assert torch.equal(valid, valid_rigid) and 0 < valid.double().mean() < 1
    splat, weight = forward_warp(img, depth, T, K, tau, 4.0, "additive")
    splat_rigid, weight_rigid = forward_warp(img, depth, T_moved, K, None, 4.0)
    torch.testing.assert_close(splat, splat_rigid, atol=1e-12, rtol=0)
    torch.testing.assert_close(weight, weight_rigid, atol=1e-12, rtol=0)
    # R ≠ I in these scenes: t + tau would be another warp.
    T_naive = T.clone()
    T_naive[0, :3, 3] = T[0, :3, 3] + tau_vec
    assert (project(depth, T_naive, K) - project(depth, T_moved, K)).abs().max() > 1e-3


def test_a_bad_tau_form_is_refused_by_name_with_or_without_tau():
    img, depth, T, K, tau = random_scene(0, 4, 5)
    for field in (tau, None):
        for call in (
            lambda: project(depth, T, K, field, "Additive"),
            lambda: inverse_warp(img, depth, T, K, field, "Additive"),
            lambda: forward_warp(img, depth, T, K, field, None, "Additive"),
        ):
            with pytest.raises(
                ValueError, match=r"tau_form must be one of \('multiplicative', 'additive'\), got 'Additive'"
            ):
                call()
