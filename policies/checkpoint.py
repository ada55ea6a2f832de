"""Checkpoints: one safetensors file of a model's state dict whose metadata holds its JSON config.

A file alone rebuilds its model (``config_to_dict`` in the metadata). Loading checks the config
against the code *before* touching weights, so a mismatch gives a clear message instead of a
shape traceback; a content hash recorded at save time catches a corrupted file. The policy
process loads the shipped checkpoint through this module; training writes and evaluation reads
the same format.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import threading
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open

log = logging.getLogger(__name__)

CKPT_FORMAT = "scout-dock-policy"
CKPT_VERSION = "1"
CKPT_NAMES = ("best.safetensors", "last.safetensors")
CONTENT_HASH_KEY = "content_sha256"
"""Metadata key of :func:`tensors_sha256` of the weights (checkpoints written before it have none)."""
MAX_CONFIG_BYTES = 64 * 1024
"""Largest config metadata read (a real config is about 1 kB of JSON)."""
MAX_CONFIG_DEPTH = 6
"""Deepest nesting of lists/objects in a config (the deepest field, ``sa_mlps``, has 2)."""


class CheckpointError(ValueError):
    """A checkpoint cannot be used with this code; the message says which file and why."""


def dvdp_api() -> Any:
    """The model registry (``policies.dvdp``), looked up at call time so tests can stand in."""
    import policies.dvdp as api

    missing = [
        n for n in ("get_config", "config_to_dict", "config_from_dict", "build_model") if not hasattr(api, n)
    ]
    if missing:
        raise RuntimeError(
            f"policies.dvdp does not provide {', '.join(missing)} (the model API is not built yet)"
        )
    return api


def resolve_device(device: str | torch.device = "auto") -> torch.device:
    if str(device) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r} requested but CUDA is not available")
    return dev


def checkpoint_file(path: str | Path) -> Path:
    """The checkpoint file for ``path`` (a file, or a training output directory)."""
    p = Path(path)
    if p.is_dir():
        for name in CKPT_NAMES:
            if (p / name).is_file():
                return p / name
        have = sorted(x.name for x in p.glob("*.safetensors"))
        raise FileNotFoundError(
            f"checkpoint directory {p} holds none of {CKPT_NAMES} (found: {have or 'nothing'})"
        )
    if not p.is_file():
        raise FileNotFoundError(f"checkpoint {p} does not exist")
    return p


def read_checkpoint_meta(path: str | Path) -> dict[str, str]:
    p = checkpoint_file(path)
    try:
        with safe_open(str(p), framework="pt") as f:
            meta = f.metadata() or {}
    except Exception as e:  # safetensors raises its own error types for garbage files
        raise CheckpointError(f"{p}: not a readable safetensors file ({e})") from e
    if meta.get("format") != CKPT_FORMAT or "config" not in meta:
        raise CheckpointError(
            f"{p}: not a policy checkpoint of this project (metadata format={meta.get('format')!r})"
        )
    return meta


def _json_depth(value: Any) -> int:
    """Nesting depth of a parsed JSON value; iterative, whatever the input."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        v, d = stack.pop()
        deepest = max(deepest, d)
        if d <= MAX_CONFIG_DEPTH and isinstance(v, dict | list):
            stack.extend((x, d + 1) for x in (v.values() if isinstance(v, dict) else v))
    return deepest


def _read_config_json(p: Path, text: str) -> dict[str, Any]:
    """The config metadata as a JSON object, bounded in size and depth before it is used."""
    if len(text) > MAX_CONFIG_BYTES:
        raise CheckpointError(f"{p}: config metadata has {len(text)} bytes; at most {MAX_CONFIG_BYTES}")
    try:
        cfg_dict = json.loads(text)
    except (ValueError, RecursionError) as e:
        raise CheckpointError(f"{p}: config metadata is not JSON ({type(e).__name__}: {e})") from e
    if not isinstance(cfg_dict, dict):
        raise CheckpointError(f"{p}: config metadata is a JSON {type(cfg_dict).__name__}, not an object")
    if _json_depth(cfg_dict) > MAX_CONFIG_DEPTH:
        raise CheckpointError(f"{p}: config metadata nested deeper than {MAX_CONFIG_DEPTH} levels")
    return cfg_dict


