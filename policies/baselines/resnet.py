"""ResNet-34 with a PSPNet pyramid pooling head, shared by the PVN3D and Hoang baselines.

PVN3D (He et al., CVPR 2020) uses an ImageNet ResNet-34 with PSPNet's dilated layout (output
stride 8: layer3 dilation 2, layer4 dilation 4) followed by a PSP module (bins 1, 2, 3, 6).  Here
it is trained from scratch (no pretrained weights: the project cannot download any), which the
DVDP paper also does ("retraining each hybrid model from scratch").
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from policies.dvdp.layers import BasicBlock, adaptive_pool, conv_bn_relu, upsample_bilinear


class _Stage(nn.Module):
    def __init__(self, cin: int, cout: int, blocks: int, stride: int, dilation: int):
        super().__init__()
        self.down = (
            nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))
            if stride != 1 or cin != cout
            else None
        )
        self.blocks = nn.ModuleList(
            [BasicBlock(cin, cout, stride, dilation)]
            + [BasicBlock(cout, cout, 1, dilation) for _ in range(blocks - 1)]
        )

    def forward(self, x: Tensor) -> Tensor:
        x = self.blocks[0](x, self.down(x) if self.down is not None else None)
        for b in self.blocks[1:]:
            x = b(x)
        return x


class ResNetPSP(nn.Module):
    """(B,3,S,S) -> PSP features (B, psp_dim, S/8, S/8) and the PSP cells' global vector."""

    def __init__(
        self, blocks: tuple[int, ...], width: int, psp_dim: int, bins: tuple[int, ...] = (1, 2, 3, 6)
    ):
        super().__init__()
        w = width
        self.stem = nn.Sequential(conv_bn_relu(3, w, 7, stride=2), nn.MaxPool2d(3, 2, 1))  # stride 4
        self.layer1 = _Stage(w, w, blocks[0], 1, 1)
        self.layer2 = _Stage(w, 2 * w, blocks[1], 2, 1)  # stride 8
        self.layer3 = _Stage(2 * w, 4 * w, blocks[2], 1, 2)  # dilated, stride 8
        self.layer4 = _Stage(4 * w, 8 * w, blocks[3], 1, 4)
        c = 8 * w
        self.bins = bins
        self.stages = nn.ModuleList(nn.Sequential(nn.Conv2d(c, c // 4, 1), nn.ReLU()) for _ in bins)
        self.bottleneck = conv_bn_relu(c + len(bins) * (c // 4), psp_dim, 1)
        self.out_channels = psp_dim

    def forward(self, x: Tensor) -> tuple[Tensor, list[Tensor]]:
        f = self.layer4(self.layer3(self.layer2(self.layer1(self.stem(x)))))  # (B,8w,S/8,S/8)
        h, w = int(f.shape[-2]), int(f.shape[-1])
        cells = [st(adaptive_pool(f, b)) for b, st in zip(self.bins, self.stages, strict=True)]
        ups = [upsample_bilinear(c, (h, w)) for c in cells]
        return self.bottleneck(torch.cat([f, *ups], 1)), cells
