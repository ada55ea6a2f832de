"""The learned docking policy: a trained checkpoint (DVDP or any baseline of Table I) as a policy.

Registered as ``dvdp``; the checkpoint's own config names the network (``dvdp``,
``dvdp_compact``, ``centerpose``, ...), so every model trained with ``cosim train`` runs
through the same policy node. Kept light: torch is imported only when the node loads the
checkpoint.
"""

from __future__ import annotations

from dataclasses import dataclass

from policies.registry import register_policy


@register_policy("dvdp")
@dataclass(frozen=True)
class LearnedPolicyConfig:
    """``ckpt``: a checkpoint file or training folder from ``cosim train`` (required)."""

    ckpt: str = ""
    device: str = "cpu"
