"""Training (``cosim train``): Adam, batch 16, validation each epoch, exact resume, fine-tuning.

Output directory layout:

- ``config.json``: the model config (``config_to_dict``) and the training arguments.
- ``last.safetensors`` / ``best.safetensors``: model weights after the latest epoch / of the
  epoch with the best autoregressive validation metrics (:func:`better_epoch`: the most dockable
  paths when the difference is beyond noise, else the lowest FDPE / 5 cm + FDOE / 5 deg;
  ``select_by="loss"`` picks the lowest teacher-forced validation loss instead); the config JSON
  is in the safetensors metadata, so ``policies.checkpoint.load_checkpoint`` rebuilds the model
  from the file alone.
- ``resume.safetensors``: weights + Adam state + RNG state + progress (epoch, batch within the
  epoch), one file written atomically every ``checkpoint_every`` steps and at each epoch end.
  After ``kill -9`` the same command continues from there; the batch order is a pure function
  of (seed, epoch), so the resumed run replays exactly the batches the killed one would have.
- ``history.jsonl``: one line per epoch (train loss, validation loss and metrics).

Validation uses the dataset's ``val`` split when present, else every ``round(1/val_fraction)``-th
train sample (by id) is held out; the ``eval`` split is never used during training. Validation
decodes autoregressively, as the policy does (``model.predict``), and scores the paths with the
paper's metrics against each sample's obstacle map: the teacher-forced loss says little about how
the greedy decoder's errors accumulate over 32 steps.

Learning rate: ``lr_schedule="cosine"`` (default) warms up linearly over the first
``warmup_fraction`` of all steps, then follows a half cosine down to ``min_lr_ratio * lr`` at the
last step; ``"constant"`` keeps ``lr``. The rate is a pure function of the global step, so a
resumed run follows the same schedule.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import save as st_save
from tqdm import tqdm

from bridge.outputs import OutputError, output_dir
from learning import metrics as M
from learning.cache import open_dataset, split_ids, splits_present
from learning.data import atomic_write_bytes, make_loader
from learning.evaluate import predict_dataset, score_predictions
from policies.checkpoint import (
    CKPT_FORMAT,
    CKPT_VERSION,
    CONTENT_HASH_KEY,
    CheckpointError,
    check_state_dict,
    checkpoint_file,
    config_from_checkpoint,
    dvdp_api,
    load_tensors,
    read_checkpoint_meta,
    resolve_device,
    tensors_sha256,
)
from policies.mirror import mirror_batch

log = logging.getLogger(__name__)

RESUME_FILE = "resume.safetensors"


class TrainError(ValueError):
    """Bad training input (config, data, output directory); the message says what and where."""


# --------------------------------------------------------------------------------------------
# Config
# --------------------------------------------------------------------------------------------


def _read_config_file(path: str | Path) -> dict:
    from bridge.config_files import ConfigFileError, load_config

    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"config file {p} does not exist")
    try:  # bounded (size, regular file, nesting); JSON unless the suffix says YAML
        d = load_config(p if p.suffix in (".yaml", ".yml", ".json") else p, "training config")
    except ConfigFileError as e:
        raise TrainError(f"config file {e}") from None
    if not isinstance(d, dict):
        raise TrainError(f"config file {p}: expected a mapping of config fields, got {type(d).__name__}")
    return d


def resolve_config(policy: str, config_file: str | Path | None = None, overrides: dict | None = None) -> Any:
    """Config for ``policy``: registered defaults, then the file's fields, then ``overrides``.

    A file may be a full ``config_to_dict`` dump (it has ``model``) or a partial mapping of
    overrides. Its ``model`` must equal ``policy``.
    """
    api = dvdp_api()
    if hasattr(api, "list_models") and policy not in api.list_models():
        raise TrainError(f"unknown policy {policy!r}; registered: {list(api.list_models())}")
    fields = _read_config_file(config_file) if config_file else {}
    if "model" in fields and fields["model"] != policy:
        raise TrainError(
            f"config file {config_file} is for model {fields['model']!r}, not --policy {policy!r}"
        )
    fields = {**fields, **(overrides or {})}
    mismatch = getattr(api, "ConfigMismatchError", ValueError)
    try:
        if "model" in fields:
            base = api.config_to_dict(api.get_config(policy))
            return api.config_from_dict({**base, **fields})
        return api.get_config(policy, **fields)
    except (TypeError, ValueError, KeyError, mismatch) as e:
        where = f"config file {config_file}" if config_file else "overrides"
        raise TrainError(f"{where}: invalid config for {policy!r}: {e}") from e


# --------------------------------------------------------------------------------------------
# Checkpoints
# --------------------------------------------------------------------------------------------


def _cpu_tensors(sd: dict[str, torch.Tensor], prefix: str = "") -> dict[str, torch.Tensor]:
    # clone: safetensors refuses tensors that share storage (tied weights, views)
    return {prefix + k: v.detach().to("cpu").contiguous().clone() for k, v in sd.items()}


def save_checkpoint(path: str | Path, model: torch.nn.Module, cfg: Any, **info: Any) -> Path:
    """Model weights + config (metadata) as one safetensors file, written atomically."""
    meta = {
        "format": CKPT_FORMAT,
        "version": CKPT_VERSION,
        "config": json.dumps(dvdp_api().config_to_dict(cfg), sort_keys=True),
        "info": json.dumps(info, sort_keys=True),
        CONTENT_HASH_KEY: tensors_sha256(model.state_dict()),
    }
    return atomic_write_bytes(path, st_save(_cpu_tensors(model.state_dict()), metadata=meta))


def _optimizer_tensors(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    sd = opt.state_dict()
    tensors, scalars = {}, {}
    for pid, state in sd["state"].items():
        for k, v in state.items():
            if torch.is_tensor(v):
                tensors[f"optim.{pid}.{k}"] = v.detach().cpu().contiguous().clone()
            else:
                scalars[f"{pid}.{k}"] = v
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def _optimizer_state(tensors: dict[str, torch.Tensor], info: dict) -> dict:
    state: dict[int, dict] = {}
    for key, v in tensors.items():
        _, pid, k = key.split(".", 2)
        state.setdefault(int(pid), {})[k] = v
    for key, v in info["scalars"].items():
        pid, k = key.split(".", 1)
        state.setdefault(int(pid), {})[k] = v
    return {"state": state, "param_groups": info["param_groups"]}


def save_resume(
    out: Path, model: torch.nn.Module, opt: torch.optim.Optimizer, cfg: Any, progress: dict
) -> Path:
    tensors = _cpu_tensors(model.state_dict(), "model.")
    opt_t, opt_info = _optimizer_tensors(opt)
    tensors.update(opt_t)
    tensors["rng.torch"] = torch.get_rng_state()
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        tensors["rng.cuda"] = torch.cuda.get_rng_state()
    meta = {
        "format": CKPT_FORMAT,
        "version": CKPT_VERSION,
        "kind": "resume",
        "config": json.dumps(dvdp_api().config_to_dict(cfg), sort_keys=True),
        "optimizer": json.dumps(opt_info),
        "progress": json.dumps(progress, sort_keys=True),
    }
    return atomic_write_bytes(out / RESUME_FILE, st_save(tensors, metadata=meta))


# --------------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------------


def _split_ids(data_dir: Path, val_fraction: float) -> tuple[list[int], list[int]]:
    train_ids = split_ids(data_dir, "train")
    if not train_ids:
        have = splits_present(data_dir)
        raise TrainError(f"dataset {data_dir}: no 'train' samples (splits present: {have or 'none'})")
    val_ids = split_ids(data_dir, "val")
    if not val_ids and val_fraction > 0:
        every = max(2, round(1.0 / val_fraction))
        val_ids = train_ids[::every]
        held = set(val_ids)
        train_ids = [i for i in train_ids if i not in held]
    return train_ids, val_ids


def _to(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def _validate(model, ds, batch_size, device) -> dict:
    pred = predict_dataset(model, ds, batch_size, device)
    agg = M.aggregate(score_predictions(ds, pred))
    return {"val_loss": pred["loss"], **{f"val_{k}": v for k, v in agg.items()}}


LR_SCHEDULES = ("cosine", "constant")
SELECT_BY = ("sr", "loss")


def learning_rate(
    step: int, total_steps: int, lr: float, schedule: str, warmup_fraction: float, min_lr_ratio: float
) -> float:
    """Rate for optimiser step ``step`` (0-based) of ``total_steps``: warm-up, then a half cosine."""
    if schedule == "constant":
        return lr
    warmup = int(warmup_fraction * total_steps)
    if step < warmup:
        return lr * (step + 1) / warmup
    span = max(1, total_steps - warmup - 1)
    progress = min(1.0, (step - warmup) / span)
    return lr * (min_lr_ratio + (1.0 - min_lr_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress)))


def rollout_mix_at(step: int, total_steps: int, mix: float, ramp_fraction: float) -> float:
    """Share of rollout inputs at optimiser step ``step``: 0 at the start (the rollouts of an
    untrained decoder are noise), rising linearly to ``mix`` at ``ramp_fraction`` of the steps."""
    if mix <= 0.0:
        return 0.0
    ramp = ramp_fraction * total_steps
    return mix if ramp <= 0 else mix * min(1.0, step / ramp)


def final_error(row: dict) -> float:
    """Validation FDPE / 5 cm + FDOE / 5 deg: the final-pose errors relative to the SR thresholds."""
    return row["val_fdpe_m"] / M.FDPE_THRESHOLD_M + row["val_fdoe_deg"] / M.FDOE_THRESHOLD_DEG


def better_epoch(row: dict, incumbent: dict | None, select_by: str = "sr") -> bool:
    """True when epoch ``row`` should replace ``incumbent`` as ``best.safetensors``.

    ``sr``: the higher share of *dockable* validation paths (``dockable_pct``: final pose within
    the SR thresholds and collision-free) wins when the two shares differ by more than two
    standard errors of their difference (pooled two-proportion test over ``val_n`` samples);
    otherwise the lower :func:`final_error` wins. Early in training these shares are a handful of
    lucky samples out of hundreds, and ranking by them first kept an epoch whose final heading
    was five times worse than later ones'. The paper's SR adds the plausibility rule, which a
    sideways first step fails while the controller docks along such a path anyway; SR stays in
    the history and in ``cosim eval``. ``loss``: the lower teacher-forced validation loss.
    Without validation: the lower train loss.
    """
    if incumbent is None:
        return True
    if "val_loss" not in row:
        return row["train_loss"] < incumbent["train_loss"]
    if select_by == "loss":
        return row["val_loss"] < incumbent["val_loss"]
    # Histories written before the dockable share existed rank by SR.
    both = "val_dockable_pct" in row and "val_dockable_pct" in incumbent
    share = "val_dockable_pct" if both else "val_sr_pct"
    new, old = row[share] / 100.0, incumbent[share] / 100.0
    n = min(row.get("val_n", 0), incumbent.get("val_n", 0))
    pooled = 0.5 * (new + old)
    margin = 2.0 * math.sqrt(2.0 * pooled * (1.0 - pooled) / n) if n else 0.0
    if abs(new - old) > margin:
        return new > old
    return final_error(row) < final_error(incumbent)


def select_epoch(history: Sequence[dict], select_by: str = "sr") -> int | None:
    """The epoch ``best.safetensors`` holds: :func:`better_epoch` applied epoch by epoch."""
    best = None
    for row in history:
        if better_epoch(row, best, select_by):
            best = row
    return None if best is None else int(best["epoch"])


@dataclass(frozen=True)
class TrainSettings:
    """Every knob of a training run besides data, model name and output folder.

    ``resume``: continue from ``out_dir/resume.safetensors`` if present (its config must match).
    ``init``: start from another checkpoint's weights (sim-then-real fine-tuning: train on the
    virtual set, then ``--init`` that run on the real set); ignored when resuming, since the
    resumed state already contains it. ``max_steps`` stops after that many optimiser steps in
    total (a resumable stop, used for budgets and tests). The paper specifies Adam and batch 16
    only; ``lr`` 1e-4 and gradient clipping at norm 1 are this project's choices.
    ``rollout_mix``: the share of decoder inputs taken from the model's own greedy rollout
    (:func:`rollout_mix_at`, ``DockingPathModel.loss``), reached linearly over the first
    ``rollout_ramp_fraction`` of the steps; 0 is pure teacher forcing.
    ``mirror_prob``: the chance that a training sample is mirrored left-right
    (:func:`policies.mirror.mirror_batch`: image, intrinsics, extrinsic and path together, so the
    geometry stays exact); validation never mirrors.
    ``patience``: stop once that many epochs in a row have not improved the selected validation
    figure (``select_by``); ``epochs`` is then the cap (and the length of the cosine schedule).
    ``threads``: torch's intra-op threads (``torch.set_num_threads``; default: torch's own, one
    per core). Data come from memory, so the step's compute is all the run does.
    ``channels_last``: the convolutions' weights and the image in NHWC, which oneDNN's CPU
    convolutions (forward and backward) run faster; the same arithmetic up to float rounding.
    """

    config_file: str | Path | None = None
    init: str | Path | None = None
    overrides: dict | None = None
    epochs: int = 30
    batch_size: int = 16
    lr: float = 1e-4
    seed: int = 0
    device: str = "auto"
    resume: bool = True
    num_workers: int = 0
    val_fraction: float = 0.1
    max_steps: int | None = None
    checkpoint_every: int = 200
    progress: bool = True
    grad_clip: float | None = 1.0
    lr_schedule: str = "cosine"
    warmup_fraction: float = 0.03
    min_lr_ratio: float = 0.05
    select_by: str = "sr"
    rollout_mix: float = 0.0
    rollout_ramp_fraction: float = 0.5
    mirror_prob: float = 0.0
    patience: int | None = None
    threads: int | None = None
    channels_last: bool = False

    def validate(self) -> TrainSettings:
        if self.batch_size < 1 or self.epochs < 0:
            raise TrainError(f"batch_size must be >= 1 and epochs >= 0, got {self.batch_size}, {self.epochs}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise TrainError(f"lr_schedule must be one of {LR_SCHEDULES}, got {self.lr_schedule!r}")
        if self.select_by not in SELECT_BY:
            raise TrainError(f"select_by must be one of {SELECT_BY}, got {self.select_by!r}")
        if not (0.0 <= self.rollout_mix <= 1.0 and 0.0 <= self.rollout_ramp_fraction <= 1.0):
            raise TrainError(
                f"need 0 <= rollout_mix <= 1 and 0 <= rollout_ramp_fraction <= 1; "
                f"got {self.rollout_mix}, {self.rollout_ramp_fraction}"
            )
        if self.patience is not None and self.patience < 1:
            raise TrainError(f"patience must be >= 1 epoch, got {self.patience}")
        if self.threads is not None and self.threads < 1:
            raise TrainError(f"threads must be >= 1, got {self.threads}")
        if not 0.0 <= self.mirror_prob <= 1.0:
            raise TrainError(f"need 0 <= mirror_prob <= 1, got {self.mirror_prob}")
        if not (0.0 <= self.warmup_fraction < 1.0 and 0.0 <= self.min_lr_ratio <= 1.0 and self.lr > 0):
            raise TrainError(
                f"need lr > 0, 0 <= warmup_fraction < 1, 0 <= min_lr_ratio <= 1; "
                f"got {self.lr}, {self.warmup_fraction}, {self.min_lr_ratio}"
            )
        return self

    def recorded(self) -> dict[str, Any]:
        """The settings as written into ``config.json`` (``train`` section)."""
        return {
            "init": str(self.init) if self.init else None,
            "epochs": self.epochs,
            "batch_size": self.batch_size,
            "lr": self.lr,
            "seed": self.seed,
            "optimizer": "Adam",
            "grad_clip": self.grad_clip,
            "lr_schedule": self.lr_schedule,
            "warmup_fraction": self.warmup_fraction,
            "min_lr_ratio": self.min_lr_ratio,
            "select_by": self.select_by,
            "rollout_mix": self.rollout_mix,
            "rollout_ramp_fraction": self.rollout_ramp_fraction,
            "mirror_prob": self.mirror_prob,
            "patience": self.patience,
            "channels_last": self.channels_last,
            "threads": torch.get_num_threads(),
        }


def train(
    data_dir: str | Path,
    policy: str,
    out_dir: str | Path,
    settings: TrainSettings | None = None,
    **fields: Any,
) -> dict:
    """Train ``policy`` on ``data_dir`` into ``out_dir``; returns a summary dict.

    ``settings`` (:class:`TrainSettings`), or its fields as keyword arguments.
    """
    s = (settings or TrainSettings(**fields)).validate()
    if settings is not None and fields:
        s = dataclasses.replace(s, **fields).validate()
    if s.threads is not None:
        torch.set_num_threads(s.threads)
    run = _Run(Path(data_dir), policy, Path(out_dir), s)
    with torch.random.fork_rng(devices=run.fork_devices):
        run.start()
        # One bar for the whole run, so its ETA is the run's; samples/s over this process's steps.
        bar = tqdm(
            total=run.total_steps,
            initial=run.state["global_step"],
            unit="step",
            disable=not s.progress,
            dynamic_ncols=True,
            file=sys.stderr,
        )
        stopped = patience_stop = False
        while run.state["epoch"] < s.epochs and not stopped:
            stopped = run.train_epoch(bar)
            if stopped and run.state["step_in_epoch"] < run.steps_per_epoch:
                break
            run.end_epoch(bar)
            if s.patience is not None and epochs_without_improvement(run.state, s.select_by) >= s.patience:
                log.info(
                    "no better validation for %d epochs: stopping at epoch %d", s.patience, run.state["epoch"]
                )
                patience_stop = True
                break
        bar.close()
    state = run.state
    return {
        "out_dir": str(run.out),
        "epochs_done": state["epoch"],
        "global_step": state["global_step"],
        "stopped_early": stopped,
        "stopped_by_patience": patience_stop,
        "best_val_loss": state["best_val_loss"],
        "best_epoch": state.get("best_epoch"),
        "history": state["history"],
        "device": str(run.dev),
    }


def epochs_without_improvement(state: dict, select_by: str) -> int:
    """Epochs since the best one by ``select_by`` (0 when the last epoch is the best)."""
    best = select_epoch(state["history"], select_by)
    return 0 if best is None else int(state["history"][-1]["epoch"]) - best


class _Run:
    """One training run's model, optimiser, data and progress ``state`` (what resume restores)."""

    def __init__(self, data_dir: Path, policy: str, out: Path, s: TrainSettings) -> None:
        self.data_dir, self.policy, self.out, self.s = data_dir, policy, out, s
        self.dev = resolve_device(s.device)
        self.api = dvdp_api()
        self.cfg = resolve_config(policy, s.config_file, s.overrides)
        self.cfg_dict = self.api.config_to_dict(self.cfg)
        train_ids, val_ids = _split_ids(data_dir, s.val_fraction)
        q = getattr(self.cfg, "num_points", None)
        self.train_ds = open_dataset(data_dir, None, ids=train_ids, num_points=q)
        self.val_ds = open_dataset(data_dir, None, ids=val_ids, num_points=q) if val_ids else None
        if hasattr(self.train_ds, "check_model"):
            self.train_ds.check_model(self.cfg.input_size, self.cfg.depth_stride)
        out.mkdir(parents=True, exist_ok=True)
        self.steps_per_epoch = math.ceil(len(self.train_ds) / s.batch_size)
        self.total_steps = self.steps_per_epoch * s.epochs
        self.fork_devices = [self.dev.index or 0] if self.dev.type == "cuda" else []
        self.t0 = time.monotonic()
        self.seen, self.t_seen = 0, time.monotonic()

    def rate(self, step: int) -> float:
        s = self.s
        return learning_rate(step, self.total_steps, s.lr, s.lr_schedule, s.warmup_fraction, s.min_lr_ratio)

    def start(self) -> None:
        """Seed, build the model and optimiser, resume or initialise, write ``config.json``."""
        s = self.s
        torch.manual_seed(s.seed)
        self.model = self.api.build_model(self.cfg).to(self.dev)
        if s.channels_last:
            self.model = self.model.to(memory_format=torch.channels_last)
            self.model.channels_last_input = True
        self.opt = torch.optim.Adam(self.model.parameters(), lr=s.lr)
        self.state = {"epoch": 0, "step_in_epoch": 0, "global_step": 0, "best_val_loss": None, "history": []}
        resume_path = self.out / RESUME_FILE
        if s.resume and resume_path.exists():
            self.state = _load_resume(resume_path, self.model, self.opt, self.cfg_dict, self.dev)
            log.info(
                "resuming %s at epoch %d, batch %d",
                self.out,
                self.state["epoch"],
                self.state["step_in_epoch"],
            )
        elif s.init is not None:
            self.state["init"] = _init_from(s.init, self.model, self.cfg_dict)
        meta = {
            "config": self.cfg_dict,
            "train": {
                "data": str(self.data_dir),
                "policy": self.policy,
                **s.recorded(),
                "init_transfer": self.state.get("init"),
                "n_train": len(self.train_ds),
                "n_val": len(self.val_ds) if self.val_ds else 0,
            },
        }
        atomic_write_bytes(self.out / "config.json", json.dumps(meta, indent=2, sort_keys=True).encode())

    def train_epoch(self, bar: tqdm) -> bool:
        """Optimiser steps over the rest of the current epoch; True when ``max_steps`` stopped it."""
        s, state = self.s, self.state
        ep = state["epoch"]
        bar.set_description(f"epoch {ep + 1}/{s.epochs}")
        loader = make_loader(
            self.train_ds,
            s.batch_size,
            shuffle=True,
            seed=s.seed,
            epoch=ep,
            start_sample=state["step_in_epoch"] * s.batch_size,
            num_workers=s.num_workers,
        )
        state.setdefault("epoch_loss_sum", 0.0)
        state.setdefault("epoch_loss_n", 0)
        self.model.train()
        for batch in loader:
            lv, step_lr = self._step(batch, ep, state)
            n = len(batch["sample_id"])
            state["step_in_epoch"] += 1
            state["global_step"] += 1
            state["epoch_loss_sum"] += lv * n
            state["epoch_loss_n"] += n
            self.seen += n
            bar.update(1)
            bar.set_postfix(
                loss=f"{lv:.4f}",
                avg=f"{state['epoch_loss_sum'] / state['epoch_loss_n']:.4f}",
                lr=f"{step_lr:.2e}",
                samples_s=f"{self.seen / max(time.monotonic() - self.t_seen, 1e-9):.1f}",
                refresh=False,
            )
            stopped = s.max_steps is not None and state["global_step"] >= s.max_steps
            if stopped or state["global_step"] % s.checkpoint_every == 0:
                save_resume(self.out, self.model, self.opt, self.cfg, _progress(state))
            if stopped:
                return True
        return False

    def _step(self, batch: dict[str, torch.Tensor], ep: int, state: dict) -> tuple[float, float]:
        """One optimiser step; returns (loss, learning rate)."""
        s = self.s
        step_lr = self.rate(state["global_step"])
        for group in self.opt.param_groups:
            group["lr"] = step_lr
        mix = rollout_mix_at(state["global_step"], self.total_steps, s.rollout_mix, s.rollout_ramp_fraction)
        if s.mirror_prob > 0:
            # drawn from the global generator, which the resume state restores
            batch = mirror_batch(batch, torch.rand(len(batch["sample_id"])) < s.mirror_prob)
        on_device = _to(batch, self.dev)
        loss, _ = self.model.loss(on_device, rollout_mix=mix) if mix else self.model.loss(on_device)
        lv = float(loss.detach())
        if not math.isfinite(lv):
            raise FloatingPointError(
                f"non-finite loss {lv} at epoch {ep}, batch {state['step_in_epoch']} "
                f"(samples {batch['sample_id'].tolist()}); lower --lr"
            )
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        if s.grad_clip:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), s.grad_clip)
        self.opt.step()
        return lv, step_lr

    def end_epoch(self, bar: tqdm) -> None:
        """Validate, log the epoch's row, write last/best checkpoints and the resume state."""
        s, state = self.s, self.state
        ep = state["epoch"]
        row = {
            "epoch": ep + 1,
            "global_step": state["global_step"],
            "train_loss": state["epoch_loss_sum"] / max(state["epoch_loss_n"], 1),
            "lr": self.rate(state["global_step"] - 1),
        }
        if self.val_ds is not None:
            bar.set_description(f"epoch {ep + 1}/{s.epochs} validating")
            row.update(_validate(self.model, self.val_ds, s.batch_size, self.dev))
        row["wall_s"] = time.monotonic() - self.t0
        state["history"].append(row)
        with open(self.out / "history.jsonl", "a") as f:
            f.write(json.dumps(row) + "\n")
        log.info(
            "epoch %d: %s", ep + 1, {k: round(v, 5) if isinstance(v, float) else v for k, v in row.items()}
        )
        info = {
            "epoch": ep + 1,
            "global_step": state["global_step"],
            **{k: v for k, v in row.items() if k.startswith("val_")},
        }
        save_checkpoint(self.out / "last.safetensors", self.model, self.cfg, **info)
        if select_epoch(state["history"], s.select_by) == ep + 1:
            state["best_epoch"] = ep + 1
            state["best_val_loss"] = row.get("val_loss", row["train_loss"])
            save_checkpoint(
                self.out / "best.safetensors", self.model, self.cfg, **info, selected_by=s.select_by
            )
        state.update(epoch=ep + 1, step_in_epoch=0, epoch_loss_sum=0.0, epoch_loss_n=0)
        save_resume(self.out, self.model, self.opt, self.cfg, _progress(state))


