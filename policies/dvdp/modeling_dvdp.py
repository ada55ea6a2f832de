"""DVDP: end-to-end visual docking path network (paper section III-B), in one readable file.

Data flow (shapes for the paper's ``dvdp`` config, batch B, stored image H x W):

    rgb (B,H,W,3) uint8 -> resize 512x512 -> DLA-34 + DLA-up/IDA-up -> F_DLA (B,64,128,128)
        -> PPM bins 1,2,3,6 (512 ch each) -> f_GAP (B,2048) -> MLP -> z (B,2048)
        -> RGB tokens F_R (B, 1+4+9+36+1 = 51, d)          [PPM cells + z, see RGBTokens]
    depth (B,H,W) -> stride-5 pixels -> X = D_Omega Diag(z) (cached D = K^-1 U~) -> body frame
        -> weights from Sigma = J sigma_d^2 J^T -> FPS 1024 -> PointNet++ SA (256, 64)
        -> F_D (B, 64, 256) (+ centroid position embedding)
    cross-attention: Q = F_D W_Q, K/V = F_R W_K/V, A = softmax_j phi(Q_i, K_j)
        F_Fused = LN(Q + A V)  (B, 64, d)                 [residual on the query side, see below]
    two decoders (positions, orientations), memory = F_Fused, T = Q = 32 steps:
        training: teacher forcing, start token + GT shifted right + positional embedding, causal mask
        inference: greedy step-by-step decoding; orientations L2-normalised
    loss = 0.63 * mean ||p - p^||_1 + 0.37 * mean ||o - o^||_1

Choices the paper leaves open (all documented where they are made):

* Deformable convolutions of DLA-up/IDA-up are plain 3x3 conv + BN + ReLU (no DCN in pure torch).
* f_GAP: each PPM branch is pooled to b x b cells and projected to fap_dim/4 channels; PSPNet would
  upsample the cells to 128x128 before the global pooling.  With piecewise-constant upsampling every
  cell covers the same area, so GAP(upsample(cells)) == mean(cells) exactly: we take the mean of
  the cells (100x cheaper) and never build the upsampled map.  Branches have no BatchNorm (a 1x1
  cell at batch 1 cannot be batch-normalised in training).
* RGB tokens F_R: the paper defines only the single vector z, but softmax over one key is
  identically 1 and the attention would degenerate to a constant.  We use the 50 PPM cells (they
  keep *where* in the image things are, each with a learned cell embedding) plus z as a 51st
  global token: M = 51 keys, cheap, and z still reaches the fused features.
* Residual: the paper writes LN(F_R + F_Cross), but F_Cross = A V has one row per *query* (depth
  token), F_R one per key.  We add the residual on the query side, LN(Q + A V) with Q = F_D W_Q, the
  standard transformer form; F_Fused therefore has one token per depth centroid (M_D = 64).
* phi(q, k) = w^T GELU(W_1 q + W_2 k + b) + c: the additive (Bahdanau) form keeps the pairwise
  tensor at (B, N, M, score_hidden) instead of concatenating (q, k) pairs.
* Depth points: pixels at offsets s//2 + s*i (block centres); depth outside [min, max] or 0 is
  masked.  Without T_base_camera the optical->body rotation (z fwd -> x fwd) is applied with zero
  translation so every encoder sees a body-like frame.  Uncertainty-aware pooling: the SA max-pool
  runs over w_j * h_j with the raw weights w = 1 / (1 + tr(Sigma) / sigma_ref^2) in (0, 1], so
  uncertain (far) neighbourhoods are damped against near ones; with ReLU features this stays a
  symmetric function.
* Ball query takes the k nearest neighbours inside the radius (vectorised top-k), padding with the
  nearest one, instead of the reference CUDA kernel's "first k in index order".
* Decoder: pre-LN transformer decoder layers (self-attention, cross-attention to memory, FFN);
  learned positional embeddings; dropout 0 by default.  The two decoders are independent and each
  conditions on its own previous outputs, as in the paper.

Inference speed (CPU, batch 1; none of this changes parameters, configs or, beyond float rounding,
outputs):

* AR decoding is KV-cached: each step runs the layers on the newest token only, the memory's
  cross-attention keys / values are computed once per sequence, and both decoders run stacked
  (one ``baddbmm`` per linear layer of both, :func:`generate_pair`).  ``generate(use_cache=False)``
  keeps the prefix-recomputing reference.  Greedy decoding of an *untrained* unit-norm decoder
  amplifies rounding differences (1e-7 -> ~1e-4 over 32 steps; the reference loop moves as much
  between 1 and 2 threads), so equality is asserted per step (== teacher forcing on its own
  outputs) and, end to end, on small models.
* FPS stays exact (no voxel hashing; configs unchanged) and runs its sequential loop in NumPy on
  CPU (bit-identical indices, ~10x less per-step dispatch); the torch loop remains for export / GPU.
* The resize gathers the two source rows / columns of every output pixel from the uint8 image
  before converting to float (:class:`ImagePreprocessor`), normalisation folded into one affine.
* :func:`inference_copy` gives an eval copy with BatchNorm folded and NHWC (channels_last) convs.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .configuration_dvdp import DVDPConfig

log = logging.getLogger(__name__)

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
# camera optical (x right, y down, z fwd) -> body (x fwd, y left, z up), used without T_base_camera
R_BODY_OPTICAL = ((0.0, 0.0, 1.0), (-1.0, 0.0, 0.0), (0.0, -1.0, 0.0))


def _exporting() -> bool:
    return torch.onnx.is_in_onnx_export() or torch.jit.is_tracing()


# ============================================================================================
# RGB stream: DLA-34 with DLA-up / IDA-up (CenterNet / CenterPose layout)
# ============================================================================================


def conv_bn_relu(cin: int, cout: int, k: int = 3, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    pad = dilation * (k // 2)
    return nn.Sequential(
        nn.Conv2d(cin, cout, k, stride, pad, dilation=dilation, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class BasicBlock(nn.Module):
    """ResNet basic block; ``residual`` may be passed in (DLA trees project it themselves)."""

    def __init__(self, cin: int, cout: int, stride: int = 1, dilation: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, dilation, dilation=dilation, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, dilation, dilation=dilation, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)

    def forward(self, x: Tensor, residual: Tensor | None = None) -> Tensor:
        residual = x if residual is None else residual
        out = F.relu(self.bn1(self.conv1(x)))
        return F.relu(self.bn2(self.conv2(out)) + residual)


class Root(nn.Module):
    """DLA aggregation node: 1x1 conv over the concatenated children."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, 1, bias=False)
        self.bn = nn.BatchNorm2d(cout)

    def forward(self, *xs: Tensor) -> Tensor:
        return F.relu(self.bn(self.conv(torch.cat(xs, 1))))


class Tree(nn.Module):
    """Hierarchical deep aggregation tree of DLA (Yu et al. 2018), levels >= 1."""

    def __init__(
        self, levels: int, cin: int, cout: int, stride: int = 1, level_root: bool = False, root_dim: int = 0
    ):
        super().__init__()
        if root_dim == 0:
            root_dim = 2 * cout
        if level_root:
            root_dim += cin
        if levels == 1:
            self.tree1: nn.Module = BasicBlock(cin, cout, stride)
            self.tree2: nn.Module = BasicBlock(cout, cout, 1)
            self.root = Root(root_dim, cout)
        else:
            self.tree1 = Tree(levels - 1, cin, cout, stride, root_dim=0)
            self.tree2 = Tree(levels - 1, cout, cout, root_dim=root_dim + cout)
        self.levels = levels
        self.level_root = level_root
        self.downsample = nn.MaxPool2d(stride, stride) if stride > 1 else None
        self.project = (
            nn.Sequential(nn.Conv2d(cin, cout, 1, bias=False), nn.BatchNorm2d(cout)) if cin != cout else None
        )

    def forward(
        self, x: Tensor, residual: Tensor | None = None, children: list[Tensor] | None = None
    ) -> Tensor:
        children = [] if children is None else children
        bottom = self.downsample(x) if self.downsample is not None else x
        residual = self.project(bottom) if self.project is not None else bottom
        if self.level_root:
            children.append(bottom)
        x1 = self.tree1(x, residual)
        if self.levels == 1:
            x2 = self.tree2(x1)
            return self.root(x2, x1, *children)
        children.append(x1)
        return self.tree2(x1, children=children)


