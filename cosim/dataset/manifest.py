"""``cosim dataset manifest``: what a generated dataset is, small enough to commit beside the code.

The dataset itself stays out of git (gigabytes); its manifest goes in: the generator's arguments
and seed (``dataset.json``), counts per split and scene, the expert's failures by reason, the
disk footprint, the generation runs as they happened (``runs.jsonl``: start / end of each run,
resumes included), and a content hash that does not depend on how the samples were spread over
shards: ``sha256`` over the ids in order, each with the sha256 of its stored members (name and
bytes, sorted by name). Two datasets with the same hash hold the same samples byte for byte,
whatever the worker count or the interruptions that made them.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import time
import zipfile
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from learning.data import SHARD_DIR, build_index, read_dataset_info

log = logging.getLogger(__name__)


def _meta(raw: bytes) -> dict[str, Any]:
    """A sample's ``meta`` member (a .npy of UTF-8 JSON bytes)."""
    return json.loads(bytes(np.lib.format.read_array(io.BytesIO(raw))).decode())


def sample_digests(root: Path, progress: bool = False) -> tuple[dict[int, str], dict[int, dict[str, Any]]]:
    """sha256 of each sample's stored members (``s<id>.<field>`` name + bytes, sorted by name), and
    each sample's metadata (read on the way: the manifest's failure counts come from it)."""
    from tqdm import tqdm

    digests: dict[int, str] = {}
    metas: dict[int, dict[str, Any]] = {}
    shards = sorted((root / SHARD_DIR).glob("shard-*.npz"))
    for path in tqdm(shards, desc="hashing shards", unit="shard", disable=not progress):
        with zipfile.ZipFile(path) as zf:
            members: dict[int, list[str]] = {}
            for name in zf.namelist():
                if name.startswith("s") and name[1:10].isdigit() and name[10] == ".":
                    members.setdefault(int(name[1:10]), []).append(name)
            for sid, names in members.items():
                h = hashlib.sha256()
                for name in sorted(names):
                    raw = zf.read(name)
                    h.update(name.encode())
                    h.update(raw)
                    if name.endswith(".meta.npy"):
                        metas[sid] = _meta(raw)
                digests[sid] = h.hexdigest()
    return digests, metas


def _runs(root: Path) -> list[dict[str, Any]]:
    path = root / "runs.jsonl"
    if not path.is_file():
        return []
    runs, open_run = [], None
    for line in path.read_text().splitlines():
        ev = json.loads(line)
        if ev.get("event") == "start":
            if open_run is not None:
                runs.append(open_run)
            open_run = {
                "started": ev["time"],
                "present_at_start": ev.get("present"),
                "workers": ev.get("workers"),
                "commit": ev.get("commit"),
            }
        elif ev.get("event") == "paused" and open_run is not None:  # e.g. SIGSTOP while the box did else
            open_run.setdefault("paused", []).append({"from": ev["time"], "to": ev.get("resumed")})
        elif ev.get("event") == "end" and open_run is not None:
            open_run.update(ended=ev["time"], generated=ev.get("generated"), wall_s=ev.get("wall_s"))
            runs.append(open_run)
            open_run = None
    if open_run is not None:  # killed (or still running): no end event; its last shard bounds it
        newest = max((p.stat().st_mtime for p in (root / SHARD_DIR).glob("shard-*.npz")), default=None)
        open_run["ended"] = None
        open_run["last_shard_written"] = (
            time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(newest)) if newest else None
        )
        runs.append(open_run)
    return runs


def dataset_manifest(root: str | Path, name: str | None = None, progress: bool = False) -> dict[str, Any]:
    """The manifest of the dataset in ``root`` (see the module docstring)."""
    root = Path(root)
    index = build_index(root, write=False)
    info = read_dataset_info(root) or {}
    expected = int(info.get("samples", len(index)))
    digests, metas = sample_digests(root, progress)
    failures = Counter(str(r["failure"]) for m in metas.values() for r in m.get("rejected_attempts", []))
    attempts = len(metas) + sum(failures.values())
    h = hashlib.sha256()
    for sid in sorted(digests):
        h.update(f"{sid}:{digests[sid]}\n".encode())
    shard_bytes = sum(p.stat().st_size for p in (root / SHARD_DIR).glob("shard-*.npz"))
    present = len(index)
    return {
        "name": name or root.name,
        "generator": {
            k: info.get(k) for k in ("generator", "samples", "seed", "train_fraction", "scenes", "settings")
        },
        "complete": present == expected,
        "samples_expected": expected,
        "samples_present": present,
        "per_split": dict(sorted(Counter(e["split"] for e in index.entries).items())),
        "per_scene": dict(sorted(Counter(e["scene"] for e in index.entries).items())),
        "expert_attempts": attempts,
        "expert_failures_by_reason": dict(sorted(failures.items())),
        "expert_success_rate": round(len(metas) / attempts, 4) if attempts else None,
        "mean_duration_s": round(sum(m["duration_s"] for m in metas.values()) / len(metas), 3)
        if metas
        else None,
        "bytes_total": shard_bytes,
        "bytes_per_sample": round(shard_bytes / present) if present else None,
        "shards": len(index.shards),
        "content_sha256": h.hexdigest(),
        "runs": _runs(root),
        "written": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def write_manifest(root: str | Path, out: str | Path, name: str | None = None, progress: bool = True) -> dict:
    manifest = dataset_manifest(root, name, progress)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest
