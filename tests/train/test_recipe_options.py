"""The options beyond the paper (docs/recipes.md): each does what its formula says, and the
``paper`` preset keeps the paper's values.

The loss-term options (``automask``, ``tau_weight``) are held to warpcore in
``tests/parity/test_parity_warpcore.py``; here: the trainer-side options and their validation.
"""

from __future__ import annotations

import math

import pytest
import torch

from sfmdepth import config, train
from sfmdepth.models import PoseNet

from tinydata import HEIGHT, WIDTH, TinyDataset


def _tiny(**overrides) -> config.TrainConfig:
    return config.config_from_preset("cpu-tiny", **{"height": HEIGHT, "width": WIDTH, "steps": 8, **overrides})


def test_paper_preset_keeps_the_papers_values():
    # docs/design.md "Networks"/"Objective": pose factor 0.01, the field from the start, weights 1,
    # no auto-masking, a constant learning rate. Any departure must be an explicit option.
    cfg = config.config_from_preset("paper")
    assert (
        cfg.pose_scale,
        cfg.translation_warmup,
        cfg.tau_weight,
        cfg.smooth_weight,
        cfg.automask,
        cfg.lr_schedule,
        cfg.pose_width,
        cfg.disp_head_init,
    ) == (0.01, 0, 1.0, 1.0, False, "constant", None, "kaiming")
    assert config.config_from_preset("cpu-small").pose_scale == 0.01
    # The recipe preset differs from cpu-small in the pose factor only.
    small, recipe = config.config_from_preset("cpu-small").to_dict(), config.config_from_preset("cpu-recipe").to_dict()
    assert {k for k in small if small[k] != recipe[k]} == {"preset", "pose_scale"}
    assert recipe["pose_scale"] == 0.1
    # The real-video preset differs from cpu-recipe in the three options of the real-video studies.
    real = config.config_from_preset("cpu-real").to_dict()
    assert {k for k in recipe if recipe[k] != real[k]} == {"preset", "disp_head_init", "translation", "automask"}
    assert (real["disp_head_init"], real["translation"], real["automask"]) == ("zero", False, True)
    # The synthetic-world preset is the real-video one without auto-masking, with the avg reduction.
    synth = config.config_from_preset("cpu-synth").to_dict()
    assert {k for k in real if real[k] != synth[k]} == {"preset", "automask", "reduction"}
    assert (synth["automask"], synth["reduction"]) == (False, "avg")
    # The moving-objects preset is cpu-synth with the paper's field on, gated by the rigid residual
    # of both sources, with the depth gradient stopped on gated pixels (docs/studies.md, eighth and
    # thirteenth rounds).
    field = config.config_from_preset("cpu-synth-field").to_dict()
    changed = {k for k in synth if synth[k] != field[k]}
    assert changed == {"preset", "translation", "tau_gate", "tau_gate_both", "tau_gate_detach"}
    assert (field["translation"], field["tau_gate"], field["tau_gate_both"], field["tau_gate_detach"]) == (
        True,
        True,
        True,
        True,
    )
    assert (field["tau_gate_detach_both"], field["tau_form"]) == (False, "multiplicative")


def test_translation_field_choices_are_the_torch_constants():
    # sfmdepth.config does not import torch (a config is read and written without it), so it
    # spells the choices out; they must be the tuples the torch code checks against, in the same
    # order, with the paper's first (the default, kept by the paper preset). The gate is a switch.
    import dataclasses
    import subprocess
    import sys

    from sfmdepth.geometry.camera import TAU_FORMS
    from sfmdepth.losses.objective import TAU_SMOOTHNESSES, TAU_SPARSITIES

    fields = {f.name: f for f in dataclasses.fields(config.TrainConfig)}
    paper = config.config_from_preset("paper")
    for name, torch_choices in (
        ("tau_form", TAU_FORMS),
        ("tau_sparsity", TAU_SPARSITIES),
        ("tau_smoothness", TAU_SMOOTHNESSES),
    ):
        assert fields[name].metadata["choices"] == torch_choices, name
        assert fields[name].default == getattr(paper, name) == torch_choices[0], name
    assert fields["tau_gate"].default is False and paper.tau_gate is False
    code = "import sys, sfmdepth.config; assert 'torch' not in sys.modules, 'sfmdepth.config imported torch'"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


@pytest.mark.parametrize(
    "field, value",
    [
        ("pose_scale", 0.0),
        ("pose_scale", -1.0),
        ("translation_warmup", -1),
        ("tau_weight", -0.5),
        ("smooth_weight", -0.5),
        ("pose_width", 0.0),
        ("lr_schedule", "linear"),
    ],
)
def test_bad_option_values_are_refused_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        config.config_from_preset("cpu-tiny", **{field: value})


