"""The supervised ceiling's scale-invariant log loss (``sfmdepth.losses.supervised``) against its
formula written out here in numpy, and the properties it is chosen for.

Held to warpcore's twin in ``tests/parity/test_parity_supervised.py``.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sfmdepth.losses import scale_invariant_log_loss, supervised_objective
from sfmdepth.losses.supervised import valid_gt
from sfmdepth.models import depth_from_disps

F64 = torch.float64


def numpy_silog(pred: np.ndarray, gt: np.ndarray) -> float:
    """Eigen et al. (2014), λ = 1, as the paper writes it: (1/n) Σ g² − (1/n²) (Σ g)², over
    1e-3 < gt < 80, g = log pred − log gt; 0 without a valid pixel."""
    valid = (gt.astype(np.float64) > 1e-3) & (gt.astype(np.float64) < 80.0)
    g = np.log(pred[valid].astype(np.float64)) - np.log(gt[valid].astype(np.float64))
    if g.size == 0:
        return 0.0
    return float(np.mean(g**2) - np.mean(g) ** 2)


def sample(seed: int, b: int = 3, h: int = 8, w: int = 12):
    rng = np.random.default_rng(seed)
    pred = rng.uniform(0.3, 40.0, size=(b, 1, h, w))
    gt = rng.uniform(0.5, 95.0, size=(b, 1, h, w))  # some beyond 80 m (invalid)
    gt[rng.uniform(size=gt.shape) < 0.3] = 0.0  # no data
    return torch.from_numpy(pred), torch.from_numpy(gt)


def test_equals_the_formula_written_in_numpy():
    # The centred form mean((g − ḡ)²) that the loss computes equals the paper's
    # mean(g²) − (mean g)² in exact arithmetic; in float64 they agree to rounding (1e-12).
    pred, gt = sample(0)
    got = scale_invariant_log_loss(pred, gt, valid_gt(gt))
    want = [numpy_silog(pred[i].numpy(), gt[i].numpy()) for i in range(pred.shape[0])]
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-12, atol=1e-12)
    assert got.shape == (3,) and (got > 0.1).all()


@pytest.mark.parametrize("k", [1e-3, 0.37, 3.0, 1000.0])
def test_a_global_scale_of_the_prediction_changes_nothing(k):
    # log(k·pred) − log gt = g + log k: a constant shift of every g, which the variance ignores.
    # This is what makes it a ceiling for a median-scaled evaluation (the scale is not scored).
    pred, gt = sample(1)
    base = scale_invariant_log_loss(pred, gt, valid_gt(gt))
    scaled = scale_invariant_log_loss(k * pred, gt, valid_gt(gt))
    np.testing.assert_allclose(scaled.numpy(), base.numpy(), rtol=1e-12, atol=1e-13)


def test_the_truth_up_to_scale_scores_zero_and_an_empty_sample_scores_zero():
    # pred = 2.5·gt on the valid pixels: g = log 2.5 everywhere, variance 0 (to 1e-15). A sample
    # with no valid pixel has nothing to average: 0 by definition, not NaN (0/0).
    _, gt = sample(2, b=2)
    pred = torch.where(gt > 0, 2.5 * gt, torch.full_like(gt, 7.0))
    gt[1] = 0.0
    got = scale_invariant_log_loss(pred, gt, valid_gt(gt))
    assert abs(got[0].item()) < 1e-15 and got[1].item() == 0.0


def test_pixels_outside_the_mask_reach_neither_value_nor_gradient():
    # A garbage prediction (≤ 0, whose log is −inf/NaN) where the truth is invalid must change
    # nothing, and its gradient must be exactly 0 (not NaN through torch.where).
    pred, gt = sample(3)
    valid = valid_gt(gt)
    bad = torch.where(valid, pred, torch.full_like(pred, -1.0)).requires_grad_(True)
    loss = scale_invariant_log_loss(bad, gt, valid)
    np.testing.assert_array_equal(loss.detach().numpy(), scale_invariant_log_loss(pred, gt, valid).numpy())
    loss.sum().backward()
    assert torch.isfinite(bad.grad).all() and (bad.grad[~valid] == 0).all() and (bad.grad[valid] != 0).any()


def test_gradcheck():
    pred, gt = sample(4, b=2, h=4, w=5)
    pred.requires_grad_(True)
    valid = valid_gt(gt)
    assert torch.autograd.gradcheck(lambda p: scale_invariant_log_loss(p, gt, valid), (pred,))


def test_the_objective_is_the_loss_of_each_scales_depth_summed():
    # Each scale's depth is the one the prediction fuses (depth_from_disps of that scale alone:
    # upsample(1 / (disp_s / mean disp_s))); the objective sums their losses, batch-averaged.
    gen = torch.Generator().manual_seed(5)
    b, h, w = 2, 16, 24
    disps = [0.05 + torch.rand(b, 1, h >> s, w >> s, generator=gen, dtype=F64) for s in range(3)]
    _, gt = sample(5, b=b, h=h, w=w)
    out = supervised_objective(disps, gt)
    per_scale = [scale_invariant_log_loss(depth_from_disps([d], h, w), gt, valid_gt(gt)).mean() for d in disps]
    for s in range(3):
        assert out[f"silog/{s}"].item() == pytest.approx(per_scale[s].item(), rel=1e-12)
        assert out[f"total/{s}"].item() == out[f"silog/{s}"].item()
    assert out["total"].item() == pytest.approx(sum(p.item() for p in per_scale), rel=1e-12)
    # Disparity is mean-normalised and the loss scale-invariant: scaling disps changes nothing.
    scaled = supervised_objective([7.0 * d for d in disps], gt)
    assert scaled["total"].item() == pytest.approx(out["total"].item(), rel=1e-12)


def test_bad_inputs_are_refused_by_name():
    pred, gt = sample(6)
    with pytest.raises(TypeError, match="valid"):
        scale_invariant_log_loss(pred, gt, valid_gt(gt).double())
    with pytest.raises(ValueError, match="depth_gt"):
        scale_invariant_log_loss(pred, gt[:, :, :4], valid_gt(gt))
    disps = [torch.rand(3, 1, 8 >> s, 12 >> s, dtype=F64) + 0.1 for s in range(3)]
    with pytest.raises(ValueError, match="disps\\[1\\]"):
        supervised_objective([disps[0], disps[0], disps[2]], gt)
    with pytest.raises(ValueError, match="list of 3"):
        supervised_objective(disps[:2], gt)