class DLA(nn.Module):
    """DLA-34 trunk: returns the 6 levels, strides 1, 2, 4, 8, 16, 32."""

    def __init__(self, levels: tuple[int, ...], channels: tuple[int, ...]):
        super().__init__()
        c = channels
        self.base_layer = conv_bn_relu(3, c[0], 7)
        self.level0 = nn.Sequential(*[conv_bn_relu(c[0], c[0]) for _ in range(levels[0])])
        self.level1 = nn.Sequential(
            conv_bn_relu(c[0], c[1], stride=2), *[conv_bn_relu(c[1], c[1]) for _ in range(levels[1] - 1)]
        )
        self.level2 = Tree(levels[2], c[1], c[2], 2, level_root=False)
        self.level3 = Tree(levels[3], c[2], c[3], 2, level_root=True)
        self.level4 = Tree(levels[4], c[3], c[4], 2, level_root=True)
        self.level5 = Tree(levels[5], c[4], c[5], 2, level_root=True)

    def forward(self, x: Tensor) -> list[Tensor]:
        x = self.base_layer(x)
        out = []
        for i in range(6):
            x = getattr(self, f"level{i}")(x)
            out.append(x)
        return out


def _bilinear_up(conv: nn.ConvTranspose2d) -> None:
    """CenterNet's fill_up_weights: a depthwise transposed conv initialised as bilinear upsampling."""
    w = conv.weight.data
    f = math.ceil(w.size(2) / 2)
    c = (2 * f - 1 - f % 2) / (2.0 * f)
    for i in range(w.size(2)):
        for j in range(w.size(3)):
            w[0, 0, i, j] = (1 - abs(i / f - c)) * (1 - abs(j / f - c))
    for ch in range(1, w.size(0)):
        w[ch, 0] = w[0, 0]


