"""Offline evaluation (``cosim eval``): the paper's Table I/II metrics on a dataset split.

Also home of checkpoint loading, shared with training: a checkpoint is a safetensors file of
the model's state dict whose metadata holds the JSON config (``config_to_dict``), so a file
alone rebuilds its model. Loading checks the config against the code *before* touching
weights, so a mismatch gives a clear message instead of a shape traceback.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import math
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import safe_open

from policies import metrics as M
from policies.data import DockingDataset, load_index, make_loader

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

DISPLAY_NAMES = {
    "dvdp": "DVDP",
    "dvdp_compact": "DVDP (compact)",
    "dvdp_no_crossatt": "w/o CrossAtt",
    "dvdp_no_ar": "w/o Decoder",
    "centerpose": "CenterPose",
    "anygrasp": "AnyGrasp",
    "pvn3d": "PVN3D",
    "hoang": "Hoang et al.",
}


EXPERT_ROW_NAME = "Expert labels (sanity)"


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


def _to(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


@torch.no_grad()
def predict_dataset(
    model: torch.nn.Module,
    dataset: DockingDataset,
    batch_size: int = 16,
    device: torch.device | str = "cpu",
    progress: bool = False,
) -> dict[str, np.ndarray]:
    """Predictions for every sample, in dataset order: ``xy`` (N,Q,2), ``yaw`` (N,Q), plus the
    ground truth ``gt_xy``, ``gt_yaw``, ``sample_id`` and the mean ``loss`` (model.loss)."""
    from tqdm import tqdm

    device = torch.device(device)
    model.eval()
    xs, ys, gx, gy, sid, losses, weights = [], [], [], [], [], [], []
    loader = make_loader(dataset, batch_size=batch_size, shuffle=False)
    for batch in tqdm(loader, desc="predict", disable=not progress, leave=False):
        b = _to(batch, device)
        out = model.predict(b)
        loss, _ = model.loss(b)
        xs.append(out["xy"].float().cpu().numpy())
        ys.append(M.yaw_from_cs(out["cs"].float().cpu().numpy()))
        gx.append(batch["path_xy"].numpy())
        gy.append(batch["path_yaw"].numpy())
        sid.append(batch["sample_id"].numpy())
        losses.append(float(loss))
        weights.append(len(batch["sample_id"]))
    return {
        "xy": np.concatenate(xs),
        "yaw": np.concatenate(ys),
        "gt_xy": np.concatenate(gx),
        "gt_yaw": np.concatenate(gy),
        "sample_id": np.concatenate(sid),
        "loss": float(np.average(losses, weights=weights)),
    }


def score_predictions(
    dataset: DockingDataset,
    pred: dict[str, np.ndarray],
    limits: M.Plausibility = M.Plausibility(),
    margin_m: float = 0.01,
) -> list[dict]:
    """Per-sample metrics, each checked against its own obstacle map."""
    rows = []
    for k, sid in enumerate(pred["sample_id"].tolist()):
        f = dataset.reader.fields(sid, ["obstacle_map", "map_resolution_m", "map_origin_xy"])
        r = M.sample_metrics(
            pred["xy"][k],
            pred["yaw"][k],
            pred["gt_xy"][k],
            pred["gt_yaw"][k],
            f["obstacle_map"],
            f["map_resolution_m"],
            f["map_origin_xy"],
            limits=limits,
            margin_m=margin_m,
        )
        rows.append({"sample_id": sid, **r})
    return rows


def format_table(rows: Sequence[dict], markdown: bool = False) -> str:
    """The paper's Table I/II layout: Method | L2 Dis. | AER | FDPE | FDOE | SR."""
    head = ["Method", "L2 Dis. ↓", "AER ↓", "FDPE ↓", "FDOE ↓", "SR ↑"]
    body = [
        [
            r["name"],
            f"{r['l2_m']:.4f} m",
            f"{r['aer_deg']:.2f}°",
            f"{r['fdpe_m']:.4f} m",
            f"{r['fdoe_deg']:.2f}°",
            f"{r['sr_pct']:.1f}%",
        ]
        for r in rows
    ]
    if markdown:
        lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + [":-:"] * 5) + "|"]
        lines += ["| " + " | ".join(b) + " |" for b in body]
        return "\n".join(lines)
    widths = [max(len(x[i]) for x in [head, *body]) for i in range(len(head))]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    sep = "-" * (sum(widths) + 2 * (len(widths) - 1))
    return "\n".join([sep, fmt.format(*head), sep, *[fmt.format(*b) for b in body], sep])


