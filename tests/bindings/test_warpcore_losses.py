"""warpcore losses (SSIM, photometric error, smoothness, resize, normalisation, objective)
against independent formulations written here: scipy correlate with mirror padding, numpy
differences, torch ``F.interpolate``, and the objective re-stated in numpy on warpcore's warps."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from scipy.ndimage import correlate

import warpcore as wc

RNG = np.random.default_rng(7)
# 3×3 Gaussian, σ = 1.5, normalised (docs/design.md: centre 0.1478, edge 0.1183, corner 0.0947).
_g = np.exp(-np.array([1.0, 0.0, 1.0]) / (2 * 1.5**2))
WINDOW = np.outer(_g, _g) / np.outer(_g, _g).sum()
C1, C2 = 0.01**2, 0.03**2


def scipy_ssim(x, y):
    """SSIM per channel; scipy ``mode="mirror"`` is torch's ``"reflect"`` (edge not repeated)."""
    x, y = x.astype(np.float64), y.astype(np.float64)

    def filt(a):
        return np.stack([correlate(p, WINDOW, mode="mirror") for p in a.reshape(-1, *a.shape[-2:])]).reshape(a.shape)

    mx, my = filt(x), filt(y)
    sx, sy, sxy = filt(x * x) - mx**2, filt(y * y) - my**2, filt(x * y) - mx * my
    return (2 * mx * my + C1) * (2 * sxy + C2) / ((mx**2 + my**2 + C1) * (sx + sy + C2))


def test_window_values_of_design_md():
    assert np.round(WINDOW[1, 1], 4) == 0.1478 and np.round(WINDOW[0, 1], 4) == 0.1183
    assert np.round(WINDOW[0, 0], 4) == 0.0947


def test_ssim_matches_scipy_with_mirror_padding():
    x = RNG.uniform(0, 1, (2, 3, 11, 13)).astype(np.float32)
    y = np.clip(x + RNG.normal(0, 0.1, x.shape), 0, 1).astype(np.float32)
    got = wc.ssim(x, y)
    assert got.shape == x.shape and got.dtype == np.float32
    np.testing.assert_allclose(got, scipy_ssim(x, y), atol=1e-6)
    # SSIM(x, x) = 1 exactly (same expression over same bits).
    assert (wc.ssim(x, x) == 1.0).all()


@pytest.mark.parametrize("ssim_weight", [0.85, 0.0, 1.0])
def test_photometric_error_matches_numpy(ssim_weight):
    x = RNG.uniform(0, 1, (3, 9, 10)).astype(np.float32)
    y = RNG.uniform(0, 1, (3, 9, 10)).astype(np.float32)
    d = np.clip((1 - scipy_ssim(x, y)) / 2, 0, 1)
    ref = (ssim_weight * d + (1 - ssim_weight) * np.abs(x.astype(np.float64) - y)).mean(axis=0)
    got = wc.photometric_error(x, y, ssim_weight=ssim_weight)
    assert got.shape == (9, 10)
    np.testing.assert_allclose(got, ref, atol=1e-6)


def numpy_smoothness(f, beta):
    f = f.astype(np.float64)
    dx, dy = np.diff(f, axis=-1), np.diff(f, axis=-2)
    terms2 = [np.diff(dx, axis=-1), np.diff(dx, axis=-2), np.diff(dy, axis=-1), np.diff(dy, axis=-2)]
    return beta * (np.abs(dx).mean() + np.abs(dy).mean()) + (1 - beta) * sum(np.abs(t).mean() for t in terms2)


def test_smoothness_matches_numpy_differences_and_is_per_sample():
    f = RNG.uniform(0, 2, (4, 6, 7, 9)).astype(np.float32)
    got = wc.smoothness(f)
    assert got.shape == (4,) and got.dtype == np.float64
    np.testing.assert_allclose(got, [numpy_smoothness(s, 0.25) for s in f], rtol=1e-6)
    one = wc.smoothness(f[0], beta=0.5)
    assert isinstance(one, float)
    np.testing.assert_allclose(one, numpy_smoothness(f[0], 0.5), rtol=1e-6)


@pytest.mark.parametrize(
    "size_in,size_out", [((8, 12), (4, 6)), ((4, 6), (16, 24)), ((7, 9), (5, 13)), ((32, 104), (128, 416))]
)
def test_resize_matches_torch_interpolate_align_corners_false(size_in, size_out):
    x = RNG.uniform(0, 1, (2, 3, *size_in)).astype(np.float32)
    ref = F.interpolate(torch.from_numpy(x), size=size_out, mode="bilinear", align_corners=False).numpy()
    np.testing.assert_allclose(wc.resize_bilinear(x, *size_out), ref, atol=1e-6)