@pytest.mark.parametrize(
    "needs, option",
    [("tau_gate", "tau_gate_detach"), ("tau_gate_detach", "tau_gate_detach_both"), ("tau_gate", "tau_gate_both")],
)
def test_gate_options_need_their_gate(needs, option):
    # Each refinement of the gate means nothing without what it refines: refused by both names.
    with pytest.raises(ValueError, match=f"{option} needs {needs}"):
        config.config_from_preset("cpu-synth", translation=True, **{option: True})
    on = dict(translation=True, tau_gate=True, tau_gate_detach=True)
    assert getattr(config.config_from_preset("cpu-synth", **{**on, option: True}), option) is True


def test_pose_scale_multiplies_the_pose_head_only():
    # Same weights, output factor 0.1 vs 0.01: the poses are 10× larger, the translation fields
    # (which keep the paper's 0.01) are identical.
    torch.manual_seed(3)
    a = PoseNet(0.25)
    b = PoseNet(0.25, output_scale=0.1)
    b.load_state_dict(a.state_dict())
    # Non-zero outputs: the heads start at zero bias, so perturb them.
    with torch.no_grad():
        for net in (a, b):
            net.pose_pred.bias.fill_(0.3)
    img, srcs = torch.rand(2, 3, 64, 96), torch.rand(2, 2, 3, 64, 96)
    pa, ta = a(img, srcs)
    pb, tb = b(img, srcs)
    torch.testing.assert_close(pb, 10.0 * pa, rtol=1e-6, atol=1e-7)
    for x, y in zip(ta, tb):
        assert torch.equal(x, y)
    with pytest.raises(ValueError, match="output_scale"):
        PoseNet(0.25, output_scale=float("nan"))


def test_translation_warmup_holds_the_field_at_zero(tmp_path):
    trainer = train.Trainer(_tiny(translation_warmup=2), tmp_path / "run", dataset=TinyDataset(), progress=False)
    batch = next(trainer._batches())
    with torch.no_grad():
        for head in trainer.pose_net.masks:  # zero-bias heads give a zero field at init: perturb
            head.bias.fill_(0.5)
    _, taus = trainer.predict_poses(batch)
    assert all(torch.count_nonzero(t) == 0 for t in taus)
    trainer.step = 2  # from step N on the field is the pose net's own
    _, taus = trainer.predict_poses(batch)
    assert all(torch.count_nonzero(t) == t.numel() for t in taus)
    # During the warm-up the field's regularisers are exactly zero.
    trainer.step = 0
    out = trainer.train_step(batch)
    assert float(out["smooth_tau"]) == 0.0 and float(out["sparse_tau"]) == 0.0


def test_cosine_schedule_follows_its_formula():
    cfg = _tiny(lr=1e-3, lr_schedule="cosine", steps=10)
    # lr(n) = lr/10 + (lr − lr/10)(1 + cos(π n / steps))/2: lr at n = 0, the midpoint at n = 5.
    assert train.learning_rate(cfg, 0) == pytest.approx(1e-3)
    assert train.learning_rate(cfg, 5) == pytest.approx(1e-4 + 0.9e-3 * 0.5)
    assert train.learning_rate(cfg, 10) == pytest.approx(1e-4)
    assert train.learning_rate(cfg, 3) == pytest.approx(1e-4 + 0.9e-3 * (1 + math.cos(math.pi * 0.3)) / 2)
    assert train.learning_rate(_tiny(lr=2e-4), 7) == 2e-4  # constant: the paper


def test_the_optimiser_runs_at_the_scheduled_rate(tmp_path):
    trainer = train.Trainer(
        _tiny(lr=1e-3, lr_schedule="cosine", steps=4), tmp_path / "run", dataset=TinyDataset(), progress=False
    )
    batches = trainer._batches()
    seen = []
    for _ in range(3):
        trainer.train_step(next(batches))
        seen.append(trainer.optimizer.param_groups[0]["lr"])
    assert seen == [train.learning_rate(trainer.cfg, n) for n in range(3)]


def test_pose_width_sets_the_pose_nets_own_width():
    depth_net, pose_net = train.build_nets(_tiny(pose_width=0.5))
    narrow = train.build_nets(_tiny())[1]
    assert pose_net.encoder[0].out_channels == 8 and narrow.encoder[0].out_channels == 2  # 16 × width


def test_zero_head_init_starts_from_a_flat_map():
    # disp = 10 · sigmoid(0) + 0.01 = 5.01 at every pixel and scale: the untrained net predicts a
    # constant depth. The other weights are those of the default init (same seed, same draws).
    from sfmdepth.models import DepthNet

    torch.manual_seed(0)
    flat = DepthNet("resnet18", 0.125, head_init="zero").eval()
    torch.manual_seed(0)
    default = DepthNet("resnet18", 0.125).eval()
    with torch.no_grad():
        disps = flat(torch.rand(2, 3, 64, 96))
    for d in disps:
        torch.testing.assert_close(d, torch.full_like(d, 5.01))
    same = {k for k, v in flat.state_dict().items() if torch.equal(v, default.state_dict()[k])}
    assert set(flat.state_dict()) - same == {f"heads.{i}.conv.weight" for i in range(3)}
    with pytest.raises(ValueError, match="head_init"):
        DepthNet("resnet18", 0.125, head_init="xavier")
