"""The rewritten objective (issue 22: both sources as one batch, one projection per scale shared
by the inverse and forward warps, the separable SSIM blur with its written-out adjoint, the fixed
images' SSIM moments blurred once) is the same computation as the straightforward one it replaced.

Why the expected values are right: ``objective_before_22`` is the previous implementation, frozen,
which tests/parity held to the warpcore oracle; here the two torch versions run on the same float64
inputs with every option of the objective, and their terms and gradients must agree to float64
rounding (the rewrite sums the same terms in another order: the separable blur instead of the
3×3 window, so agreement is to ~1e-12 relative, not bitwise).
"""

from __future__ import annotations

import itertools

import pytest
import torch
from objective_before_22 import objective as objective_before
from objective_before_22 import ssim as ssim_before

from sfmdepth.losses import objective, photometric_error, ssim
from sfmdepth.losses.photometric import gaussian_blur, ssim_reference

F64 = torch.float64


def _scene(seed: int, with_tau: bool, b: int = 2, h: int = 12, w: int = 20):
    """A small scene whose warps land partly outside the image (so every mask is exercised)."""
    gen = torch.Generator().manual_seed(seed)
    img_tgt = torch.rand(b, 3, h, w, generator=gen, dtype=F64)
    img_srcs = (img_tgt.unsqueeze(1) + 0.2 * torch.rand(b, 2, 3, h, w, generator=gen, dtype=F64)).clamp(0, 1)
    disps = [(0.3 + torch.rand(b, 1, h >> s, w >> s, generator=gen, dtype=F64)).requires_grad_() for s in range(3)]
    poses = (0.05 * torch.randn(b, 2, 6, generator=gen, dtype=F64)).requires_grad_()
    taus = None
    if with_tau:
        taus = [(0.05 * torch.randn(b, 6, h >> s, w >> s, generator=gen, dtype=F64)).requires_grad_() for s in range(3)]
    K = torch.tensor([[10.0, 0.0, w / 2], [0.0, 10.0, h / 2], [0.0, 0.0, 1.0]], dtype=F64).expand(b, 3, 3).clone()
    return img_tgt, img_srcs, disps, poses, taus, K


def _leaves(disps, poses, taus):
    return list(disps) + [poses] + (list(taus) if taus is not None else [])


BASE_OPTIONS = [
    dict(reduction=r, forward=f, automask=a, z_temperature=z)
    for r, f, a, z in itertools.product(("min", "avg"), (True, False), (False, True), (None, 3.0))
]
TAU_OPTIONS = [
    dict(tau_form=form, tau_sparsity=sp, tau_smoothness=sm, tau_gate=gate, tau_gate_detach=det, tau_weight=0.7)
    for form, sp, sm, (gate, det) in itertools.product(
        ("multiplicative", "additive"),
        ("l1", "sqrt"),
        ("paper", "group"),
        ((False, False), (True, False), (True, True)),
    )
]


def _assert_same(options: dict, with_tau: bool, seed: int) -> None:
    img_tgt, img_srcs, disps, poses, taus, K = _scene(seed, with_tau)
    new = objective(img_tgt, img_srcs, disps, poses, taus, K, **options)
    grads_new = torch.autograd.grad(new["total"], _leaves(disps, poses, taus))
    old = objective_before(img_tgt, img_srcs, disps, poses, taus, K, **options)
    grads_old = torch.autograd.grad(old["total"], _leaves(disps, poses, taus))
    assert new.keys() == old.keys()
    for key in old:
        torch.testing.assert_close(new[key], old[key], rtol=1e-11, atol=1e-13, msg=f"{key} with {options}")
    for k, (gn, go) in enumerate(zip(grads_new, grads_old)):
        torch.testing.assert_close(gn, go, rtol=1e-9, atol=1e-12, msg=f"gradient {k} with {options}")


@pytest.mark.parametrize("options", BASE_OPTIONS, ids=lambda o: "-".join(f"{k}={v}" for k, v in o.items()))
def test_rewrite_matches_previous_objective_without_field(options):
    _assert_same(options, with_tau=False, seed=1)


@pytest.mark.parametrize("options", TAU_OPTIONS, ids=lambda o: "-".join(f"{k}={v}" for k, v in o.items()))
@pytest.mark.parametrize("reduction,automask", [("min", False), ("avg", True)])
def test_rewrite_matches_previous_objective_with_field(options, reduction, automask):
    _assert_same(dict(options, reduction=reduction, automask=automask), with_tau=True, seed=2)


def test_separable_ssim_matches_the_3x3_window_and_its_gradient():
    gen = torch.Generator().manual_seed(3)
    x = torch.rand(2, 3, 9, 11, generator=gen, dtype=F64, requires_grad=True)
    y = torch.rand(2, 3, 9, 11, generator=gen, dtype=F64, requires_grad=True)
    torch.testing.assert_close(ssim(x, y), ssim_before(x, y), rtol=1e-12, atol=1e-13)
    upstream = torch.rand(2, 3, 9, 11, generator=gen, dtype=F64)
    new = torch.autograd.grad((ssim(x, y) * upstream).sum(), (x, y))
    old = torch.autograd.grad((ssim_before(x, y) * upstream).sum(), (x, y))
    for gn, go in zip(new, old):
        torch.testing.assert_close(gn, go, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("size", [(2, 2), (2, 5), (7, 3)])
def test_blur_backward_is_the_adjoint(size):
    # gradcheck compares the written-out backward with finite differences of the forward,
    # including the smallest images where both borders reflect onto the same pixel.
    x = torch.rand(1, 2, *size, dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(gaussian_blur, (x,))


def test_reference_moments_give_the_same_error():
    gen = torch.Generator().manual_seed(4)
    x, y = torch.rand(2, 2, 3, 6, 8, generator=gen, dtype=F64)
    torch.testing.assert_close(photometric_error(x, y, y_reference=ssim_reference(y)), photometric_error(x, y))


def test_blur_refuses_images_smaller_than_2x2():
    with pytest.raises(ValueError, match="at least 2×2"):
        gaussian_blur(torch.zeros(1, 1, 1, 5, dtype=F64))


def test_rewrite_keeps_the_gradient_with_respect_to_the_images():
    # The fixed images' SSIM moments are computed once, but still inside the graph: an image that
    # requires a gradient gets the same one as from the previous objective.
    img_tgt, img_srcs, disps, poses, _, K = _scene(5, with_tau=False)
    img_tgt, img_srcs = img_tgt.requires_grad_(), img_srcs.requires_grad_()
    new = torch.autograd.grad(objective(img_tgt, img_srcs, disps, poses, None, K)["total"], (img_tgt, img_srcs))
    old = torch.autograd.grad(objective_before(img_tgt, img_srcs, disps, poses, None, K)["total"], (img_tgt, img_srcs))
    for gn, go in zip(new, old):
        torch.testing.assert_close(gn, go, rtol=1e-9, atol=1e-12)
