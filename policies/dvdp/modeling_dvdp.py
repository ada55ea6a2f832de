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

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .configuration_dvdp import DVDPConfig
from .encoders import make_encoder, register_encoder
from .layers import (
    R_BODY_OPTICAL,
    BackProjector,
    BasicBlock,
    DLASeg,
    ImagePreprocessor,
    PointNet2,
    Root,
    StreamInputs,
    adaptive_pool,
    exporting,
    mlp,
)

log = logging.getLogger(__name__)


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


@register_encoder("dvdp")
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


#: the kinematic head's step bounds, just inside the plausibility rule's (learning/metrics.py:
#: a step of at most 0.5 m and 90 deg), so that float rounding never crosses them
KIN_MAX_STEP_M = 0.49
KIN_MAX_TURN_RAD = math.radians(89.0)


def integrate_steps(raw: Tensor, start: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """Per-step increments -> poses: raw (B,T,3) -> xy (B,T,2), cs (B,T,2), theta (B,T).

    Step t moves ``ds = 0.49 tanh(a)`` metres (negative: reversing) along the direction
    ``theta_{t-1} + lam * dtheta`` and turns by ``dtheta = 89deg tanh(b)``, ``lam = sigmoid(c)``.
    The direction of travel lies between the step's first and last heading, so the step is what a
    skid-steer base does when it turns while it drives (lam 0.5: a constant-curvature arc; lam 1:
    turn in place, then drive; lam 0: drive, then turn), never a sideways slide: every path passes
    the plausibility rule by construction. ``start`` (B,3) x, y, theta: the pose before step 1
    (default: the origin, the start base_link frame). Differentiable throughout.
    """
    ds = KIN_MAX_STEP_M * torch.tanh(raw[..., 0])
    dth = KIN_MAX_TURN_RAD * torch.tanh(raw[..., 1])
    lam = torch.sigmoid(raw[..., 2])
    th0 = raw.new_zeros(raw.shape[0], 1) if start is None else start[:, 2:3]
    theta = th0 + torch.cumsum(dth, 1)  # (B,T) heading after each step
    before = torch.cat([th0, theta[:, :-1]], 1)  # heading before each step
    phi = before + lam * dth  # direction of travel
    step = torch.stack([ds * torch.cos(phi), ds * torch.sin(phi)], -1)  # (B,T,2)
    xy = torch.cumsum(step, 1)
    if start is not None:
        xy = xy + start[:, None, :2]
    return xy, torch.stack([torch.cos(theta), torch.sin(theta)], -1), theta


class KinematicDecoder(PathDecoder):
    """One decoder of per-step (forward, turn, turn share) increments, integrated to poses.

    The paper's two decoders output positions and headings freely; their paths can slide sideways
    (a first point beside the start while the heading still points ahead), which the plausibility
    rule rejects. Here the outputs are the increments of :func:`integrate_steps` and the decoder's
    input at step t is the pose it has reached, (x, y, cos, sin): autoregressive over its own path,
    like the paper's position decoder. Teacher forcing feeds the ground-truth poses as inputs and
    integrates the predicted increments from the start, so the loss is on the poses the model
    would drive to (the paper's loss, eq. 8, unchanged).
    """

    def __init__(self, cfg: DVDPConfig):
        super().__init__(cfg, unit_norm=False)
        d = cfg.d_model
        self.inp = nn.Linear(4, d)
        self.head = nn.Linear(d, 3)
        # start as a gentle arc: small steps, little turning (tanh / sigmoid in their linear range)
        nn.init.normal_(self.head.weight, std=0.01)
        nn.init.zeros_(self.head.bias)

    def _out(self, h: Tensor) -> Tensor:
        return self.head(self.ln_f(h))

    def teacher_forced(self, mem: Tensor, xy: Tensor, cs: Tensor) -> tuple[Tensor, Tensor]:  # type: ignore[override]
        """Inputs: the poses (B,T,2) + (B,T,2) shifted right (ground truth or a rollout mix) ->
        the integrated predicted path xy (B,T,2), cs (B,T,2)."""
        if not self.autoregressive:
            return self.parallel(mem)
        prev = torch.cat([xy, cs], -1)[:, :-1]  # (B,T-1,4)
        raw = self._out(self._run(self._tokens(prev), mem, causal=True))  # (B,T,3)
        xy_p, cs_p, _ = integrate_steps(raw)
        return xy_p, cs_p

    def parallel(self, mem: Tensor) -> tuple[Tensor, Tensor]:  # type: ignore[override]
        q = (self.queries + self.pos).expand(mem.shape[0], -1, -1)
        xy, cs, _ = integrate_steps(self._out(self._run(q, mem, causal=False)))
        return xy, cs

    def generate(self, mem: Tensor, use_cache: bool = True) -> tuple[Tensor, Tensor]:  # type: ignore[override]
        """Greedy decoding -> xy (B,T,2), cs (B,T,2); each step's input is the pose reached so far.

        ``use_cache=False`` recomputes the prefix each step (the reference of the KV-cached loop)."""
        if not self.autoregressive:
            return self.parallel(mem)
        B = mem.shape[0]
        pose = mem.new_zeros(B, 3)  # x, y, theta
        xs, cs = [], []
        if use_cache:
            mem_kv = [layer.cross_att.memory_kv(mem) for layer in self.layers]
            caches: list[tuple[Tensor, Tensor] | None] = [None] * len(self.layers)
            tok = self.start.expand(B, 1, -1)
        prev = mem.new_zeros(B, 0, 4)
        for t in range(self.T):
            if use_cache:
                x = tok + self.pos[t]
                for i, layer in enumerate(self.layers):
                    x, caches[i] = layer.step(x, caches[i], mem_kv[i])
                raw = self._out(x)  # (B,1,3)
            else:
                raw = self._out(self._run(self._tokens(prev), mem, causal=True)[:, -1:])
            xy, c, theta = integrate_steps(raw, pose)
            pose = torch.cat([xy[:, 0], theta], -1)
            xs.append(xy)
            cs.append(c)
            if t + 1 < self.T:
                nxt = torch.cat([xy, c], -1)  # (B,1,4)
                if use_cache:
                    tok = self.inp(nxt)
                else:
                    prev = torch.cat([prev, nxt], 1)
        return torch.cat(xs, 1), torch.cat(cs, 1)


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


def image_hw(batch: dict[str, Tensor]) -> tuple[int, int] | None:
    """The full image size of a cached batch (``image_hw`` (B,2), one size per batch), else None."""
    hw = batch.get("image_hw")
    if hw is None:
        return None
    if hw.dim() != 2 or hw.shape[1] != 2 or bool((hw != hw[:1]).any()):
        raise ValueError(f"batch['image_hw'] must be (B,2) with one image size, got {hw.tolist()}")
    return int(hw[0, 0]), int(hw[0, 1])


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
        self.kinematic = cfg.head == "kinematic"
        # kinematic: one decoder of increments (pos_decoder) gives both positions and headings
        self.pos_decoder = KinematicDecoder(cfg) if self.kinematic else PathDecoder(cfg, unit_norm=False)
        self.ori_decoder = None if self.kinematic else PathDecoder(cfg, unit_norm=True)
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
                image_hw(batch),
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
        if self.kinematic:
            xy, cs = dp.generate(mem, use_cache)
            return {"xy": xy, "cs": cs}
        stacked = use_cache and dp.autoregressive and not (self.training and self.cfg.dropout > 0)
        if stacked and not exporting():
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
        xy, cs = self.teacher_forced(mem, xy_t, cs_t)
        return {"xy": xy, "cs": cs}

    def teacher_forced(self, mem: Tensor, xy_in: Tensor, cs_in: Tensor) -> tuple[Tensor, Tensor]:
        """Both heads' training pass on the input path (B,T,2) + (B,T,2) -> xy, cs (B,T,2)."""
        if self.kinematic:
            return self.pos_decoder.teacher_forced(mem, xy_in, cs_in)
        return self.pos_decoder.teacher_forced(mem, xy_in), self.ori_decoder.teacher_forced(mem, cs_in)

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
        out_xy, out_cs = self.teacher_forced(mem, xy_in, cs_in)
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
