"""Policy benchmark: parameters, FLOPs and CPU latency at batch 1 of each DVDP variant.

Every variant is timed beside the bare DLA-34 trunk (``DLASeg`` at the same input size and widths,
the heaviest single block of DVDP) in the same run, so the ratio ``latency / trunk`` is comparable
across machines; absolute milliseconds are not.  Modes:

* ``eager_fp32``: ``model.predict`` under ``torch.inference_mode`` (KV-cached AR decoding, NumPy
  FPS, gathered resize: the defaults of ``modeling_dvdp``);
* ``channels_last``: an :func:`inference_copy` with NHWC weights / image, BatchNorm kept;
* ``optimized``: ``inference_copy`` with NHWC and BatchNorm folded into the convolutions;
* ``onnxruntime``: the monolithic export (FPS and the T decoding steps unrolled) on ORT's CPU EP;
* ``onnxruntime_split``: encoder graph once + a KV-cached decoder step graph T times from Python;
* ``before_eager_fp32`` (with ``baseline_rev``): the model code of a git revision (e.g. the one
  before these optimisations) with the same weights, to measure before / after in one run.

The machine is shared and noisy, so the modes are *interleaved*: each of ``repeats`` rounds times
every mode once, and medians are reported with the load average before and after.  ``cpu_ms`` is
the process CPU time of a call (all threads): less sensitive to other processes than wall time.
FLOPs are counted by ``torch.utils.flop_counter`` over one ``predict`` (matmul / conv / attention;
element-wise ops, FPS and top-k are not counted).

The paper's target is a laptop CPU (i7-1165G7); the goals here are on 2 cores: ``dvdp`` <= 0.5 s,
``dvdp_compact`` <= 50 ms.  :func:`section` reports ``bench_policy`` as ``cosim bench policy``.
"""

from __future__ import annotations

import importlib
import logging
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import torch

from cosim.bench.figures import figure, time_interleaved
from policies.dvdp import build_model, get_config
from policies.dvdp.layers import DLASeg
from policies.dvdp.modeling_dvdp import inference_copy, synthetic_batch

log = logging.getLogger(__name__)

GOALS_S = {"dvdp": 0.5, "dvdp_compact": 0.05}
MODES = ("eager_fp32", "channels_last", "optimized", "onnxruntime", "onnxruntime_split")
_DVDP_FILES = ("__init__.py", "configuration_dvdp.py", "layers.py", "modeling_dvdp.py")


def count_flops(fn: Callable[[], Any]) -> int:
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as fc:
        fn()
    return int(fc.get_total_flops())


def load_revision(rev: str, repo: str | Path | None = None) -> ModuleType:
    """Import ``policies/dvdp`` as it was at git revision ``rev`` (read-only ``git show``) as a package.

    The before / after comparison then runs both codes in one process on the same weights (the
    parameter names did not change).  Only the model files are loaded; the package is importable
    as ``dvdp_rev_<rev>``.
    """
    repo = Path(repo) if repo is not None else Path(__file__).resolve().parents[2]
    name = f"dvdp_rev_{rev.replace('-', '_').replace('~', '_').replace('^', '_')}"
    if name in sys.modules:
        return sys.modules[name]
    root = Path(tempfile.mkdtemp(prefix="dvdp_rev_"))
    pkg = root / name
    pkg.mkdir()
    for f in _DVDP_FILES:
        try:
            src = subprocess.run(
                ["git", "-C", str(repo), "show", f"{rev}:policies/dvdp/{f}"],
                check=True,
                capture_output=True,
                text=True,
            ).stdout
        except subprocess.CalledProcessError as exc:
            raise ValueError(
                f"load_revision: cannot read policies/dvdp/{f} at {rev!r}: {exc.stderr}"
            ) from exc
        (pkg / f).write_text(src)
    sys.path.insert(0, str(root))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(str(root))


def _max_diff(a: dict[str, Any], b: dict[str, Any]) -> float:
    return float(max(np.abs(np.asarray(a[k]) - np.asarray(b[k])).max() for k in ("xy", "cs")))