def plot_paths(
    dataset: DockingDataset,
    preds: dict[str, dict[str, np.ndarray]],
    positions: Sequence[int],
    path: Path,
) -> Path:
    """Predicted vs ground-truth paths over each sample's obstacle map (paper Fig. 6 style)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(positions)
    cols = min(n, 4)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.0 * cols, 4.0 * rows), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    any_pred = next(iter(preds.values()))
    for ax, k in zip(axes.flat, positions, strict=False):
        sid = int(any_pred["sample_id"][k])
        f = dataset.reader.fields(sid, ["obstacle_map", "map_resolution_m", "map_origin_xy"])
        om, res, org = f["obstacle_map"], f["map_resolution_m"], f["map_origin_xy"]
        ext = [org[0], org[0] + om.shape[1] * res, org[1], org[1] + om.shape[0] * res]
        ax.imshow(om, origin="lower", extent=ext, cmap="Greys", vmin=0, vmax=1.5, interpolation="nearest")
        gt_xy, gt_yaw = any_pred["gt_xy"][k], any_pred["gt_yaw"][k]
        pts = [gt_xy]

        def draw(xy: np.ndarray, yaw: np.ndarray, color: str, label: str, style: str, ax=ax) -> None:
            xy0 = np.concatenate([[[0.0, 0.0]], xy])
            ax.plot(xy0[:, 0], xy0[:, 1], style, color=color, lw=1.5, label=label, ms=3)
            ax.quiver(xy[:, 0], xy[:, 1], np.cos(yaw), np.sin(yaw), color=color, scale=25, width=0.004)

        draw(gt_xy, gt_yaw, "k", "expert", "-")
        for j, (name, p) in enumerate(preds.items()):
            draw(p["xy"][k], p["yaw"][k], colors[j % len(colors)], name, "--o")
            pts.append(p["xy"][k])
        allp = np.concatenate([[[0.0, 0.0]], *pts])
        lo, hi = allp.min(0) - 0.7, allp.max(0) + 0.7
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.plot([0], [0], "g^", ms=8)
        ax.set_title(f"sample {sid}")
        ax.set_xlabel("x (m, start frame)")
        ax.set_ylabel("y (m)")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7, loc="best")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def evaluate(
    data_dir: str | Path,
    ckpts: Sequence[str | Path],
    split: str = "eval",
    out_dir: str | Path | None = None,
    batch_size: int = 16,
    device: str = "auto",
    n_plots: int = 4,
    names: Sequence[str] | None = None,
    limits: M.Plausibility = M.Plausibility(),
    margin_m: float = 0.01,
    progress: bool = True,
    print_table: bool = True,
) -> dict:
    """Score each checkpoint on ``split``; print the table, write eval.json, eval.md, paths.png.

    The same samples are drawn for every checkpoint. As a check of the data and the rules, the
    expert (ground-truth) paths are scored too: their collision-free and plausible rates should
    be 100 %.
    """
    if not ckpts:
        raise ValueError("evaluate: give at least one checkpoint")
    dev = resolve_device(device)
    load_index(data_dir)  # fails early with a clear message on a missing dataset
    loaded = [load_checkpoint(c, dev) for c in ckpts]  # fail fast on any bad checkpoint
    if names is not None and len(names) != len(ckpts):
        raise ValueError(f"evaluate: {len(names)} names for {len(ckpts)} checkpoints")
    labels: list[str] = []
    for i, (c, (_, cfg)) in enumerate(zip(ckpts, loaded, strict=True)):
        model_name = dvdp_api().config_to_dict(cfg)["model"]
        label = names[i] if names else DISPLAY_NAMES.get(model_name, model_name)
        if label in labels:
            label = f"{label} [{Path(c).resolve().parent.name}/{Path(c).name}]"
        labels.append(label)

    result: dict[str, Any] = {"data": str(data_dir), "split": split, "methods": []}
    preds: dict[str, dict[str, np.ndarray]] = {}
    gt_rows = None
    for c, label, (model, cfg) in zip(ckpts, labels, loaded, strict=True):
        q = getattr(cfg, "num_points", None)
        ds = DockingDataset(data_dir, split, num_points=q)
        pred = predict_dataset(model, ds, batch_size, dev, progress)
        rows = score_predictions(ds, pred, limits, margin_m)
        agg = M.aggregate(rows)
        cfg_dict = dvdp_api().config_to_dict(cfg)
        result["methods"].append(
            {
                "name": label,
                "ckpt": str(checkpoint_file(c)),
                "model": cfg_dict["model"],
                "loss": pred["loss"],
                **agg,
            }
        )
        result["methods"][-1]["per_sample"] = rows
        preds[label] = pred
        if gt_rows is None:
            gt_pred = {**pred, "xy": pred["gt_xy"], "yaw": pred["gt_yaw"]}
            gt_rows = M.aggregate(score_predictions(ds, gt_pred, limits, margin_m))
            plot_ds = ds
    result["n_samples"] = result["methods"][0]["n"]
    result["expert_check"] = {k: gt_rows[k] for k in ("collision_free_pct", "plausible_pct")}
    # The labels scored against themselves: errors 0 by construction, SR = the share of labels that
    # pass the collision and plausibility rules (a check of the data and of the rules, not a method).
    result["expert_row"] = {"name": EXPERT_ROW_NAME, "ckpt": None, "model": "expert", "loss": 0.0, **gt_rows}
    result["rules"] = {
        "fdpe_threshold_m": M.FDPE_THRESHOLD_M,
        "fdoe_threshold_deg": M.FDOE_THRESHOLD_DEG,
        "footprint_m": [M.FOOTPRINT_LENGTH_M, M.FOOTPRINT_WIDTH_M],
        "collision_margin_m": margin_m,
        "plausibility": limits.__dict__,
    }
    table = format_table([*result["methods"], result["expert_row"]])
    if print_table:
        print(f"Offline metrics on split '{split}' of {data_dir} ({result['n_samples']} samples)")
        print(table)
        ec = result["expert_check"]
        print(
            f"expert paths: {ec['collision_free_pct']:.1f}% collision-free, "
            f"{ec['plausible_pct']:.1f}% plausible"
        )
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "eval.json").write_text(json.dumps(result, indent=1))
        md = [
            f"# Offline evaluation: split `{split}` of `{data_dir}` ({result['n_samples']} samples)",
            "",
            format_table([*result["methods"], result["expert_row"]], markdown=True),
            "",
            "SR = FDPE < 0.05 m and FDOE < 5° and collision-free and kinematically plausible "
            "(rules in `policies/metrics.py`). Share of samples meeting each rule:",
            "",
            "| Method | final pose | collision-free | plausible | loss |",
            "|---|:-:|:-:|:-:|:-:|",
            *[
                f"| {m['name']} | {m['final_ok_pct']:.1f}% | {m['collision_free_pct']:.1f}% | "
                f"{m['plausible_pct']:.1f}% | {m['loss']:.4f} |"
                for m in result["methods"]
            ],
            "",
            f"Expert paths: {result['expert_check']['collision_free_pct']:.1f}% collision-free, "
            f"{result['expert_check']['plausible_pct']:.1f}% plausible.",
        ]
        if n_plots > 0:
            n = result["n_samples"]
            positions = sorted({int(round(x)) for x in np.linspace(0, n - 1, min(n_plots, n))})
            plot_paths(plot_ds, preds, positions, out / "paths.png")
            md += ["", "![predicted vs expert paths](paths.png)"]
            result["plot"] = str(out / "paths.png")
        (out / "eval.md").write_text("\n".join(md) + "\n")
    return result


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="cosim eval", description="Paper metrics (Table I/II) of checkpoints on a split"
    )
    p.add_argument("--data", required=True, help="dataset directory")
    p.add_argument("--ckpt", required=True, nargs="+", help="checkpoint files or training output directories")
    p.add_argument("--split", default="eval")
    p.add_argument("--out", default=None, help="directory for eval.json, eval.md, paths.png")
    p.add_argument("--batch-size", type=int, default=16)
    p.add_argument("--device", default="auto")
    p.add_argument("--plots", type=int, default=4, help="number of samples to draw")
    p.add_argument("--name", action="append", default=None, help="table label per checkpoint (repeat)")
    p.add_argument("--json", action="store_true", help="print the summary as the last line of stdout")
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        res = evaluate(
            args.data,
            args.ckpt,
            split=args.split,
            out_dir=args.out,
            batch_size=args.batch_size,
            device=args.device,
            n_plots=args.plots,
            names=args.name,
            progress=not args.no_progress,
        )
    except (FileNotFoundError, CheckpointError, ValueError) as e:
        print(f"cosim eval: error: {e}", file=sys.stderr)
        return 2
    if args.json:
        summary = {k: v for k, v in res.items() if k != "methods"}
        summary["methods"] = [{k: v for k, v in m.items() if k != "per_sample"} for m in res["methods"]]
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":  # pragma: no cover
    logging.basicConfig(level=logging.INFO)
    sys.exit(main())
