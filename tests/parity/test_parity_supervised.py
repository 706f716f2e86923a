"""The supervised ceiling's loss (torch, ``sfmdepth.losses.supervised``) held to warpcore's twin.

Both sides on the same float32 inputs. warpcore takes the logs and both passes of the variance in
f64; torch runs in the dtype it is given:

* float64 torch: the loss of given depths is the same arithmetic up to the order of summation
  (agreement ~1e-12, held to ``TOL64`` = 1e-9). The objective's depths are not: warpcore forms
  ``Z_s`` in f32 as in its photometric objective (normalise, invert, resize: ≤ 3 roundings,
  relative 1.8e-7), which moves each ``g`` by as much and the variance by at most
  ``2·max|g − ḡ|·1.8e-7`` ≲ 2e-6 for log ratios within ±5 (observed 1e-8): held to ``TOL``.
* float32 torch (what training runs): each ``log`` is good to half an ulp of its value (≤ 4.4 for
  depths up to 80 m: ulp 4.8e-7), so each ``g`` is off by ≲ 5e-7 and ``mean((g − ḡ)²)`` by about
  ``2·std(g)·5e-7`` plus the float32 summation of up to 128·416 terms (relative ~1e-6 with torch's
  pairwise sums). For the O(1) log ratios below that is ≲ 3e-6: held to ``TOL`` = 1e-5, the
  tolerance of the other parity tests.

The valid set is decided by the same comparison on both sides, kitti-eval's: the float32 true
depth widened to f64 against ``1e-3 < gt < 80`` (so float32(1e-3) = 1.00000005e-3 is valid on both
sides), and no pixel can fall in on one side and out on the other.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sfmdepth.losses import scale_invariant_log_loss, supervised_objective
from sfmdepth.losses.supervised import GT_MAX_DEPTH, GT_MIN_DEPTH, valid_gt

wc = pytest.importorskip("warpcore")
if not hasattr(wc, "supervised_objective"):
    pytest.skip("warpcore bindings not built (run `make dev`)", allow_module_level=True)

TOL, TOL64 = 1e-5, 1e-9
DTYPES = [pytest.param(torch.float64, id="torch64"), pytest.param(torch.float32, id="torch32")]
SIZES = [pytest.param((2, 24, 36), id="24x36"), pytest.param((1, 128, 416), id="128x416")]


def npy(t: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(t.detach().cpu().float().numpy())


def true_depth(gen: torch.Generator, b: int, h: int, w: int, sparse: bool) -> torch.Tensor:
    """A smooth depth in [2, 90) m with sky (0) on top and values beyond 80 m (invalid), or a
    LiDAR-like sparse version of it (5 % of the pixels, the rest 0)."""
    coarse = torch.rand(b, 1, max(h // 6, 2), max(w // 6, 2), generator=gen)
    depth = 2.0 + 88.0 * torch.nn.functional.interpolate(coarse, size=(h, w), mode="bilinear", align_corners=False)
    depth[:, :, : h // 6] = 0.0
    if sparse:
        depth = torch.where(torch.rand(b, 1, h, w, generator=gen) < 0.05, depth, torch.zeros_like(depth))
    return depth


def case(seed: int, b: int, h: int, w: int, sparse: bool):
    gen = torch.Generator().manual_seed(seed)
    gt = true_depth(gen, b, h, w, sparse)
    disps = [0.05 + torch.rand(b, 1, h >> s, w >> s, generator=gen) for s in range(3)]
    pred = 0.5 + 40.0 * torch.rand(b, 1, h, w, generator=gen)
    return gt, disps, pred


def test_the_valid_range_is_the_same_on_both_sides():
    # The evaluation protocol's range, one constant per side.
    assert (GT_MIN_DEPTH, GT_MAX_DEPTH) == (wc.GT_MIN_DEPTH, wc.GT_MAX_DEPTH) == (1e-3, 80.0)


@pytest.mark.parametrize("size", SIZES)
@pytest.mark.parametrize("sparse", [False, True], ids=["dense", "sparse"])
@pytest.mark.parametrize("dtype", DTYPES)
def test_scale_invariant_log_loss(size, sparse, dtype):
    b, h, w = size
    gt, _, pred = case(1, b, h, w, sparse)
    got = scale_invariant_log_loss(pred.to(dtype), gt.to(dtype), valid_gt(gt.to(dtype)))
    ref = wc.scale_invariant_log_loss(npy(pred[:, 0]), npy(gt[:, 0]))
    tol = TOL64 if dtype == torch.float64 else TOL
    np.testing.assert_allclose(got.double().numpy(), np.asarray(ref, dtype=np.float64), rtol=0, atol=tol)
    assert (got > 0.01).all()  # random predictions: far from the trivial 0


@pytest.mark.parametrize("size", SIZES)
@pytest.mark.parametrize("sparse", [False, True], ids=["dense", "sparse"])
@pytest.mark.parametrize("dtype", DTYPES)
def test_supervised_objective(size, sparse, dtype):
    b, h, w = size
    gt, disps, _ = case(2, b, h, w, sparse)
    out = supervised_objective([d.to(dtype) for d in disps], gt.to(dtype))
    per_sample = [wc.supervised_objective([npy(d[i, 0]) for d in disps], npy(gt[i, 0])) for i in range(b)]
    assert (
        set(out)
        == set(per_sample[0])
        == {"total", "silog"} | {f"{t}/{s}" for t in ("total", "silog") for s in range(3)}
    )
    tol = TOL  # f32 depths on warpcore's side whatever torch's dtype (module docstring)
    for key, value in out.items():  # torch averages over the batch; warpcore is per sample
        ref = float(np.mean([r[key] for r in per_sample]))
        assert abs(value.item() - ref) <= tol, f"{key}: torch {value.item():.10g} vs warpcore {ref:.10g}"


def test_the_bounds_are_compared_like_kitti_eval():
    # float32(1e-3) is 1.00000005e-3 > 1e-3: valid for kitti-eval (which widens to f64) and so on
    # both sides here; 80 is exact in float32 and excluded. A torch comparison in float32 would
    # round the bound up to the same float32 and drop the pixel.
    gt = torch.tensor([1e-3, 5e-4, 80.0, 79.9], dtype=torch.float32)
    assert valid_gt(gt).tolist() == [True, False, False, True]
    pred = torch.tensor([1.0, 1.0, 1.0, 3.0]).view(1, 1, 2, 2)
    got = scale_invariant_log_loss(pred, gt.view(1, 1, 2, 2), valid_gt(gt.view(1, 1, 2, 2)))
    ref = wc.scale_invariant_log_loss(npy(pred[0, 0]), npy(gt.view(2, 2)))
    # Two valid pixels: the variance of two log ratios a, b is ((a − b)/2)².
    lo, hi = (float(np.float32(v)) for v in (1e-3, 79.9))  # the float32 values, widened
    a, b = np.log(1.0) - np.log(lo), np.log(3.0) - np.log(hi)
    assert got.item() == pytest.approx(((a - b) / 2) ** 2, rel=1e-6)
    assert ref == pytest.approx(((a - b) / 2) ** 2, rel=1e-12)


def test_a_sample_without_true_depth_scores_zero_on_both_sides():
    # Nothing valid (sky, or everything beyond 80 m): 0 by definition, not NaN, and no gradient.
    gt = torch.tensor([0.0, 80.0, 95.0, 5e-4]).repeat(12 * 16 // 4).view(1, 1, 12, 16)
    disps = [torch.rand(1, 1, 12 >> s, 16 >> s) + 0.1 for s in range(3)]
    for d in disps:
        d.requires_grad_(True)
    out = supervised_objective(disps, gt)
    assert out["total"].item() == 0.0
    assert wc.supervised_objective([npy(d[0, 0]) for d in disps], npy(gt[0, 0]))["total"] == 0.0
    out["total"].backward()
    assert all(torch.equal(d.grad, torch.zeros_like(d)) for d in disps)
