"""sfmdepth.models: network shapes and activations (docs/design.md "Networks"), width multiplier,
local weights loader and the prediction fusion."""

from __future__ import annotations

import torch
import pytest

from sfmdepth.geometry import mean_normalize
from sfmdepth.models import DepthNet, PoseNet, depth_from_disps
from sfmdepth.models.depth import DISP_MIN, DISP_SCALE


def n_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_depthnet_resnet50_paper_size_shapes_and_range():
    # The paper configuration at 128×416: disparities at full, 1/2, 1/4, each 10·sigmoid + 0.01.
    # Training mode (batch statistics): an untrained net in eval mode has unit running stats and
    # saturates the sigmoid, which would hide a wrong activation.
    torch.manual_seed(0)
    net = DepthNet("resnet50").train()
    print(f"\nDepthNet(resnet50, width 1.0): {n_params(net):,} parameters")
    with torch.no_grad():
        disps = net(torch.rand(1, 3, 128, 416))
    assert [tuple(d.shape) for d in disps] == [(1, 1, 128, 416), (1, 1, 64, 208), (1, 1, 32, 104)]
    for d in disps:
        assert d.min() > DISP_MIN and d.max() < DISP_SCALE + DISP_MIN
        # 10·sigmoid(x) + 0.01 of an O(1) pre-activation: spread over the range, mean near 5.
        assert 1.0 < d.mean() < 9.0 and d.std() > 0.1


def test_depthnet_encoder_features_sit_at_the_design_strides():
    # Max-pool removed, layer1 at stride 2: 1/2 (64), 1/4 (256), 1/8 (512), 1/16 (1024), 1/32 (2048).
    net = DepthNet("resnet50")
    feats = net.encoder(torch.rand(1, 3, 64, 96))
    assert [tuple(f.shape[1:]) for f in feats] == [
        (64, 32, 48),
        (256, 16, 24),
        (512, 8, 12),
        (1024, 4, 6),
        (2048, 2, 3),
    ]
    small = DepthNet("resnet18", width=0.25)
    feats = small.encoder(torch.rand(1, 3, 64, 96))
    assert [tuple(f.shape[1:]) for f in feats] == [(64, 32, 48), (64, 16, 24), (128, 8, 12), (256, 4, 6), (512, 2, 3)]


def decoder_widths(net: DepthNet) -> list[int]:
    return [net.upnet[0].out_channels] + [b.xconcat[0].out_channels for b in net.blocks]


def test_width_multiplier_scales_the_decoder_channels():
    # Table 1 widths (1024; 512, 256, 128, 64, 32) times the multiplier; the encoder is unchanged.
    full, half = DepthNet("resnet18", 1.0), DepthNet("resnet18", 0.5)
    assert decoder_widths(full) == [1024, 512, 256, 128, 64, 32]
    assert decoder_widths(half) == [512, 256, 128, 64, 32, 16]
    assert n_params(half.encoder) == n_params(full.encoder)
    assert n_params(half) < n_params(full)
    print(f"\nDepthNet(resnet18): width 1.0 {n_params(full):,}, width 0.5 {n_params(half):,} parameters")
    pose, pose_half = PoseNet(1.0), PoseNet(0.5)
    assert [c.out_channels for c in pose.encoder] == [16, 32, 64, 128, 256]
    assert [c.out_channels for c in pose_half.encoder] == [8, 16, 32, 64, 128]
    assert [c.out_channels for c in pose_half.decoder] == [128, 64, 32, 16, 8]
    print(f"PoseNet: width 1.0 {n_params(pose):,}, width 0.5 {n_params(pose_half):,} parameters")


def test_small_depthnet_batch_and_gradients():
    torch.manual_seed(1)
    net = DepthNet("resnet18", width=0.25)
    disps = net(torch.rand(2, 3, 64, 96))
    assert [tuple(d.shape) for d in disps] == [(2, 1, 64, 96), (2, 1, 32, 48), (2, 1, 16, 24)]
    sum(d.mean() for d in disps).backward()
    assert net.encoder.conv1.weight.grad.abs().sum() > 0
    assert all(h.conv.weight.grad.abs().sum() > 0 for h in net.heads)


def test_posenet_shapes_and_output_scale():
    # Table 2: poses (B, 2, 6) = 0.01 · spatial mean; translation fields of 6 channels at full,
    # 1/2, 1/4, times 0.01; untrained outputs are therefore small.
    torch.manual_seed(2)
    net = PoseNet()
    print(f"\nPoseNet(width 1.0): {n_params(net):,} parameters")
    poses, taus = net(torch.rand(2, 3, 128, 416), torch.rand(2, 2, 3, 128, 416))
    assert poses.shape == (2, 2, 6)
    assert [tuple(t.shape) for t in taus] == [(2, 6, 128, 416), (2, 6, 64, 208), (2, 6, 32, 104)]
    assert poses.abs().max() < 0.1 and max(t.abs().max() for t in taus) < 0.1
    # The pose is exactly 0.01 × the spatial mean of pose_pred (checked through a hook).
    seen = {}
    net.pose_pred.register_forward_hook(lambda m, i, o: seen.setdefault("pred", o))
    poses, _ = net(torch.rand(1, 3, 64, 64), torch.rand(1, 2, 3, 64, 64))
    torch.testing.assert_close(poses, 0.01 * seen["pred"].mean(dim=(2, 3)).view(1, 2, 6))


