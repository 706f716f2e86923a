"""sfmdepth.losses: SSIM, photometric error, smoothness and the objective's own behaviour.

Numbers are checked against independent numpy implementations written here from docs/design.md
("Losses"); the objective is held to warpcore in tests/parity.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from sfmdepth.geometry import pose_vec_to_mat
from sfmdepth.losses import group_smoothness, objective, photometric_error, smoothness, sqrt_sparsity, ssim
from sfmdepth.losses.photometric import _gaussian_window

F64 = torch.float64


def np_ssim(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """SSIM per channel, 3×3 Gaussian σ = 1.5, reflect padding, C1 = 0.01², C2 = 0.03², using the
    centred form of the (co)variances (a different arithmetic path from the torch code)."""
    g = np.exp(-(np.array([-1.0, 0.0, 1.0]) ** 2) / (2 * 1.5**2))
    win = np.outer(g, g) / np.outer(g, g).sum()
    c, h, w = x.shape
    out = np.empty_like(x)
    xp = np.pad(x, ((0, 0), (1, 1), (1, 1)), mode="reflect")
    yp = np.pad(y, ((0, 0), (1, 1), (1, 1)), mode="reflect")
    for ch in range(c):
        for i in range(h):
            for j in range(w):
                px, py = xp[ch, i : i + 3, j : j + 3], yp[ch, i : i + 3, j : j + 3]
                mx, my = (win * px).sum(), (win * py).sum()
                vx, vy = (win * (px - mx) ** 2).sum(), (win * (py - my) ** 2).sum()
                cxy = (win * (px - mx) * (py - my)).sum()
                out[ch, i, j] = ((2 * mx * my + 1e-4) * (2 * cxy + 9e-4)) / ((mx**2 + my**2 + 1e-4) * (vx + vy + 9e-4))
    return out


def np_smoothness(f: np.ndarray, beta: float = 0.25) -> float:
    dx = lambda a: a[..., :, 1:] - a[..., :, :-1]  # noqa: E731
    dy = lambda a: a[..., 1:, :] - a[..., :-1, :]  # noqa: E731
    m = lambda a: np.abs(a).mean()  # noqa: E731
    return beta * (m(dx(f)) + m(dy(f))) + (1 - beta) * (m(dx(dx(f))) + m(dy(dx(f))) + m(dx(dy(f))) + m(dy(dy(f))))


def test_ssim_window_values_of_design():
    # docs/design.md: centre 0.1478, edge 0.1183, corner 0.0947 (normalised 3×3 Gaussian, σ = 1.5).
    win = _gaussian_window(F64, torch.device("cpu"))
    assert math.isclose(win.sum().item(), 1.0, abs_tol=1e-15)
    np.testing.assert_allclose(
        win.numpy(), [[0.0947, 0.1183, 0.0947], [0.1183, 0.1478, 0.1183], [0.0947, 0.1183, 0.0947]], atol=5e-5
    )


def test_ssim_matches_independent_implementation_and_is_one_on_identical_images():
    gen = torch.Generator().manual_seed(0)
    x = torch.rand(2, 3, 5, 7, generator=gen, dtype=F64)
    y = (x + 0.2 * torch.rand(2, 3, 5, 7, generator=gen, dtype=F64)).clamp(0, 1)
    out = ssim(x, y)
    assert out.shape == (2, 3, 5, 7)
    for b in range(2):
        np.testing.assert_allclose(out[b].numpy(), np_ssim(x[b].numpy(), y[b].numpy()), atol=1e-12)
    torch.testing.assert_close(ssim(x, x), torch.ones_like(x), atol=1e-12, rtol=0)


def test_ssim_uses_reflect_not_zero_padding():
    # A constant image: reflect padding keeps the border constant too (SSIM of a constant pair
    # with different levels is the luminance term only, the same at every pixel); zero padding
    # (the paper's code) would make border pixels differ.
    x = torch.full((1, 1, 4, 4), 0.5, dtype=F64)
    y = torch.full((1, 1, 4, 4), 0.25, dtype=F64)
    lum = (2 * 0.5 * 0.25 + 1e-4) / (0.5**2 + 0.25**2 + 1e-4)
    torch.testing.assert_close(ssim(x, y), torch.full_like(x, lum), atol=1e-12, rtol=0)


def test_photometric_error_formula():
    gen = torch.Generator().manual_seed(1)
    x = torch.rand(2, 3, 4, 6, generator=gen, dtype=F64)
    y = torch.rand(2, 3, 4, 6, generator=gen, dtype=F64)
    for wt in (0.85, 0.0, 1.0):
        out = photometric_error(x, y, ssim_weight=wt)
        assert out.shape == (2, 1, 4, 6)
        for b in range(2):
            s = np_ssim(x[b].numpy(), y[b].numpy())
            ref = (wt * np.clip((1 - s) / 2, 0, 1) + (1 - wt) * np.abs(x[b].numpy() - y[b].numpy())).mean(0)
            np.testing.assert_allclose(out[b, 0].numpy(), ref, atol=1e-12)
    with pytest.raises(ValueError, match="ssim_weight"):
        photometric_error(x, y, ssim_weight=1.5)


def test_smoothness_matches_independent_implementation_per_sample():
    gen = torch.Generator().manual_seed(2)
    f = torch.rand(3, 2, 5, 6, generator=gen, dtype=F64)
    out = smoothness(f)
    assert out.shape == (3,)
    for b in range(3):
        assert math.isclose(out[b].item(), np_smoothness(f[b].numpy()), abs_tol=1e-12)
    # A linear ramp has constant first and zero second differences: 0.25 · (|a| + |b|).
    v, u = torch.meshgrid(torch.arange(5, dtype=F64), torch.arange(6, dtype=F64), indexing="ij")
    ramp = (0.3 * u - 0.2 * v)[None, None]
    assert math.isclose(smoothness(ramp).item(), 0.25 * (0.3 + 0.2), abs_tol=1e-12)
    assert math.isclose(smoothness(ramp, beta=0.0).item(), 0.0, abs_tol=1e-12)


def test_gradcheck_ssim_and_smoothness():
    # SSIM is smooth everywhere (C1, C2 > 0); smoothness uses |·|, whose kink at 0 random data
    # never hits (differences are ≥ 1e-3 apart from 0 with overwhelming probability; asserted).
    gen = torch.Generator().manual_seed(3)
    x = torch.rand(1, 2, 4, 5, generator=gen, dtype=F64, requires_grad=True)
    y = torch.rand(1, 2, 4, 5, generator=gen, dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(ssim, (x, y), eps=1e-6, atol=1e-6)
    f = torch.rand(2, 2, 4, 5, generator=gen, dtype=F64, requires_grad=True)
    d = f.detach()
    diffs = [d[..., 1:] - d[..., :-1], d[..., 1:, :] - d[..., :-1, :]]
    diffs += [a[..., 1:] - a[..., :-1] for a in diffs] + [a[..., 1:, :] - a[..., :-1, :] for a in diffs]
    assert min(a.abs().min().item() for a in diffs) > 1e-4
    assert torch.autograd.gradcheck(smoothness, (f,), eps=1e-6, atol=1e-6)


def np_group_smoothness(f: np.ndarray, group: int = 3) -> float:
    """One sample ``(C, H, W)``: loops over groups and the (H−1)×(W−1) pixels, the norm written
    out as a sum over the group's channels of both forward differences."""
    c, h, w = f.shape
    total = 0.0
    for g in range(c // group):
        for y in range(h - 1):
            for x in range(w - 1):
                sq = sum(
                    (f[ch, y, x + 1] - f[ch, y, x]) ** 2 + (f[ch, y + 1, x] - f[ch, y, x]) ** 2
                    for ch in range(g * group, (g + 1) * group)
                )
                total += math.sqrt(sq + 1e-24)
    return total / ((c // group) * (h - 1) * (w - 1))


def np_sqrt_sparsity(f: np.ndarray) -> float:
    """One sample ``(C, H, W)``: ``2 m sqrt(|f| / (m + 1e-24) + 1)`` per channel, mean over all."""
    m = np.abs(f).mean(axis=(1, 2), keepdims=True)
    return float((2 * m * np.sqrt(np.abs(f) / (m + 1e-24) + 1)).mean())


def test_group_smoothness_and_sqrt_sparsity_match_numpy_per_sample():
    gen = torch.Generator().manual_seed(7)
    f = (torch.rand(3, 6, 5, 7, generator=gen, dtype=F64) - 0.5) * 0.1
    f[1, :3] = 0.0  # a sample with one all-zero vector field: group norms sqrt(ε), m_c = 0
    gs, sp = group_smoothness(f), sqrt_sparsity(f)
    assert gs.shape == sp.shape == (3,)
    for b in range(3):
        assert math.isclose(gs[b].item(), np_group_smoothness(f[b].numpy()), rel_tol=1e-12)
        assert math.isclose(group_smoothness(f, group=1)[b].item(), np_group_smoothness(f[b].numpy(), 1), rel_tol=1e-12)
        assert math.isclose(sp[b].item(), np_sqrt_sparsity(f[b].numpy()), rel_tol=1e-12)
    # A piecewise-constant 3-vector (0 left of column 3, (3, 4, 0) from it on) costs its border
    # once per vector: 5 on the H−1 pixels of column 2, so 5/(W−1) (+ sqrt(ε) elsewhere), where
    # the per-component first-order smoothness would see |3| + |4|.
    step = torch.zeros(1, 3, 4, 6, dtype=F64)
    step[0, :, :, 3:] = torch.tensor([3.0, 4.0, 0.0], dtype=F64)[:, None, None]
    assert math.isclose(group_smoothness(step).item(), 5 / 5, rel_tol=1e-11)
    with pytest.raises(ValueError, match="group_smoothness"):
        group_smoothness(f[:, :5])
    with pytest.raises(ValueError, match="group_smoothness"):
        group_smoothness(f, group=0)


def test_sqrt_sparsity_of_zero_is_zero_and_its_gradient_holds_m_constant():
    # All zero: m = 0 and 2·0·sqrt(0/ε + 1) = 0, with a finite gradient.
    zero = torch.zeros(2, 3, 4, 5, dtype=F64, requires_grad=True)
    out = sqrt_sparsity(zero)
    assert torch.equal(out, torch.zeros(2, dtype=F64))
    out.sum().backward()
    assert torch.isfinite(zero.grad).all()
    # Nonzero: with m detached, d/df [2 m sqrt(|f|/m + 1)] = 2m · sign(f)/m / (2 sqrt(|f|/m + 1))
    # = sign(f) / sqrt(|f|/m + 1), and the mean over the N = C·H·W elements of a sample divides by N.
    gen = torch.Generator().manual_seed(8)
    f = ((torch.rand(2, 3, 4, 5, generator=gen, dtype=F64) - 0.5) * 0.2).requires_grad_(True)
    sqrt_sparsity(f).sum().backward()
    d = f.detach()
    m = d.abs().mean(dim=(2, 3), keepdim=True)
    want = torch.sign(d) / torch.sqrt(d.abs() / m + 1) / (3 * 4 * 5)
    torch.testing.assert_close(f.grad, want, atol=1e-15, rtol=1e-12)


def test_gradcheck_group_smoothness():
    # sqrt(Σ + ε) is smooth wherever the group norm is not ~0 (random data: ≥ 1e-3, asserted), and
    # the field sizes are those of the objective's smallest scale.
    gen = torch.Generator().manual_seed(9)
    f = torch.rand(2, 6, 4, 5, generator=gen, dtype=F64, requires_grad=True)
    d = f.detach()
    dx, dy = d[..., :-1, 1:] - d[..., :-1, :-1], d[..., 1:, :-1] - d[..., :-1, :-1]
    assert (dx**2 + dy**2).reshape(2, 2, 3, 3, 4).sum(2).sqrt().min() > 1e-3
    assert torch.autograd.gradcheck(group_smoothness, (f,), eps=1e-6, atol=1e-6)
    assert torch.autograd.gradcheck(lambda t: group_smoothness(t, 1), (f,), eps=1e-6, atol=1e-6)


# ----------------------------------------------------------------------------- objective

H, W = 16, 24


def make_batch(b: int = 2, seed: int = 0, dtype=torch.float32, requires_grad: bool = False):
    gen = torch.Generator().manual_seed(seed)
    img_tgt = torch.rand(b, 3, H, W, generator=gen, dtype=dtype)
    img_srcs = (img_tgt[:, None] + 0.1 * torch.rand(b, 2, 3, H, W, generator=gen, dtype=dtype)).clamp(0, 1)
    disps = [0.5 + torch.rand(b, 1, H >> s, W >> s, generator=gen, dtype=dtype) for s in range(3)]
    poses = (torch.rand(b, 2, 6, generator=gen, dtype=dtype) - 0.5) * 0.02
    taus = [(torch.rand(b, 6, H >> s, W >> s, generator=gen, dtype=dtype) - 0.5) * 0.02 for s in range(3)]
    K = torch.tensor([[0.9 * W, 0, 0.5 * W], [0, 0.9 * W, 0.5 * H], [0, 0, 1]], dtype=dtype).expand(b, 3, 3)
    if requires_grad:
        for t in disps + taus + [poses]:
            t.requires_grad_(True)
    return img_tgt, img_srcs, disps, poses, taus, K


def test_objective_keys_and_total_is_the_sum_of_terms():
    out = objective(*make_batch())
    terms = ("inverse", "forward", "smooth_disp", "smooth_tau", "sparse_tau")
    expected = {"total", *terms} | {f"{t}/{s}" for t in ("total",) + terms for s in range(3)}
    assert set(out) == expected
    assert all(v.dim() == 0 and v.dtype == torch.float32 for v in out.values())
    torch.testing.assert_close(out["total"], sum(out[t] for t in terms))
    for t in terms:
        torch.testing.assert_close(out[t], sum(out[f"{t}/{s}"] for s in range(3)))


def test_objective_regularisers_follow_the_formulas():
    # w_s = 0.01 / 2^s times smoothness of the mean-normalised disparity / of tau, and mean|tau|.
    img_tgt, img_srcs, disps, poses, taus, K = make_batch()
    out = objective(img_tgt, img_srcs, disps, poses, taus, K)
    for s in range(3):
        w = 0.01 / 2**s
        d = disps[s] / disps[s].mean(dim=(1, 2, 3), keepdim=True)
        ref_d = np.mean([np_smoothness(d[b].numpy().astype(np.float64)) for b in range(2)]) * w
        ref_t = np.mean([np_smoothness(taus[s][b].numpy().astype(np.float64)) for b in range(2)]) * w
        ref_sp = taus[s].abs().mean().item() * w
        assert math.isclose(out[f"smooth_disp/{s}"].item(), ref_d, rel_tol=1e-5)
        assert math.isclose(out[f"smooth_tau/{s}"].item(), ref_t, rel_tol=1e-5)
        assert math.isclose(out[f"sparse_tau/{s}"].item(), ref_sp, rel_tol=1e-5)


def test_objective_identical_frames_identity_pose_has_zero_inverse_term():
    # Sources equal to the target and zero motion: every inverse warp is the target itself, so
    # SSIM = 1 and L1 = 0 everywhere (for any depth): inverse = 0 under both reductions.
    img_tgt, _, disps, _, _, K = make_batch(b=1, dtype=F64)
    srcs = img_tgt[:, None].expand(1, 2, 3, H, W).contiguous()
    poses = torch.zeros(1, 2, 6, dtype=F64)
    for reduction in ("min", "avg"):
        out = objective(img_tgt, srcs, disps, poses, None, K, reduction=reduction, forward=False)
        assert abs(out["inverse"].item()) < 1e-12
        assert out["forward"].item() == 0 and out["smooth_tau"].item() == 0 and out["sparse_tau"].item() == 0


def test_objective_min_is_twice_the_mean_of_the_pixelwise_minimum():
    # Independent restatement of the inverse term at scale 0 with the public geometry pieces.
    from sfmdepth.geometry import inverse_warp, mean_normalize

    img_tgt, img_srcs, disps, poses, taus, K = make_batch(b=1, seed=4, dtype=F64)
    out_min = objective(img_tgt, img_srcs, disps, poses, taus, K, reduction="min", forward=False)
    out_avg = objective(img_tgt, img_srcs, disps, poses, taus, K, reduction="avg", forward=False)
    depth = 1.0 / mean_normalize(disps[0])
    errs, valids = [], []
    for i in range(2):
        warped, valid = inverse_warp(
            img_srcs[:, i], depth, pose_vec_to_mat(poses[:, i]), K, taus[0][:, 3 * i : 3 * i + 3]
        )
        errs.append(photometric_error(warped, img_tgt))
        valids.append(valid)
    e0 = torch.where(valids[0], errs[0], torch.inf)
    e1 = torch.where(valids[1], errs[1], torch.inf)
    m = torch.minimum(e0, e1)
    ref_min = 2 * m[torch.isfinite(m)].mean()
    ref_avg = errs[0][valids[0]].mean() + errs[1][valids[1]].mean()
    torch.testing.assert_close(out_min["inverse/0"], ref_min, atol=1e-12, rtol=0)
    torch.testing.assert_close(out_avg["inverse/0"], ref_avg, atol=1e-12, rtol=0)
    assert out_min["inverse/0"] < out_avg["inverse/0"]  # 2·min ≤ sum, strictly for random data


def test_objective_translation_regularisers_follow_their_options():
    # tau_sparsity="sqrt" / tau_smoothness="group": w_s times the numpy formulas above on trans_s
    # (the ungated field even with the gate on); the other terms do not move.
    img_tgt, img_srcs, disps, poses, taus, K = make_batch(dtype=F64)
    base = objective(img_tgt, img_srcs, disps, poses, taus, K)
    out = objective(
        img_tgt, img_srcs, disps, poses, taus, K, tau_sparsity="sqrt", tau_smoothness="group", tau_gate=True
    )
    for s in range(3):
        w = 0.01 / 2**s
        ref_sp = np.mean([np_sqrt_sparsity(taus[s][b].numpy()) for b in range(2)]) * w
        ref_gs = np.mean([np_group_smoothness(taus[s][b].numpy()) for b in range(2)]) * w
        assert math.isclose(out[f"sparse_tau/{s}"].item(), ref_sp, rel_tol=1e-12)
        assert math.isclose(out[f"smooth_tau/{s}"].item(), ref_gs, rel_tol=1e-12)
    only = objective(img_tgt, img_srcs, disps, poses, taus, K, tau_sparsity="sqrt")
    torch.testing.assert_close(only["smooth_tau"], base["smooth_tau"], atol=0, rtol=0)
    for term in ("inverse", "forward", "smooth_disp"):
        torch.testing.assert_close(only[term], base[term], atol=0, rtol=0)


def test_objective_gate_multiplies_tau_by_the_rigid_residual_test_and_leaves_automask_off():
    # Scale 0 restated with the public pieces: tau_i · (valid_rigid & (e_rigid > id_i)) in both
    # warps, for each form and reduction; the gate is neither all on nor all off (asserted). The
    # restatement masks no pixel: the gate needs id_i too, but must not switch auto-masking on
    # (which would keep only e < id, a different value here: asserted).
    from sfmdepth.geometry import forward_warp, inverse_warp, mean_normalize

    img_tgt, img_srcs, disps, poses, taus, K = make_batch(b=1, seed=3, dtype=F64)
    poses = poses * 5  # motion the rigid warp does not explain everywhere
    depth = 1.0 / mean_normalize(disps[0])
    identity = [photometric_error(img_srcs[:, i], img_tgt) for i in range(2)]
    for tau_form in ("multiplicative", "additive"):
        errors, fwd = [], 0.0
        for i in range(2):
            T = pose_vec_to_mat(poses[:, i])
            rigid, valid = inverse_warp(img_srcs[:, i], depth, T, K)
            gate = valid & (photometric_error(rigid, img_tgt) > identity[i])
            assert 0.05 < gate.double().mean() < 0.95
            tau = taus[0][:, 3 * i : 3 * i + 3] * gate
            warped, ok = inverse_warp(img_srcs[:, i], depth, T, K, tau, tau_form)
            errors.append(torch.where(ok, photometric_error(warped, img_tgt), torch.inf))
            splat, weight = forward_warp(img_tgt, depth, T, K, tau, None, tau_form)
            fwd = fwd + photometric_error(splat, img_srcs[:, i])[weight > 0].mean()
        best = torch.minimum(*errors)
        want = {
            "min": 2 * best[torch.isfinite(best)].mean(),
            "avg": sum(e[torch.isfinite(e)].mean() for e in errors),
        }
        keep = torch.isfinite(best) & (best < torch.minimum(*identity))  # an empty mean is 0
        masked_min = 2 * torch.where(keep, best, 0.0).sum() / keep.sum().clamp(min=1)
        assert abs(masked_min - want["min"]) > 1e-4
        for reduction in ("min", "avg"):
            kw = dict(reduction=reduction, tau_gate=True, tau_form=tau_form)
            out = objective(img_tgt, img_srcs, disps, poses, taus, K, **kw)
            torch.testing.assert_close(out["inverse/0"], want[reduction], atol=1e-12, rtol=0)
            torch.testing.assert_close(out["forward/0"], fwd, atol=1e-12, rtol=0)


def test_objective_gate_both_multiplies_tau_by_both_sources_gates():
    # Scale 0 restated with the public pieces: tau_i · g_0 · g_1 in both warps, g_i =
    # valid_rigid_i & (e_rigid_i > id_i). The scene makes the rule matter: the product is on for
    # fewer pixels than either source's own gate, and for some (asserted). Refused without the gate.
    from sfmdepth.geometry import forward_warp, inverse_warp, mean_normalize

    img_tgt, img_srcs, disps, poses, taus, K = make_batch(b=1, seed=4, dtype=F64)
    poses = poses * 5  # motion the rigid warp does not explain everywhere
    depth = 1.0 / mean_normalize(disps[0])
    identity = [photometric_error(img_srcs[:, i], img_tgt) for i in range(2)]
    Ts = [pose_vec_to_mat(poses[:, i]) for i in range(2)]
    gates = []
    for i in range(2):
        rigid, valid = inverse_warp(img_srcs[:, i], depth, Ts[i], K)
        gates.append(valid & (photometric_error(rigid, img_tgt) > identity[i]))
    both = gates[0] & gates[1]
    assert 0.02 < both.double().mean() < min(g.double().mean() for g in gates) - 0.01
    errors, fwd = [], 0.0
    for i in range(2):
        tau = taus[0][:, 3 * i : 3 * i + 3] * both
        warped, ok = inverse_warp(img_srcs[:, i], depth, Ts[i], K, tau)
        errors.append(torch.where(ok, photometric_error(warped, img_tgt), torch.inf))
        splat, weight = forward_warp(img_tgt, depth, Ts[i], K, tau, None)
        fwd = fwd + photometric_error(splat, img_srcs[:, i])[weight > 0].mean()
    want = sum(e[torch.isfinite(e)].mean() for e in errors)
    out = objective(img_tgt, img_srcs, disps, poses, taus, K, reduction="avg", tau_gate=True, tau_gate_both=True)
    torch.testing.assert_close(out["inverse/0"], want, atol=1e-12, rtol=0)
    torch.testing.assert_close(out["forward/0"], fwd, atol=1e-12, rtol=0)
    each = objective(img_tgt, img_srcs, disps, poses, taus, K, reduction="avg", tau_gate=True)
    assert abs(each["inverse/0"].item() - want.item()) > 1e-6  # the per-source gate is another value
    with pytest.raises(ValueError, match="tau_gate_both needs tau_gate"):
        objective(img_tgt, img_srcs, disps, poses, taus, K, tau_gate_both=True)


def _gate_detach_grads(batch, **kw):
    img_tgt, img_srcs, disps, poses, taus, K = batch
    out = objective(img_tgt, img_srcs, disps, poses, taus, K, reduction="avg", tau_gate=True, **kw)
    return out, torch.autograd.grad(out["total"], [*disps, poses, *taus])


def _assert_grads(a, b, same: bool) -> None:
    if same:
        for x, y in zip(a, b):
            torch.testing.assert_close(x, y, atol=1e-13, rtol=0)
    else:
        assert max((x - y).abs().max().item() for x, y in zip(a, b)) > 1e-6


def test_objective_detach_both_stops_the_depth_gradient_only_where_both_gates_are_on():
    # The detach rules change gradients only: every value is tau_gate's. Two cases pin where
    # "both" stops the depth's gradient:
    # (1) source t+1 moved out of view (tx = 50 depth units): its rigid warp is valid nowhere, so
    #     its gate is off everywhere and "both" stops nothing: its gradient is the undetached
    #     gate's, while the per-source rule stops it on t−1's gated pixels (a different gradient);
    # (2) the same source twice (same image and pose): the two gates agree pixel by pixel, so
    #     "both" is the per-source rule, and both differ from no detach (some pixel is gated).
    img_tgt, img_srcs, disps, poses, taus, K = make_batch(b=1, seed=3, dtype=F64, requires_grad=True)
    with torch.no_grad():
        poses.mul_(5)  # motion the rigid warp does not explain everywhere
    far = poses.detach().clone()
    far[:, 1, 0] = 50.0
    far.requires_grad_(True)
    same_srcs = img_srcs[:, :1].repeat(1, 2, 1, 1, 1)
    same_poses = poses.detach()[:, :1].repeat(1, 2, 1).requires_grad_(True)
    for case, batch, both_is_undetached in (
        ("t+1 out of view", (img_tgt, img_srcs, disps, far, taus, K), True),
        ("the same source twice", (img_tgt, same_srcs, disps, same_poses, taus, K), False),
    ):
        plain, g_plain = _gate_detach_grads(batch)
        each, g_each = _gate_detach_grads(batch, tau_gate_detach=True)
        both, g_both = _gate_detach_grads(batch, tau_gate_detach=True, tau_gate_detach_both=True)
        for key in plain:
            assert each[key].item() == plain[key].item() == both[key].item(), (case, key)
        _assert_grads(g_each, g_plain, same=False)
        _assert_grads(g_both, g_plain, same=both_is_undetached)
        _assert_grads(g_both, g_each, same=not both_is_undetached)
    with pytest.raises(ValueError, match="tau_gate_detach_both needs tau_gate_detach"):
        objective(img_tgt, img_srcs, disps, poses, taus, K, tau_gate=True, tau_gate_detach_both=True)


def test_objective_is_per_sample_then_batch_mean():
    # Two samples with very different valid-pixel counts: the batch value is the mean of the two
    # single-sample values (per-sample means), not a pooled mean over all pixels.
    a = make_batch(b=1, seed=5)
    b = make_batch(b=1, seed=6)
    b[3].mul_(40.0)  # large motion: few valid pixels in sample b
    both = [
        torch.cat([x, y]) if isinstance(x, torch.Tensor) else [torch.cat([p, q]) for p, q in zip(x, y)]
        for x, y in zip(a, b)
    ]
    for kw in ({}, {"reduction": "avg", "z_temperature": 4.0}):
        out_a, out_b, out_ab = objective(*a, **kw), objective(*b, **kw), objective(*both, **kw)
        for key in out_ab:
            torch.testing.assert_close(out_ab[key], (out_a[key] + out_b[key]) / 2, atol=1e-6, rtol=1e-5)


def test_objective_switches_change_the_right_terms():
    batch = make_batch()
    base = objective(*batch)
    no_fwd = objective(*batch, forward=False)
    assert no_fwd["forward"].item() == 0 and base["forward"].item() > 0
    torch.testing.assert_close(no_fwd["inverse"], base["inverse"])
    img_tgt, img_srcs, disps, poses, taus, K = batch
    no_tau = objective(img_tgt, img_srcs, disps, poses, None, K)
    assert no_tau["smooth_tau"].item() == 0 and no_tau["sparse_tau"].item() == 0
    assert no_tau["inverse"].item() != base["inverse"].item()  # tau enters the warps
    soft = objective(*batch, z_temperature=4.0)
    assert soft["forward"].item() != base["forward"].item()
    torch.testing.assert_close(soft["inverse"], base["inverse"])


def test_objective_gradients_reach_depth_pose_and_translation():
    img_tgt, img_srcs, disps, poses, taus, K = make_batch(requires_grad=True)
    objective(img_tgt, img_srcs, disps, poses, taus, K, z_temperature=4.0)["total"].backward()
    for name, t in (
        [(f"disp{s}", d) for s, d in enumerate(disps)]
        + [("poses", poses)]
        + [(f"tau{s}", t) for s, t in enumerate(taus)]
    ):
        assert t.grad is not None and torch.isfinite(t.grad).all() and t.grad.abs().sum() > 0, name


def test_objective_stays_float32_under_autocast():
    # bfloat16 autocast around the call (as in mixed-precision training) and bfloat16 network
    # outputs: the geometry and photometric terms still run in float32 (same value as float32).
    batch = make_batch()
    ref = objective(*batch)
    img_tgt, img_srcs, disps, poses, taus, K = batch
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = objective(img_tgt, img_srcs, [d.bfloat16().float() for d in disps], poses, taus, K)
        low = objective(img_tgt, img_srcs, [d.bfloat16() for d in disps], poses.bfloat16(), taus, K)
    assert out["total"].dtype == torch.float32 and low["total"].dtype == torch.float32
    exact = objective(img_tgt, img_srcs, [d.bfloat16().float() for d in disps], poses.bfloat16().float(), taus, K)
    torch.testing.assert_close(low["total"], exact["total"], atol=1e-6, rtol=1e-6)
    assert abs(out["total"].item() - ref["total"].item()) < 0.05  # bf16 rounding of the disparities only


def test_objective_loss_scales_keeps_the_finest_scales_terms_exactly():
    # Each scale's terms are computed from its own disparity and field alone (every scale is
    # warped at full size, and nothing is shared across scales but the fixed images), so summing
    # the first k scales must give the k scales' terms of the full objective bit for bit, the
    # scales left out must be 0, and no gradient may reach their disparities or fields.
    batch = make_batch(b=2, seed=5, dtype=F64, requires_grad=True)
    img_tgt, img_srcs, disps, poses, taus, K = batch
    kw = dict(reduction="min", forward=True, automask=True, tau_gate=True)
    full = objective(*batch, **kw)
    for k in (1, 2):
        out = objective(*batch, **kw, loss_scales=k)
        assert set(out) == set(full)
        for name in ("inverse", "forward", "smooth_disp", "smooth_tau", "sparse_tau", "total"):
            for s in range(3):
                want = full[f"{name}/{s}"] if s < k else torch.zeros((), dtype=F64)
                torch.testing.assert_close(out[f"{name}/{s}"], want, atol=0, rtol=0)
            torch.testing.assert_close(out[name], sum(full[f"{name}/{s}"] for s in range(k)), atol=1e-15, rtol=0)
        grads = torch.autograd.grad(out["total"], [*disps, *taus], allow_unused=True)
        for s in range(3):
            for g in (grads[s], grads[3 + s]):
                assert (g is not None and g.abs().max() > 0) if s < k else (g is None or not g.any())
    for bad in (0, 4, True, 2.0):
        with pytest.raises(ValueError, match=r"loss_scales must be an integer in 1\.\.3"):
            objective(*batch, loss_scales=bad)


def test_objective_bad_input():
    img_tgt, img_srcs, disps, poses, taus, K = make_batch()
    with pytest.raises(ValueError, match="reduction"):
        objective(img_tgt, img_srcs, disps, poses, taus, K, reduction="mean")
    with pytest.raises(ValueError, match=r"disps\[1\]"):
        objective(img_tgt, img_srcs, [disps[0], disps[0], disps[2]], poses, taus, K)
    with pytest.raises(ValueError, match=r"taus\[2\]"):
        objective(img_tgt, img_srcs, disps, poses, [taus[0], taus[1], taus[2][:, :3]], K)
    with pytest.raises(ValueError, match="img_srcs"):
        objective(img_tgt, img_srcs[:, :1], disps, poses, taus, K)
    with pytest.raises(ValueError, match="disps"):
        objective(img_tgt, img_srcs, disps[:2], poses, taus, K)
    with pytest.raises(TypeError, match=r"disps\[0\]: dtype torch.float64.*img_tgt"):
        objective(img_tgt, img_srcs, [disps[0].double()] + disps[1:], poses, taus, K)
    # The string options name themselves and their choices, with or without a field.
    for option, choices in (
        ("tau_form", "multiplicative"),
        ("tau_sparsity", "l1"),
        ("tau_smoothness", "paper"),
    ):
        for field in (taus, None):
            with pytest.raises(ValueError, match=f"{option} must be one of .*{choices}.*'bogus'"):
                objective(img_tgt, img_srcs, disps, poses, field, K, **{option: "bogus"})
