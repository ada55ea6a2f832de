"""Configuration dataclasses of the DVDP network, its ablations and the baseline encoders.

One dataclass, :class:`DVDPConfig`, describes every variant: the encoder family (``encoder``),
the fusion rule (``fusion``) and the decoder kind (``decoder``) select the architecture, the
remaining fields size it.  Variants are registered by name as factories returning a config, so a
checkpoint's JSON config (``config_to_dict``) names its variant and every field, and
``config_from_dict`` refuses a config that does not match the code (unknown or missing fields,
wrong model name) with :class:`ConfigMismatchError` instead of a shape traceback at load time.

Paper: "DVDP: An End-to-End Policy for Mobile Robot Visual Docking with RGB-D Perception" (Min, Li,
Yang, Chen, Yuan), section III-B (sizes of ``dvdp``) and Tables I-II
(the variants).  Choices the paper leaves open are documented at the field they set.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

ENCODERS = ("dvdp", "centerpose", "anygrasp", "pvn3d", "hoang")
FUSIONS = ("cross_attention", "sum_ln")
DECODERS = ("ar", "parallel")
HEADS = ("pose", "kinematic")
#: fields added after checkpoints were first shipped, with the value every earlier checkpoint had
LATER_FIELDS: dict[str, Any] = {"head": "pose"}


class ConfigMismatchError(ValueError):
    """A config (dict or overrides) that does not match the code; ``fields`` names the culprits."""

    def __init__(self, message: str, fields: list[str]):
        super().__init__(f"{message}: {', '.join(fields)}")
        self.fields = list(fields)


@dataclass
class DVDPConfig:
    """Every knob of a docking-path model.  Defaults are the paper's ``dvdp`` at 512x512."""

    model: str = "dvdp"
    encoder: str = "dvdp"  # one of ENCODERS
    fusion: str = "cross_attention"  # dvdp encoder only: cross_attention | sum_ln (ablation)
    decoder: str = "ar"  # ar (paper) | parallel (ablation "w/o Decoder")
    num_points: int = 32  # Q = T: points of the predicted path (same for every variant)
    # pose (paper): a position decoder and an orientation decoder output the poses directly.
    # kinematic: one decoder outputs per-step forward and turning increments, integrated to poses,
    # so that every path is kinematically plausible for a skid-steer base (modeling_dvdp.py)
    head: str = "pose"

    # --- RGB stream -------------------------------------------------------------------------
    input_size: int = 512  # the image is resized to input_size x input_size (paper: 512)
    dla_levels: tuple[int, ...] = (1, 1, 1, 2, 2, 1)  # DLA-34
    dla_channels: tuple[int, ...] = (16, 32, 64, 128, 256, 512)
    ppm_bins: tuple[int, ...] = (1, 2, 3, 6)
    fap_dim: int = 2048  # d: width of f_GAP = len(ppm_bins) * (fap_dim // len(ppm_bins))
    z_dim: int = 2048  # width of z = MLP(f_GAP)
    # --- ResNet-34 (+PSP) of the pvn3d / hoang baselines ---------------------------------------
    resnet_blocks: tuple[int, ...] = (3, 4, 6, 3)
    resnet_width: int = 64  # channels of the stem; stages use 1x, 2x, 4x, 8x
    psp_dim: int = 512  # PSP output channels (pvn3d / hoang)
    # --- CenterPose baseline: the DLA feature map is average-pooled to a token grid ------------
    token_grid: int = 8

    # --- depth stream -----------------------------------------------------------------------
    depth_stride: int = 5  # uniform sub-sampling S (paper: stride 5 along each axis)
    min_depth_m: float = 0.1  # closer (or 0 = invalid) depth is masked
    max_depth_m: float = 8.0  # farther depth is masked (D455 useful range)
    # First-order depth noise sigma_d(z) = a + b z^2 (stereo: error grows with z^2).  Defaults
    # approximate the D455's RMS error of <= 2 % at 4 m (Intel D400 datasheet, rev. 2022): 0.08 m
    # at 4 m -> b = 0.005 1/m; a = 1 mm floor.
    depth_sigma_a_m: float = 0.001
    depth_sigma_b_per_m: float = 0.005
    sigma_ref_m: float = 0.05  # weight w = 1 / (1 + tr(Sigma) / sigma_ref^2)
    uncertainty_pooling: bool = True
    fps_points: int = 1024  # Pi_FPS before PointNet++
    sa_npoints: tuple[int, ...] = (256, 64)  # PointNet++ SSG set abstraction levels -> M = 64
    sa_radii_m: tuple[float, ...] = (0.3, 0.8)  # metric scene: rooms, not CAD objects
    sa_nsamples: tuple[int, ...] = (32, 32)
    sa_mlps: tuple[tuple[int, ...], ...] = ((64, 64, 128), (128, 128, 256))
    # --- AnyGrasp stand-in: dense 3-D conv U-Net on a voxel grid in the body frame -------------
    voxel_grid: tuple[int, int, int] = (64, 64, 16)  # cells along x, y, z
    voxel_bounds_m: tuple[float, ...] = (0.0, 6.4, -3.2, 3.2, -0.4, 1.2)  # xmin xmax ymin ...
    voxel_widths: tuple[int, ...] = (32, 64, 128)
    seed_points: int = 64  # AnyGrasp-style FPS seeds that become tokens

    # --- fusion + decoders ------------------------------------------------------------------
    d_model: int = 256
    score_hidden: int = 64  # hidden width of the additive attention score MLP phi
    dec_layers: int = 3
    dec_heads: int = 8
    dec_ff: int = 1024
    dropout: float = 0.0

    # --- loss (paper eq. loss) ---------------------------------------------------------------
    loss_alpha: float = 0.63
    loss_beta: float = 0.37

    def _check_values(self) -> None:
        """Every number finite and in its range: sizes and counts >= 1, scalars >= 0 (field named)."""
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("model", "encoder", "fusion", "decoder", "head"):
                if not isinstance(v, str):
                    raise ValueError(f"DVDPConfig.{f.name}={v!r} must be a string")
                continue
            if f.name == "uncertainty_pooling":
                if not isinstance(v, bool):
                    raise ValueError(f"DVDPConfig.{f.name}={v!r} must be true or false")
                continue
            flat = list(_flatten(v)) if isinstance(v, tuple | list) else [v]
            if isinstance(v, tuple | list) and not flat:
                raise ValueError(f"DVDPConfig.{f.name} is empty")
            for x in flat:
                if isinstance(x, bool) or not isinstance(x, int | float):
                    raise ValueError(f"DVDPConfig.{f.name}={v!r}: {x!r} is not a number")
                if not math.isfinite(x):
                    raise ValueError(f"DVDPConfig.{f.name}={v!r} must be finite")
                if f.name in _SIGNED_FIELDS:
                    continue
                if isinstance(f.default, int) or f.name in _COUNT_TUPLES:
                    if not isinstance(x, int) or x < (0 if f.name in _MAY_BE_ZERO else 1):
                        what = "whole numbers" if isinstance(v, tuple | list) else "a whole number"
                        raise ValueError(f"DVDPConfig.{f.name}={v!r} must be {what} >= 1")
                elif x < 0:
                    raise ValueError(f"DVDPConfig.{f.name}={v!r} must be >= 0")
        if not self.dropout < 1.0:
            raise ValueError(f"DVDPConfig.dropout={self.dropout} must be < 1")
        if self.loss_alpha + self.loss_beta <= 0:
            raise ValueError("DVDPConfig.loss_alpha + loss_beta must be > 0")
        if not self.min_depth_m < self.max_depth_m:
            raise ValueError(
                f"DVDPConfig.min_depth_m={self.min_depth_m} must be below max_depth_m={self.max_depth_m}"
            )
        b = self.voxel_bounds_m
        if len(b) == 6 and not (b[0] < b[1] and b[2] < b[3] and b[4] < b[5]):
            raise ValueError(f"DVDPConfig.voxel_bounds_m={b}: each minimum must be below its maximum")

    def validate(self) -> None:
        """Raise ValueError naming the field when a value cannot build a model."""
        self._check_values()
        if self.encoder not in ENCODERS:
            raise ValueError(f"DVDPConfig.encoder={self.encoder!r} not in {ENCODERS}")
        if self.fusion not in FUSIONS:
            raise ValueError(f"DVDPConfig.fusion={self.fusion!r} not in {FUSIONS}")
        if self.decoder not in DECODERS:
            raise ValueError(f"DVDPConfig.decoder={self.decoder!r} not in {DECODERS}")
        if self.head not in HEADS:
            raise ValueError(f"DVDPConfig.head={self.head!r} not in {HEADS}")
        if len(self.dla_levels) != 6 or len(self.dla_channels) != 6:
            raise ValueError("DVDPConfig.dla_levels / dla_channels need 6 entries (DLA-34 layout)")
        if self.fap_dim % len(self.ppm_bins):
            raise ValueError(f"DVDPConfig.fap_dim={self.fap_dim} not divisible by {len(self.ppm_bins)} bins")
        if not (len(self.sa_npoints) == len(self.sa_radii_m) == len(self.sa_nsamples) == len(self.sa_mlps)):
            raise ValueError("DVDPConfig.sa_npoints / sa_radii_m / sa_nsamples / sa_mlps differ in length")
        if self.d_model % self.dec_heads:
            raise ValueError(f"DVDPConfig.d_model={self.d_model} not divisible by dec_heads={self.dec_heads}")
        if self.input_size % 32:
            raise ValueError(f"DVDPConfig.input_size={self.input_size} must be a multiple of 32 (DLA stride)")
        if self.num_points < 1 or self.depth_stride < 1:
            raise ValueError("DVDPConfig.num_points and depth_stride must be >= 1")
        if len(self.voxel_bounds_m) != 6 or len(self.voxel_grid) != 3:
            raise ValueError("DVDPConfig.voxel_bounds_m needs 6 numbers and voxel_grid 3")


