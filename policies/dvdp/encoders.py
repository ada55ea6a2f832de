"""Encoders by name (``DVDPConfig.encoder``): DVDP's own and the baselines of the paper's Table I.

Every encoder maps :class:`policies.dvdp.layers.StreamInputs` to a memory (B, M, d_model) for the
same two decoders. An encoder class registers itself with :func:`register_encoder`; the modules
that hold the built-in ones are imported on the first lookup of a name not yet registered, so the
model file never imports the baselines and the baselines import only the shared layers.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from torch import nn

from .configuration_dvdp import DVDPConfig

EncoderFactory = Callable[[DVDPConfig], nn.Module]
_ENCODERS: dict[str, EncoderFactory] = {}
#: modules whose import registers the built-in encoders
_BUILTIN_MODULES = ("policies.dvdp.modeling_dvdp", "policies.baselines")


def register_encoder(name: str) -> Callable[[EncoderFactory], EncoderFactory]:
    """Class decorator: ``cfg.encoder == name`` builds this class with ``cls(cfg)``."""

    def add(factory: EncoderFactory) -> EncoderFactory:
        if _ENCODERS.get(name, factory) is not factory:
            raise ValueError(f"encoder {name!r} is registered twice ({_ENCODERS[name]} and {factory})")
        _ENCODERS[name] = factory
        return factory

    return add


def registered_encoders() -> list[str]:
    for module in _BUILTIN_MODULES:
        importlib.import_module(module)
    return sorted(_ENCODERS)


def make_encoder(cfg: DVDPConfig) -> nn.Module:
    """The encoder ``cfg.encoder`` names, built for ``cfg``."""
    if cfg.encoder not in _ENCODERS:
        registered_encoders()
    if cfg.encoder not in _ENCODERS:
        raise ValueError(f"no encoder {cfg.encoder!r} (config field 'encoder'); have {sorted(_ENCODERS)}")
    return _ENCODERS[cfg.encoder](cfg)
