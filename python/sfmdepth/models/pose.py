"""Pose and per-pixel translation network (the paper's Table 2).

Input ``concat(I_t, I_{t−1}, I_{t+1})`` (9 channels, mapped from [0, 1] to [−1, 1]); ReLU, biases,
no BN. Encoder ``cnv1``–``cnv5`` (kernels 7, 5, 3, 3, 3; 16…256 channels; stride 2). Pose head
``cnv6``, ``cnv7`` (3×3, 256, stride 2) and ``pose_pred`` (1×1 → 12, linear); the pose is 0.01 ×
its spatial mean, ``(B, 2, 6)`` in ``(tx, ty, tz, rx, ry, rz)`` order for ``[t−1, t+1]``.
Translation decoder from ``cnv5`` (no encoder skips): bilinear ×2 then 3×3 conv at 1/16 (256),
1/8 (128), 1/4 (64, head ``mask3``), 1/2 (32, ``mask2``), full (16, ``mask1``); heads are linear
3×3 convs with 6 channels (3 per source) times 0.01. Widths scale with ``width``.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..geometry.checks import check_tensor
from .depth import STRIDE, _scaled

#: Output scaling of the pose and translation heads (keeps early predictions small).
OUTPUT_SCALE = 0.01
_ENC = ((7, 16), (5, 32), (3, 64), (3, 128), (3, 256))
_POSE = 256
_DEC = (256, 128, 64, 32, 16)


def _conv(c_in: int, c_out: int, kernel: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(c_in, c_out, kernel, stride=stride, padding=kernel // 2)


class PoseNet(nn.Module):
    """Relative poses of the two sources and their per-pixel translation fields.

    Args:
        width: channel width multiplier (1.0 = Table 2).
        output_scale: factor of the pose head (the paper's 0.01; the translation heads keep 0.01).
    """

    def __init__(self, width: float = 1.0, output_scale: float = OUTPUT_SCALE) -> None:
        super().__init__()
        if not width > 0:
            raise ValueError(f"PoseNet: width must be positive, got {width}")
        if not (math.isfinite(output_scale) and output_scale > 0):
            raise ValueError(f"PoseNet: output_scale must be a finite number > 0, got {output_scale}")
        self.output_scale = float(output_scale)
        enc, c = [], 9
        for kernel, ch in _ENC:
            enc.append(_conv(c, _scaled(ch, width), kernel, 2))
            c = _scaled(ch, width)
        self.encoder = nn.ModuleList(enc)
        c5 = c
        self.cnv6 = _conv(c5, _scaled(_POSE, width), 3, 2)
        self.cnv7 = _conv(_scaled(_POSE, width), _scaled(_POSE, width), 3, 2)
        self.pose_pred = nn.Conv2d(_scaled(_POSE, width), 12, 1)
        dec, c = [], c5
        for ch in _DEC:
            dec.append(_conv(c, _scaled(ch, width), 3))
            c = _scaled(ch, width)
        self.decoder = nn.ModuleList(dec)
        self.masks = nn.ModuleList([_conv(_scaled(ch, width), 6, 3) for ch in _DEC[2:]])  # 1/4, 1/2, 1
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.xavier_uniform_(module.weight)
                nn.init.zeros_(module.bias)

    def forward(self, img_tgt: torch.Tensor, img_srcs: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Predict ``T_src_tgt`` pose vectors and translation fields.

        Args:
            img_tgt: ``(B, 3, H, W)`` in [0, 1]; ``H`` and ``W`` divisible by 32.
            img_srcs: ``(B, 2, 3, H, W)`` ``[t−1, t+1]``.

        Returns:
            ``poses`` ``(B, 2, 6)`` and ``taus`` ``[(B, 6, H, W), (B, 6, H/2, W/2), (B, 6, H/4, W/4)]``
            (channels 0–2 for ``t−1``, 3–5 for ``t+1``).
        """
        dims = check_tensor("img_tgt", img_tgt, ("B", 3, "H", "W"))
        check_tensor("img_srcs", img_srcs, ("B", 2, 3, "H", "W"), dims)
        b, _, h, w = img_tgt.shape
        if h % STRIDE or w % STRIDE:
            raise ValueError(f"PoseNet: H and W must be divisible by {STRIDE}, got {h}×{w}")
        x = torch.cat([img_tgt, img_srcs[:, 0], img_srcs[:, 1]], 1) * 2.0 - 1.0
        for conv in self.encoder:
            x = F.relu(conv(x))
        cnv5 = x
        p = F.relu(self.cnv7(F.relu(self.cnv6(cnv5))))
        poses = self.output_scale * self.pose_pred(p).mean(dim=(2, 3)).view(b, 2, 6)

        taus = []
        x = cnv5
        for k, conv in enumerate(self.decoder):
            scale = 2 ** (4 - k)  # 1/16, 1/8, 1/4, 1/2, 1
            x = F.interpolate(x, size=(h // scale, w // scale), mode="bilinear", align_corners=False)
            x = F.relu(conv(x))
            if k >= 2:
                taus.append(OUTPUT_SCALE * self.masks[k - 2](x))
        return poses, taus[::-1]