#: tuples whose entries are counts or sizes (whole numbers >= 1)
_COUNT_TUPLES = ("dla_levels", "dla_channels", "ppm_bins", "resnet_blocks", "sa_npoints", "sa_nsamples",
                 "sa_mlps", "voxel_grid", "voxel_widths")  # fmt: skip
#: numbers that may be negative (coordinates)
_SIGNED_FIELDS = ("voxel_bounds_m",)
#: counts that may be 0
_MAY_BE_ZERO: tuple[str, ...] = ()


def _flatten(v: Any) -> Any:
    for x in v:
        if isinstance(x, tuple | list):
            yield from _flatten(x)
        else:
            yield x


# --------------------------------------------------------------------------------------------
# registry of named variants
# --------------------------------------------------------------------------------------------

_COMPACT: dict[str, Any] = dict(
    input_size=128,
    dla_channels=(8, 16, 32, 64, 128, 256),
    fap_dim=256,
    z_dim=256,
    resnet_width=16,
    psp_dim=64,
    depth_stride=10,
    fps_points=256,
    sa_npoints=(64, 32),
    sa_nsamples=(16, 16),
    sa_mlps=((32, 32, 64), (64, 64, 128)),
    voxel_grid=(32, 32, 8),
    voxel_widths=(16, 32, 64),
    seed_points=32,
    d_model=128,
    score_hidden=32,
    dec_layers=2,
    dec_heads=4,
    dec_ff=256,
)

