"""ONNX export of a docking-path model: the inference graph with the AR decoding unrolled.

The exported graph takes fixed-shape tensors (batch size and stored image size are baked in at
export time) and returns ``xy`` (B,Q,2) and ``cs`` (B,Q,2):

    inputs:  rgb (B,H,W,3) uint8, depth (B,H,W) float32 raw units, depth_scale (B,) float32,
             K (B,3,3) float32, T_base_camera (B,4,4) float32
    outputs: xy, cs

The Python-side ray cache of ``BackProjector`` is replaced in the graph by the closed-form
K^-1 U~ (distortion is not part of the exported graph: undistort beforehand or use eager).  FPS
and the Q decoding steps are unrolled by the tracer (fixed trip counts), so the graph is large
for the paper sizes (~1,400 FPS steps) but contains only standard ONNX ops (opset 17).

Split export (:func:`export_onnx_split`, run by :class:`SplitOnnxPolicy`): the encoder as one graph
(inputs as above; outputs ``mem`` (B,M,d) and ``mem_kv``, the cross-attention keys / values of
every decoder layer, computed once per frame) and one decoder *step* as a second, small graph
with the KV cache as explicit input / output, run T times from a Python loop:

    step inputs:  y_prev (2,B,2) previous outputs of the position / orientation decoders (zeros
                  at t = 0), first (1,) 1.0 at t = 0 else 0.0, onehot (T,) e_t, mask (T,) 0 for
                  slots <= t else -inf, cache (2,L,2,B,h,T,hd) self-attention keys / values,
                  mem_kv (2,L,2,B,h,M,hd)
    step outputs: y (2,B,2) (orientation unit-norm), cache_out (slot t written)

The cache has fixed size T: slot t is written by a one-hot blend and later slots are masked with
-inf, so the step graph has static shapes and the masked softmax equals attention over the prefix.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from .modeling_dvdp import DecoderLayer, DockingPathModel, PathDecoder

log = logging.getLogger(__name__)

INPUT_NAMES = ("rgb", "depth", "depth_scale", "K", "T_base_camera")
OUTPUT_NAMES = ("xy", "cs")


class InferenceGraph(nn.Module):
    """Positional-argument wrapper around ``DockingPathModel.predict`` for tracing."""

    def __init__(self, model: DockingPathModel):
        super().__init__()
        self.model = model

    def forward(
        self, rgb: Tensor, depth: Tensor, depth_scale: Tensor, K: Tensor, T: Tensor
    ) -> tuple[Tensor, Tensor]:
        out = self.model.predict(
            {"rgb": rgb, "depth": depth, "depth_scale": depth_scale, "K": K, "T_base_camera": T}
        )
        return out["xy"], out["cs"]


def example_inputs(batch: dict[str, Tensor]) -> tuple[Tensor, ...]:
    """The exported graph's inputs from a model batch (missing T_base_camera -> optical->body)."""
    from .layers import R_BODY_OPTICAL

    B = batch["rgb"].shape[0]
    T = batch.get("T_base_camera")
    if T is None:
        T = torch.eye(4).repeat(B, 1, 1)
        T[:, :3, :3] = torch.tensor(R_BODY_OPTICAL)
    return (
        batch["rgb"].to(torch.uint8).contiguous(),
        batch["depth"].to(torch.float32).contiguous(),
        batch["depth_scale"].to(torch.float32).reshape(B).contiguous(),
        batch["K"].to(torch.float32).contiguous(),
        T.to(torch.float32).contiguous(),
    )


def export_onnx(
    model: DockingPathModel,
    path: str | Path,
    batch: dict[str, Tensor],
    opset: int = 17,
    constant_folding: bool = True,
) -> Path:
    """Trace ``model.predict`` on ``batch`` (its shapes are baked in) and write ``path``.

    ``constant_folding=False`` exports about 2x faster (tests); ORT folds the constants at load anyway.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            torch.onnx.export(
                InferenceGraph(model).eval(),
                example_inputs(batch),
                str(path),
                input_names=list(INPUT_NAMES),
                output_names=list(OUTPUT_NAMES),
                opset_version=opset,
                dynamo=False,
                do_constant_folding=constant_folding,
            )
    finally:
        model.train(was_training)
    log.info("exported %s to %s (%.1f MB)", model.cfg.model, path, path.stat().st_size / 1e6)
    return path


def onnx_session(path: str | Path, threads: int = 2):
    """An ONNX Runtime CPU session limited to ``threads`` intra-op threads."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def run_onnx(session, batch: dict[str, Tensor]) -> dict[str, np.ndarray]:
    wanted = {i.name for i in session.get_inputs()}  # unused inputs (e.g. depth of centerpose) are pruned
    feeds = {n: t.numpy() for n, t in zip(INPUT_NAMES, example_inputs(batch), strict=True) if n in wanted}
    xy, cs = session.run(list(OUTPUT_NAMES), feeds)
    return {"xy": xy, "cs": cs}


