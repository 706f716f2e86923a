"""Depth network: modified ResNet encoder + the ASPP-style decoder of the paper's Table 1.

Encoder (a ResNet body, random init, nothing downloaded): the max-pool after ``conv1`` is
removed and ``layer1`` gets stride 2, so the features sit at 1/2 (``conv1``), 1/4 (``layer1``),
1/8, 1/16 and 1/32 (``layer4``). ``resnet50`` and ``resnet18`` are torchvision's; ``resnet18-w0.5``
is a ResNet-18 with every width halved (``models/resnet.py``), a quarter of resnet18's arithmetic.
Input images in [0, 1] are mapped to [−1, 1] (the paper's code).

Decoder (Table 1): from 1/32 up to full resolution, five blocks. A block takes the coarser
feature ``X``, upsamples it (bilinear ×2) and runs a 1×1 conv (``conv``, the block's input
width), then ``conv_1`` (1×1), ``conv_2`` (3×3, rate r0) and ``conv_3`` (3×3, rate r1, on
``conv_1 ‖ conv_2``), the encoder skip (BN + ELU of the encoder feature, then 1×1; the last
block has none and uses ``conv4_4``, 3×3 at rate 12 on ``conv4_2 ‖ conv4_3`` instead) and, from
the third block on, ``skipx_1``: a 1×1 conv of the previous block's upsampled input. They are
fused by concat + 1×1 (``xconcat``, BN, no activation). Rates (2, 4) at the three coarse blocks
and (3, 6) at the two fine ones. Every conv has BN, then ELU unless Table 1 says "none"; the
heads ``disp2, disp3, disp4`` (1/4, 1/2, full) are ``10 · sigmoid(conv3×3) + 0.01`` without BN.
Channel widths (1024, 512, 256, 128, 64, 32 for ResNet-50) scale with ``width``.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Optional, Union

import torch
import torch.nn as nn
import torch.nn.functional as F
import torchvision

from ..geometry.checks import check_tensor
from .resnet import RESNET18_WIDTHS, ResNet18Body

#: Disparity head: ``DISP_SCALE · sigmoid(·) + DISP_MIN`` (paper's code, ``nets.py``).
DISP_SCALE = 10.0
DISP_MIN = 0.01
#: Input sizes must be multiples of the encoder's total stride.
STRIDE = 32

#: ResNet-18 at half of every width: a quarter of the multiply-adds of every conv but ``conv1``
#: (whose input stays RGB), 0.266 of resnet18's encoder arithmetic (docs/design.md "Networks").
NARROW_WIDTHS = tuple(c // 2 for c in RESNET18_WIDTHS)
#: encoder name -> (body builder, output channels of ``conv1`` and ``layer1``–``layer4``). The
#: decoder's skips take these widths. config.py's ``encoder`` choices list the same names.
_ENCODERS = {
    "resnet50": (partial(torchvision.models.resnet50, weights=None), (64, 256, 512, 1024, 2048)),
    "resnet18": (partial(torchvision.models.resnet18, weights=None), RESNET18_WIDTHS),
    "resnet18-w0.5": (partial(ResNet18Body, NARROW_WIDTHS), NARROW_WIDTHS),
}
#: The encoder names, for config validation (tests hold config.py's choices to them).
ENCODERS = tuple(_ENCODERS)
#: Table 1 widths: ``upnet`` and the (input, output) widths of the five decoder blocks.
_UPNET = 1024
_BLOCKS = ((1024, 512), (512, 256), (256, 128), (128, 64), (64, 32))
_RATES = ((2, 4), (2, 4), (2, 4), (3, 6), (3, 6))


def _scaled(channels: int, width: float) -> int:
    return max(1, int(round(channels * width)))


class ConvBN(nn.Sequential):
    """Conv (no bias) → BN → optional ELU, 'same' padding for odd kernels."""

    def __init__(self, c_in: int, c_out: int, kernel: int = 1, rate: int = 1, act: bool = True) -> None:
        layers: list[nn.Module] = [
            nn.Conv2d(c_in, c_out, kernel, padding=rate * (kernel // 2), dilation=rate, bias=False),
            nn.BatchNorm2d(c_out),
        ]
        if act:
            layers.append(nn.ELU())
        super().__init__(*layers)


def _up2(x: torch.Tensor) -> torch.Tensor:
    return F.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=False)


class DecoderBlock(nn.Module):
    """One ASPP-style up-sampling block of Table 1 (returns the fused feature and its ``conv``)."""

    def __init__(
        self,
        c_prev: int,
        c_in: int,
        c_out: int,
        rates: tuple[int, int],
        c_skip: Optional[int],
        c_skip2: Optional[int],
    ) -> None:
        super().__init__()
        r0, r1 = rates
        self.conv = ConvBN(c_prev, c_in, 1, act=False)
        self.conv_1 = ConvBN(c_in, c_out, 1)
        self.conv_2 = ConvBN(c_in, c_out, 3, r0)
        self.conv_3 = ConvBN(2 * c_out, c_out, 3, r1)
        if c_skip is not None:
            self.skip_pre = nn.Sequential(nn.BatchNorm2d(c_skip), nn.ELU())
            self.skip = ConvBN(c_skip, c_out, 1)
        else:
            self.skip_pre = None
            self.skip = ConvBN(2 * c_out, c_out, 3, 2 * r1)  # conv4_4: rate 12 in the last block
        self.skip2 = ConvBN(c_skip2, c_out, 1) if c_skip2 is not None else None
        n_fused = 4 + (self.skip2 is not None)
        self.xconcat = ConvBN(n_fused * c_out, c_out, 1, act=False)

    def forward(
        self, x: torch.Tensor, enc: Optional[torch.Tensor], prev_conv: Optional[torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        conv = self.conv(_up2(x))
        c1 = self.conv_1(conv)
        c2 = self.conv_2(conv)
        c3 = self.conv_3(torch.cat([c1, c2], 1))
        if self.skip_pre is not None:
            skip = self.skip(self.skip_pre(enc))
        else:
            skip = self.skip(torch.cat([c2, c3], 1))
        parts = [c1, c2, c3, skip]
        if self.skip2 is not None:
            parts.append(self.skip2(_up2(prev_conv)))
        return self.xconcat(torch.cat(parts, 1)), conv


class DispHead(nn.Module):
    """``disp = 10 · sigmoid(conv3×3(x)) + 0.01`` (with bias, no BN)."""

    def __init__(self, c_in: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c_in, 1, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return DISP_SCALE * torch.sigmoid(self.conv(x)) + DISP_MIN


class Encoder(nn.Module):
    """ResNet body without max-pool, ``layer1`` at stride 2 (five feature maps)."""

    def __init__(self, name: str) -> None:
        super().__init__()
        if name not in _ENCODERS:
            raise ValueError(f"DepthNet: encoder must be one of {sorted(_ENCODERS)}, got {name!r}")
        build, self.channels = _ENCODERS[name]
        self.name = name
        net = build()
        self.conv1, self.bn1, self.relu = net.conv1, net.bn1, net.relu
        self.layer1, self.layer2, self.layer3, self.layer4 = net.layer1, net.layer2, net.layer3, net.layer4
        first = self.layer1[0]
        if isinstance(first, torchvision.models.resnet.Bottleneck):
            first.conv2.stride = (2, 2)  # torchvision puts the stride on the 3×3 conv
            first.downsample[0].stride = (2, 2)
        else:
            # BasicBlock c → c (64, or 32 narrow) has no projection: add one so the residual can be strided.
            c = first.conv1.in_channels
            first.conv1.stride = (2, 2)
            first.downsample = nn.Sequential(nn.Conv2d(c, c, 1, stride=2, bias=False), nn.BatchNorm2d(c))
            nn.init.kaiming_normal_(first.downsample[0].weight, mode="fan_out", nonlinearity="relu")
            first.stride = 2

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        f0 = self.relu(self.bn1(self.conv1(x)))
        f1 = self.layer1(f0)
        f2 = self.layer2(f1)
        f3 = self.layer3(f2)
        f4 = self.layer4(f3)
        return [f0, f1, f2, f3, f4]


class DepthNet(nn.Module):
    """Disparity network of the paper (Table 1), outputs at full, 1/2 and 1/4 resolution.

    Args:
        encoder: ``"resnet50"`` (paper), ``"resnet18"`` (small CPU presets) or
            ``"resnet18-w0.5"`` (ResNet-18 at half of every width, for CPU budgets).
        width: decoder width multiplier (1.0 = Table 1); the encoder's widths are the encoder's.
        weights_path: optional local file with a torchvision ResNet ``state_dict`` for the encoder
            (for instance ImageNet weights the user saved with
            ``torch.save(torchvision.models.resnet50(weights="IMAGENET1K_V2").state_dict(), path)``
            on a machine with network access). ``fc.*`` keys are ignored; any other missing or
            unexpected key is an error. Nothing is ever downloaded. ``resnet18-w0.5`` has
            torchvision's parameter names at half the widths: no ImageNet file fits it (a
            resnet18 file is refused by its first shape), one saved from a narrow encoder does.
        head_init: ``kaiming`` (like every decoder conv) or ``zero``: the disparity heads' weights
            start at 0, so the untrained net predicts a flat map (beyond the paper).
    """

    def __init__(
        self,
        encoder: str = "resnet50",
        width: float = 1.0,
        weights_path: Optional[Union[str, Path]] = None,
        head_init: str = "kaiming",
    ) -> None:
        super().__init__()
        if not width > 0:
            raise ValueError(f"DepthNet: width must be positive, got {width}")
        self.encoder = Encoder(encoder)
        enc_ch = self.encoder.channels
        self.upnet_pre = nn.Sequential(nn.BatchNorm2d(enc_ch[4]), nn.ELU())
        self.upnet = ConvBN(enc_ch[4], _scaled(_UPNET, width), 1, act=False)
        blocks = []
        c_prev = _scaled(_UPNET, width)
        prev_in = None
        for k, ((c_in, c_out), rates) in enumerate(zip(_BLOCKS, _RATES)):
            c_in, c_out = _scaled(c_in, width), _scaled(c_out, width)
            c_skip = enc_ch[3 - k] if k < 4 else None  # layer3, layer2, layer1, conv1, none
            c_skip2 = prev_in if k >= 2 else None  # skipx_1 from the third block on (Table 1)
            blocks.append(DecoderBlock(c_prev, c_in, c_out, rates, c_skip, c_skip2))
            c_prev, prev_in = c_out, c_in
        self.blocks = nn.ModuleList(blocks)
        self.heads = nn.ModuleList([DispHead(_scaled(c, width)) for _, c in _BLOCKS[2:]])  # 1/4, 1/2, 1
        for name, module in self.named_modules():
            if name.startswith("encoder"):
                continue  # the body's own (torchvision's) init
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_in", nonlinearity="relu")
                if module.bias is not None:
                    nn.init.zeros_(module.bias)
        if head_init not in ("kaiming", "zero"):
            raise ValueError(f"DepthNet: head_init must be 'kaiming' or 'zero', got {head_init!r}")
        if head_init == "zero":
            # Every head starts at sigmoid(0): a flat disparity map, i.e. the constant-depth
            # prediction, instead of a random pattern of saturated sigmoids.
            for head in self.heads:
                nn.init.zeros_(head.conv.weight)
        if weights_path is not None:
            load_encoder_weights(self.encoder, weights_path)

    def forward(self, img: torch.Tensor) -> list[torch.Tensor]:
        """Disparities of an image batch.

        Args:
            img: ``(B, 3, H, W)`` in [0, 1]; ``H`` and ``W`` divisible by 32.

        Returns:
            ``[disp full (B, 1, H, W), disp 1/2 (B, 1, H/2, W/2), disp 1/4 (B, 1, H/4, W/4)]``,
            each in (0.01, 10.01).
        """
        check_tensor("img", img, ("B", 3, "H", "W"))
        h, w = img.shape[-2:]
        if h % STRIDE or w % STRIDE:
            raise ValueError(f"DepthNet: H and W must be divisible by {STRIDE}, got {h}×{w}")
        feats = self.encoder(img * 2.0 - 1.0)
        x = self.upnet(self.upnet_pre(feats[4]))
        prev_conv = None
        disps = []
        for k, block in enumerate(self.blocks):
            enc = feats[3 - k] if k < 4 else None
            x, prev_conv = block(x, enc, prev_conv)
            if k >= 2:
                disps.append(self.heads[k - 2](x))
        return disps[::-1]


def load_encoder_weights(encoder: Encoder, weights_path: Union[str, Path]) -> None:
    """Load a local torchvision ResNet ``state_dict`` into ``encoder`` (``fc.*`` ignored).

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the file is not a state dict, or keys/shapes do not match the encoder.
    """
    path = Path(weights_path)
    if not path.is_file():
        raise FileNotFoundError(f"DepthNet: weights file not found: {path}")
    if path.stat().st_size == 0:
        raise ValueError(f"DepthNet: weights file {path} is empty (0 bytes)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for a file that is not a state dict
        reason = str(exc).split("\n")[0].split(" Re-running `torch.load`")[0].strip()
        if "weights_only" in reason:
            reason = "it holds objects other than tensors and plain values"
        raise ValueError(f"DepthNet: weights file {path} is not a torch state dict: {reason}") from None
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise ValueError(f"DepthNet: {path} does not hold a state dict (got {type(state).__name__})")
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    own = encoder.state_dict()
    # The strided projection added to resnet18's first block has no ImageNet counterpart.
    optional = (
        {k for k in own if k.startswith("layer1.0.downsample.")}
        if "layer1.0.downsample.0.weight" not in state
        else set()
    )
    missing = sorted(set(own) - set(state) - optional)
    unexpected = sorted(set(state) - set(own))
    if missing or unexpected:
        raise ValueError(
            f"DepthNet: {path} does not match the encoder: missing {missing[:5]}"
            f"{'…' if len(missing) > 5 else ''}, unexpected {unexpected[:5]}{'…' if len(unexpected) > 5 else ''}"
        )
    for key, value in state.items():
        if own[key].shape != value.shape:
            raise ValueError(
                f"DepthNet: {path}: {key} has shape {tuple(value.shape)}, expected {tuple(own[key].shape)} "
                f"(encoder {encoder.name!r})"
            )
    encoder.load_state_dict(state, strict=False)
