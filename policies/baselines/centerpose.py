"""CenterPose baseline encoder (Lin et al., ICRA 2022): RGB only, DLA-34 with DLA-up / IDA-up.

Verified against the paper's description and CenterPose's public design: a DLA-34 trunk with
DLA-up/IDA-up to a stride-4, 64-channel map (CenterNet's ``DLASeg``), no depth input and no PPM.
CenterPose's keypoint / cuboid heads are dropped (they predict object keypoints, not paths): the
stride-4 map is average-pooled to a ``token_grid`` x ``token_grid`` grid, each cell projected to
d_model with a learned 2-D cell embedding; those tokens are the decoder memory.  Deformable
convolutions are plain 3x3 convolutions, as in the DVDP trunk.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from policies.dvdp.encoders import register_encoder
from policies.dvdp.layers import DLASeg, StreamInputs, adaptive_pool


@register_encoder("centerpose")
class CenterPoseEncoder(nn.Module):
    uses_rgb = True
    uses_depth = False

    def __init__(self, cfg):
        super().__init__()
        self.grid = cfg.token_grid
        self.rgb = DLASeg(cfg.dla_levels, cfg.dla_channels)
        self.proj = nn.Sequential(nn.Linear(self.rgb.out_channels, cfg.d_model), nn.LayerNorm(cfg.d_model))
        self.cell_emb = nn.Parameter(torch.randn(self.grid * self.grid, cfg.d_model) * 0.02)

    def forward(self, x: StreamInputs) -> Tensor:
        f = self.rgb(x.img)  # (B,64,S/4,S/4)
        g = adaptive_pool(f, self.grid).flatten(2).transpose(1, 2)  # (B,G*G,64)
        return self.proj(g) + self.cell_emb  # (B,G*G,d)