# ============================================================================================
# Split export: encoder graph + KV-cached decoder step graph
# ============================================================================================

STEP_INPUTS = ("y_prev", "first", "onehot", "mask", "cache", "mem_kv")
STEP_OUTPUTS = ("y", "cache_out")


def _decoders(model: DockingPathModel) -> tuple[PathDecoder, PathDecoder]:
    dp, do = model.pos_decoder, model.ori_decoder
    if do is None:
        raise ValueError(
            f"export_onnx_split({model.cfg.model}): the kinematic head is one decoder of increments, "
            "not the decoder pair this graph steps; use export_onnx"
        )
    if not dp.autoregressive:
        raise ValueError(
            f"export_onnx_split({model.cfg.model}): decoder={model.cfg.decoder!r} has no AR loop; "
            "use export_onnx"
        )
    return dp, do


class EncoderGraph(nn.Module):
    """Inputs as :class:`InferenceGraph` -> mem (B,M,d), mem_kv (2 decoders, L, k|v, B, h, M, hd)."""

    def __init__(self, model: DockingPathModel):
        super().__init__()
        self.model = model
        self.decoders = _decoders(model)

    def forward(
        self, rgb: Tensor, depth: Tensor, depth_scale: Tensor, K: Tensor, T: Tensor
    ) -> tuple[Tensor, Tensor]:
        mem = self.model.encode(
            {"rgb": rgb, "depth": depth, "depth_scale": depth_scale, "K": K, "T_base_camera": T}
        )
        kv = [
            torch.stack(layer.cross_att.memory_kv(mem)) for dec in self.decoders for layer in dec.layers
        ]  # each (2, B, h, M, hd)
        L = len(self.decoders[0].layers)
        return mem, torch.stack(kv).view(2, L, *kv[0].shape)


