"""Baseline encoders of the paper's Table I, re-engineered into the DVDP framework.

Each encoder maps :class:`policies.dvdp.layers.StreamInputs` to a memory (B, M, d_model)
that feeds the *same* two autoregressive decoders as DVDP (paper section IV-C).  What each file
could and could not verify of the original method is stated in its module docstring.
"""

from __future__ import annotations

# importing the modules registers their encoders (policies.dvdp.encoders)
from . import anygrasp, centerpose, hoang, pvn3d

__all__ = ["anygrasp", "centerpose", "hoang", "pvn3d"]
