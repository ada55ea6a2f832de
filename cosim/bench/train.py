"""Training-step benchmark: a step fed from the render cache beside the bare step, in one run.

The bare step is the model's forward and backward (``model.loss``, ``backward``, gradient clip,
Adam) on one batch already collated in memory, on one torch thread (``cosim train``'s default):
what a training step cannot go below. Timed beside it, interleaved round by round so that load
changes hit every mode alike:

* ``cache``: the trainer's step fed by ``make_loader`` over a :class:`learning.cache.CachedDockingDataset`
  (images at the model's 128 x 128, depth at Omega), mirror augmentation on, as ``cosim train --data CACHE``;
* ``images``: the same step fed by a :class:`learning.data.DockingDataset` of 640 x 480 PNG
  frames, which decodes both images of every sample at every step (the format before the cache);
* ``bare_all_threads``: the bare step on one torch thread per core (torch's default);
* ``bare_channels_last``: the bare step with NHWC convolutions (``cosim train --channels-last``).

The data are synthetic samples (:func:`learning.data.write_synthetic_dataset`, 640 x 480), made
into a label store and a cache with the converter of ``cosim dataset render --from-images``, so
the bench needs no generated dataset and renders nothing.
"""

from __future__ import annotations

import logging
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from cosim.bench.figures import figure, time_interleaved

log = logging.getLogger(__name__)

BATCH = 16
#: the data side of a cached step may add at most this share to the bare step
CACHE_OVERHEAD_GOAL = 0.10


def _data(root: Path, n: int) -> tuple[Path, Path]:
    from cosim.dataset.render_cache import render_cache
    from learning.data import write_synthetic_dataset
    from learning.labels import export_labels

    images, labels, cache = root / "images", root / "labels", root / "cache"
    write_synthetic_dataset(images, n, seed=0, train_fraction=1.0, width=640, height=480)
    export_labels(images, labels, range(n), chunk=n, progress=False)
    render_cache(labels, cache, input_size=128, depth_stride=10, progress=False, from_images=images)
    return images, cache


def _stepper(model: torch.nn.Module) -> Callable[[dict[str, torch.Tensor]], float]:
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)

    def step(batch: dict[str, torch.Tensor]) -> float:
        loss, _ = model.loss(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        return float(loss.detach())

    return step


def _fed(loader_factory: Callable[[], Any], step: Callable[[dict], float]) -> Callable[[], float]:
    """One step on the loader's next batch, mirrored as the trainer does (a new epoch when spent)."""
    from policies.mirror import mirror_batch

    state = {"it": iter(loader_factory())}
    gen = torch.Generator().manual_seed(0)

    def fn() -> float:
        try:
            batch = next(state["it"])
        except StopIteration:
            state["it"] = iter(loader_factory())
            batch = next(state["it"])
        flip = torch.rand(len(batch["sample_id"]), generator=gen) < 0.5
        return step(mirror_batch(batch, flip))

    return fn


def bench_train(repeats: int = 5, samples: int = 48) -> dict[str, Any]:
    from learning.cache import CachedDockingDataset
    from learning.data import DockingDataset, collate, make_loader
    from policies.dvdp import build_model, get_config

    threads = torch.get_num_threads()
    with tempfile.TemporaryDirectory(prefix="bench_train_") as tmp:
        images, cache = _data(Path(tmp), samples)
        cfg = get_config("dvdp_compact")
        torch.manual_seed(0)
        model = build_model(cfg).train()
        step = _stepper(model)
        torch.manual_seed(0)
        nhwc = build_model(cfg).train().to(memory_format=torch.channels_last)
        nhwc.channels_last_input = True
        step_nhwc = _stepper(nhwc)
        cached = CachedDockingDataset(cache, "train", num_points=cfg.num_points)
        stored = DockingDataset(images, "train", num_points=cfg.num_points)
        fixed = collate([cached[i] for i in range(BATCH)])

        def one_thread(fn: Callable[[], float]) -> Callable[[], float]:
            def run() -> float:
                torch.set_num_threads(1)
                try:
                    return fn()
                finally:
                    torch.set_num_threads(threads)

            return run

        fns = {
            "bare": one_thread(lambda: step(fixed)),
            "cache": one_thread(_fed(lambda: make_loader(cached, BATCH, shuffle=True), step)),
            "images": one_thread(_fed(lambda: make_loader(stored, BATCH, shuffle=True), step)),
            "bare_all_threads": lambda: step(fixed),
            "bare_channels_last": one_thread(lambda: step_nhwc(fixed)),
        }
        modes = time_interleaved(fns, repeats, warmup=1)  # warm-up: allocator, taps, ray caches
    return {
        "model": "dvdp_compact",
        "batch": BATCH,
        "threads": threads,
        "repeats": repeats,
        "modes": {k: {"median_ms": v["median_ms"], "cpu_ms": v["cpu_ms"]} for k, v in modes.items()},
    }


def section(quick: bool = False) -> dict[str, Any]:
    res = bench_train(repeats=2 if quick else 6, samples=32 if quick else 48)
    m = {k: v["median_ms"] for k, v in res["modes"].items()}
    bare = f"bare forward + backward + Adam on an in-memory batch of {BATCH}, one thread"
    figures = [
        figure(
            "train_step_from_cache",
            m["cache"],
            "ms",
            m["bare"],
            bare,
            goal=f"<= {1 + CACHE_OVERHEAD_GOAL:.2f} x bare",
            met=m["cache"] <= (1 + CACHE_OVERHEAD_GOAL) * m["bare"],
        ),
        figure("train_step_from_png_frames", m["images"], "ms", m["bare"], bare),
        figure(f"train_step_bare_{res['threads']}_threads", m["bare_all_threads"], "ms", m["bare"], bare),
        figure("train_step_bare_channels_last", m["bare_channels_last"], "ms", m["bare"], bare),
    ]
    return {"figures": figures, "detail": res}
