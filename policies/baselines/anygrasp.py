"""AnyGrasp baseline encoder (Fang et al., T-RO 2023): points only.

AnyGrasp / GraspNet-baseline encode the scene point cloud with a sparse-convolution ResUNet14
(MinkowskiEngine) and take per-point features at FPS-sampled seed points (graspness-guided in
AnyGrasp).  MinkowskiEngine cannot be used here (CUDA extension, not pure PyTorch), so this is a
stand-in, faithful in structure, not in sparsity:

* voxelisation ("voxel hashing") of the body-frame points into a fixed grid (``voxel_grid`` cells
  over ``voxel_bounds_m``), per-voxel features = occupancy, mean offset in the cell, mean weight
  (the uncertainty weight of DVDP's depth stream), by scatter-add;
* a *dense* 3-D convolutional U-Net (2 downsamplings, skip connections, residual blocks, BN):
  the same receptive-field layout as a sparse U-Net, computed on all cells (empty ones too);
* seed tokens: FPS over the valid points (``seed_points``), each reads its voxel's U-Net feature,
  plus a position embedding -> d_model.  No graspness head (there is nothing to grasp).

Points outside the bounds are ignored by the voxel grid (they can still be seeds; their feature is
then the grid's boundary cell).  Without ``T_base_camera`` the grid is in the pseudo-body frame
(camera at the origin), see ``BackProjector``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from policies.dvdp.encoders import register_encoder
from policies.dvdp.layers import StreamInputs, farthest_point_sample, gather_points, mlp


def conv3(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv3d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm3d(cout), nn.ReLU(inplace=True)
    )


class Res3(nn.Module):
    def __init__(self, c: int):
        super().__init__()
        self.a = conv3(c, c)
        self.b = nn.Sequential(nn.Conv3d(c, c, 3, 1, 1, bias=False), nn.BatchNorm3d(c))

    def forward(self, x: Tensor) -> Tensor:
        return F.relu(x + self.b(self.a(x)))


class DenseUNet3D(nn.Module):
    def __init__(self, cin: int, widths: tuple[int, ...]):
        super().__init__()
        w0, w1, w2 = widths
        self.enc0 = nn.Sequential(conv3(cin, w0), Res3(w0))
        self.enc1 = nn.Sequential(conv3(w0, w1, 2), Res3(w1))
        self.enc2 = nn.Sequential(conv3(w1, w2, 2), Res3(w2))
        self.up1 = nn.ConvTranspose3d(w2, w1, 2, 2)
        self.dec1 = nn.Sequential(conv3(2 * w1, w1), Res3(w1))
        self.up0 = nn.ConvTranspose3d(w1, w0, 2, 2)
        self.dec0 = nn.Sequential(conv3(2 * w0, w0), Res3(w0))
        self.out_channels = w0

    def forward(self, x: Tensor) -> Tensor:
        e0 = self.enc0(x)
        e1 = self.enc1(e0)
        e2 = self.enc2(e1)
        d1 = self.dec1(torch.cat([self.up1(e2), e1], 1))
        return self.dec0(torch.cat([self.up0(d1), e0], 1))


@register_encoder("anygrasp")
class AnyGraspEncoder(nn.Module):
    uses_rgb = False
    uses_depth = True

    def __init__(self, cfg):
        super().__init__()
        if any(g % 4 for g in cfg.voxel_grid):
            raise ValueError(
                f"DVDPConfig.voxel_grid={cfg.voxel_grid} must be divisible by 4 (two downsamplings)"
            )
        self.grid = tuple(int(g) for g in cfg.voxel_grid)
        lo = torch.tensor(cfg.voxel_bounds_m[0::2], dtype=torch.float32)
        hi = torch.tensor(cfg.voxel_bounds_m[1::2], dtype=torch.float32)
        self.register_buffer("lo", lo, persistent=False)
        self.register_buffer(
            "cell", (hi - lo) / torch.tensor(self.grid, dtype=torch.float32), persistent=False
        )
        self.seeds = cfg.seed_points
        self.unet = DenseUNet3D(5, cfg.voxel_widths)
        self.pos_emb = mlp([3, 64, cfg.d_model])
        self.proj = nn.Linear(self.unet.out_channels, cfg.d_model)
        self.ln = nn.LayerNorm(cfg.d_model)

    def voxel_index(self, pts: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """pts (B,N,3) -> flat cell index (B,N), inside-bounds mask, offset in the cell in [0,1)^3."""
        g = torch.tensor(self.grid, device=pts.device)
        f = (pts - self.lo) / self.cell
        ijk = torch.floor(f)
        inside = ((ijk >= 0) & (ijk < g)).all(-1)
        ijk = torch.minimum(torch.clamp(ijk, min=0), (g - 1).to(ijk.dtype)).long()
        flat = (ijk[..., 0] * self.grid[1] + ijk[..., 1]) * self.grid[2] + ijk[..., 2]
        return flat, inside, f - torch.floor(f)

    def voxelise(self, pc: dict[str, Tensor]) -> Tensor:
        """Scatter-mean point features into the dense grid (B, 5, X, Y, Z)."""
        pts, valid, w = pc["pts"], pc["valid"], pc["w"]
        B, N, _ = pts.shape
        V = self.grid[0] * self.grid[1] * self.grid[2]
        flat, inside, off = self.voxel_index(pts)
        keep = (valid & inside).to(pts.dtype)[..., None]  # (B,N,1)
        src = torch.cat([torch.ones_like(w)[..., None], off, w[..., None]], -1) * keep  # (B,N,5)
        acc = torch.zeros(B, V, 5, dtype=pts.dtype, device=pts.device)
        acc = acc.scatter_add(1, flat[..., None].expand(B, N, 5), src)
        cnt = acc[..., :1]
        feat = torch.cat([(cnt > 0).to(pts.dtype), acc[..., 1:] / cnt.clamp_min(1.0)], -1)  # (B,V,5)
        return feat.transpose(1, 2).reshape(B, 5, *self.grid)

    def forward(self, x: StreamInputs) -> Tensor:
        pc = x.pc
        vox = self.unet(self.voxelise(pc))  # (B,w0,X,Y,Z)
        B, C = vox.shape[:2]
        idx = farthest_point_sample(pc["pts"], self.seeds, pc["valid"])  # (B,S)
        seeds = gather_points(pc["pts"], idx)  # (B,S,3)
        flat, _, _ = self.voxel_index(seeds)
        f = gather_points(vox.reshape(B, C, -1).transpose(1, 2), flat)  # (B,S,w0)
        return self.ln(self.proj(f) + self.pos_emb(seeds))  # (B,S,d)
