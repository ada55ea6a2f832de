"""Baseline encoders of the paper's Table I, re-engineered into the DVDP framework.

Each encoder maps :class:`policies.dvdp.modeling_dvdp.StreamInputs` to a memory (B, M, d_model)
that feeds the *same* two autoregressive decoders as DVDP (paper section IV-C).  What each file
could and could not verify of the original method is stated in its module docstring.
"""

from __future__ import annotations

from torch import nn


def make_baseline_encoder(cfg) -> nn.Module:
    """Encoder for ``cfg.encoder`` in {centerpose, anygrasp, pvn3d, hoang}."""
    if cfg.encoder == "centerpose":
        from .centerpose import CenterPoseEncoder

        return CenterPoseEncoder(cfg)
    if cfg.encoder == "anygrasp":
        from .anygrasp import AnyGraspEncoder

        return AnyGraspEncoder(cfg)
    if cfg.encoder == "pvn3d":
        from .pvn3d import PVN3DEncoder

        return PVN3DEncoder(cfg)
    if cfg.encoder == "hoang":
        from .hoang import HoangEncoder

        return HoangEncoder(cfg)
    raise ValueError(f"no baseline encoder {cfg.encoder!r} (config field 'encoder')")