def test_mean_normalize_divides_by_the_mean_of_the_last_two_dims():
    d = RNG.uniform(0.01, 10, (3, 5, 8)).astype(np.float32)
    ref = d / d.astype(np.float64).mean(axis=(-2, -1), keepdims=True)
    np.testing.assert_allclose(wc.mean_normalize(d), ref, rtol=1e-6)


# ---- objective: re-stated in numpy on top of warpcore's (separately tested) warps ----


def make_sample(h=16, w=24, seed=3, taus=True):
    rng = np.random.default_rng(seed)
    K = np.array([[0.9 * w, 0, 0.5 * w], [0, 0.9 * w, 0.5 * h], [0, 0, 1]], np.float32)
    sample = dict(
        img_tgt=rng.uniform(0, 1, (3, h, w)).astype(np.float32),
        img_srcs=rng.uniform(0, 1, (2, 3, h, w)).astype(np.float32),
        disps=[rng.uniform(0.1, 3, (h >> s, w >> s)).astype(np.float32) for s in range(3)],
        poses=(rng.uniform(-1, 1, (2, 6)) * [0.2, 0.2, 0.2, 0.03, 0.03, 0.03]).astype(np.float32),
        taus=[rng.uniform(-0.1, 0.1, (6, h >> s, w >> s)).astype(np.float32) for s in range(3)] if taus else None,
        K=K,
    )
    return sample


def torch_resize(x, h, w):
    return F.interpolate(torch.from_numpy(x)[None], size=(h, w), mode="bilinear", align_corners=False)[0].numpy()


def numpy_objective(img_tgt, img_srcs, disps, poses, taus, K, reduction="min", forward=True, z_temperature=None):
    """docs/design.md "Objective", line by line; warps from warpcore, everything else numpy/torch."""
    _, h, w = img_tgt.shape
    T = [wc.pose_vec_to_mat(poses[i]) for i in range(2)]
    out = {}
    for s in range(3):
        ws = 0.01 / 2**s
        D = disps[s] / disps[s].astype(np.float64).mean()
        Z = torch_resize((1.0 / D).astype(np.float32)[None], h, w)[0]
        tau_full = None if taus is None else torch_resize(taus[s], h, w)
        errors, fwd = [], 0.0
        for i in range(2):
            tau_i = None if tau_full is None else np.ascontiguousarray(tau_full[3 * i : 3 * i + 3])
            warped, valid = wc.inverse_warp(img_srcs[i], Z, T[i], K, tau_i)
            e = np.clip((1 - scipy_ssim(warped, img_tgt)) / 2, 0, 1) * 0.85 + 0.15 * np.abs(
                warped - img_tgt.astype(np.float64)
            )
            errors.append(np.where(valid, e.mean(axis=0), np.inf))
            if forward:
                splat, weight = wc.forward_warp(img_tgt, Z, T[i], K, tau_i, z_temperature)
                f = (
                    np.clip((1 - scipy_ssim(splat, img_srcs[i])) / 2, 0, 1) * 0.85
                    + 0.15 * np.abs(splat - img_srcs[i].astype(np.float64))
                ).mean(axis=0)
                fwd += f[weight > 0].mean() if (weight > 0).any() else 0.0
        if reduction == "min":
            best = np.minimum(*errors)
            inv = 2 * best[np.isfinite(best)].mean()
        else:
            inv = sum(e[np.isfinite(e)].mean() for e in errors)
        terms = dict(
            inverse=inv,
            forward=fwd,
            smooth_disp=ws * numpy_smoothness(D[None], 0.25),
            smooth_tau=0.0 if taus is None else ws * numpy_smoothness(taus[s], 0.25),
            sparse_tau=0.0 if taus is None else ws * np.abs(taus[s].astype(np.float64)).mean(),
        )
        terms["total"] = sum(terms.values())
        for k, v in terms.items():
            out[f"{k}/{s}"] = v
            out[k] = out.get(k, 0.0) + v
    return out


@pytest.mark.parametrize(
    "reduction,forward,taus,z_temperature",
    [
        ("min", True, True, None),
        ("avg", True, True, 4.0),
        ("min", False, False, None),
        ("avg", False, True, None),
    ],
)
def test_objective_matches_a_numpy_restatement(reduction, forward, taus, z_temperature):
    sample = make_sample(taus=taus)
    got = wc.objective(**sample, reduction=reduction, forward=forward, z_temperature=z_temperature)
    ref = numpy_objective(**sample, reduction=reduction, forward=forward, z_temperature=z_temperature)
    assert set(got) == set(ref)
    for key in ref:
        # float32 resizes/warps feed float64 means: agreement to ~1e-6 relative.
        np.testing.assert_allclose(got[key], ref[key], rtol=1e-5, atol=1e-7, err_msg=key)
    if not forward:
        assert got["forward"] == 0.0
    if not taus:
        assert got["smooth_tau"] == 0.0 and got["sparse_tau"] == 0.0