def bench_policy(
    names: Sequence[str] = ("dvdp", "dvdp_compact"),
    threads: int = 2,
    repeats: int = 5,
    warmup: int = 1,
    image_hw: tuple[int, int] = (480, 640),
    onnx: bool | Sequence[str] = True,
    channels_last: bool = True,
    seed: int = 0,
    baseline_rev: str | None = None,
) -> dict[str, Any]:
    """Benchmark ``names`` at batch 1 on a synthetic ``image_hw`` RGB-D frame; returns a JSON-ready dict.

    ``onnx``: True / False for every variant, or the names to export (the monolithic export of
    ``dvdp`` unrolls ~1,400 FPS steps and takes minutes).  ``baseline_rev``: also time the model
    code of that git revision (``before_eager_fp32``), interleaved with the others.
    """
    prev_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    rng = np.random.default_rng(seed)
    onnx_names = set(names) if onnx is True else set() if onnx is False else set(onnx)
    old = load_revision(baseline_rev) if baseline_rev else None
    out: dict[str, Any] = {
        "threads": threads,
        "image_hw": list(image_hw),
        "batch": 1,
        "torch": torch.__version__,
        "loadavg_start": list(os.getloadavg()),
        "baseline_rev": baseline_rev,
        "variants": {},
        "trunks": {},
    }
    try:
        for name in names:
            cfg = get_config(name)
            torch.manual_seed(seed)
            model = build_model(cfg).eval()
            batch = synthetic_batch(rng, 1, image_hw, cfg.num_points)
            trunk_key = f"dla34_{cfg.input_size}_{'x'.join(map(str, cfg.dla_channels))}"
            trunk = DLASeg(cfg.dla_levels, cfg.dla_channels).eval()
            x = torch.randn(
                1, 3, cfg.input_size, cfg.input_size, generator=torch.Generator().manual_seed(seed)
            )
            r: dict[str, Any] = {
                "params": sum(p.numel() for p in model.parameters()),
                "input_size": cfg.input_size,
                "trunk": trunk_key,
            }
            with torch.inference_mode():
                r["flops"] = count_flops(lambda m=model, b=batch: m.predict(b))
                ref = model.predict(batch)
            fns: dict[str, Callable[[], Any]] = {
                "trunk": lambda t=trunk, x=x: t(x),
                "eager_fp32": lambda m=model, b=batch: m.predict(b),
            }
            if channels_last:
                cl = inference_copy(model, channels_last=True, fold_bn=False)
                opt = inference_copy(model, channels_last=True, fold_bn=True)
                fns["channels_last"] = lambda m=cl, b=batch: m.predict(b)
                fns["optimized"] = lambda m=opt, b=batch: m.predict(b)
            if old is not None:
                before = old.build_model(old.get_config(name)).eval()
                before.load_state_dict(model.state_dict())
                fns["before_eager_fp32"] = lambda m=before, b=batch: m.predict(b)
            tmp = tempfile.TemporaryDirectory()
            if name in onnx_names:
                from policies.dvdp.export import (
                    SplitOnnxPolicy,
                    export_onnx,
                    export_onnx_split,
                    onnx_session,
                    run_onnx,
                )

                t0 = time.perf_counter()
                sess = onnx_session(export_onnx(model, Path(tmp.name) / f"{name}.onnx", batch), threads)
                r["onnx_export_s"] = time.perf_counter() - t0
                fns["onnxruntime"] = lambda s=sess, b=batch: run_onnx(s, b)
                if cfg.decoder == "ar":
                    t0 = time.perf_counter()
                    enc, step = export_onnx_split(model, Path(tmp.name) / "split", batch)
                    split = SplitOnnxPolicy(enc, step, cfg.num_points, threads)
                    r["onnx_split_export_s"] = time.perf_counter() - t0
                    fns["onnxruntime_split"] = lambda p=split, b=batch: p.predict(b)
            try:
                with torch.inference_mode():
                    agree = {k: _max_diff(fn(), ref) for k, fn in fns.items() if k != "trunk"}
                    timings = time_interleaved(fns, repeats, warmup)
            finally:
                tmp.cleanup()
            out["trunks"].setdefault(
                trunk_key,
                {
                    "params": sum(p.numel() for p in trunk.parameters()),
                    "flops": count_flops(lambda t=trunk, x=x: t(x)),
                    "eager_fp32": timings["trunk"],
                },
            )
            trunk_ms = timings.pop("trunk")["median_ms"]
            r["trunk_ms_same_run"] = trunk_ms
            r["max_abs_diff_vs_eager"] = agree
            for mode, t in timings.items():
                r[mode] = t
                r[f"{mode}_vs_trunk"] = t["median_ms"] / trunk_ms
            if "before_eager_fp32" in timings:
                r["speedup_vs_before"] = {
                    m: timings["before_eager_fp32"]["median_ms"] / timings[m]["median_ms"]
                    for m in MODES
                    if m in timings
                }
            best_mode = min((m for m in MODES if m in timings), key=lambda m: timings[m]["median_ms"])
            r["best_mode"], r["best_ms"] = best_mode, timings[best_mode]["median_ms"]
            if name in GOALS_S:
                r["goal_ms"] = 1e3 * GOALS_S[name]
                r["meets_goal"] = r["best_ms"] <= r["goal_ms"]
            out["variants"][name] = r
            log.info("bench %s: %s", name, {k: v for k, v in r.items() if not isinstance(v, dict)})
    finally:
        torch.set_num_threads(prev_threads)
    out["loadavg_end"] = list(os.getloadavg())
    return out


def main(argv: Sequence[str] | None = None) -> None:
    """CLI: ``python -m cosim.bench.policy [names] [--repeats N] [--threads N] [--no-onnx]
    [--onnx-only NAMES] [--baseline-rev REV]``; prints the JSON of :func:`bench_policy`."""
    import argparse
    import json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", default=["dvdp", "dvdp_compact"])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--no-onnx", action="store_true")
    ap.add_argument("--onnx-only", nargs="*", default=None, help="export only these variants to ONNX")
    ap.add_argument("--baseline-rev", default=None)
    a = ap.parse_args(argv)
    onnx: bool | list[str] = False if a.no_onnx else (a.onnx_only if a.onnx_only is not None else True)
    logging.basicConfig(level=logging.INFO)
    res = bench_policy(a.names, a.threads, a.repeats, onnx=onnx, baseline_rev=a.baseline_rev)
    print(json.dumps(res, indent=2))


def section(quick: bool = False) -> dict[str, Any]:
    res = bench_policy(repeats=2 if quick else 5, warmup=1, onnx=not quick)
    figures = []
    for name, r in res["variants"].items():
        trunk_ms = res["trunks"][r["trunk"]]["eager_fp32"]["median_ms"]
        goal = GOALS_S.get(name)
        figures.append(
            figure(
                f"policy_{name}_latency",
                r["best_ms"],
                "ms",
                trunk_ms,
                f"bare DLA-34 trunk {r['trunk']}",
                goal=None if goal is None else f"<= {1e3 * goal:.0f} ms",
                met=r.get("meets_goal"),
            )
        )
    return {"figures": figures, "detail": res}


if __name__ == "__main__":
    main()
