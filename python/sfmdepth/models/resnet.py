"""A ResNet-18 body at any channel widths, for the depth net's narrow encoder (issue 31).

torchvision's ``ResNet`` class fixes a BasicBlock net's widths at 64, 64, 128, 256, 512 (its
``width_per_group`` widens Bottlenecks only), so the body is assembled here from torchvision's
``BasicBlock``: ``conv1`` (7×7, stride 2) + BN + ReLU, then four stages of two blocks at strides
1, 2, 2, 2, a 1×1 projection wherever a block changes width or stride. There is no max-pool, no
pooling head and no ``fc``; the :class:`~sfmdepth.models.depth.Encoder` applies the depth net's
modification (``layer1`` at stride 2) to this body exactly as to torchvision's. Parameter names
are torchvision's, so :func:`~sfmdepth.models.depth.load_encoder_weights` reads a state dict of
either, and at :data:`RESNET18_WIDTHS` the tensors have torchvision ``resnet18``'s shapes.
"""

from __future__ import annotations

import torch.nn as nn
from torchvision.models.resnet import BasicBlock

#: torchvision resnet18's widths: ``conv1``, ``layer1``–``layer4``.
RESNET18_WIDTHS = (64, 64, 128, 256, 512)
#: Blocks per stage and the stages' strides (ResNet-18, He et al. 2016, Table 1).
BLOCKS_PER_STAGE = 2
STAGE_STRIDES = (1, 2, 2, 2)


class ResNet18Body(nn.Module):
    """``conv1``, ``bn1``, ``relu``, ``layer1``–``layer4`` of a ResNet-18 with the given widths.

    Args:
        widths: output channels of ``conv1`` and of ``layer1``–``layer4``, e.g. ``(32, 32, 64,
            128, 256)`` for half of :data:`RESNET18_WIDTHS`.

    Initialisation is torchvision's: Kaiming normal (``fan_out``, ReLU gain) for every conv, BN
    weight 1 and bias 0 (no zero-initialised residual branch).
    """

    def __init__(self, widths: tuple[int, int, int, int, int]) -> None:
        super().__init__()
        if len(widths) != 1 + len(STAGE_STRIDES) or min(widths) < 1:
            raise ValueError(f"ResNet18Body: widths must be 5 positive channel counts, got {widths}")
        c_in = widths[0]
        self.conv1 = nn.Conv2d(3, c_in, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(c_in)
        self.relu = nn.ReLU(inplace=True)
        for k, (c_out, stride) in enumerate(zip(widths[1:], STAGE_STRIDES), start=1):
            blocks = []
            for b in range(BLOCKS_PER_STAGE):
                s = stride if b == 0 else 1
                project = None
                if s != 1 or c_in != c_out:
                    project = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride=s, bias=False), nn.BatchNorm2d(c_out))
                blocks.append(BasicBlock(c_in, c_out, s, project))
                c_in = c_out
            setattr(self, f"layer{k}", nn.Sequential(*blocks))
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(module, nn.BatchNorm2d):
                nn.init.ones_(module.weight)
                nn.init.zeros_(module.bias)
