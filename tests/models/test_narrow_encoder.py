"""The narrow depth encoder ``resnet18-w0.5`` (issue 31): ResNet-18 at half of every width.

Shapes and feature widths, the body's construction (at full widths it is torchvision's
resnet18), its arithmetic against resnet18's (counted), deterministic init, the weights and
checkpoint refusals, and the config option. A training step through the Trainer is in
tests/train/test_narrow_encoder_training.py (it needs the tiny dataset there).
"""

from __future__ import annotations

import pytest
import torch
import torchvision
from torch.utils.flop_counter import FlopCounterMode

from sfmdepth import checkpoint, config
from sfmdepth.models import DepthNet
from sfmdepth.models.depth import DISP_MIN, DISP_SCALE, ENCODERS, NARROW_WIDTHS, Encoder
from sfmdepth.models.resnet import RESNET18_WIDTHS, ResNet18Body

NARROW = "resnet18-w0.5"


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    yield


def test_narrow_widths_are_half_of_resnet18s():
    assert RESNET18_WIDTHS == (64, 64, 128, 256, 512)
    assert NARROW_WIDTHS == (32, 32, 64, 128, 256)


@pytest.mark.parametrize("size", [(64, 224), (128, 416)])
def test_output_shapes_at_every_scale(size):
    # The CPU presets' size and the paper's: disparities at full, 1/2 and 1/4, in the head's range
    # (closed: the untrained net saturates some sigmoids to 0 in float32).
    h, w = size
    net = DepthNet(NARROW, width=0.25).eval()
    with torch.no_grad():
        disps = net(torch.rand(1, 3, h, w))
    assert [tuple(d.shape) for d in disps] == [(1, 1, h, w), (1, 1, h // 2, w // 2), (1, 1, h // 4, w // 4)]
    for d in disps:
        assert torch.isfinite(d).all() and d.min() >= DISP_MIN and d.max() <= DISP_MIN + DISP_SCALE


def test_feature_widths_at_each_stride_and_the_decoder_skips_follow_them():
    # The design's strides (1/2, 1/4, 1/8, 1/16, 1/32: no max-pool, layer1 at stride 2) at half
    # of resnet18's widths; the decoder's encoder skips take those widths.
    net = DepthNet(NARROW, width=0.25)
    feats = net.encoder(torch.rand(2, 3, 64, 224))
    assert [tuple(f.shape[1:]) for f in feats] == [
        (32, 32, 112),
        (32, 16, 56),
        (64, 8, 28),
        (128, 4, 14),
        (256, 2, 7),
    ]
    assert net.upnet[0].in_channels == 256
    assert [b.skip[0].in_channels for b in net.blocks[:4]] == [128, 64, 32, 32]  # layer3 … conv1


def test_the_body_at_resnet18_widths_is_torchvisions_resnet18():
    # Same parameter names and shapes as torchvision's resnet18 (less fc), and the depth net's
    # modification (the strided projection on layer1's first block) lands on both alike.
    ours = ResNet18Body(RESNET18_WIDTHS).state_dict()
    theirs = {
        k: v for k, v in torchvision.models.resnet18(weights=None).state_dict().items() if not k.startswith("fc.")
    }
    assert {k: tuple(v.shape) for k, v in ours.items()} == {k: tuple(v.shape) for k, v in theirs.items()}
    narrow, full = Encoder(NARROW).state_dict(), Encoder("resnet18").state_dict()
    assert list(narrow) == list(full)
    assert narrow["layer1.0.downsample.0.weight"].shape == (32, 32, 1, 1)
    assert narrow["layer1.0.conv1.weight"].shape == (32, 32, 3, 3)
    with pytest.raises(ValueError, match="widths"):
        ResNet18Body((32, 32, 64))


def _forward_flops(module: torch.nn.Module, x: torch.Tensor) -> int:
    counter = FlopCounterMode(display=False)
    with counter, torch.no_grad():
        module(x)
    return counter.get_total_flops()


@pytest.mark.parametrize("size", [(64, 224), (128, 416)])
def test_the_narrow_encoder_does_0_266_of_resnet18s_arithmetic(size):
    # Conv multiply-adds per input pixel (H·W) of the modified resnet18 (FlopCounterMode counts
    # convs only, 2 FLOP each; BN, ReLU and the residual adds are not counted):
    #   conv1   7·7·3·64 at 1/2                                  = 9408/4            = 2352
    #   layer1  4 convs 3·3·64·64 at 1/4, + 1×1 projection 64·64 = (4·36864 + 4096)/16 = 9472
    #   layer2  3·3·64·128 + 3 × 3·3·128·128 + 1×1 64·128, at 1/8 = 524288/64           = 8192
    #   layer3, layer4: the same pattern at double the widths and half the side  = 8192 each
    #   total 2352 + 9472 + 3·8192 = 36400.
    # Halving every width divides each conv's c_in·c_out by 4, except conv1, whose input stays
    # RGB (3 channels): it only halves. Narrow: 2352/2 + (36400 − 2352)/4 = 9688. The ratio
    # 9688/36400 = 0.2662 holds exactly at any size divisible by 32 (all strides are exact).
    h, w = size
    x = torch.rand(1, 3, h, w)
    full = _forward_flops(Encoder("resnet18").eval(), x)
    narrow = _forward_flops(Encoder(NARROW).eval(), x)
    assert full == 2 * 36400 * h * w
    assert narrow == 2 * 9688 * h * w
    assert 0.26 < narrow / full < 0.27
    # Parameters follow the same rule (conv weights quarter, conv1 and the BN vectors halve).
    n_full = sum(p.numel() for p in Encoder("resnet18").parameters())
    n_narrow = sum(p.numel() for p in Encoder(NARROW).parameters())
    assert 0.25 < n_narrow / n_full < 0.26


def test_init_is_deterministic_for_a_seed_and_torchvisions_rule():
    def state(seed: int) -> dict[str, torch.Tensor]:
        torch.manual_seed(seed)
        return DepthNet(NARROW, width=0.125).state_dict()

    a, b, c = state(7), state(7), state(8)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not torch.equal(a["encoder.layer2.0.conv1.weight"], c["encoder.layer2.0.conv1.weight"])
    # torchvision's init: BN weight 1, bias 0; Kaiming normal fan_out, std = sqrt(2 / (c_out·k²)).
    assert torch.equal(a["encoder.bn1.weight"], torch.ones(32)) and torch.equal(a["encoder.bn1.bias"], torch.zeros(32))
    torch.manual_seed(0)
    w = ResNet18Body(NARROW_WIDTHS).layer4[1].conv2.weight  # 256·256·9 samples
    assert w.std().item() == pytest.approx((2 / (256 * 9)) ** 0.5, rel=0.01)


def test_a_resnet18_weights_file_is_refused_by_shape_naming_the_encoder(tmp_path):
    path = tmp_path / "resnet18.pth"
    torch.save(torchvision.models.resnet18(weights=None).state_dict(), path)
    with pytest.raises(ValueError, match=r"conv1.weight has shape \(64, 3, 7, 7\), expected \(32, 3, 7, 7\).*w0.5"):
        DepthNet(NARROW, 0.25, weights_path=path)
    # A narrow encoder's own state dict loads.
    src = DepthNet(NARROW, 0.25)
    mine = tmp_path / "narrow.pth"
    torch.save(src.encoder.state_dict(), mine)
    dst = DepthNet(NARROW, 0.25, weights_path=mine)
    assert all(torch.equal(dst.encoder.state_dict()[k], v) for k, v in src.encoder.state_dict().items())


def test_narrow_checkpoint_weights_do_not_load_into_a_full_width_net(tmp_path):
    # A checkpoint whose weights are narrow but whose config says resnet18 (and the reverse) is
    # the one-line refusal of checkpoint.load_weights, not a 100-line load_state_dict error.
    cfg = config.config_from_preset("cpu-tiny")
    narrow_state = DepthNet(NARROW, cfg.width_mult).state_dict()
    ckpt = {"config": cfg.to_dict(), "depth_net": narrow_state}
    with pytest.raises(checkpoint.CheckpointError) as exc:
        checkpoint.load_weights(DepthNet("resnet18", cfg.width_mult), ckpt, "depth_net", tmp_path / "x.pt")
    msg = str(exc.value)
    assert "\n" not in msg and "do not fit" in msg and "encoder.conv1.weight is (32, 3, 7, 7) in the file" in msg
    full_ckpt = {
        "config": {**cfg.to_dict(), "encoder": NARROW},
        "depth_net": DepthNet("resnet18", cfg.width_mult).state_dict(),
    }
    with pytest.raises(checkpoint.CheckpointError, match=f"encoder '{NARROW}'.*do not fit|do not fit.*'{NARROW}'"):
        checkpoint.load_weights(DepthNet(NARROW, cfg.width_mult), full_ckpt, "depth_net", tmp_path / "y.pt")


def test_config_accepts_the_narrow_encoder_and_names_a_bad_one():
    # config.py lists the names without importing torch; they must be the networks' names.
    field = next(f for f in config.option_fields() if f.name == "encoder")
    assert tuple(field.metadata["choices"]) == ENCODERS
    overrides = config.parse_overrides([f"encoder={NARROW}"])
    for preset in ("cpu-small", "cpu-recipe", "cpu-real", "cpu-synth", "cpu-synth-field", "cpu-tiny"):
        cfg = config.config_from_preset(preset, **overrides)
        cfg.validate()
        assert cfg.encoder == NARROW
        assert config.config_from_preset(preset).encoder == "resnet18"  # no preset's default changed
    with pytest.raises(ValueError, match=r"encoder must be one of .*'resnet18-w0.25'"):
        config.config_from_preset("cpu-synth", **config.parse_overrides(["encoder=resnet18-w0.25"])).validate()
    with pytest.raises(ValueError, match="encoder"):
        DepthNet("resnet18-w0.25")
