"""``cosim dataset render``: a label store's start frames rendered again, into a render cache.

Each sample's start frame is rendered from its recipe (:func:`cosim.dataset.recipes.render_start_frame`,
the camera node of the run, so the same renderer gives the generator's bytes) and reduced to what
the model reads (:func:`learning.cache.model_view`), or kept whole with ``full_res``. The cache
follows the label store chunk by chunk: a cache chunk whose label chunk is unchanged (same sha256)
is kept, one whose label chunk changed or is new is rendered, so rendering again after more labels
land costs only the new chunks. Worker processes take batches of ids; a chunk is written (atomically)
as soon as all its samples are back, so an interrupted render keeps every finished chunk.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import logging
import multiprocessing as mp
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from learning.cache import (
    CACHE_INFO,
    CHUNK_DIR,
    FORMAT,
    VERSION,
    CacheError,
    cache_chunk_name,
    file_sha256,
    model_view,
    read_chunk_header,
    write_chunk,
)
from learning.data import DatasetReader, atomic_write_bytes
from learning.labels import LabelStore, decode_chunk

log = logging.getLogger(__name__)

#: ids per worker task: small enough to balance two workers, large enough to amortise the pickling
BATCH = 20


def _init_worker() -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    torch.set_num_threads(1)  # one process per core: torch's own threads would fight the other worker
    logging.basicConfig(level=logging.WARNING)


def _render_batch(
    items: list[tuple[int, dict[str, Any], list[list[float]]]],
    input_size: int,
    depth_stride: int,
    full_res: bool,
) -> tuple[list[tuple[int, dict[str, np.ndarray], tuple[int, int]]], str, float]:
    """Render and reduce ``(id, meta, K)`` items; returns the arrays, the GL backend and the CPU time."""
    from cosim.dataset.recipes import RecipeError, render_start_frame
    from cosim.sim.sensors.d455 import gl_backend

    t0 = time.process_time()
    out = []
    for sid, meta, K in items:
        f = render_start_frame(meta, where=f"sample {sid}")
        if not np.array_equal(f["K"], np.asarray(K)):
            raise RecipeError(
                f"sample {sid}: the rendered camera's K {f['K'].tolist()} is not the labels' {K}"
            )
        hw = (int(f["rgb"].shape[0]), int(f["rgb"].shape[1]))
        arrays = (
            {"rgb": f["rgb"], "depth": f["depth"]}
            if full_res
            else model_view(f["rgb"], f["depth"], input_size, depth_stride)
        )
        out.append((sid, arrays, hw))
    return out, gl_backend(), time.process_time() - t0


def _stored_batch(
    reader: DatasetReader, items: list[tuple[int, dict[str, Any], list[list[float]]]], **view: Any
) -> tuple[list[tuple[int, dict[str, np.ndarray], tuple[int, int]]], str, float]:
    """:func:`_render_batch` with the frames an image dataset stored (a conversion, no rendering)."""
    t0 = time.process_time()
    out = []
    for sid, _, K in items:
        s = reader.sample(sid)
        if not np.array_equal(s.K, np.asarray(K)):
            raise CacheError(f"{reader.root}: sample {sid}'s K is not the labels' (another dataset?)")
        arrays = (
            {"rgb": s.rgb, "depth": s.depth}
            if view["full_res"]
            else model_view(s.rgb, s.depth, view["input_size"], view["depth_stride"])
        )
        out.append((sid, arrays, (int(s.rgb.shape[0]), int(s.rgb.shape[1]))))
    return out, f"stored frames of {reader.root}", time.process_time() - t0


def _rendered_batches(
    plan: list,
    input_size: int,
    depth_stride: int,
    full_res: bool,
    workers: int,
    from_images: Path | None = None,
) -> Iterator[tuple[int, tuple]]:
    """(chunk index, :func:`_render_batch` result) for every batch of every planned chunk.

    One worker renders in this process; more render in spawned processes, results as they finish.
    ``from_images``: the frames are read from that image dataset instead (in this process).
    """
    tasks = [
        (c, [(r.sample_id, r.meta, r.K.tolist()) for r in records[k : k + BATCH]])
        for c, (_, _, records) in enumerate(plan)
        for k in range(0, len(records), BATCH)
    ]
    if from_images is not None:
        reader = DatasetReader(from_images)
        missing = [sid for _, items in tasks for sid, _, _ in items if sid not in reader.index]
        if missing:
            raise CacheError(
                f"{from_images}: holds no frames of samples {missing[:5]} ({len(missing)} in all)"
            )
        for c, items in tasks:
            yield (
                c,
                _stored_batch(
                    reader, items, input_size=input_size, depth_stride=depth_stride, full_res=full_res
                ),
            )
        return
    if workers == 1 or len(tasks) <= 1:
        os.environ.setdefault("MUJOCO_GL", "egl")
        for c, items in tasks:
            yield c, _render_batch(items, input_size, depth_stride, full_res)
        return
    ctx = mp.get_context("spawn")
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker) as pool:
        pending = {
            pool.submit(_render_batch, items, input_size, depth_stride, full_res): c for c, items in tasks
        }
        try:
            for fut in cf.as_completed(pending):
                yield pending[fut], fut.result()
        finally:
            for fut in pending:
                fut.cancel()


def _write_info(out: Path, labels_root: Path, input_size: int, depth_stride: int, full_res: bool) -> dict:
    want = {
        "format": FORMAT,
        "version": VERSION,
        "input_size": None if full_res else input_size,
        "depth_stride": None if full_res else depth_stride,
        "full_res": full_res,
    }
    p = out / CACHE_INFO
    if out.exists() and not out.is_dir():
        raise CacheError(f"{out}: exists and is not a folder")
    if out.is_dir() and not p.is_file() and any(out.iterdir()):
        raise CacheError(
            f"{out}: a folder with other files and no {CACHE_INFO}: not a cache; use another --out"
        )
    if p.is_file():
        try:
            old = json.loads(p.read_text())
        except ValueError as err:
            raise CacheError(f"{p}: unreadable ({err}); remove it or use another --out") from None
        diffs = [f"{k}: {old.get(k)!r} there vs {v!r} now" for k, v in want.items() if old.get(k) != v]
        if diffs:
            raise CacheError(f"{out}: a cache of other settings ({'; '.join(diffs)}); use another --out")
        info = {**old, "labels": str(labels_root.resolve())}
    else:
        info = {**want, "labels": str(labels_root.resolve()), "renderer": None}
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(p, json.dumps(info, indent=1, sort_keys=True).encode())
    return info


def _todo(store: LabelStore, out: Path) -> tuple[list[tuple[Path, str]], list[str]]:
    """Label chunks whose cache chunk is absent or stale (with their sha256), and those up to date."""
    todo, fresh = [], []
    for label_path in store.chunks:
        sha = file_sha256(label_path)
        cache_path = out / CHUNK_DIR / cache_chunk_name(label_path.name)
        if cache_path.is_file():
            try:
                if read_chunk_header(cache_path)["label_sha256"] == sha:
                    fresh.append(cache_path.name)
                    continue
            except CacheError as err:
                log.warning("%s is unreadable, rendering it again: %s", cache_path, err)
        todo.append((label_path, sha))
    return todo, fresh


def render_cache(
    labels_root: str | Path,
    out: str | Path,
    input_size: int = 128,
    depth_stride: int = 10,
    full_res: bool = False,
    workers: int = 2,
    progress: bool = True,
    from_images: str | Path | None = None,
) -> dict[str, Any]:
    """Render every label chunk not yet in the cache ``out``; returns a summary (figures included).

    ``from_images``: take the start frames from that image dataset (``cosim dataset generate``'s
    format, the one the labels were exported from) instead of rendering them: a conversion.
    """
    labels_root, out = Path(labels_root), Path(out)
    store = LabelStore(labels_root)
    if not store.chunks:
        raise CacheError(f"{labels_root}: the label store has no chunks")
    if input_size < 1 or depth_stride < 1 or workers < 1:
        raise CacheError(
            f"input_size, depth_stride and workers must be >= 1, got {input_size}, {depth_stride}, {workers}"
        )
    info = _write_info(out, labels_root, input_size, depth_stride, full_res)
    todo, fresh = _todo(store, out)
    # every chunk is decoded before any work: a bad label chunk stops the run before it renders
    plan = []
    for label_path, sha in todo:
        records, _ = decode_chunk(label_path)
        plan.append((label_path, sha, records))
    n_samples = sum(len(r) for _, _, r in plan)
    log.info(
        "render cache %s: %d chunk(s) up to date, %d to render (%d samples)",
        out,
        len(fresh),
        len(plan),
        n_samples,
    )
    t0 = time.perf_counter()
    bar = None
    if progress and n_samples:
        from tqdm import tqdm

        bar = tqdm(total=n_samples, unit="sample", desc="render", dynamic_ncols=True)
    written, cpu_s, bytes_written, renderer = [], 0.0, 0, info.get("renderer")
    parts: dict[int, dict[int, tuple[dict[str, np.ndarray], tuple[int, int]]]] = {
        c: {} for c in range(len(plan))
    }
    try:
        src = None if from_images is None else Path(from_images)
        for c, (rendered, gl, cpu) in _rendered_batches(
            plan, input_size, depth_stride, full_res, workers, src
        ):
            cpu_s, renderer = cpu_s + cpu, gl
            for sid, arrays, hw in rendered:
                parts[c][sid] = (arrays, hw)
            if bar is not None:
                bar.update(len(rendered))
            label_path, sha, records = plan[c]
            if len(parts[c]) == len(records):
                path = _write_chunk(
                    out, label_path, sha, records, parts.pop(c), input_size, depth_stride, full_res
                )
                written.append(path.name)
                bytes_written += path.stat().st_size
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - t0
    if renderer and renderer != info.get("renderer"):
        if info.get("renderer") not in (None, renderer):
            log.warning("cache %s: chunks rendered on %s, now on %s", out, info["renderer"], renderer)
        _write_info_renderer(out, renderer)
    rendered_n = sum(len(r) for _, _, r in plan)
    return {
        "out": str(out),
        "written": written,
        "unchanged": fresh,
        "samples_rendered": rendered_n,
        "wall_s": round(wall, 2),
        "cpu_s_per_sample": round(cpu_s / rendered_n, 4) if rendered_n else None,
        "bytes_per_sample": round(bytes_written / rendered_n) if rendered_n else None,
        "renderer": renderer,
    }


def _write_chunk(
    out: Path,
    label_path: Path,
    sha: str,
    records: list,
    parts: dict[int, tuple[dict[str, np.ndarray], tuple[int, int]]],
    input_size: int,
    depth_stride: int,
    full_res: bool,
) -> Path:
    ids = [r.sample_id for r in records]
    sizes = {parts[i][1] for i in ids}
    if len(sizes) != 1:
        raise CacheError(f"{label_path.name}: start frames of different sizes {sorted(sizes)} in one chunk")
    names = list(parts[ids[0]][0])
    arrays = {n: np.stack([parts[i][0][n] for i in ids]) for n in names}
    header = {
        "format": FORMAT,
        "version": VERSION,
        "ids": ids,
        "splits": [r.split for r in records],
        "image_hw": list(sizes.pop()),
        "input_size": None if full_res else input_size,
        "depth_stride": None if full_res else depth_stride,
        "full_res": full_res,
        "label_chunk": label_path.name,
        "label_sha256": sha,
    }
    return write_chunk(out, cache_chunk_name(label_path.name), header, arrays)


def _write_info_renderer(out: Path, renderer: str) -> None:
    p = out / CACHE_INFO
    info = json.loads(p.read_text())
    info["renderer"] = renderer
    atomic_write_bytes(p, json.dumps(info, indent=1, sort_keys=True).encode())