_VARIANTS: dict[str, dict[str, Any]] = {
    "dvdp": {},
    "dvdp_compact": dict(_COMPACT),
    "dvdp_no_crossatt": dict(fusion="sum_ln"),
    "dvdp_no_ar": dict(decoder="parallel"),
    "centerpose": dict(encoder="centerpose"),
    "anygrasp": dict(encoder="anygrasp"),
    "pvn3d": dict(encoder="pvn3d"),
    "hoang": dict(encoder="hoang"),
    "dvdp_kinematic": dict(head="kinematic"),
    "dvdp_compact_kinematic": dict(_COMPACT, head="kinematic"),
    # every comparison variant at the compact size too (Tables I/II trained on CPU)
    "dvdp_no_crossatt_compact": dict(_COMPACT, fusion="sum_ln"),
    "dvdp_no_ar_compact": dict(_COMPACT, decoder="parallel"),
    "centerpose_compact": dict(_COMPACT, encoder="centerpose"),
    "anygrasp_compact": dict(_COMPACT, encoder="anygrasp"),
    "pvn3d_compact": dict(_COMPACT, encoder="pvn3d"),
    "hoang_compact": dict(_COMPACT, encoder="hoang"),
}

_REGISTRY: dict[str, Callable[..., DVDPConfig]] = {}


