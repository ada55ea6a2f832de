"""Hoang et al. baseline encoder ("Graspability-aware object pose estimation in cluttered scenes",
IEEE RA-L 9(4), 2024, pp. 3124-3130): an RGB-D encoder.

What could be verified here: only the citation (title, venue, authors) and what the DVDP paper
says of it -- an RGB-D method whose RGB backbone is ResNet-based and uses a Pyramid Pooling Module
(DVDP section IV-C).  The RA-L paper itself was not available offline, so its exact layers could
NOT be checked.  This encoder is therefore a reconstruction from those facts plus the title:

* RGB: ResNet-34 + PSP (as PVN3D, stride 8), giving a dense colour map and the PSP cells;
* depth: PointNet++ (SSG, as DVDP's depth stream);
* per-point colour-geometry fusion (DenseFusion style, as PVN3D);
* "graspability-aware": a learned per-point score g_i = sigmoid(MLP(token_i)) gates each point
  token, i.e. the network learns which scene points matter (for docking: the station), and the
  PSP cells are appended as global context tokens.

Treat its Table I row as "a ResNet+PPM RGB-D encoder with learned point saliency", not as a
verified re-implementation of Hoang et al.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from policies.dvdp.encoders import register_encoder
from policies.dvdp.layers import PointNet2, StreamInputs, mlp

from .pvn3d import DenseFusion, sample_pixels
from .resnet import ResNetPSP


@register_encoder("hoang")
class HoangEncoder(nn.Module):
    uses_rgb = True
    uses_depth = True

    def __init__(self, cfg):
        super().__init__()
        self.rgb = ResNetPSP(cfg.resnet_blocks, cfg.resnet_width, cfg.psp_dim, cfg.ppm_bins)
        self.points = PointNet2(cfg)
        self.fusion = DenseFusion(cfg.psp_dim, self.points.out_channels, cfg.d_model)
        self.pos_emb = mlp([3, 64, cfg.d_model])
        self.grasp = mlp([cfg.d_model, cfg.d_model // 2, 1])
        c4 = 8 * cfg.resnet_width // 4
        self.cell_proj = nn.Linear(c4, cfg.d_model)
        self.cell_emb = nn.Parameter(torch.randn(sum(b * b for b in cfg.ppm_bins), cfg.d_model) * 0.02)
        self.ln = nn.LayerNorm(cfg.d_model)

    def forward(self, x: StreamInputs) -> Tensor:
        fmap, cells = self.rgb(x.img)
        pc = self.points(x.pc)
        tok = self.fusion(sample_pixels(fmap, pc["uv"]), pc["feat"], pc["valid"]) + self.pos_emb(pc["pts"])
        tok = tok * torch.sigmoid(self.grasp(tok))  # graspability (saliency) gate (B,M,d)
        ctx = self.cell_proj(torch.cat([c.flatten(2) for c in cells], 2).transpose(1, 2)) + self.cell_emb
        return self.ln(torch.cat([tok, ctx], 1))  # (B, M + 50, d)
