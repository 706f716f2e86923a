"""The speed options (docs/design.md "Speed"): each changes how a step runs, not what it computes.

Why the expected values are right: channels-last and torch.compile reorder float32 arithmetic
only, so one training step must give the eager NCHW step's losses and gradients to float32
rounding as a deep net amplifies it (batch norm over two 32×64 samples divides by small
variances: observed 2e-5 relative on the losses, 2e-4 on the gradients, so the bound is 1e-3); bf16 autocast computes the nets in bfloat16 (8 bits of mantissa, relative error
≤ 2^-8 per operation), so its losses may differ by about a percent, never more than a few, while
the objective itself still runs in float32 (its terms are float32 tensors) and the weights, the
optimiser state and the checkpoint stay float32. Run on CPU so that the GPU paths cannot rot.
"""

from __future__ import annotations

import pytest
import torch

from sfmdepth import config, train

from tinydata import HEIGHT, WIDTH, TinyDataset


def _trainer(tmp_path, name: str, **overrides) -> train.Trainer:
    cfg = config.config_from_preset(
        "cpu-tiny", **{"height": HEIGHT, "width": WIDTH, "steps": 4, "translation": True, **overrides}
    )
    return train.Trainer(cfg, tmp_path / name, dataset=TinyDataset(augment=False), progress=False)


def _one_step(trainer: train.Trainer) -> tuple[dict, dict, dict]:
    """Losses and gradients of one forward/backward, and the weights after a whole step."""
    batch = next(trainer._batches())
    disps = trainer.predict_depth(batch)
    losses = trainer.compute_losses(batch, disps, *trainer.predict_poses(batch))
    losses["total"].backward()
    grads = {name: p.grad.clone() for name, p in trainer.depth_net.named_parameters()}
    trainer.optimizer.zero_grad(set_to_none=True)
    trainer.train_step(batch)
    return {k: v.item() for k, v in losses.items()}, grads, trainer.state_dict()["depth_net"]


def _assert_same_step(tmp_path, rtol: float, gradients: bool = True, **option) -> None:
    base_losses, base_grads, base_weights = _one_step(_trainer(tmp_path, "base"))
    losses, grads, weights = _one_step(_trainer(tmp_path, "option", **option))
    assert losses.keys() == base_losses.keys()
    for key, value in base_losses.items():
        assert losses[key] == pytest.approx(value, rel=rtol, abs=1e-7), key
    # Gradients, not weights after the step, carry the comparison: NAdam's first update is about
    # lr·sign(g), so a gradient of 1e-12 against 0 moves a weight by lr either way.
    scale = max(g.abs().max().item() for g in base_grads.values())
    for key, value in base_grads.items() if gradients else ():
        torch.testing.assert_close(grads[key], value, rtol=rtol, atol=rtol * scale, msg=key)
    assert weights.keys() == base_weights.keys()  # same key names: checkpoints stay interchangeable
    assert all(weights[k].dtype == v.dtype for k, v in base_weights.items())


def test_channels_last_gives_the_same_step(tmp_path):
    trainer = _trainer(tmp_path, "layout", channels_last=True)
    assert trainer.depth_net.encoder.conv1.weight.is_contiguous(memory_format=torch.channels_last)
    _assert_same_step(tmp_path, rtol=1e-3, channels_last=True)


def test_bf16_autocast_runs_the_nets_in_bf16_and_the_objective_in_float32(tmp_path):
    trainer = _trainer(tmp_path, "amp", amp="bf16")
    batch = next(trainer._batches())
    disps = trainer.predict_depth(batch)
    poses, taus = trainer.predict_poses(batch)
    assert {d.dtype for d in disps} == {torch.bfloat16} and poses.dtype == torch.bfloat16
    losses = trainer.compute_losses(batch, disps, poses, taus)
    assert {v.dtype for v in losses.values()} == {torch.float32}
    assert all(p.dtype == torch.float32 for p in trainer.depth_net.parameters())
    # One whole step: the losses within bf16's rounding of the float32 step (observed 4e-4
    # relative on the photometric terms, 2 % on the smoothness of the finest disparity, whose
    # neighbour differences bf16 rounds). The weight gradients of a freshly initialised net are not held: in bf16 they
    # point another way (cosine 0.61 to the float32 gradients here), which is why bf16 is an
    # option whose effect on learning is measured before any preset uses it (docs/design.md).
    _assert_same_step(tmp_path, rtol=5e-2, gradients=False, amp="bf16")


def test_amp_choices_are_checked():
    with pytest.raises(ValueError, match="amp must be one of"):
        config.config_from_preset("cpu-tiny", amp="fp8").validate()


@pytest.mark.heavy
def test_torch_compile_gives_the_same_step(tmp_path):
    # Inductor on CPU compiles C++ for both nets, forward and backward: 7 minutes on two cores
    # (measured with another build running), so `make test-heavy`, not `make test`.
    _assert_same_step(tmp_path, rtol=1e-3, compile=True)
