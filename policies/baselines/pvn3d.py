"""PVN3D baseline encoder (He et al., CVPR 2020): ResNet-34 + PSP on RGB, PointNet++ on points,
DenseFusion-style per-point fusion.

Verified (from the PVN3D paper's architecture description): RGB through a PSPNet with a ResNet-34
backbone, the point cloud through PointNet++, and per-point fusion following DenseFusion (Wang et
al., CVPR 2019): each point's geometric embedding is concatenated with the colour embedding of the
pixel it projects to, a second pair of per-point embeddings is made, a global feature is obtained
by average pooling an MLP of the fused features, and the per-point output concatenates the
per-point and global features.

Deviations: PVN3D propagates features back to every point (PointNet++ feature propagation) and
decodes keypoint offsets / semantics; here the fusion runs at the last set-abstraction level's
centroids (one token each, M = sa_npoints[-1]) and the shared DVDP path decoders replace the
keypoint-voting heads.  The colour embedding of a centroid is bilinearly sampled from the stride-8
PSP map at the centroid's pixel (its sub-sampled pixel in the stored image, kept through FPS).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from policies.dvdp.encoders import register_encoder
from policies.dvdp.layers import PointNet2, StreamInputs, mlp

from .resnet import ResNetPSP


def sample_pixels(fmap: Tensor, uv: Tensor) -> Tensor:
    """Bilinear features at normalised pixels: fmap (B,C,h,w), uv (B,M,2) in [-1,1] -> (B,M,C)."""
    return (
        F.grid_sample(fmap, uv[:, :, None, :], mode="bilinear", align_corners=False)
        .squeeze(-1)
        .transpose(1, 2)
    )


class DenseFusion(nn.Module):
    """Per-point fusion of colour and geometry embeddings (DenseFusion's PoseNetFeat layout)."""

    def __init__(self, c_rgb: int, c_geo: int, d: int):
        super().__init__()
        self.r1, self.g1 = nn.Linear(c_rgb, d // 2), nn.Linear(c_geo, d // 2)
        self.r2, self.g2 = nn.Linear(d // 2, d), nn.Linear(d // 2, d)
        self.glob = mlp([2 * d, 2 * d, 2 * d])
        self.out = nn.Linear(d + 2 * d + 2 * d, d)

    def forward(self, rgb: Tensor, geo: Tensor, valid: Tensor) -> Tensor:
        r1, g1 = F.relu(self.r1(rgb)), F.relu(self.g1(geo))
        e1 = torch.cat([r1, g1], -1)  # (B,M,d)
        e2 = torch.cat([F.relu(self.r2(r1)), F.relu(self.g2(g1))], -1)  # (B,M,2d)
        m = valid[..., None].to(e2.dtype)
        g = (F.relu(self.glob(e2)) * m).sum(1, keepdim=True) / m.sum(1, keepdim=True).clamp_min(
            1.0
        )  # (B,1,2d)
        return self.out(torch.cat([e1, e2, g.expand(-1, e1.shape[1], -1)], -1))  # (B,M,d)


@register_encoder("pvn3d")
class PVN3DEncoder(nn.Module):
    uses_rgb = True
    uses_depth = True

    def __init__(self, cfg):
        super().__init__()
        self.rgb = ResNetPSP(cfg.resnet_blocks, cfg.resnet_width, cfg.psp_dim, cfg.ppm_bins)
        self.points = PointNet2(cfg)
        self.fusion = DenseFusion(cfg.psp_dim, self.points.out_channels, cfg.d_model)
        self.pos_emb = mlp([3, 64, cfg.d_model])
        self.ln = nn.LayerNorm(cfg.d_model)

    def forward(self, x: StreamInputs) -> Tensor:
        fmap, _ = self.rgb(x.img)  # (B,psp,S/8,S/8)
        pc = self.points(x.pc)  # centroids
        rgb = sample_pixels(fmap, pc["uv"])  # (B,M,psp)
        return self.ln(self.fusion(rgb, pc["feat"], pc["valid"]) + self.pos_emb(pc["pts"]))  # (B,M,d)