class IDAUp(nn.Module):
    """Iterative deep aggregation up: project, upsample and merge layers[startp+1:endp] in place.

    CenterNet's DeformConv (DCNv2 + BN + ReLU) is replaced by a plain 3x3 conv + BN + ReLU.
    """

    def __init__(self, o: int, channels: list[int], up_f: list[int]):
        super().__init__()
        for i in range(1, len(channels)):
            f = int(up_f[i])
            setattr(self, f"proj_{i}", conv_bn_relu(channels[i], o))
            setattr(self, f"node_{i}", conv_bn_relu(o, o))
            up = nn.ConvTranspose2d(o, o, f * 2, stride=f, padding=f // 2, groups=o, bias=False)
            _bilinear_up(up)
            setattr(self, f"up_{i}", up)

    def forward(self, layers: list[Tensor], startp: int, endp: int) -> None:
        for i in range(startp + 1, endp):
            k = i - startp
            layers[i] = getattr(self, f"up_{k}")(getattr(self, f"proj_{k}")(layers[i]))
            layers[i] = getattr(self, f"node_{k}")(layers[i] + layers[i - 1])


class DLAUp(nn.Module):
    def __init__(self, startp: int, channels: list[int], scales: list[int]):
        super().__init__()
        self.startp = startp
        in_channels = list(channels)
        scales_a = np.array(scales, dtype=int)
        for i in range(len(channels) - 1):
            j = -i - 2
            setattr(self, f"ida_{i}", IDAUp(channels[j], in_channels[j:], list(scales_a[j:] // scales_a[j])))
            scales_a[j + 1 :] = scales_a[j]
            in_channels[j + 1 :] = [channels[j] for _ in channels[j + 1 :]]

    def forward(self, layers: list[Tensor]) -> list[Tensor]:
        out = [layers[-1]]
        for i in range(len(layers) - self.startp - 1):
            getattr(self, f"ida_{i}")(layers, len(layers) - i - 2, len(layers))
            out.insert(0, layers[-1])
        return out


class DLASeg(nn.Module):
    """DLA-34 + DLA-up + IDA-up to stride 4: (B,3,S,S) -> F_DLA (B, channels[2], S/4, S/4)."""

    def __init__(self, levels: tuple[int, ...], channels: tuple[int, ...]):
        super().__init__()
        self.base = DLA(levels, channels)
        first, last = 2, 5  # down ratio 4
        ch = list(channels[first:])
        self.dla_up = DLAUp(first, ch, [2**i for i in range(len(ch))])
        self.ida_up = IDAUp(channels[first], list(channels[first:last]), [2**i for i in range(last - first)])
        self.first, self.last = first, last
        self.out_channels = channels[first]

    def forward(self, x: Tensor) -> Tensor:
        layers = self.base(x)  # 6 levels
        up = self.dla_up(layers)  # strides 4, 8, 16, 32 after aggregation
        y = [up[i].clone() for i in range(self.last - self.first)]
        self.ida_up(y, 0, len(y))
        return y[-1]  # (B, 64, S/4, S/4)


def _pool_matrix(n: int, b: int, dtype: torch.dtype, device: torch.device) -> Tensor:
    """(b, n) averaging matrix of adaptive average pooling: bin i covers [floor(i n/b), ceil((i+1) n/b))."""
    P = torch.zeros(b, n, dtype=dtype, device=device)
    for i in range(b):
        lo, hi = (i * n) // b, -((-(i + 1) * n) // b)
        P[i, lo:hi] = 1.0 / (hi - lo)
    return P


def adaptive_pool(f: Tensor, b: int) -> Tensor:
    """adaptive_avg_pool2d(f, b) as two small matmuls: exports to ONNX for any b (the ONNX exporter
    refuses adaptive pooling whose output size does not divide the input, e.g. 3 bins of 128)."""
    h, w = int(f.shape[-2]), int(f.shape[-1])
    Ph, Pw = _pool_matrix(h, b, f.dtype, f.device), _pool_matrix(w, b, f.dtype, f.device)
    return Ph @ f @ Pw.T  # (B,C,b,b)


def _bilinear_matrix(n_out: int, n_in: int, dtype: torch.dtype, device: torch.device) -> Tensor:
    """(n_out, n_in) matrix of 1-D linear interpolation with torch's align_corners=False rule."""
    src = np.clip((np.arange(n_out) + 0.5) * n_in / n_out - 0.5, 0, None)
    i0 = np.minimum(np.floor(src).astype(int), n_in - 1)
    i1 = np.minimum(i0 + 1, n_in - 1)
    lam = src - i0
    U = np.zeros((n_out, n_in))
    np.add.at(U, (np.arange(n_out), i0), 1 - lam)
    np.add.at(U, (np.arange(n_out), i1), lam)
    return torch.tensor(U, dtype=dtype, device=device)


def upsample_bilinear(f: Tensor, size: tuple[int, int]) -> Tensor:
    """F.interpolate(f, size, 'bilinear', align_corners=False) as two matmuls: ONNX Runtime's Resize
    disagrees with torch by ~1e-2 when upsampling tiny PPM cells (3x3 -> 64x64)."""
    Uh = _bilinear_matrix(int(size[0]), int(f.shape[-2]), f.dtype, f.device)
    Uw = _bilinear_matrix(int(size[1]), int(f.shape[-1]), f.dtype, f.device)
    return Uh @ f @ Uw.T


def _linear_taps(n_out: int, n_in: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Source rows i0, i1 and weight of i1 of torch's bilinear rule (align_corners=False, no antialias)."""
    src = np.clip((np.arange(n_out) + 0.5) * (n_in / n_out) - 0.5, 0, None)
    i0 = np.minimum(np.floor(src).astype(np.int64), n_in - 1)
    i1 = np.minimum(i0 + 1, n_in - 1)
    return i0, i1, (src - i0).astype(np.float32)


class ImagePreprocessor(nn.Module):
    """uint8 (B,H,W,3) -> normalised (B,3,S,S) float: bilinear resize then ImageNet normalisation.

    Equal (to ~1e-6) to ``F.interpolate(rgb / 255, (S,S), 'bilinear', align_corners=False)`` followed
    by ``(x - mean) / std``, but ~10x cheaper at 480x640: bilinear resizing without antialiasing
    reads only two source rows and two source columns per output row / column, so those rows and
    columns are gathered from the uint8 image first and only the (2S, W) and (2S, 2S) slabs are
    converted to float; the two 1-D lerps run on them, and normalisation (affine per channel, so it
    commutes with the convex interpolation weights) is one multiply-add on the S x S result.  Taps
    are cached per (H, W, device).  Not a learned stage: gradients do not flow into the image.
    """

    def __init__(self, size: int):
        super().__init__()
        self.size = size
        self._taps: dict[tuple, tuple[Tensor, ...]] = {}
        mean, std = torch.tensor(IMAGENET_MEAN), torch.tensor(IMAGENET_STD)
        self.register_buffer("gain", (1.0 / (255.0 * std)).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("offset", (-mean / std).view(1, 3, 1, 1), persistent=False)

    def taps(self, h: int, w: int, device: torch.device) -> tuple[Tensor, ...]:
        key = (h, w, str(device))
        if key not in self._taps:
            r0, r1, lr = _linear_taps(self.size, h)
            c0, c1, lc = _linear_taps(self.size, w)
            self._taps[key] = (
                torch.from_numpy(np.concatenate([r0, r1])).to(device),
                torch.from_numpy(np.concatenate([c0, c1])).to(device),
                torch.from_numpy(lr).to(device).view(1, -1, 1, 1),
                torch.from_numpy(lc).to(device).view(1, 1, -1, 1),
            )
        return self._taps[key]

    def forward(self, rgb: Tensor, channels_last: bool = False) -> Tensor:
        H, W = int(rgb.shape[1]), int(rgb.shape[2])  # ints also while tracing (export bakes shapes in)
        S = self.size
        rows, cols, lr, lc = self.taps(H, W, rgb.device)
        x = rgb.index_select(1, rows).float()  # (B, 2S, W, 3) rows i0 then rows i1
        x = torch.lerp(x[:, :S], x[:, S:], lr)  # (B, S, W, 3)
        x = x.index_select(2, cols)  # (B, S, 2S, 3)
        x = torch.lerp(x[:, :, :S], x[:, :, S:], lc)  # (B, S, S, 3), 0..255
        x = x.permute(0, 3, 1, 2)  # channels_last view of (B, 3, S, S)
        x = x * self.gain + self.offset
        return x.contiguous(memory_format=torch.channels_last if channels_last else torch.contiguous_format)


class PPMCells(nn.Module):
    """Pyramid pooling: per bin b, adaptive average pool to b x b and 1x1 conv to fap_dim/len(bins)."""

    def __init__(self, cin: int, bins: tuple[int, ...], dim: int):
        super().__init__()
        self.bins = bins
        per = dim // len(bins)
        self.branches = nn.ModuleList(nn.Sequential(nn.Conv2d(cin, per, 1), nn.ReLU()) for _ in bins)

    def forward(self, f: Tensor) -> list[Tensor]:
        # f (B,C,h,w) -> [(B, per, b, b) for b in bins]
        return [br(adaptive_pool(f, b)) for b, br in zip(self.bins, self.branches, strict=True)]


class FAP(nn.Module):
    """Feature Aggregation Pipeline: PPM -> concat -> GAP (as the mean of the cells) -> MLP -> z."""

    def __init__(self, cfg: DVDPConfig, cin: int):
        super().__init__()
        self.ppm = PPMCells(cin, cfg.ppm_bins, cfg.fap_dim)
        self.mlp = nn.Sequential(
            nn.Linear(cfg.fap_dim, cfg.z_dim), nn.ReLU(), nn.Linear(cfg.z_dim, cfg.z_dim)
        )

    def forward(self, f_dla: Tensor) -> tuple[list[Tensor], Tensor, Tensor]:
        cells = self.ppm(f_dla)  # [(B,512,b,b)]
        # GAP of the piecewise-constant upsampled map == mean of its cells (equal areas)
        f_gap = torch.cat([c.mean(dim=(2, 3)) for c in cells], 1)  # (B, 2048)
        z = self.mlp(f_gap)  # (B, 2048)
        return cells, f_gap, z


class RGBTokens(nn.Module):
    """F_R: the PPM cells (sum b^2 = 50 tokens, learned cell embedding) plus z as one more token."""

    def __init__(self, cfg: DVDPConfig):
        super().__init__()
        per = cfg.fap_dim // len(cfg.ppm_bins)
        n_cells = sum(b * b for b in cfg.ppm_bins)
        self.cell_proj = nn.Linear(per, cfg.d_model)
        self.cell_emb = nn.Parameter(torch.randn(n_cells, cfg.d_model) * 0.02)
        self.z_proj = nn.Linear(cfg.z_dim, cfg.d_model)

    def forward(self, cells: list[Tensor], z: Tensor) -> Tensor:
        flat = torch.cat([c.flatten(2) for c in cells], 2).transpose(1, 2)  # (B, 50, per)
        tok = self.cell_proj(flat) + self.cell_emb  # (B, 50, d)
        return torch.cat([tok, self.z_proj(z)[:, None]], 1)  # (B, 51, d)


# ============================================================================================
# Depth stream: cached back-projection, uncertainty, FPS, ball query, PointNet++ SA
# ============================================================================================


def pixel_grid(h: int, w: int, stride: int, dtype: torch.dtype = torch.float64) -> tuple[Tensor, Tensor]:
    """Pixel coordinates (u, v) of the sub-sampling Omega: block centres s//2 + s*i, row-major."""
    us = torch.arange(stride // 2, w, stride, dtype=dtype)
    vs = torch.arange(stride // 2, h, stride, dtype=dtype)
    v, u = torch.meshgrid(vs, us, indexing="ij")
    return u.reshape(-1), v.reshape(-1)


def normalised_rays(K: Tensor, u: Tensor, v: Tensor) -> Tensor:
    """K^-1 [u v 1]^T for upper-triangular K (closed form, ONNX-friendly).  K (B,3,3) -> (B,3,N)."""
    fx, s, cx = K[:, 0, 0, None], K[:, 0, 1, None], K[:, 0, 2, None]
    fy, cy = K[:, 1, 1, None], K[:, 1, 2, None]
    y = (v[None] - cy) / fy
    x = (u[None] - cx - s * y) / fx
    return torch.stack([x, y, torch.ones_like(x)], 1)


def undistort_normalised(xd: Tensor, yd: Tensor, dist: Tensor, iters: int = 8) -> tuple[Tensor, Tensor]:
    """Invert Brown-Conrady (k1 k2 p1 p2 k3) on normalised coordinates by fixed-point iteration."""
    k1, k2, p1, p2, k3 = (dist[:, i, None] for i in range(5))
    x, y = xd, yd
    for _ in range(iters):
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x, y = (xd - dx) / radial, (yd - dy) / radial
    return x, y


class BackProjector(nn.Module):
    """Cached back-projection X = D_Omega Diag(p_Omega / s_depth) with first-order uncertainty.

    D = K^-1 U~ (undistortion baked in when ``dist_coeffs`` are given) is cached and rebuilt only
    when K, the distortion or the image size change (``builds`` counts rebuilds).  While tracing
    for ONNX the rays are computed in-graph from K instead (no Python cache, no distortion).
    """

    def __init__(self, cfg: DVDPConfig):
        super().__init__()
        self.cfg = cfg
        self._key: tuple | None = None
        self._D: Tensor | None = None
        self.builds = 0

    def directions(self, K: Tensor, h: int, w: int, dist: Tensor | None = None) -> Tensor:
        """D_Omega (B, 3, N) float32 for intrinsics K (B,3,3) of an h x w image."""
        s = self.cfg.depth_stride
        if _exporting():
            u, v = pixel_grid(h, w, s, K.dtype)
            return normalised_rays(K, u.to(K.device), v.to(K.device)).float()
        Kd = K.detach().to("cpu", torch.float64)
        dd = None if dist is None else dist.detach().to("cpu", torch.float64)
        key = (h, w, s, Kd.numpy().tobytes(), None if dd is None else dd.numpy().tobytes())
        if key != self._key or self._D is None or self._D.device != K.device:
            u, v = pixel_grid(h, w, s)
            rays = normalised_rays(Kd, u, v)  # (B,3,N) float64
            if dd is not None:
                x, y = undistort_normalised(rays[:, 0], rays[:, 1], dd)
                rays = torch.stack([x, y, torch.ones_like(x)], 1)
            self._D = rays.float().to(K.device)
            self._key = key
            self.builds += 1
        return self._D

    def sigma_d_m(self, z_m: Tensor) -> Tensor:
        """Depth noise (metres) at metric depth z: sigma_d = a + b z^2."""
        return self.cfg.depth_sigma_a_m + self.cfg.depth_sigma_b_per_m * z_m * z_m

    def forward(
        self,
        depth: Tensor,
        depth_scale: Tensor,
        K: Tensor,
        T_base_camera: Tensor | None = None,
        dist: Tensor | None = None,
    ) -> dict[str, Tensor]:
        """depth (B,H,W) raw -> dict of pts (B,N,3) body frame, pts_cam, w, valid (B,N), uv (B,N,2), cov."""
        B, H, W = depth.shape
        s = self.cfg.depth_stride
        D = self.directions(K, H, W, dist)  # (B|1, 3, N)
        p = depth[:, s // 2 :: s, s // 2 :: s].reshape(B, -1).float()  # p_Omega (B, N) raw units
        scale = depth_scale.reshape(B, 1).float()
        z = p / scale  # metric depth (B, N)
        valid = (z > self.cfg.min_depth_m) & (z < self.cfg.max_depth_m)
        z = torch.where(valid, z, torch.zeros_like(z))
        X = D * z[:, None, :]  # (B, 3, N) camera frame
        # Sigma_i = J_i sigma_d^2 J_i^T with J_i = K^-1 u~_i / s_depth and sigma_d in raw units
        sigma_raw = self.sigma_d_m(z) * scale  # (B, N)
        J = D / scale[:, :, None]  # (B, 3, N) metres per raw unit
        tr = (J * J).sum(1) * sigma_raw**2  # trace(Sigma) (B, N), m^2
        w = torch.where(valid, 1.0 / (1.0 + tr / self.cfg.sigma_ref_m**2), torch.zeros_like(tr))
        if T_base_camera is None:
            R = torch.tensor(R_BODY_OPTICAL, dtype=X.dtype, device=X.device).expand(B, 3, 3)
            t = torch.zeros(B, 3, 1, dtype=X.dtype, device=X.device)
        else:
            R, t = T_base_camera[:, :3, :3].float(), T_base_camera[:, :3, 3:].float()
        Xb = R @ X + t  # (B, 3, N) body frame
        Xb = torch.where(valid[:, None], Xb, torch.zeros_like(Xb))
        # pixel coordinates of Omega, normalised to [-1, 1] for grid_sample (align_corners=False)
        u, v = pixel_grid(H, W, s, torch.float32)
        uv = torch.stack([(2 * u + 1) / W - 1, (2 * v + 1) / H - 1], -1).to(depth.device)
        return {
            "pts": Xb.transpose(1, 2),
            "pts_cam": X.transpose(1, 2),
            "w": w,
            "valid": valid,
            "uv": uv[None].expand(B, -1, -1),
            "J": J.transpose(1, 2),
            "sigma_raw": sigma_raw,
        }


def point_covariance(J: Tensor, sigma_raw: Tensor) -> Tensor:
    """Sigma = J sigma_d^2 J^T per point: J (B,N,3), sigma_raw (B,N) -> (B,N,3,3)."""
    return J[..., :, None] * J[..., None, :] * (sigma_raw**2)[..., None, None]


def gather_points(x: Tensor, idx: Tensor) -> Tensor:
    """x (B,N,*C) gathered at idx (B,*S) -> (B,*S,*C)."""
    B = x.shape[0]
    flat = idx.reshape(B, -1)
    tail = x.shape[2:]
    g = torch.gather(x, 1, flat.reshape(B, -1, *([1] * len(tail))).expand(B, flat.shape[1], *tail))
    return g.reshape(*idx.shape, *tail)


def farthest_point_sample(xyz: Tensor, n: int, valid: Tensor) -> Tensor:
    """Exact farthest-point sampling over the batch: xyz (B,N,3), valid (B,N) -> idx (B,n) of valid points.

    Invalid points keep distance -1 and are never chosen while a valid one remains (with fewer valid
    points than n, already chosen valid points repeat).  The n selection steps are inherently
    sequential and each is a handful of O(N) element-wise ops, so the loop is bound by per-op
    dispatch cost (torch: ~6 ops x 5-10 us per step; 1,344 steps per ``dvdp`` predict).  On CPU,
    outside export, the same arithmetic runs in NumPy (~1 us per op, ~10x faster overall) and gives
    bit-identical indices: float32 (x - c)^2 summed x, y, z in that order, min, first argmax.
    While tracing (ONNX) or on an accelerator the torch loop is used.
    """
    if _exporting() or xyz.device.type != "cpu":
        return _fps_torch(xyz, n, valid)
    return _fps_numpy(xyz, n, valid)


def _fps_torch(xyz: Tensor, n: int, valid: Tensor) -> Tensor:
    """Traceable FPS: one (B,N) distance update per selected point."""
    B, N, _ = xyz.shape
    dist = torch.where(valid, torch.full_like(xyz[..., 0], 1e10), torch.full_like(xyz[..., 0], -1.0))
    far = valid.to(torch.float32).argmax(1)  # first valid point (B,)
    idx = []
    for _ in range(n):
        idx.append(far)
        c = gather_points(xyz, far[:, None])  # (B,1,3)
        dist = torch.minimum(dist, ((xyz - c) ** 2).sum(-1))
        far = dist.argmax(1)
    return torch.stack(idx, 1)


def _fps_numpy(xyz: Tensor, n: int, valid: Tensor) -> Tensor:
    """The loop of :func:`_fps_torch` in NumPy with preallocated buffers (CPU eager fast path)."""
    B, N, _ = xyz.shape
    x = np.ascontiguousarray(xyz.detach().to(torch.float32).numpy().transpose(2, 0, 1))  # (3,B,N)
    ok = valid.detach().numpy()
    dist = np.where(ok, np.float32(1e10), np.float32(-1.0)).astype(np.float32)  # (B,N)
    far = ok.argmax(1)  # first valid point (B,); 0 when none is valid, as torch's argmax
    out = np.empty((B, n), np.int64)
    tmp, d = np.empty_like(x), np.empty_like(dist)
    rows = np.arange(B)
    for i in range(n):
        out[:, i] = far
        np.subtract(x, x[:, rows, far][:, :, None], out=tmp)
        np.multiply(tmp, tmp, out=tmp)
        np.add(tmp[0], tmp[1], out=d)
        np.add(d, tmp[2], out=d)
        np.minimum(dist, d, out=dist)
        far = dist.argmax(1)
    return torch.from_numpy(out).to(xyz.device)


def ball_query(xyz: Tensor, centres: Tensor, radius: float, k: int, valid: Tensor) -> Tensor:
    """k nearest valid neighbours within radius: (B,N,3), (B,S,3) -> idx (B,S,k), padded with nearest."""
    k = min(k, xyz.shape[1])
    d2 = ((centres[:, :, None, :] - xyz[:, None, :, :]) ** 2).sum(-1)  # (B,S,N)
    d2 = d2.masked_fill(~valid[:, None, :], float("inf"))
    d2k, idx = torch.topk(d2, k, dim=-1, largest=False)  # ascending
    return torch.where(d2k <= radius * radius, idx, idx[..., :1])


class SetAbstraction(nn.Module):
    """PointNet++ SSG set abstraction with uncertainty-aware max pooling."""

    def __init__(
        self, npoint: int, radius: float, nsample: int, cin: int, mlp: tuple[int, ...], weighted: bool
    ):
        super().__init__()
        self.npoint, self.radius, self.nsample, self.weighted = npoint, radius, nsample, weighted
        layers: list[nn.Module] = []
        c = cin + 3
        for co in mlp:
            layers += [nn.Conv2d(c, co, 1, bias=False), nn.BatchNorm2d(co), nn.ReLU(inplace=True)]
            c = co
        self.mlp = nn.Sequential(*layers)
        self.out_channels = c

    def forward(self, pc: dict[str, Tensor]) -> dict[str, Tensor]:
        xyz, valid, w = pc["pts"], pc["valid"], pc["w"]
        idx = farthest_point_sample(xyz, self.npoint, valid)  # (B,S)
        new = {k: gather_points(v, idx) for k, v in pc.items() if k in ("pts", "valid", "w", "uv", "pts_cam")}
        nbr = ball_query(xyz, new["pts"], self.radius, self.nsample, valid)  # (B,S,k)
        rel = (gather_points(xyz, nbr) - new["pts"][:, :, None]) / self.radius  # (B,S,k,3)
        g = rel if pc.get("feat") is None else torch.cat([rel, gather_points(pc["feat"], nbr)], -1)
        h = self.mlp(g.permute(0, 3, 1, 2))  # (B,C,S,k)
        if self.weighted:
            # Raw weights in (0, 1]: a neighbourhood of far, uncertain points is damped as a whole.
            # (Dividing by the neighbourhood's largest weight would undo that: every ball's most
            # certain point would get weight 1, however far the ball.)
            gw = gather_points(w, nbr)  # (B,S,k)
            h = h * gw[:, None]
        feat = h.amax(-1).transpose(1, 2)  # (B,S,C)
        new["feat"] = feat * new["valid"][..., None].to(feat.dtype)
        return new


class PointNet2(nn.Module):
    """Pi_FPS to fps_points, then the SA levels: -> F_D (B, M, C) with centroid xyz, w, valid, uv."""

    def __init__(self, cfg: DVDPConfig):
        super().__init__()
        self.fps_points = cfg.fps_points
        sas, c = [], 0
        for n, r, k, mlp in zip(cfg.sa_npoints, cfg.sa_radii_m, cfg.sa_nsamples, cfg.sa_mlps, strict=True):
            sa = SetAbstraction(n, r, k, c, mlp, cfg.uncertainty_pooling)
            sas.append(sa)
            c = sa.out_channels
        self.sas = nn.ModuleList(sas)
        self.out_channels = c

    def forward(self, pc: dict[str, Tensor]) -> dict[str, Tensor]:
        if pc["pts"].shape[1] > self.fps_points:
            idx = farthest_point_sample(pc["pts"], self.fps_points, pc["valid"])
            pc = {
                k: gather_points(v, idx) for k, v in pc.items() if k in ("pts", "valid", "w", "uv", "pts_cam")
            }
        for sa in self.sas:
            pc = sa(pc)
        return pc


def mlp(dims: list[int], act: type[nn.Module] = nn.ReLU) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i < len(dims) - 2:
            layers.append(act())
    return nn.Sequential(*layers)


# ============================================================================================
# Fusion
# ============================================================================================


class AdditiveCrossAttention(nn.Module):
    """Q from depth, K/V from RGB, score phi(q,k) = w^T GELU(W1 q + W2 k + b) + c, F = LN(Q + A V)."""

    def __init__(self, d_depth: int, d_rgb: int, d: int, hidden: int):
        super().__init__()
        self.wq, self.wk, self.wv = nn.Linear(d_depth, d), nn.Linear(d_rgb, d), nn.Linear(d_rgb, d)
        self.sq, self.sk = nn.Linear(d, hidden), nn.Linear(d, hidden, bias=False)
        self.score = nn.Linear(hidden, 1)
        self.ln = nn.LayerNorm(d)

    def forward(self, f_d: Tensor, f_r: Tensor) -> tuple[Tensor, Tensor]:
        q, k, v = self.wq(f_d), self.wk(f_r), self.wv(f_r)  # (B,N,d), (B,M,d), (B,M,d)
        e = F.gelu(self.sq(q)[:, :, None] + self.sk(k)[:, None])  # (B,N,M,h)
        a = torch.softmax(self.score(e).squeeze(-1), dim=-1)  # A (B,N,M), softmax over keys
        return self.ln(q + a @ v), a  # F_Fused (B,N,d)


# ============================================================================================
# Encoders
# ============================================================================================


@dataclass
class StreamInputs:
    img: Tensor | None  # (B,3,S,S) normalised, or None for depth-only encoders
    pc: dict[str, Tensor] | None  # back-projected points, or None for RGB-only encoders


class DVDPEncoder(nn.Module):
    """DLA-34 + FAP (RGB) and PointNet++ (depth) fused by cross-attention (or sum + LN ablation)."""

    uses_rgb = True
    uses_depth = True

    def __init__(self, cfg: DVDPConfig):
        super().__init__()
        self.cfg = cfg
        self.rgb = DLASeg(cfg.dla_levels, cfg.dla_channels)
        self.fap = FAP(cfg, self.rgb.out_channels)
        self.points = PointNet2(cfg)
        dd = self.points.out_channels
        self.pos_emb = mlp([3, 64, dd])  # global position of each centroid (SA features are relative)
        if cfg.fusion == "cross_attention":
            self.tokens = RGBTokens(cfg)
            self.fuse = AdditiveCrossAttention(dd, cfg.d_model, cfg.d_model, cfg.score_hidden)
        else:  # "w/o CrossAtt": RGB and depth features summed and normalised
            self.proj_d = nn.Linear(dd, cfg.d_model)
            self.proj_z = nn.Linear(cfg.z_dim, cfg.d_model)
            self.ln = nn.LayerNorm(cfg.d_model)

    def forward(self, x: StreamInputs) -> Tensor:
        f_dla = self.rgb(x.img)  # (B,64,S/4,S/4)
        cells, _, z = self.fap(f_dla)  # z (B, z_dim)
        pc = self.points(x.pc)
        f_d = pc["feat"] + self.pos_emb(pc["pts"])  # F_D (B, M_D, d_D)
        if self.cfg.fusion == "cross_attention":
            fused, _ = self.fuse(f_d, self.tokens(cells, z))
            return fused
        return self.ln(self.proj_d(f_d) + self.proj_z(z)[:, None])


def make_encoder(cfg: DVDPConfig) -> nn.Module:
    if cfg.encoder == "dvdp":
        return DVDPEncoder(cfg)
    # baselines live in policies/baselines and reuse the building blocks above
    from policies.baselines import make_baseline_encoder

    return make_baseline_encoder(cfg)


# ============================================================================================
# Decoders
# ============================================================================================


class MHA(nn.Module):
    """Plain multi-head attention (matmul + softmax: exports to ONNX everywhere)."""

    def __init__(self, d: int, heads: int, dropout: float):
        super().__init__()
        self.h = heads
        self.q, self.k, self.v, self.o = (nn.Linear(d, d) for _ in range(4))
        self.drop = nn.Dropout(dropout)

    def forward(self, x: Tensor, mem: Tensor, mask: Tensor | None = None) -> Tensor:
        B, T, d = x.shape
        hd = d // self.h
        q = self.q(x).view(B, T, self.h, hd).transpose(1, 2)  # (B,h,T,hd)
        k = self.k(mem).view(B, -1, self.h, hd).transpose(1, 2)  # (B,h,M,hd)
        v = self.v(mem).view(B, -1, self.h, hd).transpose(1, 2)
        att = (q @ k.transpose(-2, -1)) / math.sqrt(hd)  # (B,h,T,M)
        if mask is not None:
            att = att + mask
        att = self.drop(torch.softmax(att, -1))
        return self.o((att @ v).transpose(1, 2).reshape(B, T, d))

    # ---- incremental decoding ----------------------------------------------------------------
    def heads(self, y: Tensor) -> Tensor:
        """(B,T,d) -> (B,h,T,hd)."""
        B, T, d = y.shape
        return y.view(B, T, self.h, d // self.h).transpose(1, 2)

    def memory_kv(self, mem: Tensor) -> tuple[Tensor, Tensor]:
        """Keys and values of a fixed memory, computed once per decoded sequence: 2 x (B,h,M,hd)."""
        return self.heads(self.k(mem)), self.heads(self.v(mem))

    def attend(self, x: Tensor, k: Tensor, v: Tensor) -> Tensor:
        """Queries from x (B,T,d) over cached keys / values (B,h,S,hd), no mask -> (B,T,d).

        SDPA's math equals the matmul + softmax of ``forward`` to ~1e-7 in 2-3 ops instead of 6.
        """
        B, T, d = x.shape
        p = self.drop.p if self.training else 0.0
        o = F.scaled_dot_product_attention(self.heads(self.q(x)), k, v, dropout_p=p)
        return self.o(o.transpose(1, 2).reshape(B, T, d))


class DecoderLayer(nn.Module):
    def __init__(self, d: int, heads: int, ff: int, dropout: float):
        super().__init__()
        self.ln1, self.ln2, self.ln3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.self_att, self.cross_att = MHA(d, heads, dropout), MHA(d, heads, dropout)
        self.ff = nn.Sequential(nn.Linear(d, ff), nn.GELU(), nn.Linear(ff, d), nn.Dropout(dropout))

    def forward(self, x: Tensor, mem: Tensor, mask: Tensor | None) -> Tensor:
        h = self.ln1(x)
        x = x + self.self_att(h, h, mask)
        x = x + self.cross_att(self.ln2(x), mem)
        return x + self.ff(self.ln3(x))

    def step(
        self, x: Tensor, cache: tuple[Tensor, Tensor] | None, mem_kv: tuple[Tensor, Tensor]
    ) -> tuple[Tensor, tuple[Tensor, Tensor]]:
        """One new token x (B,1,d) given the self-attention keys / values of the earlier tokens.

        Pre-LN layers transform each position from its own input and the earlier positions only,
        so caching k_j, v_j of steps j < t and attending with the new query over [cache, k_t] is
        the causal ``forward`` restricted to its last row (``mem_kv``: cross-attention keys /
        values of the memory, from ``MHA.memory_kv``).  Returns the new token and the grown cache.
        """
        h = self.ln1(x)
        k, v = self.self_att.heads(self.self_att.k(h)), self.self_att.heads(self.self_att.v(h))
        if cache is not None:
            k, v = torch.cat([cache[0], k], 2), torch.cat([cache[1], v], 2)
        x = x + self.self_att.attend(h, k, v)
        x = x + self.cross_att.attend(self.ln2(x), *mem_kv)
        return x + self.ff(self.ln3(x)), (k, v)


def causal_mask(t: int, device: torch.device | None = None) -> Tensor:
    """M_causal in {0, -inf}^{T x T}: step t sees steps <= t."""
    return torch.full((t, t), float("-inf"), device=device).triu(1)


class PathDecoder(nn.Module):
    """Autoregressive (or parallel, ablation) transformer decoder of a T x 2 sequence."""

    def __init__(self, cfg: DVDPConfig, unit_norm: bool):
        super().__init__()
        d, self.T = cfg.d_model, cfg.num_points
        self.autoregressive = cfg.decoder == "ar"
        self.unit_norm = unit_norm
        self.start = nn.Parameter(torch.randn(d) * 0.02)  # e_start
        self.inp = nn.Linear(2, d)
        self.pos = nn.Parameter(torch.randn(self.T, d) * 0.02)
        self.queries = None if self.autoregressive else nn.Parameter(torch.randn(self.T, d) * 0.02)
        self.layers = nn.ModuleList(
            DecoderLayer(d, cfg.dec_heads, cfg.dec_ff, cfg.dropout) for _ in range(cfg.dec_layers)
        )
        self.ln_f = nn.LayerNorm(d)
        self.head = nn.Linear(d, 2)

    def _out(self, h: Tensor) -> Tensor:
        y = self.head(self.ln_f(h))
        if self.unit_norm:
            y = y / y.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        return y

    def _run(self, tokens: Tensor, mem: Tensor, causal: bool) -> Tensor:
        mask = causal_mask(tokens.shape[1], tokens.device) if causal else None
        for layer in self.layers:
            tokens = layer(tokens, mem, mask)
        return tokens

    def _tokens(self, prev: Tensor) -> Tensor:
        """Queries q_1 = e_start, q_t = embed(y_{t-1}), + positional embedding: (B,t-1,2) -> (B,t,d)."""
        B = prev.shape[0]
        start = self.start.expand(B, 1, -1)
        tok = torch.cat([start, self.inp(prev)], 1) if prev.shape[1] else start
        return tok + self.pos[: tok.shape[1]]

    def teacher_forced(self, mem: Tensor, target: Tensor) -> Tensor:
        """Training pass: target (B,T,2) shifted right as inputs, causal mask -> (B,T,2).

        ``target`` is the input sequence: the ground truth, or a mix of it with the model's own
        rollout (:meth:`DockingPathModel.loss`); its last step is never an input."""
        if not self.autoregressive:
            return self.parallel(mem)
        return self._out(self._run(self._tokens(target[:, :-1]), mem, causal=True))

    def parallel(self, mem: Tensor) -> Tensor:
        q = (self.queries + self.pos).expand(mem.shape[0], -1, -1)
        return self._out(self._run(q, mem, causal=False))

    def generate(self, mem: Tensor, use_cache: bool = True) -> Tensor:
        """Greedy step-by-step decoding -> (B,T,2).

        ``use_cache=True``: each step embeds only the newest output and runs the layers on that one
        token (:meth:`DecoderLayer.step`) with the self-attention keys / values of the earlier steps
        cached and the memory's cross-attention keys / values computed once per sequence: O(T) token
        passes instead of O(T^2).  ``use_cache=False`` recomputes the whole prefix each step (the
        reference; both agree to ~1e-6).
        """
        if not self.autoregressive:
            return self.parallel(mem)
        if not use_cache:
            ys = mem.new_zeros(mem.shape[0], 0, 2)
            for _ in range(self.T):
                y = self._out(self._run(self._tokens(ys), mem, causal=True)[:, -1:])
                ys = torch.cat([ys, y], 1)
            return ys
        B = mem.shape[0]
        mem_kv = [layer.cross_att.memory_kv(mem) for layer in self.layers]
        caches: list[tuple[Tensor, Tensor] | None] = [None] * len(self.layers)
        tok = self.start.expand(B, 1, -1)
        ys = []
        for t in range(self.T):
            x = tok + self.pos[t]
            for i, layer in enumerate(self.layers):
                x, caches[i] = layer.step(x, caches[i], mem_kv[i])
            y = self._out(x)  # (B,1,2)
            ys.append(y)
            if t + 1 < self.T:
                tok = self.inp(y)
        return torch.cat(ys, 1)


def _stack(a: Tensor, b: Tensor, bias: bool = False) -> Tensor:
    """Stack one parameter of two decoders on a leading axis: weights transposed for bmm, (2,1,n) biases."""
    return torch.stack([a, b])[:, None] if bias else torch.stack([a.t(), b.t()])


class _StackedLinear:
    """nn.Linear of the two decoders as one baddbmm over (2, rows, in)."""

    def __init__(self, a: nn.Linear, b: nn.Linear):
        self.w, self.b = _stack(a.weight, b.weight), _stack(a.bias, b.bias, bias=True)

    def __call__(self, x: Tensor) -> Tensor:
        return torch.baddbmm(self.b, x, self.w)


class _StackedLayerNorm:
    def __init__(self, a: nn.LayerNorm, b: nn.LayerNorm):
        self.w, self.b, self.eps, self.shape = (
            _stack(a.weight, b.weight, True),
            _stack(a.bias, b.bias, True),
            a.eps,
            a.normalized_shape,
        )

    def __call__(self, x: Tensor) -> Tensor:
        return torch.addcmul(self.b, F.layer_norm(x, self.shape, eps=self.eps), self.w)


def generate_pair(pos: PathDecoder, ori: PathDecoder, mem: Tensor) -> tuple[Tensor, Tensor]:
    """Greedy KV-cached decoding of both AR decoders in one pass -> (xy, cs), each (B,T,2).

    The two decoders are independent (each conditions on its own outputs) and have the same shapes,
    so their weights are stacked on a leading axis once per call and every linear layer of both
    runs as one ``baddbmm``: half the ~25 small ops per layer and step, which dominate decoding at
    batch 1 (per-op dispatch, not FLOPs).  Equals ``pos.generate(mem)``, ``ori.generate(mem)`` to
    float rounding (~1e-7 per step).  Inference only: no dropout.
    """
    if not (pos.autoregressive and ori.autoregressive) or pos.unit_norm or not ori.unit_norm:
        raise ValueError("generate_pair needs the AR position decoder first and the unit-norm one second")
    B, M, d = mem.shape
    h = pos.layers[0].self_att.h
    hd = d // h
    T = pos.T
    layers = []
    for la, lb in zip(pos.layers, ori.layers, strict=True):
        sa, sb, ca, cb = la.self_att, lb.self_att, la.cross_att, lb.cross_att
        qkv = _StackedLinear(sa.q, sb.q)
        qkv.w = torch.cat([qkv.w, _stack(sa.k.weight, sb.k.weight), _stack(sa.v.weight, sb.v.weight)], 2)
        qkv.b = torch.cat([qkv.b, _stack(sa.k.bias, sb.k.bias, True), _stack(sa.v.bias, sb.v.bias, True)], 2)
        m2 = mem.reshape(1, B * M, d).expand(2, -1, -1)
        mk = _StackedLinear(ca.k, cb.k)(m2).view(2 * B, M, h, hd).transpose(1, 2)  # (2B,h,M,hd)
        mv = _StackedLinear(ca.v, cb.v)(m2).view(2 * B, M, h, hd).transpose(1, 2)
        layers.append(
            (
                _StackedLayerNorm(la.ln1, lb.ln1),
                qkv,
                _StackedLinear(sa.o, sb.o),
                _StackedLayerNorm(la.ln2, lb.ln2),
                _StackedLinear(ca.q, cb.q),
                (mk, mv),
                _StackedLinear(ca.o, cb.o),
                _StackedLayerNorm(la.ln3, lb.ln3),
                _StackedLinear(la.ff[0], lb.ff[0]),
                _StackedLinear(la.ff[2], lb.ff[2]),
            )
        )
    ln_f, head, inp = (
        _StackedLayerNorm(pos.ln_f, ori.ln_f),
        _StackedLinear(pos.head, ori.head),
        _StackedLinear(pos.inp, ori.inp),
    )
    posemb = torch.stack([pos.pos, ori.pos], 1)[:, :, None]  # (T,2,1,d)
    tok = torch.stack([pos.start, ori.start])[:, None].expand(2, B, d)  # (2,B,d)
    caches: list[tuple[Tensor, Tensor] | None] = [None] * len(layers)
    ys = []
    for t in range(T):
        x = tok + posemb[t]
        for i, (ln1, qkv, so, ln2, cq, (mk, mv), co, ln3, ff1, ff2) in enumerate(layers):
            q, k, v = qkv(ln1(x)).view(2 * B, 3, h, 1, hd).unbind(1)  # each (2B,h,1,hd)
            c = caches[i]
            if c is not None:
                k, v = torch.cat([c[0], k], 2), torch.cat([c[1], v], 2)
            caches[i] = (k, v)
            x = x + so(F.scaled_dot_product_attention(q, k, v).view(2, B, d))
            q = cq(ln2(x)).view(2 * B, h, 1, hd)
            x = x + co(F.scaled_dot_product_attention(q, mk, mv).view(2, B, d))
            x = x + ff2(F.gelu(ff1(ln3(x))))
        y = head(ln_f(x))  # (2,B,2)
        y = torch.cat([y[:1], y[1:] / y[1:].norm(dim=-1, keepdim=True).clamp_min(1e-6)])
        ys.append(y)
        if t + 1 < T:
            tok = inp(y)
    out = torch.stack(ys, 2)  # (2,B,T,2)
    return out[0], out[1]


# ============================================================================================
# The model
# ============================================================================================


class DockingPathModel(nn.Module):
    """RGB-D -> (Q positions, Q unit orientation vectors) in the start base_link frame.

    ``model(batch)`` / ``model.predict(batch)`` decode autoregressively; ``model.loss(batch)`` uses
    teacher forcing.  Batch keys: see ``policies.dvdp`` docstring.
    """

    def __init__(self, cfg: DVDPConfig):
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        self.backproject = BackProjector(cfg)
        self.encoder = make_encoder(cfg)
        self.pos_decoder = PathDecoder(cfg, unit_norm=False)
        self.ori_decoder = PathDecoder(cfg, unit_norm=True)
        self.preprocess = ImagePreprocessor(cfg.input_size)
        self.channels_last_input = False

    # ---- inputs ------------------------------------------------------------------------------
    def _check(self, batch: dict[str, Tensor], targets: bool) -> None:
        need = ["rgb", "depth", "depth_scale", "K"] + (["path_xy", "path_yaw"] if targets else [])
        missing = [k for k in need if k not in batch]
        if missing:
            raise KeyError(f"DockingPathModel({self.cfg.model}): batch lacks {missing}")
        rgb, depth = batch["rgb"], batch["depth"]
        if rgb.dim() != 4 or rgb.shape[-1] != 3:
            raise ValueError(f"batch['rgb'] must be (B,H,W,3), got {tuple(rgb.shape)}")
        if depth.dim() != 3 or depth.shape[0] != rgb.shape[0]:
            raise ValueError(
                f"batch['depth'] must be (B,H,W) with B={rgb.shape[0]}, got {tuple(depth.shape)}"
            )
        if batch["K"].shape[-2:] != (3, 3):
            raise ValueError(f"batch['K'] must be (B,3,3), got {tuple(batch['K'].shape)}")
        if targets:
            Q = self.cfg.num_points
            if tuple(batch["path_xy"].shape[1:]) != (Q, 2) or tuple(batch["path_yaw"].shape[1:]) != (Q,):
                raise ValueError(
                    f"targets must be path_xy (B,{Q},2) and path_yaw (B,{Q}) for num_points={Q}, got "
                    f"{tuple(batch['path_xy'].shape)} and {tuple(batch['path_yaw'].shape)}"
                )

    def prepare(self, batch: dict[str, Tensor]) -> StreamInputs:
        img = pc = None
        if self.encoder.uses_rgb:
            img = self.preprocess(batch["rgb"], self.channels_last_input)  # (B,3,S,S)
        if self.encoder.uses_depth:
            pc = self.backproject(
                batch["depth"],
                batch["depth_scale"],
                batch["K"],
                batch.get("T_base_camera"),
                batch.get("dist_coeffs"),
            )
        return StreamInputs(img, pc)

    def encode(self, batch: dict[str, Tensor]) -> Tensor:
        """F_Fused (B, M, d_model): the memory of both decoders."""
        return self.encoder(self.prepare(batch))

    # ---- outputs -----------------------------------------------------------------------------
    def predict(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        self._check(batch, targets=False)
        mem = self.encode(batch)
        return self.decode(mem)

    def decode(self, mem: Tensor, use_cache: bool = True) -> dict[str, Tensor]:
        """Greedy AR decoding of both decoders from the memory F_Fused (B, M, d_model).

        With ``use_cache`` (default) both decoders run KV-cached and stacked (:func:`generate_pair`;
        per decoder with :meth:`PathDecoder.generate` while training with dropout, where the
        stacked pass would skip dropout); ``use_cache=False`` is the reference prefix-recomputing
        loop.  All agree to float rounding.
        """
        dp, do = self.pos_decoder, self.ori_decoder
        stacked = use_cache and dp.autoregressive and not (self.training and self.cfg.dropout > 0)
        if stacked and not _exporting():
            xy, cs = generate_pair(dp, do, mem)
            return {"xy": xy, "cs": cs}
        return {"xy": dp.generate(mem, use_cache), "cs": do.generate(mem, use_cache)}

    def forward(self, batch: dict[str, Tensor], targets: bool = False) -> dict[str, Tensor]:
        """targets=False: autoregressive prediction; True: teacher-forced outputs on the batch's path."""
        if not targets:
            return self.predict(batch)
        self._check(batch, targets=True)
        mem = self.encode(batch)
        xy_t, cs_t = self.targets(batch)
        return {
            "xy": self.pos_decoder.teacher_forced(mem, xy_t),
            "cs": self.ori_decoder.teacher_forced(mem, cs_t),
        }

    @staticmethod
    def targets(batch: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        yaw = batch["path_yaw"].float()
        return batch["path_xy"].float(), torch.stack([torch.cos(yaw), torch.sin(yaw)], -1)

    def loss(self, batch: dict[str, Tensor], rollout_mix: float = 0.0) -> tuple[Tensor, dict[str, float]]:
        """0.63 * mean_i ||p_i - p^_i||_1 + 0.37 * mean_i ||o_i - o^_i||_1 (teacher forcing).

        ``rollout_mix`` p in [0, 1]: each decoder input token is, with probability p (drawn from
        torch's global generator), the model's own greedy rollout at that step instead of the
        ground truth; the targets stay the ground truth. Pure teacher forcing (p = 0, the paper)
        trains each step on a perfect prefix, so at inference the greedy decoder meets prefixes
        it never saw and its errors compound over the 32 steps; with rollout inputs it learns to
        return to the path from where its own decoding has put it (scheduled sampling with
        model rollouts). The rollout is computed without gradient; the parallel decoder ignores p.
        """
        self._check(batch, targets=True)
        mem = self.encode(batch)
        xy_t, cs_t = self.targets(batch)
        xy_in, cs_in = xy_t, cs_t
        if rollout_mix > 0.0 and self.pos_decoder.autoregressive:
            with torch.no_grad():
                roll = self.decode(mem.detach())  # xy, cs (B,T,2)
            pick = torch.rand(xy_t.shape[:2], device=xy_t.device)[..., None] < rollout_mix  # (B,T,1)
            xy_in = torch.where(pick, roll["xy"], xy_t)
            cs_in = torch.where(pick, roll["cs"], cs_t)
        out_xy = self.pos_decoder.teacher_forced(mem, xy_in)
        out_cs = self.ori_decoder.teacher_forced(mem, cs_in)
        pos = (out_xy - xy_t).abs().sum(-1).mean()
        ori = (out_cs - cs_t).abs().sum(-1).mean()
        loss = self.cfg.loss_alpha * pos + self.cfg.loss_beta * ori
        return loss, {
            "loss": float(loss.detach()),
            "pos_l1": float(pos.detach()),
            "ori_l1": float(ori.detach()),
        }


def fold_batchnorm(module: nn.Module) -> int:
    """Fold eval-mode BatchNorm2d into the Conv2d before it, in place; returns how many were folded.

    Only pairs whose data flow is known are folded: consecutive children of an ``nn.Sequential``
    (conv -> bn by definition) and the conv/bn pairs of :class:`BasicBlock` and :class:`Root`.
    The folded conv gets W' = W gamma / sqrt(var + eps), b' = beta + (b - mean) gamma / sqrt(var + eps),
    the BN becomes ``nn.Identity``: outputs agree to float rounding (~1e-6 relative) and the trunk
    skips one full pass over every feature map.  Changes the parameter names (``bn*`` gone, conv
    biases added), so use it on an inference copy (:func:`inference_copy`), never before saving.
    """
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    pairs: list[tuple[nn.Module, str, str]] = []
    for m in module.modules():
        if isinstance(m, nn.Sequential):
            names = [n for n, _ in m.named_children()]
            pairs += [(m, a, b) for a, b in zip(names, names[1:], strict=False)]
        elif isinstance(m, BasicBlock):
            pairs += [(m, "conv1", "bn1"), (m, "conv2", "bn2")]
        elif isinstance(m, Root):
            pairs.append((m, "conv", "bn"))
    n = 0
    for parent, a, b in pairs:
        conv, bn = getattr(parent, a), getattr(parent, b)
        if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d) and not bn.training:
            setattr(parent, a, fuse_conv_bn_eval(conv, bn))
            setattr(parent, b, nn.Identity())
            n += 1
    return n


def inference_copy(
    model: DockingPathModel, channels_last: bool = True, fold_bn: bool = True
) -> DockingPathModel:
    """An eval-mode copy of ``model`` prepared for fast CPU inference; ``model`` is left untouched.

    ``fold_bn``: BatchNorm folded into the convolutions (:func:`fold_batchnorm`).  ``channels_last``:
    4-D weights and the normalised image in NHWC, which oneDNN's convolutions prefer (no layout
    reorders between layers; ~1.3-1.5x on the DLA trunk here).  ``predict`` of the copy equals the
    original's to float rounding.  The copy's state_dict has other keys when ``fold_bn``: it is for
    inference only (save the original).
    """
    import copy

    m = copy.deepcopy(model).eval()
    for p in m.parameters():
        p.requires_grad_(False)
    if fold_bn:
        n = fold_batchnorm(m)
        log.debug("inference_copy(%s): folded %d BatchNorm layers", m.cfg.model, n)
    if channels_last:
        m.to(memory_format=torch.channels_last)
        m.channels_last_input = True
    return m


def build_model(cfg: DVDPConfig) -> DockingPathModel:
    model = DockingPathModel(cfg)
    log.debug("built %s: %.2f M parameters", cfg.model, sum(p.numel() for p in model.parameters()) / 1e6)
    return model


# ============================================================================================
# Synthetic RGB-D batches (tests, benchmark)
# ============================================================================================


def synthetic_batch(
    rng: np.random.Generator, batch_size: int = 2, hw: tuple[int, int] = (96, 128), num_points: int = 32
) -> dict[str, Tensor]:
    """A plausible RGB-D batch: a floor, a wall at 2-5 m with a bright 'dock' patch, noisy depth.

    The target path runs straight from the start to the wall point under the patch, so the label
    depends on what both streams see.
    """
    H, W = hw
    fx = fy = 0.9 * W
    K = np.array([[fx, 0, W / 2 - 0.5], [0, fy, H / 2 - 0.5], [0, 0, 1]], np.float64)
    rgb = np.empty((batch_size, H, W, 3), np.uint8)
    depth = np.empty((batch_size, H, W), np.uint16)
    xy = np.empty((batch_size, num_points, 2), np.float32)
    yaw = np.empty((batch_size, num_points), np.float32)
    vv, uu = np.mgrid[0:H, 0:W]
    cam_h = 0.3
    for b in range(batch_size):
        wall = rng.uniform(2.0, 5.0)
        col = int(rng.integers(W // 6, 5 * W // 6))
        ray_y = (vv - K[1, 2]) / fy
        floor = np.where(ray_y > 1e-3, cam_h / np.maximum(ray_y, 1e-3), np.inf)
        z = np.minimum(floor, wall) + rng.normal(0, 0.01, (H, W))
        d = np.clip(z * 1000, 0, 65535).astype(np.uint16)
        d[rng.random((H, W)) < 0.05] = 0  # holes
        depth[b] = d
        img = rng.integers(40, 90, (H, W, 3)).astype(np.uint8)
        img[np.abs(uu - col) < W // 16] = (230, 40, 40)
        rgb[b] = img
        gx = wall - 0.3
        gy = -(col - K[0, 2]) / fx * wall
        s = np.linspace(0, 1, num_points)
        xy[b] = np.stack([s * gx, s * gy], -1)
        yaw[b] = np.arctan2(gy, gx)
    T = np.eye(4)
    T[:3, :3] = np.array(R_BODY_OPTICAL)
    T[2, 3] = cam_h
    return {
        "rgb": torch.from_numpy(rgb),
        "depth": torch.from_numpy(depth.astype(np.int32)).to(torch.float32),
        "depth_scale": torch.full((batch_size,), 1000.0),
        "K": torch.from_numpy(np.repeat(K[None], batch_size, 0)).float(),
        "T_base_camera": torch.from_numpy(np.repeat(T[None], batch_size, 0)).float(),
        "path_xy": torch.from_numpy(xy),
        "path_yaw": torch.from_numpy(yaw),
    }