def _type_problem(reference: Any, value: Any) -> str | None:
    """Whether ``value`` (from a file) has the JSON type of ``reference`` (the code's default)."""
    if isinstance(reference, bool):
        return None if isinstance(value, bool) else f"expected true or false, got {value!r:.60}"
    if isinstance(reference, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
        return None if ok else f"expected an integer, got {value!r:.60}"
    if isinstance(reference, float):
        ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
        return None if ok else f"expected a finite number, got {value!r:.60}"
    if isinstance(reference, str):
        return None if isinstance(value, str) else f"expected a string, got {value!r:.60}"
    if isinstance(reference, list):
        if not isinstance(value, list):
            return f"expected a list, got {value!r:.60}"
        for i, item in enumerate(value):
            problem = (
                _type_problem(reference[0], item)
                if reference
                else (None if not isinstance(item, dict | list) else "expected a plain value")
            )
            if problem is not None:
                return f"[{i}]: {problem}"
        return None
    if reference is None:  # an optional field: any plain value, the code checks it
        return None if not isinstance(value, dict | list) else f"expected a plain value, got {value!r:.60}"
    return None


def _check_config_types(p: Path, api: Any, name: str, cfg_dict: dict[str, Any]) -> None:
    """Every field of the file's config of the type of that model's default config.

    A config is code's input: a string where an integer belongs would otherwise fail (or
    worse, not fail) somewhere inside the model's constructor.
    """
    try:
        reference = api.config_to_dict(api.get_config(name))
    except Exception as e:  # the registry cannot describe this model: nothing to compare with
        log.debug("no reference config for %r: %s", name, e)
        return
    for key, value in cfg_dict.items():
        if key in reference:
            problem = _type_problem(reference[key], value)
            if problem is not None:
                raise CheckpointError(f"{p}: config field '{key}': {problem}")


def config_from_checkpoint(path: str | Path) -> Any:
    """Rebuild the config stored in a checkpoint, or raise :class:`CheckpointError`."""
    p = checkpoint_file(path)
    meta = read_checkpoint_meta(p)
    api = dvdp_api()
    cfg_dict = _read_config_json(p, meta["config"])
    name = cfg_dict.get("model")
    known = list(api.list_models()) if hasattr(api, "list_models") else None
    if not isinstance(name, str) or (known is not None and name not in known):
        raise CheckpointError(
            f"{p}: trained with model {name!r:.60}, which this code does not know (known: {known})"
        )
    _check_config_types(p, api, name, cfg_dict)
    mismatch = getattr(api, "ConfigMismatchError", None)
    try:
        return api.config_from_dict(cfg_dict)
    except Exception as e:
        if (mismatch is not None and isinstance(e, mismatch)) or isinstance(
            e, (TypeError, ValueError, KeyError)
        ):
            raise CheckpointError(f"{p}: its config does not match the code: {e}") from e
        raise


def check_state_dict(model: torch.nn.Module, tensors: dict[str, torch.Tensor], where: str) -> None:
    """Compare names and shapes before loading, to report a mismatch in words."""
    _check_shapes(model, {k: tuple(v.shape) for k, v in tensors.items()}, where)


def _check_shapes(model: torch.nn.Module, have: dict[str, tuple[int, ...]], where: str) -> None:
    want = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    missing = sorted(set(want) - set(have))
    extra = sorted(set(have) - set(want))
    shapes = [
        f"{k}: file {have[k]} vs code {want[k]}" for k in sorted(set(want) & set(have)) if want[k] != have[k]
    ]
    if missing or extra or shapes:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing (e.g. {missing[:3]})")
        if extra:
            parts.append(f"{len(extra)} unexpected (e.g. {extra[:3]})")
        if shapes:
            parts.append(f"{len(shapes)} of other shape (e.g. {shapes[:3]})")
        raise CheckpointError(
            f"{where}: weights do not fit the model built from its config: {'; '.join(parts)}. "
            "The code changed since this checkpoint was trained; retrain or use the matching code version."
        )


def load_tensors(path: str | Path, prefix: str = "") -> dict[str, torch.Tensor]:
    out = {}
    with safe_open(str(path), framework="pt") as f:
        for k in f.keys():  # noqa: SIM118 - safe_open is not a mapping
            if k.startswith(prefix):
                out[k[len(prefix) :]] = f.get_tensor(k)
    return out


def tensors_sha256(tensors: dict[str, torch.Tensor]) -> str:
    """sha256 over every tensor's name, dtype, shape and bytes, in name order.

    Stored at save time under :data:`CONTENT_HASH_KEY`; equal for a state dict and the tensors
    loaded back from its file, on any device.
    """
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().to("cpu").contiguous()
        h.update(json.dumps([name, str(t.dtype), list(t.shape)]).encode())
        h.update(memoryview(t.reshape(-1).view(torch.uint8).numpy()))
    return h.hexdigest()


def _header_shapes(p: Path) -> dict[str, tuple[int, ...]]:
    """Names and shapes of the file's tensors, from the safetensors header (no data read)."""
    try:
        with safe_open(str(p), framework="pt") as f:
            return {k: tuple(f.get_slice(k).get_shape()) for k in f.keys()}  # noqa: SIM118
    except Exception as e:  # safetensors raises its own error types
        raise CheckpointError(f"{p}: unreadable tensor header ({e})") from e


class _Outgrown(Exception):
    """The model being built has more weights than the checkpoint file holds."""


def _build_on_meta(api: Any, cfg: Any, p: Path, shapes: dict[str, tuple[int, ...]]) -> torch.nn.Module:
    """Build the model without memory (meta device), stopping as soon as it outgrows the file.

    A config is a few hundred bytes that sizes the model: ``d_model: 10**9`` in a 1 MB file
    would allocate tens of GB. On the meta device nothing is allocated, and the parameter
    registration hook aborts the build once the parameters counted exceed what the file holds
    (in values or in tensors), so even a huge layer count costs little time.
    """
    most_values = sum(math.prod(s) for s in shapes.values())
    counted = {"values": 0, "tensors": 0}
    builder = threading.get_ident()

    def count(module: torch.nn.Module, name: str, param: torch.nn.Parameter | None) -> None:
        if param is None or threading.get_ident() != builder:  # other threads build their own modules
            return
        counted["values"] += param.numel()
        counted["tensors"] += 1
        if counted["values"] > most_values or counted["tensors"] > len(shapes):
            raise _Outgrown

    hook = torch.nn.modules.module.register_module_parameter_registration_hook(count)
    try:
        with torch.device("meta"):
            return api.build_model(cfg)
    except _Outgrown:
        raise CheckpointError(
            f"{p}: its config describes a model with more weights than the file holds "
            f"({most_values} values in {len(shapes)} tensors); refusing to build it"
        ) from None
    except Exception as e:  # the config passed its checks but the model code refuses it
        raise CheckpointError(f"{p}: its config does not build a model: {type(e).__name__}: {e}") from e
    finally:
        hook.remove()


def _is_preset(api: Any, cfg: Any) -> bool:
    """Whether ``cfg`` is exactly the registered default config of its model."""
    try:
        d = api.config_to_dict(cfg)
        return d == api.config_to_dict(api.get_config(d["model"]))
    except Exception:  # no reference to compare with: treat it as unknown
        return False


def _check_weights(p: Path, meta: dict[str, str], tensors: dict[str, torch.Tensor]) -> None:
    """Refuse non-finite weights and, when the file records one, a content hash mismatch."""
    for name, t in tensors.items():
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            raise CheckpointError(f"{p}: tensor '{name}' holds NaN or infinity")
    want = meta.get(CONTENT_HASH_KEY)
    if want is not None and tensors_sha256(tensors) != want:
        raise CheckpointError(
            f"{p}: weights differ from the content hash recorded when it was saved (corrupted file?)"
        )


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> tuple[torch.nn.Module, Any]:
    """Load ``(model in eval mode, config)`` from a checkpoint file or training directory.

    Raises ``FileNotFoundError`` for a missing file and :class:`CheckpointError` when the file
    is not a checkpoint, its config / weights do not match the current code, a weight is not
    finite, or the weights differ from the content hash saved with them (checked when present).
    Names and shapes are compared on a model built on the meta device before anything is
    allocated, so a config sizing a huge model fails fast.
    """
    p = checkpoint_file(path)
    meta = read_checkpoint_meta(p)
    cfg = config_from_checkpoint(p)
    api = dvdp_api()
    if not _is_preset(api, cfg):
        # The code's own presets have known sizes; the first meta build of a process costs a
        # few seconds of torch imports, which a preset's load (a policy process start) skips.
        shapes = _header_shapes(p)
        _check_shapes(_build_on_meta(api, cfg, p, shapes), shapes, str(p))
    model = api.build_model(cfg)
    tensors = load_tensors(p)
    _check_weights(p, meta, tensors)
    check_state_dict(model, tensors, str(p))
    model.load_state_dict(tensors, strict=True)
    model.to(resolve_device(device)).eval()
    return model, cfg