def test_posenet_input_order_matters():
    # concat(I_t, I_{t−1}, I_{t+1}): swapping the two sources changes the prediction.
    torch.manual_seed(3)
    net = PoseNet(0.25)
    tgt, srcs = torch.rand(1, 3, 64, 64), torch.rand(1, 2, 3, 64, 64)
    p1, _ = net(tgt, srcs)
    p2, _ = net(tgt, srcs.flip(1))
    assert not torch.allclose(p1, p2)


def test_sizes_must_be_multiples_of_32():
    with pytest.raises(ValueError, match="divisible by 32"):
        DepthNet("resnet18", 0.25)(torch.rand(1, 3, 64, 100))
    with pytest.raises(ValueError, match="divisible by 32"):
        PoseNet(0.25)(torch.rand(1, 3, 48, 64), torch.rand(1, 2, 3, 48, 64))
    with pytest.raises(ValueError, match="img_srcs"):
        PoseNet(0.25)(torch.rand(1, 3, 64, 64), torch.rand(1, 3, 3, 64, 64))
    with pytest.raises(ValueError, match="encoder"):
        DepthNet("vgg16")


def test_weights_loader_round_trip_and_errors(tmp_path):
    # A torchvision-format state dict (with the fc head) saved locally loads into the encoder.
    src = DepthNet("resnet18", 0.25)
    state = dict(src.encoder.state_dict())
    state["fc.weight"] = torch.zeros(1000, 512)
    state["fc.bias"] = torch.zeros(1000)
    path = tmp_path / "resnet18.pth"
    torch.save(state, path)
    dst = DepthNet("resnet18", 0.25, weights_path=path)
    for key, value in src.encoder.state_dict().items():
        torch.testing.assert_close(dst.encoder.state_dict()[key], value, atol=0, rtol=0)
    with pytest.raises(FileNotFoundError, match="missing.pth"):
        DepthNet("resnet18", 0.25, weights_path=tmp_path / "missing.pth")
    bad = tmp_path / "bad.pth"
    torch.save({"conv1.weight": torch.zeros(64, 3, 7, 7)}, bad)
    with pytest.raises(ValueError, match="missing"):
        DepthNet("resnet18", 0.25, weights_path=bad)
    with pytest.raises(ValueError, match="unexpected|does not match"):
        DepthNet("resnet50", 0.25, weights_path=path)


def test_depth_from_disps_is_the_mean_of_upsampled_normalised_depths():
    # Independent restatement: interpolate(1 / (d / mean d)) averaged over scales. A constant
    # pyramid normalises to 1 at every scale, so the fused depth is exactly 1.
    gen = torch.Generator().manual_seed(4)
    disps = [0.1 + torch.rand(2, 1, 16 >> s, 24 >> s, generator=gen, dtype=torch.float64) for s in range(3)]
    out = depth_from_disps(disps, 32, 48)
    ref = (
        sum(
            torch.nn.functional.interpolate(1 / mean_normalize(d), size=(32, 48), mode="bilinear", align_corners=False)
            for d in disps
        )
        / 3
    )
    torch.testing.assert_close(out, ref, atol=1e-12, rtol=0)
    const = [torch.full((1, 1, 8 >> s, 8 >> s), 3.0 + s) for s in range(3)]
    torch.testing.assert_close(depth_from_disps(const, 8, 8), torch.ones(1, 1, 8, 8))
    with pytest.raises(ValueError, match="disps"):
        depth_from_disps([], 8, 8)


def test_objective_gradients_reach_every_head_of_both_networks():
    # End to end at the cpu-tiny size: the loss must train the depth heads (all three scales),
    # the pose head (through the warps) and the translation heads (through warps + regularisers).
    from sfmdepth.losses import objective

    torch.manual_seed(5)
    depth_net, pose_net = DepthNet("resnet18", 0.125), PoseNet(0.125)
    img_tgt = torch.rand(2, 3, 32, 64)
    img_srcs = (img_tgt[:, None] + 0.1 * torch.rand(2, 2, 3, 32, 64)).clamp(0, 1)
    K = torch.tensor([[30.0, 0, 32], [0, 30.0, 16], [0, 0, 1]]).expand(2, 3, 3)
    disps = depth_net(img_tgt)
    poses, taus = pose_net(img_tgt, img_srcs)
    objective(img_tgt, img_srcs, disps, poses, taus, K, z_temperature=4.0)["total"].backward()
    heads = {f"disp head {s}": h.conv.weight for s, h in enumerate(depth_net.heads)}
    heads.update({"pose_pred": pose_net.pose_pred.weight})
    heads.update({f"mask head {s}": m.weight for s, m in enumerate(pose_net.masks)})
    for name, weight in heads.items():
        assert weight.grad is not None and torch.isfinite(weight.grad).all() and weight.grad.abs().sum() > 0, name
