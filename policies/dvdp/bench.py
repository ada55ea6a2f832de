"""Policy benchmark: parameters, FLOPs and CPU latency at batch 1 of each DVDP variant.

Every variant is timed beside the bare DLA-34 trunk (``DLASeg`` at the same input size and widths,
the heaviest single block of DVDP) in the same run, so the ratio ``latency / trunk`` is comparable
across machines; absolute milliseconds are not.  Modes: eager fp32, eager channels_last, and ONNX
Runtime (CPU EP, same thread count).  FLOPs are counted by ``torch.utils.flop_counter`` over one
``predict`` (matmul / conv / attention ops; element-wise ops, FPS and top-k are not counted).

The paper's target is a laptop CPU (i7-1165G7); the goals here are on 2 cores: ``dvdp`` <= 0.5 s,
``dvdp_compact`` <= 50 ms.  The lead wires ``bench_policy`` into ``cosim bench policy --json``.
"""

from __future__ import annotations

import logging
import statistics
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from . import build_model, get_config
from .modeling_dvdp import DLASeg, synthetic_batch

log = logging.getLogger(__name__)

GOALS_S = {"dvdp": 0.5, "dvdp_compact": 0.05}


def _time(fn: Callable[[], Any], repeats: int, warmup: int) -> dict[str, float]:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return {"median_ms": 1e3 * statistics.median(ts), "min_ms": 1e3 * min(ts), "repeats": repeats}


def count_flops(fn: Callable[[], Any]) -> int:
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as fc:
        fn()
    return int(fc.get_total_flops())


def bench_policy(
    names: Sequence[str] = ("dvdp", "dvdp_compact"),
    threads: int = 2,
    repeats: int = 5,
    warmup: int = 1,
    image_hw: tuple[int, int] = (480, 640),
    onnx: bool = True,
    channels_last: bool = True,
    seed: int = 0,
) -> dict[str, Any]:
    """Benchmark ``names`` at batch 1 on a synthetic ``image_hw`` RGB-D frame; returns a JSON-ready dict."""
    prev_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    rng = np.random.default_rng(seed)
    out: dict[str, Any] = {
        "threads": threads,
        "image_hw": list(image_hw),
        "batch": 1,
        "torch": torch.__version__,
        "variants": {},
        "trunks": {},
    }
    try:
        for name in names:
            cfg = get_config(name)
            model = build_model(cfg).eval()
            batch = synthetic_batch(rng, 1, image_hw, cfg.num_points)
            trunk_key = f"dla34_{cfg.input_size}_{'x'.join(map(str, cfg.dla_channels))}"
            with torch.no_grad():
                if trunk_key not in out["trunks"]:
                    trunk = DLASeg(cfg.dla_levels, cfg.dla_channels).eval()
                    x = torch.randn(
                        1, 3, cfg.input_size, cfg.input_size, generator=torch.Generator().manual_seed(seed)
                    )
                    out["trunks"][trunk_key] = {
                        "params": sum(p.numel() for p in trunk.parameters()),
                        "flops": count_flops(lambda t=trunk, x=x: t(x)),
                        "eager_fp32": _time(lambda t=trunk, x=x: t(x), repeats, warmup),
                    }
                trunk_ms = out["trunks"][trunk_key]["eager_fp32"]["median_ms"]
                r: dict[str, Any] = {
                    "params": sum(p.numel() for p in model.parameters()),
                    "flops": count_flops(lambda m=model, b=batch: m.predict(b)),
                    "input_size": cfg.input_size,
                    "trunk": trunk_key,
                    "eager_fp32": _time(lambda m=model, b=batch: m.predict(b), repeats, warmup),
                }
                if channels_last:
                    model.to(memory_format=torch.channels_last)
                    model.channels_last_input = True
                    r["channels_last"] = _time(lambda m=model, b=batch: m.predict(b), repeats, warmup)
                    model.to(memory_format=torch.contiguous_format)
                    model.channels_last_input = False
            if onnx:
                from .export import export_onnx, onnx_session, run_onnx

                with tempfile.TemporaryDirectory() as tmp:
                    t0 = time.perf_counter()
                    path = export_onnx(model, Path(tmp) / f"{name}.onnx", batch)
                    sess = onnx_session(path, threads)
                    r["onnx_export_s"] = time.perf_counter() - t0
                    r["onnxruntime"] = _time(lambda s=sess, b=batch: run_onnx(s, b), repeats, warmup)
                    with torch.no_grad():
                        ref = model.predict(batch)
                    got = run_onnx(sess, batch)
                    r["onnx_max_abs_diff"] = float(
                        max(np.abs(got[k] - ref[k].numpy()).max() for k in ("xy", "cs"))
                    )
            for mode in ("eager_fp32", "channels_last", "onnxruntime"):
                if mode in r:
                    r[f"{mode}_vs_trunk"] = r[mode]["median_ms"] / trunk_ms
            best = min(r[m]["median_ms"] for m in ("eager_fp32", "channels_last", "onnxruntime") if m in r)
            r["best_ms"] = best
            if name in GOALS_S:
                r["goal_ms"] = 1e3 * GOALS_S[name]
                r["meets_goal"] = best <= 1e3 * GOALS_S[name]
            out["variants"][name] = r
            log.info("bench %s: %s", name, {k: v for k, v in r.items() if not isinstance(v, dict)})
    finally:
        torch.set_num_threads(prev_threads)
    return out


if __name__ == "__main__":  # python -m policies.dvdp.bench [names...]
    import json
    import sys

    logging.basicConfig(level=logging.INFO)
    print(json.dumps(bench_policy(sys.argv[1:] or ("dvdp", "dvdp_compact")), indent=2))