def _progress(state: dict) -> dict:
    return {k: state[k] for k in state}


def _load_resume(path: Path, model, opt, cfg_dict: dict, dev: torch.device) -> dict:
    meta = read_checkpoint_meta(path)
    saved = json.loads(meta["config"])
    if saved != json.loads(json.dumps(cfg_dict, sort_keys=True)):
        diff = sorted(k for k in set(saved) | set(cfg_dict) if saved.get(k) != cfg_dict.get(k))
        raise TrainError(
            f"{path} belongs to a run with another config (differs in {diff}); "
            "use a new --out directory, or --no-resume to overwrite"
        )
    tensors = load_tensors(path)
    model_t = {k[6:]: v for k, v in tensors.items() if k.startswith("model.")}
    check_state_dict(model, model_t, str(path))
    model.load_state_dict(model_t)
    opt_t = {k: v for k, v in tensors.items() if k.startswith("optim.")}
    opt.load_state_dict(_optimizer_state(opt_t, json.loads(meta["optimizer"])))
    torch.set_rng_state(tensors["rng.torch"])
    if "rng.cuda" in tensors and dev.type == "cuda":
        torch.cuda.set_rng_state(tensors["rng.cuda"])
    return json.loads(meta["progress"])


#: config fields that may differ between an --init checkpoint and the model it starts (the head and
#: the decoder's wiring); every other field must match, so the encoder's weights mean the same
TRANSFERABLE_FIELDS = ("model", "head")


