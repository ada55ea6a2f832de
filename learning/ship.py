"""Shipping a trained checkpoint (``cosim ship``): the release file the policy loads by default.

A training folder holds ``best.safetensors`` in float32 with the optimiser's companions beside it;
what the repository ships is one file: the chosen weights, optionally stored as float16 (half the
bytes; the model is rebuilt in float32 and the weights are widened on load, so inference runs
in float32 exactly as during validation), the model config, the training info of the source
checkpoint and a ``shipped`` record (source file name, its content hash, the storage dtype and
the release's free-form notes). The content hash covers the stored tensors, so a shipped file
that was truncated or edited is refused by ``learning.evaluate.load_checkpoint`` like any other.

float16 keeps about three significant decimal digits: the paths a float16 release plans differ
from its float32 source's by far less than the metrics' thresholds (the shipping test bounds it).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import save as st_save

from learning.data import atomic_write_bytes
from policies.checkpoint import (
    CKPT_FORMAT,
    CKPT_VERSION,
    CONTENT_HASH_KEY,
    CheckpointError,
    checkpoint_file,
    load_checkpoint,
    load_tensors,
    read_checkpoint_meta,
    tensors_sha256,
)

DTYPES = {"float16": torch.float16, "float32": torch.float32}


def ship_checkpoint(
    src: str | Path, dst: str | Path, dtype: str = "float16", notes: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Write ``src`` (a checkpoint file or training folder) as the release file ``dst``.

    The source is loaded and checked first (:func:`load_checkpoint`: config, shapes, finite
    weights, content hash), so a broken run cannot be shipped. Floating-point weights are stored
    as ``dtype``; integer buffers (batch-norm counters) are kept as they are. Returns the
    ``shipped`` record written into the file's metadata, with the file's size added.
    """
    if dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {sorted(DTYPES)}, got {dtype!r}")
    src_file = checkpoint_file(src)
    load_checkpoint(src_file)  # refuses a broken source with a clear error
    meta = read_checkpoint_meta(src_file)
    tensors = load_tensors(src_file)
    stored = {
        k: (v.to(DTYPES[dtype]) if v.is_floating_point() else v).contiguous() for k, v in tensors.items()
    }
    for name, t in stored.items():
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            raise CheckpointError(f"{src_file}: tensor '{name}' overflows {dtype} (largest |w| too big)")
    record = {
        "source": src_file.name,
        "source_content_sha256": meta.get(CONTENT_HASH_KEY) or tensors_sha256(tensors),
        "dtype": dtype,
        "notes": notes or {},
    }
    out_meta = {
        "format": CKPT_FORMAT,
        "version": CKPT_VERSION,
        "config": meta["config"],
        "info": meta.get("info", "{}"),
        "shipped": json.dumps(record, sort_keys=True),
        CONTENT_HASH_KEY: tensors_sha256(stored),
    }
    path = atomic_write_bytes(Path(dst), st_save(stored, metadata=out_meta))
    load_checkpoint(path)  # what was written loads back
    return {**record, "bytes": path.stat().st_size, "content_sha256": out_meta[CONTENT_HASH_KEY]}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="cosim ship",
        description="Write a training run's checkpoint as a single release file (optionally float16).",
    )
    p.add_argument("src", help="checkpoint file or training folder (its best.safetensors is used)")
    p.add_argument("--out", required=True, help="release file to write, e.g. models/dvdp_compact.safetensors")
    p.add_argument("--dtype", default="float16", choices=sorted(DTYPES), help="storage type of the weights")
    p.add_argument(
        "--note", action="append", default=[], metavar="KEY=VALUE", help="free-form note kept in the file"
    )
    p.add_argument("--json", action="store_true", help="print the shipped record as JSON")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    notes = {}
    for item in args.note:
        key, sep, value = item.partition("=")
        if not sep or not key:
            print(f"cosim ship: error: --note {item!r}: expected KEY=VALUE", file=sys.stderr)
            return 2
        notes[key] = value
    from bridge.outputs import OutputError, output_file

    try:
        output_file(args.out)
    except OutputError as err:
        print(f"cosim ship: error: {err}", file=sys.stderr)
        return 2
    try:
        record = ship_checkpoint(args.src, args.out, args.dtype, notes)
    except (FileNotFoundError, CheckpointError, ValueError) as e:
        print(f"cosim ship: error: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(record, sort_keys=True))
    else:
        print(f"{args.out}: {record['bytes'] / 1e6:.1f} MB, {record['dtype']}, from {args.src}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
