"""DVDP's reusable building blocks: the layers DVDP and the baseline encoders share.

RGB: DLA-34 with DLA-up / IDA-up (CenterNet / CenterPose layout), matrix-form adaptive pooling and
bilinear upsampling (export everywhere), the uint8 resize + normalisation. Depth: cached
back-projection with first-order uncertainty, farthest point sampling, ball query, PointNet++ set
abstraction. :class:`StreamInputs` is what every encoder receives. The choices these layers make
where the paper is silent are documented in :mod:`policies.dvdp.modeling_dvdp`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .configuration_dvdp import DVDPConfig

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
# camera optical (x right, y down, z fwd) -> body (x fwd, y left, z up), used without T_base_camera
R_BODY_OPTICAL = ((0.0, 0.0, 1.0), (-1.0, 0.0, 0.0), (0.0, -1.0, 0.0))


def exporting() -> bool:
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

    def resize(self, rgb: Tensor) -> Tensor:
        """uint8 (B,H,W,3) -> (B,S,S,3) float32 in 0..255: the bilinear resize alone.

        An S x S input passes through exactly (every tap lands on a pixel with weight 0), so an
        image cached at the model's size (:mod:`learning.cache`, this resize rounded to uint8)
        meets the same normalisation as a full frame.
        """
        H, W = int(rgb.shape[1]), int(rgb.shape[2])  # ints also while tracing (export bakes shapes in)
        S = self.size
        rows, cols, lr, lc = self.taps(H, W, rgb.device)
        x = rgb.index_select(1, rows).float()  # (B, 2S, W, 3) rows i0 then rows i1
        x = torch.lerp(x[:, :S], x[:, S:], lr)  # (B, S, W, 3)
        x = x.index_select(2, cols)  # (B, S, 2S, 3)
        return torch.lerp(x[:, :, :S], x[:, :, S:], lc)  # (B, S, S, 3), 0..255

    def forward(self, rgb: Tensor, channels_last: bool = False) -> Tensor:
        x = self.resize(rgb).permute(0, 3, 1, 2)  # channels_last view of (B, 3, S, S)
        x = x * self.gain + self.offset
        return x.contiguous(memory_format=torch.channels_last if channels_last else torch.contiguous_format)


# ============================================================================================
# Depth stream: cached back-projection, uncertainty, FPS, ball query, PointNet++ SA
# ============================================================================================


def pixel_grid(h: int, w: int, stride: int, dtype: torch.dtype = torch.float64) -> tuple[Tensor, Tensor]:
    """Pixel coordinates (u, v) of the sub-sampling Omega: block centres s//2 + s*i, row-major."""
    us = torch.arange(stride // 2, w, stride, dtype=dtype)
    vs = torch.arange(stride // 2, h, stride, dtype=dtype)
    v, u = torch.meshgrid(vs, us, indexing="ij")
    return u.reshape(-1), v.reshape(-1)


def omega_shape(h: int, w: int, stride: int) -> tuple[int, int]:
    """Rows and columns of the sub-sampling Omega of an h x w image (:func:`pixel_grid`)."""
    return len(range(stride // 2, h, stride)), len(range(stride // 2, w, stride))


def omega_sample(depth: Tensor, stride: int) -> Tensor:
    """The depth pixels of Omega: (..., H, W) -> (..., h, w), rows and columns s//2 + s*i."""
    s = stride
    return depth[..., s // 2 :: s, s // 2 :: s]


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
        if exporting():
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
        image_hw: tuple[int, int] | None = None,
    ) -> dict[str, Tensor]:
        """depth (B,H,W) raw -> dict of pts (B,N,3) body frame, pts_cam, w, valid (B,N), uv (B,N,2), cov.

        ``image_hw``: the depth is already Omega's pixels (:func:`omega_sample`) of an image of
        this size, whose K this is (a cached batch); the result is the same, bit for bit.
        """
        s = self.cfg.depth_stride
        if image_hw is None:
            B, H, W = depth.shape
            p = omega_sample(depth, s).reshape(B, -1).float()  # p_Omega (B, N) raw units
        else:
            (B, h, w), (H, W) = depth.shape, (int(image_hw[0]), int(image_hw[1]))
            if (h, w) != omega_shape(H, W, s):
                raise ValueError(
                    f"depth of {h}x{w} is not the stride-{s} Omega of a {H}x{W} image "
                    f"({omega_shape(H, W, s)}): the cache was made for another depth_stride"
                )
            p = depth.reshape(B, -1).float()
        D = self.directions(K, H, W, dist)  # (B|1, 3, N)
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
    if exporting() or xyz.device.type != "cpu":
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


@dataclass
class StreamInputs:
    img: Tensor | None  # (B,3,S,S) normalised, or None for depth-only encoders
    pc: dict[str, Tensor] | None  # back-projected points, or None for RGB-only encoders
