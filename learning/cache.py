"""The render cache: a label store's start frames at the resolution the model reads.

A label store (:mod:`learning.labels`) holds every sample but its images; ``cosim dataset render``
renders each start frame again from its recipe and keeps, per sample, only what the network
reads of it:

- ``rgb`` (S, S, 3) uint8: the frame resized to the model's ``input_size`` S by the model's own
  bilinear rule (:meth:`policies.dvdp.layers.ImagePreprocessor.resize`), rounded to the nearest
  level (at most half a level from the float the model computes from the full frame);
- ``depth`` (h, w) uint16: the depth pixels of the back-projection's sub-sampling Omega
  (:func:`policies.dvdp.layers.omega_sample`, stride s), exactly the values the model reads;
- ``depth_mirror`` (h, w) uint16: Omega of the horizontally flipped depth (mirror augmentation
  and mirror averaging: Omega of a flipped frame is not the flip of Omega);

with the full frame's size ``image_hw``, which K belongs to. At S = 128, s = 10 a 640 x 480 frame
keeps 61 KB of its 1.5 MB. ``--full-res`` keeps the full frames instead (any model size reads
them, at 1.5 MB a sample).

A cache is a folder::

    ROOT/
      cache.json                 format, labels folder, input_size, depth_stride, full_res, renderer
      chunks/ids-<first>-<last>.npz   one per label chunk, uncompressed, header member __header__

Each chunk's header names the label chunk it was rendered from and that file's sha256, so a cache
never pairs images with other labels: a label chunk that changed makes its cache chunk stale
(``cosim dataset render`` renders it again; reading refuses it). Reading is bounded: only stored
(uncompressed) members are read, each checked against the shape the header promises.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from learning.data import SHARD_DIR, DockingDataset, atomic_write_bytes, batch_item, load_index, resample_path
from learning.labels import LABEL_DIR, LabelError, Labels, LabelStore
from policies.dvdp.layers import ImagePreprocessor, omega_sample

FORMAT = "scout-dock-render-cache"
VERSION = 1
CACHE_INFO = "cache.json"
CHUNK_DIR = "chunks"
#: a 500-sample chunk at 128 / stride 10 is 31 MB; at full resolution 768 MB
MAX_CHUNK_BYTES = 2 * 2**30


class CacheError(ValueError):
    """A render cache is missing, stale or malformed (names the file and what is wrong)."""


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def cache_chunk_name(label_chunk: str) -> str:
    """``ids-000000-000499.npz.xz`` -> ``ids-000000-000499.npz``."""
    return label_chunk.removesuffix(".xz")


# --------------------------------------------------------------------------------------------
# What a sample keeps
# --------------------------------------------------------------------------------------------


def model_view(
    rgb: np.ndarray, depth: np.ndarray, input_size: int, depth_stride: int
) -> dict[str, np.ndarray]:
    """The cached arrays of one full frame: rgb (S,S,3) uint8, depth and depth_mirror (h,w) uint16."""
    x = ImagePreprocessor(input_size).resize(torch.from_numpy(np.ascontiguousarray(rgb))[None])[0]
    small = torch.round(x).clamp_(0, 255).to(torch.uint8).numpy()
    return {
        "rgb": np.ascontiguousarray(small),
        "depth": np.ascontiguousarray(omega_sample(depth, depth_stride)),
        "depth_mirror": np.ascontiguousarray(omega_sample(depth[:, ::-1], depth_stride)),
    }


def encode_chunk(header: dict[str, Any], arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    head = np.frombuffer(json.dumps(header, sort_keys=True).encode(), dtype=np.uint8)
    np.savez(buf, __header__=head, **arrays)
    return buf.getvalue()


def write_chunk(root: str | Path, name: str, header: dict[str, Any], arrays: dict[str, np.ndarray]) -> Path:
    path = Path(root) / CHUNK_DIR / name
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write_bytes(path, encode_chunk(header, arrays))


def _expected_shapes(header: dict[str, Any]) -> dict[str, tuple[tuple[int, ...], str]]:
    n = len(header["ids"])
    H, W = (int(v) for v in header["image_hw"])
    if header["full_res"]:
        return {"rgb": ((n, H, W, 3), "|u1"), "depth": ((n, H, W), "<u2")}
    S, s = int(header["input_size"]), int(header["depth_stride"])
    h, w = len(range(s // 2, H, s)), len(range(s // 2, W, s))
    return {
        "rgb": ((n, S, S, 3), "|u1"),
        "depth": ((n, h, w), "<u2"),
        "depth_mirror": ((n, h, w), "<u2"),
    }


def read_chunk_header(path: str | Path) -> dict[str, Any]:
    """The header of a cache chunk (cheap: no image is read)."""
    return _open_chunk(Path(path))[1]


def _open_chunk(path: Path) -> tuple[zipfile.ZipFile, dict[str, Any]]:
    if not path.is_file():
        raise CacheError(f"{path}: not a file")
    size = path.stat().st_size
    if size > MAX_CHUNK_BYTES:
        raise CacheError(f"{path}: {size} bytes, larger than a cache chunk can be ({MAX_CHUNK_BYTES})")
    try:
        zf = zipfile.ZipFile(path)
        for info in zf.infolist():
            if info.compress_type != zipfile.ZIP_STORED:
                raise CacheError(f"{path}: member {info.filename} is compressed; cache chunks store members")
        with zf.open("__header__.npy") as f:
            head = np.lib.format.read_array(f, allow_pickle=False)
        header = json.loads(bytes(head).decode())
        for k in ("format", "ids", "image_hw", "input_size", "depth_stride", "full_res", "label_sha256"):
            if k not in header:
                raise CacheError(f"{path}: header lacks '{k}'")
        if header["format"] != FORMAT:
            raise CacheError(f"{path}: format {header['format']!r}, not {FORMAT!r}")
    except CacheError:
        raise
    except (OSError, KeyError, ValueError, zipfile.BadZipFile, EOFError, UnicodeDecodeError) as err:
        raise CacheError(f"{path}: not a readable cache chunk ({type(err).__name__}: {err})") from None
    return zf, header


def read_chunk(path: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Header and arrays of a cache chunk, each array checked against the header's shape."""
    path = Path(path)
    zf, header = _open_chunk(path)
    arrays: dict[str, np.ndarray] = {}
    try:
        with zf:
            for name, (shape, dtype) in _expected_shapes(header).items():
                with zf.open(f"{name}.npy") as f:
                    version = np.lib.format.read_magic(f)
                    read_header = (
                        np.lib.format.read_array_header_1_0
                        if version == (1, 0)
                        else np.lib.format.read_array_header_2_0
                    )
                    got_shape, _, got_dtype = read_header(f)
                    if tuple(got_shape) != shape or got_dtype.str != dtype:
                        raise CacheError(
                            f"{path}: member {name} is {got_dtype.str} {tuple(got_shape)}, "
                            f"the header promises {dtype} {shape}"
                        )
                    data = f.read(int(np.prod(shape)) * got_dtype.itemsize)
                arrays[name] = np.frombuffer(data, dtype=got_dtype).reshape(shape)
    except CacheError:
        raise
    except (OSError, KeyError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise CacheError(f"{path}: unreadable member ({type(err).__name__}: {err})") from None
    return header, arrays


# --------------------------------------------------------------------------------------------
# Reading a cache
# --------------------------------------------------------------------------------------------


def read_cache_info(root: str | Path) -> dict[str, Any]:
    p = Path(root) / CACHE_INFO
    try:
        info = json.loads(p.read_text())
    except FileNotFoundError:
        raise CacheError(f"{root}: no {CACHE_INFO}: not a render cache (cosim dataset render)") from None
    except (OSError, ValueError) as err:
        raise CacheError(f"{p}: unreadable ({err})") from None
    if not isinstance(info, dict) or info.get("format") != FORMAT:
        raise CacheError(f"{p}: not a {FORMAT} file")
    return info


def is_cache(root: str | Path) -> bool:
    return (Path(root) / CACHE_INFO).is_file()


class RenderCache:
    """The images of a render cache by sample id, checked against the labels they were made from."""

    def __init__(self, root: str | Path, labels_root: str | Path | None = None):
        self.root = Path(root)
        self.info = read_cache_info(self.root)
        self.labels_root = Path(labels_root or self.info["labels"])
        self.labels = LabelStore(self.labels_root)
        self._where: dict[int, Path] = {}
        self._chunks: dict[Path, tuple[dict[str, Any], dict[str, np.ndarray], dict[int, int]]] = {}
        stale, absent = [], []
        for label_path in self.labels.chunks:
            path = self.root / CHUNK_DIR / cache_chunk_name(label_path.name)
            if not path.is_file():
                absent.append(path.name)
                continue
            header = read_chunk_header(path)
            if header["label_sha256"] != file_sha256(label_path):
                stale.append(path.name)
                continue
            for sid in header["ids"]:
                self._where[int(sid)] = path
        if stale:
            raise CacheError(
                f"{self.root}: chunks {stale} were rendered from other labels than {self.labels_root}'s; "
                f"render them again: cosim dataset render {self.labels_root} --out {self.root}"
            )
        self.absent = absent

    @property
    def full_res(self) -> bool:
        return bool(self.info["full_res"])

    def ids(self) -> list[int]:
        return sorted(self._where)

    def _chunk(self, sample_id: int) -> tuple[dict[str, np.ndarray], int, tuple[int, int]]:
        try:
            path = self._where[int(sample_id)]
        except KeyError:
            raise CacheError(
                f"{self.root}: sample {sample_id} is not rendered (chunks not rendered yet: "
                f"{self.absent or 'none'}); run cosim dataset render {self.labels_root} --out {self.root}"
            ) from None
        if path not in self._chunks:
            header, arrays = read_chunk(path)
            self._chunks[path] = (header, arrays, {int(s): k for k, s in enumerate(header["ids"])})
        header, arrays, pos = self._chunks[path]
        H, W = header["image_hw"]
        return arrays, pos[int(sample_id)], (int(H), int(W))

    def images(self, sample_id: int) -> dict[str, np.ndarray]:
        """``rgb``, ``depth`` (and ``depth_mirror`` unless full resolution), ``image_hw`` (2,)."""
        arrays, k, hw = self._chunk(sample_id)
        out = {name: a[k] for name, a in arrays.items()}
        out["image_hw"] = np.asarray(hw, dtype=np.int64)
        return out


def _files_state(folder: Path) -> tuple[tuple[str, int, int], ...]:
    """Name, size and modification time of every file in ``folder`` (none when it is absent)."""
    if not folder.is_dir():
        return ()
    return tuple(sorted((p.name, (st := p.stat()).st_size, st.st_mtime_ns) for p in folder.iterdir()))


_OPEN_CACHES: dict[tuple, RenderCache] = {}


def open_render_cache(root: str | Path, labels_root: str | Path | None = None) -> RenderCache:
    """One :class:`RenderCache` per cache, labels and state of their files, in this process.

    Training opens a cache four times (train and validation ids, two datasets) and evaluation
    once a row: each :class:`RenderCache` decodes the whole label store (about 4 s for 10,000
    samples) and holds the chunks it read. Sharing one decodes once and holds each chunk once.
    A file written since (a re-rendered chunk, a new label chunk) changes the key: a fresh one.
    """
    root = Path(root).resolve()
    labels = Path(labels_root or read_cache_info(root)["labels"]).resolve()
    key = (
        root,
        labels,
        _files_state(root),
        _files_state(root / CHUNK_DIR),
        _files_state(labels / LABEL_DIR),
    )
    cache = _OPEN_CACHES.get(key)
    if cache is None:
        for old in [k for k in _OPEN_CACHES if k[:2] == (root, labels)]:
            del _OPEN_CACHES[old]  # an older state of the same cache: never read again
        cache = _OPEN_CACHES[key] = RenderCache(root, labels)
    return cache


class CachedDockingDataset(Dataset):
    """:class:`learning.data.DockingDataset`'s batch fields from a render cache and its labels.

    A reduced cache (not ``--full-res``) adds ``depth_mirror`` and ``image_hw`` (the batch keys
    the model and :func:`policies.mirror.mirror_batch` read); its ``rgb`` is at the cache's
    ``input_size`` and its ``depth`` is Omega of its ``depth_stride``, so a model of another size
    or stride is refused here, with the command that renders a cache it can read.
    """

    def __init__(
        self,
        root: str | Path,
        split: str | None = "train",
        ids: Sequence[int] | None = None,
        num_points: int | None = None,
        labels_root: str | Path | None = None,
    ) -> None:
        self.root = Path(root)
        self.cache = open_render_cache(self.root, labels_root)
        self.labels = self.cache.labels
        have = set(self.cache.ids())
        if ids is None:
            ids = [i for i in self.labels.ids(split) if i in have]
        self.ids = [int(i) for i in ids]
        missing = [i for i in self.ids if i not in have]
        if missing:
            raise CacheError(
                f"{self.root}: {len(missing)} requested samples are not rendered (first {missing[:5]}); "
                f"run cosim dataset render {self.cache.labels_root} --out {self.root}"
            )
        self.split, self.num_points = split, num_points
        if not self.ids:
            raise ValueError(f"render cache {self.root}: no rendered samples in split {split!r}")

    def check_model(self, input_size: int, depth_stride: int) -> None:
        """A reduced cache fits one model size and stride; say which, and how to get another."""
        info = self.cache.info
        if info["full_res"]:
            return
        if (info["input_size"], info["depth_stride"]) != (input_size, depth_stride):
            raise CacheError(
                f"{self.root}: cached at input_size {info['input_size']}, depth_stride "
                f"{info['depth_stride']}; the model reads {input_size} and {depth_stride}: render a "
                f"cache for it (cosim dataset render {self.cache.labels_root} --out DIR --input-size "
                f"{input_size} --depth-stride {depth_stride}, or --full-res)"
            )

    def __len__(self) -> int:
        return len(self.ids)

    def label(self, i: int) -> Labels:
        return self.labels[self.ids[i]]

    def label_fields(self, sample_id: int) -> dict[str, Any]:
        r = self.labels[sample_id]
        return {
            "obstacle_map": r.obstacle_map,
            "map_resolution_m": r.map_resolution_m,
            "map_origin_xy": r.map_origin_xy,
            "meta": r.meta,
        }

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        sid = self.ids[i]
        r = self.labels[sid]
        img = self.cache.images(sid)
        path_xy, path_yaw = r.path_xy, r.path_yaw
        if self.num_points is not None and self.num_points != len(path_xy):
            path_xy, path_yaw = resample_path(r.traj_xy, r.traj_yaw, self.num_points)
        item = batch_item(sid, r, np.array(img["rgb"]), np.array(img["depth"]), path_xy, path_yaw)
        if "depth_mirror" in img:
            item["depth_mirror"] = torch.from_numpy(np.array(img["depth_mirror"]))
            item["image_hw"] = torch.from_numpy(img["image_hw"])
        return item


# --------------------------------------------------------------------------------------------
# Either source
# --------------------------------------------------------------------------------------------


def _not_a_label_store(root: str | Path) -> None:
    if LabelStore.is_store(root) and not (Path(root) / SHARD_DIR).is_dir():
        raise LabelError(
            f"{root} is a label store, which holds no images: render it first "
            f"(cosim dataset render {root} --out CACHE) and pass the cache"
        )


def split_ids(root: str | Path, split: str) -> list[int]:
    """Ids of ``split`` in an image dataset or in a render cache (rendered ones only)."""
    _not_a_label_store(root)
    if is_cache(root):
        cache = open_render_cache(root)
        have = set(cache.ids())
        return [i for i in cache.labels.ids(split) if i in have]
    return load_index(root).ids(split)


def splits_present(root: str | Path) -> list[str]:
    _not_a_label_store(root)
    if is_cache(root):
        return sorted({r.split for r in open_render_cache(root).labels})
    return sorted({e["split"] for e in load_index(root).entries})


def open_dataset(
    root: str | Path,
    split: str | None = "train",
    ids: Sequence[int] | None = None,
    num_points: int | None = None,
) -> DockingDataset | CachedDockingDataset:
    """A render cache (``cache.json``) or an image dataset (``cosim dataset generate``)."""
    _not_a_label_store(root)
    if is_cache(root):
        return CachedDockingDataset(root, split, ids, num_points)
    return DockingDataset(root, split, ids, num_points)
