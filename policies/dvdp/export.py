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
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from .modeling_dvdp import DockingPathModel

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
    from .modeling_dvdp import R_BODY_OPTICAL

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
                InferenceGraph(model),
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