def register_model(name: str, factory: Callable[..., DVDPConfig]) -> None:
    """Register a config factory under ``name`` (``factory(**overrides) -> DVDPConfig``)."""
    if name in _REGISTRY:
        raise ValueError(f"model {name!r} already registered")
    _REGISTRY[name] = factory


def _make_factory(name: str, preset: dict[str, Any]) -> Callable[..., DVDPConfig]:
    def factory(**overrides: Any) -> DVDPConfig:
        known = {f.name for f in fields(DVDPConfig)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ConfigMismatchError(f"unknown DVDPConfig field(s) for {name!r}", unknown)
        if "model" in overrides and overrides["model"] != name:
            raise ConfigMismatchError(f"model override {overrides['model']!r} != {name!r}", ["model"])
        kw = {**preset, **overrides, "model": name}
        cfg = DVDPConfig(**_normalise(kw))
        cfg.validate()
        return cfg

    return factory


for _name, _preset in _VARIANTS.items():
    register_model(_name, _make_factory(_name, _preset))


def list_models() -> list[str]:
    """Names of the registered variants, in registration order."""
    return list(_REGISTRY)


def get_config(name: str, **overrides: Any) -> DVDPConfig:
    """Config of variant ``name`` with ``overrides`` applied (unknown fields raise)."""
    if name not in _REGISTRY:
        raise KeyError(f"unknown DVDP model {name!r}; registered: {list_models()}")
    return _REGISTRY[name](**overrides)


def _normalise(kw: dict[str, Any]) -> dict[str, Any]:
    """JSON gives lists where the dataclass holds tuples: turn them back (nested too)."""

    def tup(v: Any) -> Any:
        return tuple(tup(x) for x in v) if isinstance(v, list | tuple) else v

    return {k: tup(v) for k, v in kw.items()}


def config_to_dict(cfg: DVDPConfig) -> dict[str, Any]:
    """JSON-ready dict of every field (``"model"`` included), tuples as lists."""

    def lst(v: Any) -> Any:
        return [lst(x) for x in v] if isinstance(v, tuple | list) else v

    return {k: lst(v) for k, v in dataclasses.asdict(cfg).items()}


def config_from_dict(d: dict[str, Any]) -> DVDPConfig:
    """Inverse of :func:`config_to_dict`; raises ConfigMismatchError naming bad fields."""
    if not isinstance(d, dict):
        raise ConfigMismatchError(f"config must be a dict, got {type(d).__name__}", ["<root>"])
    known = [f.name for f in fields(DVDPConfig)]
    d = {**{k: v for k, v in LATER_FIELDS.items() if k not in d}, **d}  # checkpoints older than a field
    unknown = sorted(set(d) - set(known))
    missing = sorted(set(known) - set(d))
    if unknown or missing:
        raise ConfigMismatchError(
            f"config does not match the code (unknown: {unknown}; missing: {missing})",
            unknown + missing,
        )
    name = d["model"]
    if name not in _REGISTRY:
        raise ConfigMismatchError(f"unknown model name {name!r} (registered: {list_models()})", ["model"])
    cfg = DVDPConfig(**_normalise(dict(d)))
    try:
        cfg.validate()
    except ValueError as exc:
        raise ConfigMismatchError(
            str(exc), [f for f in known if f"DVDPConfig.{f}" in str(exc)] or ["?"]
        ) from exc
    return cfg


__all__ = [
    "ConfigMismatchError",
    "DVDPConfig",
    "config_from_dict",
    "config_to_dict",
    "get_config",
    "list_models",
    "register_model",
]