class DecoderStepGraph(nn.Module):
    """One greedy step of both decoders with a fixed-size KV cache (see module docstring)."""

    def __init__(self, model: DockingPathModel):
        super().__init__()
        self.model = model
        self.decoders = _decoders(model)

    @staticmethod
    def _layer(
        layer: DecoderLayer, x: Tensor, K: Tensor, V: Tensor, e: Tensor, mask: Tensor, mk: Tensor, mv: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        sa, ca = layer.self_att, layer.cross_att
        h = layer.ln1(x)  # (B,1,d)
        e4 = e.view(1, 1, -1, 1)
        K = K * (1.0 - e4) + sa.heads(sa.k(h)) * e4  # slot t <- k_t, other slots kept exactly
        V = V * (1.0 - e4) + sa.heads(sa.v(h)) * e4
        q = sa.heads(sa.q(h))  # (B,h,1,hd)
        scale = 1.0 / math.sqrt(q.shape[-1])
        att = torch.softmax((q @ K.transpose(-2, -1)) * scale + mask.view(1, 1, 1, -1), -1)
        B, _, d = x.shape
        x = x + sa.o((att @ V).transpose(1, 2).reshape(B, 1, d))
        q = ca.heads(ca.q(layer.ln2(x)))
        att = torch.softmax((q @ mk.transpose(-2, -1)) * scale, -1)
        x = x + ca.o((att @ mv).transpose(1, 2).reshape(B, 1, d))
        return x + layer.ff(layer.ln3(x)), K, V

    def forward(
        self, y_prev: Tensor, first: Tensor, onehot: Tensor, mask: Tensor, cache: Tensor, mem_kv: Tensor
    ) -> tuple[Tensor, Tensor]:
        ys, caches = [], []
        for j, dec in enumerate(self.decoders):
            tok = first * dec.start + (1.0 - first) * dec.inp(y_prev[j])  # (B,d); exact blend
            x = (tok + onehot @ dec.pos)[:, None]  # (B,1,d)
            per_layer = []
            for i, layer in enumerate(dec.layers):
                x, K, V = self._layer(
                    layer, x, cache[j, i, 0], cache[j, i, 1], onehot, mask, mem_kv[j, i, 0], mem_kv[j, i, 1]
                )
                per_layer.append(torch.stack([K, V]))
            ys.append(dec._out(x)[:, 0])
            caches.append(torch.stack(per_layer))
        return torch.stack(ys), torch.stack(caches)


def export_onnx_split(
    model: DockingPathModel,
    directory: str | Path,
    batch: dict[str, Tensor],
    opset: int = 17,
    constant_folding: bool = True,
) -> tuple[Path, Path]:
    """Write ``<name>_encoder.onnx`` and ``<name>_step.onnx`` into ``directory``; returns both paths."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    name = model.cfg.model
    enc_path, step_path = directory / f"{name}_encoder.onnx", directory / f"{name}_step.onnx"
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            inputs = example_inputs(batch)
            # wrappers in eval mode: export restores the wrapper's mode, which recurses into model
            enc = EncoderGraph(model).eval()
            torch.onnx.export(
                enc,
                inputs,
                str(enc_path),
                input_names=list(INPUT_NAMES),
                output_names=["mem", "mem_kv"],
                opset_version=opset,
                dynamo=False,
                do_constant_folding=constant_folding,
            )
            _, mem_kv = enc(*inputs)
            feeds = step_feeds(model, mem_kv.numpy())
            torch.onnx.export(
                DecoderStepGraph(model).eval(),
                tuple(torch.from_numpy(feeds[n]) for n in STEP_INPUTS),
                str(step_path),
                input_names=list(STEP_INPUTS),
                output_names=list(STEP_OUTPUTS),
                opset_version=opset,
                dynamo=False,
                do_constant_folding=constant_folding,
            )
    finally:
        model.train(was_training)
    log.info("exported %s split graphs to %s", name, directory)
    return enc_path, step_path


def step_feeds(model: DockingPathModel, mem_kv: np.ndarray) -> dict[str, np.ndarray]:
    """Inputs of decoder step 0 for cross-attention keys / values ``mem_kv`` (2,L,2,B,h,M,hd)."""
    dec = _decoders(model)[0]
    T = dec.T
    _, L, _, B, h, _, hd = mem_kv.shape
    mask = np.full(T, -np.inf, np.float32)
    mask[0] = 0.0
    return {
        "y_prev": np.zeros((2, B, 2), np.float32),
        "first": np.ones(1, np.float32),
        "onehot": np.eye(T, dtype=np.float32)[0],
        "mask": mask,
        "cache": np.zeros((2, L, 2, B, h, T, hd), np.float32),
        "mem_kv": np.ascontiguousarray(mem_kv, np.float32),
    }


class SplitOnnxPolicy:
    """Runs the split export: encoder session once, then the step session T times in Python."""

    def __init__(self, encoder_path: str | Path, step_path: str | Path, num_points: int, threads: int = 2):
        self.encoder = onnx_session(encoder_path, threads)
        self.step = onnx_session(step_path, threads)
        self.T = num_points
        self._wanted = {i.name for i in self.encoder.get_inputs()}

    def predict(self, batch: dict[str, Tensor]) -> dict[str, np.ndarray]:
        feeds = {
            n: t.numpy() for n, t in zip(INPUT_NAMES, example_inputs(batch), strict=True) if n in self._wanted
        }
        _, mem_kv = self.encoder.run(["mem", "mem_kv"], feeds)
        T = self.T
        eye = np.eye(T, dtype=np.float32)
        mask = np.full(T, -np.inf, np.float32)
        _, L, _, B, h, _, hd = mem_kv.shape
        y = np.zeros((2, B, 2), np.float32)
        cache = np.zeros((2, L, 2, B, h, T, hd), np.float32)
        ys = []
        for t in range(T):
            mask[t] = 0.0
            first = np.array([1.0 if t == 0 else 0.0], np.float32)
            y, cache = self.step.run(
                list(STEP_OUTPUTS),
                {
                    "y_prev": y,
                    "first": first,
                    "onehot": eye[t],
                    "mask": mask,
                    "cache": cache,
                    "mem_kv": mem_kv,
                },
            )
            ys.append(y)
        out = np.stack(ys, 2)  # (2,B,T,2)
        return {"xy": out[0], "cs": out[1]}
