"""DVDP docking-path networks (paper section III-B), their ablations and baseline encoders.

API (the training / evaluation code codes against exactly this):

* ``list_models() -> list[str]``: registered variants (dvdp, dvdp_compact, dvdp_no_crossatt,
  dvdp_no_ar, centerpose, anygrasp, pvn3d, hoang).
* ``get_config(name, **overrides) -> DVDPConfig``; unknown override fields raise
  ``ConfigMismatchError``.
* ``config_to_dict(cfg) -> dict`` (JSON-ready, includes ``"model": name``) and
  ``config_from_dict(d) -> DVDPConfig`` raising ``ConfigMismatchError`` (``.fields`` lists the
  offending names) on unknown / missing fields or an unknown model name.
* ``build_model(cfg) -> DockingPathModel`` (a ``torch.nn.Module``).

Batch dict (tensors, batch first):

* ``rgb`` (B,H,W,3) uint8 as stored (the model converts and resizes to ``cfg.input_size``);
* ``depth`` (B,H,W) uint16 / integer / float raw depth units (0 = invalid);
* ``depth_scale`` (B,) raw units per metre; ``K`` (B,3,3) intrinsics of the stored image size;
* optional ``T_base_camera`` (B,4,4) camera optical -> base_link, optional ``dist_coeffs`` (B,5)
  plumb_bob (baked into the cached ray matrix);
* training: ``path_xy`` (B,Q,2) metres in the start base_link frame, ``path_yaw`` (B,Q) radians,
  Q = ``cfg.num_points`` (32 for every variant);
* a batch from a render cache (``learning.cache``): ``rgb`` already at ``cfg.input_size``,
  ``depth`` (B,h,w) the pixels of the stride-``cfg.depth_stride`` sub-sampling, ``depth_mirror``
  the same of the flipped frame, ``image_hw`` (B,2) the full frame's size that K belongs to.

Model: ``model.loss(batch) -> (loss, {"loss", "pos_l1", "ori_l1"})`` (teacher forcing);
``model.predict(batch)`` == ``model(batch)`` -> ``{"xy": (B,Q,2), "cs": (B,Q,2) unit norm}``
(autoregressive decoding, no targets needed); ``model(batch, targets=True)`` gives the
teacher-forced outputs.  ONNX export: ``policies.dvdp.export`` (monolithic ``export_onnx`` or the
split encoder + KV-cached decoder step, ``export_onnx_split`` / ``SplitOnnxPolicy``); benchmark:
``cosim.bench.policy``.  Fast CPU inference: ``inference_copy(model)`` (BatchNorm folded,
channels_last; a copy for inference only) and ``torch.inference_mode()`` around ``predict``.
"""

from __future__ import annotations

from .configuration_dvdp import (
    ConfigMismatchError,
    DVDPConfig,
    config_from_dict,
    config_to_dict,
    get_config,
    list_models,
    register_model,
)
from .modeling_dvdp import DockingPathModel, build_model, inference_copy, synthetic_batch

__all__ = [
    "ConfigMismatchError",
    "DVDPConfig",
    "DockingPathModel",
    "build_model",
    "config_from_dict",
    "config_to_dict",
    "get_config",
    "inference_copy",
    "list_models",
    "register_model",
    "synthetic_batch",
]