def _init_from(init: str | Path, model: torch.nn.Module, cfg_dict: dict) -> dict[str, Any]:
    """Start ``model`` from the weights of checkpoint ``init``; returns what was taken.

    The same model: every tensor, checked by name and shape. Another variant that differs only in
    :data:`TRANSFERABLE_FIELDS` (a pose-head checkpoint starting a kinematic-head model): every
    tensor whose name and shape match (the encoder whole, the decoder layers), the rest (the
    kinematic head's input and output layers) freshly initialised and listed.
    """
    p = checkpoint_file(init)
    init_cfg = config_from_checkpoint(p)
    init_dict = dvdp_api().config_to_dict(init_cfg)
    tensors = load_tensors(p)
    if init_dict.get("model") == cfg_dict.get("model"):
        check_state_dict(model, tensors, str(p))
        model.load_state_dict(tensors)
        log.info("initialised weights from %s", p)
        return {"from": str(p), "model": init_dict["model"], "loaded": len(tensors), "fresh": []}
    differ = sorted(k for k in cfg_dict if k not in TRANSFERABLE_FIELDS and init_dict.get(k) != cfg_dict[k])
    if differ:
        raise CheckpointError(
            f"--init {p} is a {init_dict.get('model')!r} model, not {cfg_dict.get('model')!r}, and "
            f"differs in {differ}: only a variant with the same encoder and sizes can start this one"
        )
    own = model.state_dict()
    take = {k: v for k, v in tensors.items() if k in own and tuple(v.shape) == tuple(own[k].shape)}
    enc = [k for k in own if k.startswith("encoder.") and k not in take]
    if enc:
        raise CheckpointError(f"--init {p}: encoder tensors {enc[:3]} do not fit; not the same encoder")
    model.load_state_dict({**own, **take})
    fresh = sorted(k for k in own if k not in take)
    log.info("initialised %d tensors from %s (%s); fresh: %s", len(take), p, init_dict["model"], fresh)
    return {"from": str(p), "model": init_dict["model"], "loaded": len(take), "fresh": fresh}


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="cosim train", description="Train a registered policy on a docking dataset"
    )
    p.add_argument(
        "--data",
        required=True,
        help="render cache (cosim dataset render) or image dataset (cosim dataset generate)",
    )
    p.add_argument("--policy", required=True, help="registered model name, e.g. dvdp, dvdp_compact")
    p.add_argument("--out", required=True, help="output directory (checkpoints, history)")
    p.add_argument("--config", default=None, help="JSON/YAML file of config fields overriding the defaults")
    p.add_argument("--init", default=None, help="checkpoint to fine-tune from (sim-then-real)")
    p.add_argument("--epochs", type=int, default=30, help="passes over the train split")
    p.add_argument("--batch-size", type=int, default=16, help="samples per optimiser step (paper: 16)")
    p.add_argument("--lr", type=float, default=1e-4, help="peak Adam learning rate")
    p.add_argument(
        "--lr-schedule", choices=LR_SCHEDULES, default="cosine", help="cosine (warm-up + decay) or constant"
    )
    p.add_argument(
        "--warmup-fraction", type=float, default=0.03, help="share of all steps of linear warm-up (cosine)"
    )
    p.add_argument("--min-lr-ratio", type=float, default=0.05, help="final rate / --lr of the cosine")
    p.add_argument(
        "--select-by",
        choices=SELECT_BY,
        default="sr",
        help="best.safetensors by autoregressive validation SR/FDPE/FDOE (sr) or teacher-forced loss",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the weights and the batch order")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda | cuda:N")
    p.add_argument("--workers", type=int, default=0, help="DataLoader worker processes")
    p.add_argument(
        "--val-fraction", type=float, default=0.1, help="share of train ids held out (without a val split)"
    )
    p.add_argument(
        "--rollout-mix",
        type=float,
        default=0.0,
        help="share of decoder inputs from the model's own greedy rollout instead of the ground truth "
        "(0: pure teacher forcing, the paper; see docs/learning.md)",
    )
    p.add_argument(
        "--rollout-ramp-fraction",
        type=float,
        default=0.5,
        help="share of all steps over which --rollout-mix rises linearly from 0",
    )
    p.add_argument(
        "--mirror-prob",
        type=float,
        default=0.0,
        help="chance that a training sample is mirrored left-right (image, camera and path together)",
    )
    p.add_argument(
        "--patience",
        type=int,
        default=None,
        help="stop when this many epochs in a row did not improve the --select-by figure (--epochs: the cap)",
    )
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch intra-op threads (default 1: on 2 shared cores two threads fight whatever else runs, "
        "8x slower in cosim bench train; 0: one per core); run a second job beside it instead",
    )
    p.add_argument(
        "--channels-last",
        action="store_true",
        help="NHWC convolutions (faster CPU steps: cosim bench train, train_step_bare_channels_last)",
    )
    p.add_argument("--max-steps", type=int, default=None, help="stop (resumably) after this many steps")
    p.add_argument("--checkpoint-every", type=int, default=200, help="steps between resume checkpoints")
    p.add_argument("--no-resume", action="store_true", help="do not resume: OUT must be new or empty")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the summary as the last line of stdout")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.threads < 0:
        print(f"cosim train: error: --threads must be >= 0, got {args.threads}", file=sys.stderr)
        return 2
    try:
        # A folder of an earlier run is continued (its resume file), never overwritten.
        output_dir(args.out, resume_marker=None if args.no_resume else RESUME_FILE)
    except OutputError as e:
        print(f"cosim train: error: {e}", file=sys.stderr)
        return 2
    try:
        summary = train(
            args.data,
            args.policy,
            args.out,
            config_file=args.config,
            init=args.init,
            epochs=args.epochs,
            batch_size=args.batch_size,
            lr=args.lr,
            seed=args.seed,
            device=args.device,
            resume=not args.no_resume,
            num_workers=args.workers,
            val_fraction=args.val_fraction,
            max_steps=args.max_steps,
            checkpoint_every=args.checkpoint_every,
            progress=not args.no_progress,
            lr_schedule=args.lr_schedule,
            warmup_fraction=args.warmup_fraction,
            min_lr_ratio=args.min_lr_ratio,
            select_by=args.select_by,
            rollout_mix=args.rollout_mix,
            rollout_ramp_fraction=args.rollout_ramp_fraction,
            mirror_prob=args.mirror_prob,
            patience=args.patience,
            threads=args.threads or None,
            channels_last=args.channels_last,
        )
    except (FileNotFoundError, TrainError, CheckpointError, ValueError) as e:
        print(f"cosim train: error: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(summary, default=float))
    return 0


if __name__ == "__main__":  # pragma: no cover
    logging.basicConfig(level=logging.INFO)
    sys.exit(main())
