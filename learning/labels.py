"""The dataset as recipes plus labels: everything of a sample but its images, small enough for git.

A sample's images are a function of its recipe (``meta.render`` and ``meta.d455``:
:mod:`cosim.dataset.recipes` renders them again), so what is costly to make, the expert's rollout,
is kept here once: the labels (32-pose path, driven trajectory, obstacle map, camera model) and the
meta with the recipe (generator, seed, id, attempt, scene, scene seed, randomisation, start pose,
camera imperfections, the render state of the start frame).

A label store is a folder::

    ROOT/
      dataset.json                      the generator's arguments (as the image dataset's)
      labels/ids-<first>-<last>.npz.xz  one chunk of ids (first..last inclusive, 6 digits)

A chunk is an uncompressed ``.npz`` compressed as one xz (LZMA) stream: one stream over a chunk
sees the repetition across its samples (metas, maps) that per-member zlib would not. Members:

- ``__header__``: JSON ``{"format", "version", "ids", "splits", "missing"}`` (``missing``: ids of the
  chunk's range the generator gave up on);
- ``traj_offsets`` (n+1,) int64 and ``traj``: the (T, 3) float32 x, y, yaw of every sample's
  trajectory, stored component by component (3, T); ``path``: (n, Q, 3) float32 stored as (3, n, Q);
- ``map_shapes`` (n, 2) int64, ``map_offsets`` (n+1,) int64, ``map_bits`` (packed uint8, row-major,
  one ``np.packbits`` per map), ``map_origin_xy`` (n, 2) float64;
- ``K`` (n, 3, 3), ``D`` (n, 5), ``T_base_camera`` (n, 4, 4) float64;
- ``scalars``: JSON list of ``{depth_scale, traj_rate_hz, map_resolution_m}``; ``meta``: JSON list.

The float32 arrays are stored as :func:`pack_floats` gives them (the difference of consecutive
bit patterns, split into byte planes), one component after another: exact, and xz then finds the
structure of a smooth series (a trajectory: 2.3 KB a sample raw, 1.14 KB stored; a whole sample
with its meta and map about 2.1 KB). Reading is bounded: a chunk file larger than
:data:`MAX_CHUNK_BYTES` or decompressing past :data:`MAX_CHUNK_DECOMPRESSED` is refused before
it is parsed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import lzma
import re
from collections import Counter
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from learning.data import Sample, SampleError, atomic_write_bytes

FORMAT = "scout-dock-labels"
VERSION = 2
LABEL_DIR = "labels"
INFO_FILE = "dataset.json"
#: a chunk of 500 samples is about 1.2 MB stored and 10 MB unpacked
MAX_CHUNK_BYTES = 64 * 2**20
MAX_CHUNK_DECOMPRESSED = 512 * 2**20
_CHUNK_RE = re.compile(r"^ids-(\d{6})-(\d{6})\.npz\.xz$")


class LabelError(ValueError):
    """A label chunk is unreadable, too large or inconsistent (names the file and the field)."""


@dataclasses.dataclass
class Labels:
    """One sample without its images: what :class:`learning.data.Sample` holds but ``rgb``/``depth``."""

    sample_id: int
    split: str
    K: np.ndarray
    D: np.ndarray
    depth_scale: float
    T_base_camera: np.ndarray
    traj_xy: np.ndarray
    traj_yaw: np.ndarray
    traj_rate_hz: float
    path_xy: np.ndarray
    path_yaw: np.ndarray
    obstacle_map: np.ndarray
    map_resolution_m: float
    map_origin_xy: np.ndarray
    meta: dict[str, Any]

    @classmethod
    def of(cls, sample_id: int, split: str, s: Sample) -> Labels:
        return cls(
            sample_id, split, s.K, s.D, s.depth_scale, s.T_base_camera, s.traj_xy, s.traj_yaw,
            s.traj_rate_hz, s.path_xy, s.path_yaw, s.obstacle_map, s.map_resolution_m, s.map_origin_xy,
            s.meta,
        )  # fmt: skip

    def sample(self, rgb: np.ndarray, depth: np.ndarray) -> Sample:
        """The full sample with these images (checked as every stored sample is)."""
        fields = {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(Sample)
            if f.name not in ("rgb", "depth")
        }
        return Sample(rgb=rgb, depth=depth, **fields).validate(self.sample_id)

    def digest(self) -> str:
        """sha256 over every field in a fixed order (the store's content hash is over these)."""
        h = hashlib.sha256()
        h.update(f"{self.sample_id}:{self.split}\n".encode())
        for name in ("K", "D", "T_base_camera", "traj_xy", "traj_yaw", "path_xy", "path_yaw", "obstacle_map",
                     "map_origin_xy"):  # fmt: skip
            a = np.ascontiguousarray(getattr(self, name))
            h.update(f"{name}:{a.dtype.str}:{a.shape}\n".encode())
            h.update(a.tobytes())
        scalars = [self.depth_scale, self.traj_rate_hz, self.map_resolution_m]
        h.update(json.dumps(scalars).encode())
        h.update(json.dumps(self.meta, sort_keys=True).encode())
        return h.hexdigest()


# --------------------------------------------------------------------------------------------
# Exact float packing
# --------------------------------------------------------------------------------------------


def pack_floats(a: np.ndarray) -> np.ndarray:
    """float32 array -> uint8 byte planes of the running difference of its bit patterns (exact)."""
    bits = np.ascontiguousarray(a, dtype=np.float32).reshape(-1).view(np.uint32)
    delta = np.diff(bits, prepend=np.uint32(0))  # wraps modulo 2**32: invertible by cumsum
    return np.ascontiguousarray(delta.view(np.uint8).reshape(-1, 4).T).reshape(-1)


def unpack_floats(planes: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Inverse of :func:`pack_floats`."""
    n = int(np.prod(shape))
    if planes.dtype != np.uint8 or planes.size != 4 * n:
        raise ValueError(f"expected {4 * n} packed bytes for shape {shape}, got {planes.size} {planes.dtype}")
    delta = np.ascontiguousarray(planes.reshape(4, n).T).view(np.uint32).reshape(-1)
    return np.cumsum(delta, dtype=np.uint32).view(np.float32).reshape(shape)


# --------------------------------------------------------------------------------------------
# Chunks
# --------------------------------------------------------------------------------------------


def chunk_name(first: int, last: int) -> str:
    return f"ids-{first:06d}-{last:06d}.npz.xz"


def encode_chunk(records: list[Labels], missing: Iterable[int] = ()) -> bytes:
    """The xz-compressed chunk of these labels (ids ascending)."""
    records = sorted(records, key=lambda r: r.sample_id)
    if not records:
        raise ValueError("encode_chunk: no labels")
    Q = {len(r.path_xy) for r in records}
    if len(Q) != 1:
        raise ValueError(f"encode_chunk: paths of different lengths {sorted(Q)}")
    traj = np.concatenate([np.c_[r.traj_xy, r.traj_yaw] for r in records]).astype(np.float32)
    path = np.stack([np.c_[r.path_xy, r.path_yaw] for r in records]).astype(np.float32)
    bits = [np.packbits(np.ascontiguousarray(r.obstacle_map, dtype=np.uint8).reshape(-1)) for r in records]
    header = {
        "format": FORMAT,
        "version": VERSION,
        "ids": [int(r.sample_id) for r in records],
        "splits": [r.split for r in records],
        "missing": sorted(int(i) for i in missing),
        "traj_shape": list(traj.shape),
        "path_shape": list(path.shape),
    }
    arrays = {
        "__header__": _json(header),
        "traj_offsets": np.cumsum([0] + [len(r.traj_xy) for r in records]).astype(np.int64),
        # one component after another (all x, all y, all yaw): the running difference then steps
        # along a smooth series, not across x -> y -> yaw of one pose (2.3 KB -> 1.14 KB a sample)
        "traj": pack_floats(traj.T),
        "path": pack_floats(path.transpose(2, 0, 1)),
        "map_shapes": np.array([r.obstacle_map.shape for r in records], dtype=np.int64).reshape(-1, 2),
        "map_offsets": np.cumsum([0] + [len(b) for b in bits]).astype(np.int64),
        "map_bits": np.concatenate(bits) if bits else np.zeros(0, np.uint8),
        "map_origin_xy": np.stack([np.asarray(r.map_origin_xy, np.float64) for r in records]),
        "K": np.stack([np.asarray(r.K, np.float64) for r in records]),
        "D": np.stack([np.asarray(r.D, np.float64) for r in records]),
        "T_base_camera": np.stack([np.asarray(r.T_base_camera, np.float64) for r in records]),
        "scalars": _json(
            [
                {
                    "depth_scale": r.depth_scale,
                    "traj_rate_hz": r.traj_rate_hz,
                    "map_resolution_m": r.map_resolution_m,
                }
                for r in records
            ]
        ),
        "meta": _json([r.meta for r in records]),
    }
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return lzma.compress(buf.getvalue(), preset=9)


def _json(obj: Any) -> np.ndarray:
    return np.frombuffer(json.dumps(obj).encode(), dtype=np.uint8)


def _read_bounded(path: Path) -> bytes:
    if not path.is_file():  # a FIFO or a device would block or never end
        raise LabelError(f"{path}: not a regular file" if path.exists() else f"{path}: no such file")
    size = path.stat().st_size
    if size > MAX_CHUNK_BYTES:
        raise LabelError(f"{path}: {size} bytes, more than a label chunk may be ({MAX_CHUNK_BYTES})")
    dec = lzma.LZMADecompressor()
    try:
        raw = dec.decompress(path.read_bytes(), max_length=MAX_CHUNK_DECOMPRESSED)
    except lzma.LZMAError as err:
        raise LabelError(f"{path}: not an xz stream ({err})") from None
    if not dec.eof:
        raise LabelError(
            f"{path}: truncated, or unpacks to more than {MAX_CHUNK_DECOMPRESSED} bytes "
            "(a chunk of 500 unpacks to ~10 MB)"
        )
    return raw


def decode_chunk(path: str | Path) -> tuple[list[Labels], list[int]]:
    """(labels in id order, the ids the generator gave up on) of one chunk file; LabelError if bad."""
    path = Path(path)
    raw = _read_bounded(path)
    field = "__header__"
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            hdr = json.loads(bytes(z["__header__"]).decode())
            if hdr.get("format") != FORMAT or hdr.get("version") != VERSION:
                raise ValueError(
                    f"format {hdr.get('format')!r} v{hdr.get('version')!r}, expected {FORMAT!r} v{VERSION}"
                )
            ids, splits = [int(i) for i in hdr["ids"]], [str(s) for s in hdr["splits"]]
            n = len(ids)
            field = "traj"
            t_rows, t_cols = (int(v) for v in hdr["traj_shape"])
            traj = unpack_floats(z["traj"], (t_cols, t_rows)).T
            field = "path"
            n_p, q_p, c_p = (int(v) for v in hdr["path_shape"])
            path_arr = unpack_floats(z["path"], (c_p, n_p, q_p)).transpose(1, 2, 0)
            field = "map_bits"
            toff, moff, shapes, mbits = z["traj_offsets"], z["map_offsets"], z["map_shapes"], z["map_bits"]
            origin, K, D, T = z["map_origin_xy"], z["K"], z["D"], z["T_base_camera"]
            field = "scalars"
            scalars = json.loads(bytes(z["scalars"]).decode())
            field = "meta"
            metas = json.loads(bytes(z["meta"]).decode())
        field = "counts"
        per_sample = {"splits": splits, "path": path_arr, "map_shapes": shapes, "K": K, "D": D,
                      "T_base_camera": T, "scalars": scalars, "meta": metas,
                      "map_origin_xy": origin}  # fmt: skip
        for name, arr in per_sample.items():
            if len(arr) != n:
                field = name
                raise ValueError(f"{len(arr)} entries for {n} ids")
        if len(toff) != n + 1 or len(moff) != n + 1 or toff[-1] != len(traj) or moff[-1] != len(mbits):
            field = "offsets"
            raise ValueError("offsets do not cover the arrays")
        out = []
        for k, sid in enumerate(ids):
            field = f"sample {sid}"
            hm, wm = (int(v) for v in shapes[k])
            om = np.unpackbits(mbits[moff[k] : moff[k + 1]], count=hm * wm).reshape(hm, wm)
            sc = scalars[k]
            rec = Labels(
                sid, splits[k], K[k], D[k], float(sc["depth_scale"]), T[k],
                traj[toff[k] : toff[k + 1], :2].copy(), traj[toff[k] : toff[k + 1], 2].copy(),
                float(sc["traj_rate_hz"]), path_arr[k, :, :2].copy(), path_arr[k, :, 2].copy(), om,
                float(sc["map_resolution_m"]), origin[k], metas[k],
            )  # fmt: skip
            _check(rec)
            out.append(rec)
        return out, [int(i) for i in hdr.get("missing", [])]
    except LabelError:
        raise
    except (KeyError, ValueError, TypeError, OSError, EOFError) as err:
        raise LabelError(f"{path}: {field}: {err}") from None


def _check(rec: Labels) -> None:
    """The label fields pass Sample.validate (with a 1 x 1 stand-in image)."""
    rec.sample(np.zeros((1, 1, 3), np.uint8), np.zeros((1, 1), np.uint16))


# --------------------------------------------------------------------------------------------
# The store
# --------------------------------------------------------------------------------------------


class LabelStore:
    """Read access to a label store folder (see the module docstring)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        d = self.root / LABEL_DIR
        if not d.is_dir():
            raise LabelError(f"{self.root}: no {LABEL_DIR}/ folder: not a label store")
        self.chunks: list[Path] = []
        for p in sorted(d.iterdir()):
            if _CHUNK_RE.match(p.name):
                self.chunks.append(p)
        self._labels: dict[int, Labels] | None = None
        self.missing: list[int] = []

    @staticmethod
    def is_store(root: str | Path) -> bool:
        return (Path(root) / LABEL_DIR).is_dir()

    def info(self) -> dict[str, Any]:
        p = self.root / INFO_FILE
        return json.loads(p.read_text()) if p.is_file() else {}

    def _load(self) -> dict[int, Labels]:
        if self._labels is None:
            labels: dict[int, Labels] = {}
            for path in self.chunks:
                recs, missing = decode_chunk(path)
                self.missing += missing
                for r in recs:
                    if r.sample_id in labels:
                        raise LabelError(f"{path}: sample {r.sample_id} is also in another chunk")
                    labels[r.sample_id] = r
            self._labels = dict(sorted(labels.items()))
        return self._labels

    def ids(self, split: str | None = None) -> list[int]:
        return [i for i, r in self._load().items() if split is None or r.split == split]

    def __len__(self) -> int:
        return len(self._load())

    def __getitem__(self, sample_id: int) -> Labels:
        try:
            return self._load()[int(sample_id)]
        except KeyError:
            raise KeyError(f"{self.root}: no labels for sample {sample_id}") from None

    def __iter__(self) -> Iterator[Labels]:
        return iter(self._load().values())

    def content_sha256(self) -> str:
        """Over the ids in order, each with :meth:`Labels.digest`: independent of the chunking."""
        h = hashlib.sha256()
        for r in self:
            h.update(f"{r.sample_id}:{r.digest()}\n".encode())
        return h.hexdigest()


def write_chunk(
    root: str | Path, records: list[Labels], first: int, last: int, missing: Iterable[int] = ()
) -> Path:
    """Write (or replace) the chunk of ids ``first..last`` atomically; returns its path."""
    bad = [r.sample_id for r in records if not first <= r.sample_id <= last]
    if bad:
        raise ValueError(f"write_chunk: ids {bad[:5]} lie outside {first}..{last}")
    for r in records:
        try:
            _check(r)
        except SampleError as err:
            raise ValueError(f"write_chunk: {err}") from None
    path = Path(root) / LABEL_DIR / chunk_name(first, last)
    return atomic_write_bytes(path, encode_chunk(records, missing))


# --------------------------------------------------------------------------------------------
# Export from an image dataset
# --------------------------------------------------------------------------------------------

_LABEL_FIELDS = ("K", "D", "depth_scale", "T_base_camera", "traj_xy", "traj_yaw", "traj_rate_hz", "path_xy",
                 "path_yaw", "obstacle_map", "map_resolution_m", "map_origin_xy", "meta")  # fmt: skip


def gave_up_ids(data_root: str | Path) -> set[int]:
    """Ids the generator gave up on (every attempt rejected), from the runs' end records."""
    p = Path(data_root) / "runs.jsonl"
    out: set[int] = set()
    if p.is_file():
        for line in p.read_text().splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue  # a run killed mid-write leaves a partial last line
            if isinstance(rec, dict) and rec.get("event") == "end":
                out.update(int(i) for i in rec.get("gave_up", []))
    return out


def export_labels(
    data_root: str | Path,
    labels_root: str | Path,
    ids: range,
    chunk: int = 500,
    allow_missing: bool = False,
    progress: bool = False,
) -> dict[str, Any]:
    """Write the label chunks of ``ids`` (``chunk`` ids each, aligned to multiples of ``chunk``)
    from an image dataset; no image is decoded.

    A chunk is written when each of its ids is in the dataset or was given up by the generator
    (``runs.jsonl``); with ``allow_missing`` an absent id counts as given up (a run that is known to
    have finished). Chunks still being generated are skipped and reported; chunks already in the
    store with the same content are left as they are. Returns ``{"written", "unchanged", "skipped"}``
    (chunk file names) and the store's ``content_sha256``.
    """
    from tqdm import tqdm

    from learning.data import DatasetReader, load_index, read_dataset_info

    data_root, labels_root = Path(data_root), Path(labels_root)
    if chunk < 1:
        raise ValueError(f"chunk: expected >= 1 ids, got {chunk}")
    info = read_dataset_info(data_root)
    if info is None:
        raise ValueError(f"{data_root}: no dataset.json: not a generated dataset")
    n_set = int(info.get("samples", ids.stop))
    if ids.step != 1 or ids.start % chunk or (ids.stop % chunk and ids.stop != n_set):
        raise ValueError(
            f"ids {ids.start}:{ids.stop}: must be a range of whole chunks of {chunk} ids "
            f"(the last chunk of the {n_set}-sample set may be shorter)"
        )
    if labels_root.exists() and not labels_root.is_dir():
        raise ValueError(f"{labels_root}: exists and is not a folder")
    if labels_root.is_dir() and not LabelStore.is_store(labels_root) and any(labels_root.iterdir()):
        raise ValueError(f"{labels_root}: a folder with other files and no {LABEL_DIR}/: not a label store")
    index = load_index(data_root)
    reader = DatasetReader(data_root, index)
    given_up = gave_up_ids(data_root)
    report: dict[str, Any] = {"written": [], "unchanged": [], "skipped": []}
    (labels_root / LABEL_DIR).mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(labels_root / INFO_FILE, json.dumps(info, indent=2, sort_keys=True).encode())
    starts = range(ids.start, ids.stop, chunk)
    try:
        for first in tqdm(starts, desc="label chunks", unit="chunk", disable=not progress):
            last = min(first + chunk, ids.stop) - 1
            present = [i for i in range(first, last + 1) if i in index]
            absent = [i for i in range(first, last + 1) if i not in index]
            if any(i not in given_up for i in absent) and not allow_missing:
                report["skipped"].append(f"{chunk_name(first, last)} ({len(absent)} ids not generated yet)")
                continue
            if not present:
                report["skipped"].append(f"{chunk_name(first, last)} (no samples)")
                continue
            records = []
            for sid in present:
                f = reader.fields(sid, _LABEL_FIELDS)
                split = index.entry(sid)["split"]
                records.append(Labels(sample_id=sid, split=split, **f))
            data = encode_chunk(records, absent)
            path = labels_root / LABEL_DIR / chunk_name(first, last)
            if path.is_file() and _same_content(path, records, absent):
                report["unchanged"].append(path.name)
                continue
            atomic_write_bytes(path, data)
            report["written"].append(path.name)
    finally:
        reader.close()
    manifest = write_manifest(labels_root)
    report["content_sha256"] = manifest["content_sha256"]
    return report


MANIFEST_FILE = "manifest.json"


def store_manifest(labels_root: str | Path) -> dict[str, Any]:
    """What a label store holds: counts per split and scene, the ids given up, every chunk with
    its sha256 and size, and the content hash (over the samples, independent of the chunking)."""
    store = LabelStore(labels_root)
    recs = list(store)
    info = store.info()
    chunks = []
    for p in store.chunks:
        data = p.read_bytes()
        ids = [int(v) for v in _CHUNK_RE.match(p.name).groups()]  # type: ignore[union-attr]
        chunks.append(
            {"file": p.name, "ids": ids, "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}
        )
    return {
        "format": FORMAT,
        "version": VERSION,
        "generator": info.get("generator"),
        "samples_planned": info.get("samples"),
        "seed": info.get("seed"),
        "present": len(recs),
        "by_split": dict(sorted(Counter(r.split for r in recs).items())),
        "by_scene": dict(sorted(Counter(str(r.meta.get("scene", "?")) for r in recs).items())),
        "gave_up": sorted(store.missing),
        "chunks": chunks,
        "bytes": sum(c["bytes"] for c in chunks),
        "content_sha256": store.content_sha256(),
    }


def write_manifest(labels_root: str | Path) -> dict[str, Any]:
    """:func:`store_manifest` written to ``ROOT/manifest.json`` (atomically)."""
    m = store_manifest(labels_root)
    atomic_write_bytes(Path(labels_root) / MANIFEST_FILE, (json.dumps(m, indent=1) + "\n").encode())
    return m


def _same_content(path: Path, records: list[Labels], missing: list[int]) -> bool:
    try:
        old, old_missing = decode_chunk(path)
    except LabelError:
        return False
    return old_missing == sorted(missing) and [r.digest() for r in old] == [r.digest() for r in records]
