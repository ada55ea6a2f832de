"""Docking dataset: sample validation, path resampling, sharded storage, index and torch Dataset.

The on-disk format is documented in ``docs/dataset_format.md`` (so that a real-robot recording
can be converted into it). In short:

- ``ROOT/shards/shard-<tag>-<seq>.npz``: chunks of samples, each written by one writer
  atomically (temporary file, fsync, hard-link to the final name, directory fsync). A shard
  either exists whole under its final name or not at all, so a crash (even ``kill -9``) never
  leaves a half-written sample visible.
- Colour is stored as lossless PNG by default (``rgb_codec="jpeg"`` is available and recorded
  per sample); depth, the obstacle map are always 16-/8-bit PNG (lossless).
- ``ROOT/index.json`` is a cache derived from the shards (rebuilt when the set of shards
  changes), so it can never be the source of corruption.

This module never imports ``cosim`` or ``mujoco`` (sim-to-real seam).
"""

from __future__ import annotations

import dataclasses
import io
import json
import logging
import math
import os
import re
import secrets
import zipfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from bridge.geometry import wrap_angle
from learning.metrics import path_collision_free

log = logging.getLogger(__name__)

FORMAT_NAME = "scout-dock-dataset"
FORMAT_VERSION = 1
SHARD_DIR = "shards"
INDEX_FILE = "index.json"
INFO_FILE = "dataset.json"
SPLITS = ("train", "eval", "val")
DEFAULT_NUM_POINTS = 32
#: Equivalent arc length per radian of heading change used by :func:`resample_path`.
#: 0.3 m/rad is about half the SCOUT Mini footprint diagonal (0.612 x 0.580 m -> 0.84 m / 2.8),
#: i.e. the distance a footprint corner travels per radian of in-place rotation.
DEFAULT_TURN_LENGTH_M = 0.3

_SHARD_RE = re.compile(r"^shard-(?P<tag>[A-Za-z0-9_]+)-(?P<seq>\d{6})\.npz$")
_TMP_SUFFIX = ".part"
_MANIFEST_KEY = "__manifest__"
_ARRAY_FIELDS = ("K", "D", "T_base_camera", "traj_xy", "traj_yaw", "path_xy", "path_yaw", "map_origin_xy")


class SampleError(ValueError):
    """A sample field is missing or malformed; the message names the sample and the field."""


class ShardError(ValueError):
    """A shard file is unreadable or inconsistent; the message names the file (and the sample).

    A ValueError, as SampleError is: both are bad input, which the train and eval commands
    report with exit status 2.
    """


# --------------------------------------------------------------------------------------------
# Sample
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Sample:
    """One docking start: first RGB-D frame and the expert's trajectory (docs/internals.md)."""

    rgb: np.ndarray  # (H, W, 3) uint8, rgb8
    depth: np.ndarray  # (H, W) uint16 raw; metres = raw / depth_scale; 0 = invalid
    K: np.ndarray  # (3, 3) float64 colour intrinsics (aligned depth uses them too)
    D: np.ndarray  # (5,) float64 plumb_bob
    depth_scale: float  # raw units per metre
    T_base_camera: np.ndarray  # (4, 4) float64 camera optical frame -> base_link
    traj_xy: np.ndarray  # (L, 2) float32 start base_link frame
    traj_yaw: np.ndarray  # (L,) float32
    traj_rate_hz: float
    path_xy: np.ndarray  # (Q, 2) float32
    path_yaw: np.ndarray  # (Q,) float32
    obstacle_map: np.ndarray  # (Hm, Wm) uint8, 1 = occupied
    map_resolution_m: float
    map_origin_xy: np.ndarray  # (2,) start-frame coordinates of cell (0,0)'s corner
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)

    def validate(self, sample_id: int | str = "?") -> Sample:
        """Check every field's dtype, shape and range; raise :class:`SampleError` naming it.

        Returns ``self`` so calls can be chained. Converts exact-kind arrays (e.g. a float64
        ``traj_xy``) to the documented dtypes where that loses nothing meaningful.
        """

        def fail(field: str, what: str) -> SampleError:
            return SampleError(f"sample {sample_id}: field '{field}' {what}")

        def arr(field: str, dtype: Any, shape: tuple[int | None, ...], cast: bool) -> np.ndarray:
            v = getattr(self, field)
            if not isinstance(v, np.ndarray):
                if not cast:
                    raise fail(
                        field, f"must be a numpy array of {np.dtype(dtype).name}, got {type(v).__name__}"
                    )
                v = np.asarray(v)
            if v.ndim != len(shape) or any(
                s is not None and s != d for s, d in zip(shape, v.shape, strict=True)
            ):
                want = "x".join("N" if s is None else str(s) for s in shape)
                raise fail(field, f"must have shape {want}, got {'x'.join(map(str, v.shape)) or 'scalar'}")
            if v.dtype != dtype:
                if not cast:
                    raise fail(field, f"must be {np.dtype(dtype).name}, got {v.dtype.name}")
                if not np.issubdtype(v.dtype, np.number):
                    raise fail(field, f"must be numeric, got {v.dtype.name}")
                v = v.astype(dtype)
            if np.issubdtype(v.dtype, np.floating) and not np.all(np.isfinite(v)):
                raise fail(field, "contains NaN or infinity")
            setattr(self, field, v)
            return v

        rgb = arr("rgb", np.uint8, (None, None, 3), cast=False)
        depth = arr("depth", np.uint16, (None, None), cast=False)
        if depth.shape != rgb.shape[:2]:
            raise fail("depth", f"must be aligned to rgb ({rgb.shape[0]}x{rgb.shape[1]}), got {depth.shape}")
        K = arr("K", np.float64, (3, 3), cast=True)
        if K[0, 0] <= 0 or K[1, 1] <= 0 or abs(K[2, 2] - 1.0) > 1e-9:
            raise fail("K", f"is not a camera matrix (fx, fy > 0, K[2,2] = 1): {K.tolist()}")
        arr("D", np.float64, (5,), cast=True)
        T = arr("T_base_camera", np.float64, (4, 4), cast=True)
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or not np.allclose(T[3], [0, 0, 0, 1]):
            raise fail("T_base_camera", "is not a rigid transform")
        if not (isinstance(self.depth_scale, (int, float, np.number)) and self.depth_scale > 0):
            raise fail("depth_scale", f"must be a positive number, got {self.depth_scale!r}")
        self.depth_scale = float(self.depth_scale)
        txy = arr("traj_xy", np.float32, (None, 2), cast=True)
        tyaw = arr("traj_yaw", np.float32, (None,), cast=True)
        if len(txy) < 1 or len(tyaw) != len(txy):
            raise fail("traj_yaw", f"must have one heading per traj_xy row ({len(txy)}), got {len(tyaw)}")
        if not (isinstance(self.traj_rate_hz, (int, float, np.number)) and self.traj_rate_hz > 0):
            raise fail("traj_rate_hz", f"must be a positive number, got {self.traj_rate_hz!r}")
        self.traj_rate_hz = float(self.traj_rate_hz)
        pxy = arr("path_xy", np.float32, (None, 2), cast=True)
        pyaw = arr("path_yaw", np.float32, (None,), cast=True)
        if len(pxy) < 2 or len(pyaw) != len(pxy):
            raise fail("path_yaw", f"must have Q >= 2 points matching path_xy ({len(pxy)}), got {len(pyaw)}")
        om = arr("obstacle_map", np.uint8, (None, None), cast=False)
        if om.size and om.max() > 1:
            raise fail("obstacle_map", f"must hold 0 (free) or 1 (occupied), found {int(om.max())}")
        if not (isinstance(self.map_resolution_m, (int, float, np.number)) and self.map_resolution_m > 0):
            raise fail("map_resolution_m", f"must be a positive number, got {self.map_resolution_m!r}")
        self.map_resolution_m = float(self.map_resolution_m)
        arr("map_origin_xy", np.float64, (2,), cast=True)
        if not isinstance(self.meta, dict):
            raise fail("meta", f"must be a dict, got {type(self.meta).__name__}")
        try:
            json.dumps(self.meta)
        except (TypeError, ValueError) as e:
            raise fail("meta", f"must be JSON-serialisable: {e}") from None
        return self


# --------------------------------------------------------------------------------------------
# Fixed-length resampling
# --------------------------------------------------------------------------------------------


def resample_path(
    traj_xy: np.ndarray,
    traj_yaw: np.ndarray,
    q: int = DEFAULT_NUM_POINTS,
    turn_length_m: float = DEFAULT_TURN_LENGTH_M,
) -> tuple[np.ndarray, np.ndarray]:
    """Resample a trajectory to ``q`` poses evenly spaced in a combined translation+turn length.

    Why not plain arc length: the VPG expert rotates in place twice (face the virtual point,
    then align with the dock). Arc-length resampling would give those rotations zero points
    and the network would never see them. Here each step's length is
    ``|dp| + turn_length_m * |dyaw|`` so a pure rotation of ``a`` radians gets as many points
    as ``turn_length_m * a`` metres of straight driving.

    The output excludes ``traj[0]`` (the start pose, the identity in the start frame) and ends
    exactly on the trajectory's final pose: point k sits at ``S * (k + 1) / q``. Positions and
    the *unwrapped* heading are interpolated linearly in that parameter, so a resampled point
    always lies on the recorded polyline. A trajectory that never moves yields ``q`` copies of
    its final pose. Returns ``(path_xy (q,2) float32, path_yaw (q,) float32)`` with yaw wrapped
    to (-pi, pi].
    """
    xy = np.asarray(traj_xy, dtype=np.float64)
    yaw = np.asarray(traj_yaw, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) < 1:
        raise ValueError(f"resample_path: traj_xy must be (L>=1, 2), got {xy.shape}")
    if yaw.shape != (len(xy),):
        raise ValueError(f"resample_path: traj_yaw must be ({len(xy)},), got {yaw.shape}")
    if q < 1:
        raise ValueError(f"resample_path: q must be >= 1, got {q}")
    if turn_length_m < 0:
        raise ValueError(f"resample_path: turn_length_m must be >= 0, got {turn_length_m}")
    uyaw = np.unwrap(yaw)
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1) + turn_length_m * np.abs(np.diff(uyaw))
    s = np.concatenate([[0.0], np.cumsum(step)])
    total = s[-1]
    if total <= 1e-12:
        out_xy = np.repeat(xy[-1:], q, axis=0)
        out_yaw = np.full(q, uyaw[-1])
    else:
        # Piecewise-linear interpolation in s. Zero-length steps (possible only for a robot
        # standing still, or with turn_length_m = 0) make runs of equal knots; searching with
        # side="left" takes the run's last knot for the points after it and its first knot for
        # the points before it, so such a change happens exactly where it was recorded.
        t = total * np.arange(1, q + 1) / q
        i1 = np.clip(np.searchsorted(s, t, side="left"), 1, len(s) - 1)
        i0 = i1 - 1
        w = ((t - s[i0]) / np.maximum(s[i1] - s[i0], 1e-12))[:, None]
        out_xy = xy[i0] * (1 - w) + xy[i1] * w
        out_yaw = uyaw[i0] * (1 - w[:, 0]) + uyaw[i1] * w[:, 0]
        out_xy[-1], out_yaw[-1] = xy[-1], uyaw[-1]
    return out_xy.astype(np.float32), wrap_angle(out_yaw).astype(np.float32)


# --------------------------------------------------------------------------------------------
# Encoding
# --------------------------------------------------------------------------------------------


def _png(img: np.ndarray, level: int) -> np.ndarray:
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, level])
    if not ok:
        raise RuntimeError(f"PNG encoding failed for an array of shape {img.shape} dtype {img.dtype}")
    return buf.reshape(-1)


def _decode(buf: np.ndarray, flags: int, what: str, where: str) -> np.ndarray:
    if what == "obstacle_map" and np.size(buf) == 0:
        return np.zeros((0, 0), dtype=np.uint8)
    img = cv2.imdecode(np.asarray(buf, dtype=np.uint8), flags)
    if img is None:
        raise ShardError(f"{where}: cannot decode {what}")
    return img


def encode_sample(sample: Sample, rgb_codec: str = "png", jpeg_quality: int = 95, png_level: int = 3) -> dict:
    """Turn a validated sample into the arrays stored in a shard (see docs/dataset_format.md)."""
    if rgb_codec == "png":
        rgb_buf = _png(cv2.cvtColor(sample.rgb, cv2.COLOR_RGB2BGR), png_level)
    elif rgb_codec == "jpeg":
        ok, rgb_buf = cv2.imencode(
            ".jpg", cv2.cvtColor(sample.rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]
        )
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        rgb_buf = rgb_buf.reshape(-1)
    else:
        raise ValueError(f"rgb_codec must be 'png' (lossless) or 'jpeg', got {rgb_codec!r}")
    scalars = {
        "depth_scale": sample.depth_scale,
        "traj_rate_hz": sample.traj_rate_hz,
        "map_resolution_m": sample.map_resolution_m,
        "rgb_codec": rgb_codec,
        "jpeg_quality": int(jpeg_quality) if rgb_codec == "jpeg" else None,
    }
    out = {
        "rgb": rgb_buf,
        "depth": _png(sample.depth, png_level),
        # an empty map (no occupancy information, e.g. some real recordings) is stored as 0 bytes
        "obstacle_map": _png(sample.obstacle_map, png_level)
        if sample.obstacle_map.size
        else np.zeros(0, np.uint8),
        "scalars": np.frombuffer(json.dumps(scalars).encode(), dtype=np.uint8),
        "meta": np.frombuffer(json.dumps(sample.meta, sort_keys=True).encode(), dtype=np.uint8),
    }
    for f in _ARRAY_FIELDS:
        out[f] = np.ascontiguousarray(getattr(sample, f))
    return out


def _member(sample_id: int, field: str) -> str:
    return f"s{sample_id:09d}.{field}"


_SCALAR_KEYS = ("depth_scale", "traj_rate_hz", "map_resolution_m")


def _read_scalars(get: Any, sample_id: int, where: str) -> dict[str, float]:
    """The sample's scalars member: a JSON object holding every key of _SCALAR_KEYS."""
    scalars = json.loads(bytes(get(_member(sample_id, "scalars"))).decode())
    if not isinstance(scalars, dict):
        raise ShardError(f"{where}: sample {sample_id}: scalars are not a JSON object")
    missing = [k for k in _SCALAR_KEYS if k not in scalars]
    if missing:
        raise ShardError(f"{where}: sample {sample_id}: scalars lack {', '.join(missing)}")
    out = {}
    for k in _SCALAR_KEYS:
        v = scalars[k]
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
            raise ShardError(
                f"{where}: sample {sample_id}: scalar '{k}' must be a positive number, got {v!r}"
            )
        out[k] = float(v)
    return out


def decode_sample(get: Any, sample_id: int, where: str) -> Sample:
    """Rebuild a :class:`Sample` from stored arrays; ``get(name)`` returns one member's array.

    The result is validated like a sample being written, so NaN intrinsics or a wrong shape in
    a shard are a :class:`ShardError` naming the shard, the sample and the field, not a NaN
    loss (or a shape traceback) later in training.
    """
    try:
        scalars = _read_scalars(get, sample_id, where)
        meta = json.loads(bytes(get(_member(sample_id, "meta"))).decode())
        rgb = cv2.cvtColor(
            _decode(get(_member(sample_id, "rgb")), cv2.IMREAD_COLOR, "rgb", where), cv2.COLOR_BGR2RGB
        )
        depth = _decode(get(_member(sample_id, "depth")), cv2.IMREAD_UNCHANGED, "depth", where)
        om = _decode(get(_member(sample_id, "obstacle_map")), cv2.IMREAD_UNCHANGED, "obstacle_map", where)
        arrays = {f: get(_member(sample_id, f)) for f in _ARRAY_FIELDS}
    except ShardError:
        raise
    except (KeyError, ValueError, zipfile.BadZipFile, OSError, EOFError, RecursionError) as e:
        # BadZipFile covers a member failing its CRC check; RecursionError a JSON bomb in meta
        raise ShardError(f"{where}: sample {sample_id} is unreadable: {e}") from e
    if depth.dtype != np.uint16:
        raise ShardError(f"{where}: sample {sample_id} depth decoded as {depth.dtype}, expected uint16")
    sample = Sample(rgb=rgb, depth=depth, obstacle_map=om, meta=meta, **scalars, **arrays)
    try:
        return sample.validate(sample_id)
    except SampleError as e:
        raise ShardError(f"{where}: {e}") from e


# --------------------------------------------------------------------------------------------
# Atomic files
# --------------------------------------------------------------------------------------------


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


_EXCLUSIVE = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)


def _create_temporary(path: Path, attempts: int = 16) -> tuple[Path, int]:
    """A new temporary file beside ``path``, created exclusively: never an existing file or a
    symlink someone placed there (which a plain open would follow and overwrite)."""
    for _ in range(attempts):
        tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}{_TMP_SUFFIX}")
        try:
            return tmp, os.open(tmp, _EXCLUSIVE, 0o666)
        except FileExistsError:
            continue
    raise FileExistsError(f"{path.parent}: no free temporary name for {path.name} in {attempts} tries")


def atomic_write_bytes(path: str | Path, data: bytes, overwrite: bool = True) -> Path:
    """Write ``data`` to ``path`` so that readers see either the old file or the whole new one.

    Temporary file in the same directory, fsync, then rename (``overwrite``) or hard link
    (no overwrite: raises ``FileExistsError`` if ``path`` exists), then fsync the directory.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp, fd = _create_temporary(path)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    try:
        if overwrite:
            os.replace(tmp, path)
        else:
            os.link(tmp, path)
            os.unlink(tmp)
    except BaseException:
        if tmp.exists():
            tmp.unlink()
        raise
    _fsync_dir(path.parent)
    return path


def cleanup_partial(root: str | Path) -> int:
    """Delete temporary files left by killed writers. Call it before starting writers (not while
    other writers run: their in-progress temporaries would be removed). Returns the count."""
    n = 0
    for d in (Path(root), Path(root) / SHARD_DIR):
        if not d.is_dir():
            continue
        for p in d.iterdir():
            if p.name.endswith(_TMP_SUFFIX):
                p.unlink(missing_ok=True)
                n += 1
    if n:
        log.info("removed %d partial file(s) under %s", n, root)
    return n


# --------------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------------


class ShardWriter:
    """Buffers encoded samples and writes them as one atomic shard every ``chunk_size`` samples.

    One writer per worker process, each with its own ``tag`` (letters, digits, ``_``). A crash
    loses at most the samples still buffered; they are simply missing on resume (see
    :func:`missing_sample_ids`) and get regenerated. Closing (or leaving the ``with`` block,
    even through an exception) flushes what is buffered, since every buffered sample is complete.
    """

    def __init__(
        self,
        root: str | Path,
        tag: str = "w000",
        chunk_size: int = 64,
        rgb_codec: str = "png",
        jpeg_quality: int = 95,
        png_level: int = 3,
    ) -> None:
        if not re.fullmatch(r"[A-Za-z0-9_]+", tag):
            raise ValueError(f"ShardWriter: tag must be letters, digits or '_', got {tag!r}")
        if chunk_size < 1:
            raise ValueError(f"ShardWriter: chunk_size must be >= 1, got {chunk_size}")
        if rgb_codec not in ("png", "jpeg"):
            raise ValueError(f"ShardWriter: rgb_codec must be 'png' or 'jpeg', got {rgb_codec!r}")
        self.root = Path(root)
        self.dir = self.root / SHARD_DIR
        self.dir.mkdir(parents=True, exist_ok=True)
        self.tag = tag
        self.chunk_size = chunk_size
        self.codec = (rgb_codec, jpeg_quality, png_level)
        self._buf: dict[str, np.ndarray] = {}
        self._entries: list[dict] = []
        self._ids: set[int] = set()
        seqs = [
            int(m["seq"]) for p in self.dir.iterdir() if (m := _SHARD_RE.match(p.name)) and m["tag"] == tag
        ]
        self._seq = max(seqs, default=-1) + 1
        self.written: list[Path] = []

    def add(self, sample_id: int, sample: Sample, split: str) -> None:
        """Validate, encode and buffer one sample; flushes a shard when the chunk is full."""
        if not isinstance(sample_id, (int, np.integer)) or sample_id < 0:
            raise ValueError(f"ShardWriter.add: sample_id must be a non-negative int, got {sample_id!r}")
        sample_id = int(sample_id)
        if split not in SPLITS:
            raise ValueError(
                f"ShardWriter.add: sample {sample_id}: split must be one of {SPLITS}, got {split!r}"
            )
        if sample_id in self._ids:
            raise ValueError(f"ShardWriter.add: sample {sample_id} is already buffered in this shard")
        sample.validate(sample_id)
        for field, a in encode_sample(sample, *self.codec).items():
            self._buf[_member(sample_id, field)] = a
        self._entries.append(
            {
                "id": sample_id,
                "split": split,
                "scene": str(sample.meta.get("scene", "")),
                "H": int(sample.rgb.shape[0]),
                "W": int(sample.rgb.shape[1]),
                "Q": int(len(sample.path_xy)),
            }
        )
        self._ids.add(sample_id)
        if len(self._entries) >= self.chunk_size:
            self.flush()

    def flush(self) -> Path | None:
        """Write the buffered samples as one shard (atomically); returns its path or None."""
        if not self._entries:
            return None
        manifest = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "tag": self.tag,
            "samples": self._entries,
        }
        arrays = dict(self._buf)
        arrays[_MANIFEST_KEY] = np.frombuffer(json.dumps(manifest).encode(), dtype=np.uint8)
        bio = io.BytesIO()
        np.savez(bio, **arrays)  # members are PNG/JSON bytes already; zip deflate would gain little
        data = bio.getvalue()
        while True:
            path = self.dir / f"shard-{self.tag}-{self._seq:06d}.npz"
            self._seq += 1
            try:
                atomic_write_bytes(path, data, overwrite=False)
                break
            except FileExistsError:
                continue
        log.debug("wrote %s (%d samples, %.1f kB)", path.name, len(self._entries), len(data) / 1e3)
        self.written.append(path)
        self._buf, self._entries, self._ids = {}, [], set()
        return path

    def close(self) -> None:
        self.flush()

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------------------------------
# Index
# --------------------------------------------------------------------------------------------


def read_manifest(path: str | Path, verify: bool = False) -> dict:
    """Read a shard's manifest; with ``verify`` also CRC-check every member. Raises ShardError."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as zf:
            if verify and (bad := zf.testzip()) is not None:
                raise ShardError(f"{path}: member {bad} fails its CRC check")
            with zf.open(_MANIFEST_KEY + ".npy") as f:
                manifest = json.loads(bytes(np.lib.format.read_array(f)).decode())
            names = set(zf.namelist())
    except ShardError:
        raise
    except (zipfile.BadZipFile, KeyError, OSError, ValueError, EOFError) as e:
        raise ShardError(f"{path}: unreadable shard ({e})") from e
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT_NAME:
        got = manifest.get("format") if isinstance(manifest, dict) else type(manifest).__name__
        raise ShardError(f"{path}: not a {FORMAT_NAME} shard (format={got!r})")
    if manifest.get("version") != FORMAT_VERSION:
        raise ShardError(
            f"{path}: format version {manifest.get('version')} but this code reads {FORMAT_VERSION}"
        )
    samples = manifest.get("samples")
    if not isinstance(samples, list):
        raise ShardError(f"{path}: manifest has no list of samples")
    for k, e in enumerate(samples):
        problem = _entry_problem(e)
        if problem is not None:
            raise ShardError(f"{path}: manifest entry {k}: {problem}")
        need = _member(e["id"], "depth") + ".npy"
        if need not in names:
            raise ShardError(f"{path}: manifest lists sample {e['id']} but member {need} is missing")
    return manifest


def _entry_problem(e: Any) -> str | None:
    """What is wrong with one sample entry of a manifest or of index.json, or None."""
    if not isinstance(e, dict):
        return f"expected an object, got {type(e).__name__}"
    sid = e.get("id")
    if isinstance(sid, bool) or not isinstance(sid, int) or sid < 0:
        return f"id must be a non-negative integer, got {sid!r}"
    if e.get("split") not in SPLITS:
        return f"sample {sid}: split must be one of {SPLITS}, got {e.get('split')!r}"
    for k in ("H", "W", "Q"):
        v = e.get(k)
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            return f"sample {sid}: {k} must be a non-negative integer, got {v!r}"
    return None


@dataclasses.dataclass
class DatasetIndex:
    """Sample id -> (shard, split, ...). Built from the shards; ``entries`` sorted by id."""

    root: Path
    entries: list[dict]
    shards: dict[str, int]  # shard file name -> size in bytes (freshness check of the cache)
    skipped: list[str] = dataclasses.field(default_factory=list)

    def __post_init__(self) -> None:
        self._by_id = {e["id"]: e for e in self.entries}

    def ids(self, split: str | None = None) -> list[int]:
        return [e["id"] for e in self.entries if split is None or e["split"] == split]

    def entry(self, sample_id: int) -> dict:
        try:
            return self._by_id[sample_id]
        except KeyError:
            raise KeyError(f"sample {sample_id} is not in the dataset at {self.root}") from None

    def __contains__(self, sample_id: object) -> bool:
        return sample_id in self._by_id

    def __len__(self) -> int:
        return len(self.entries)


def _list_shards(root: Path) -> dict[str, int]:
    d = root / SHARD_DIR
    if not d.is_dir():
        return {}
    return {p.name: p.stat().st_size for p in sorted(d.iterdir()) if _SHARD_RE.match(p.name)}


def build_index(root: str | Path, verify: bool = False, write: bool = True) -> DatasetIndex:
    """Scan every shard and rebuild the index (written atomically to ROOT/index.json).

    Unreadable shards are skipped with a warning (their samples count as missing, so a resumed
    generation regenerates them). A sample id found in several shards (only possible if a
    generator wrote an id twice) is kept once, from the first shard by name, with a warning.
    """
    root = Path(root)
    shards = _list_shards(root)
    entries: dict[int, dict] = {}
    skipped: list[str] = []
    for name in shards:
        try:
            manifest = read_manifest(root / SHARD_DIR / name, verify=verify)
        except ShardError as e:
            log.warning("skipping shard: %s", e)
            skipped.append(name)
            continue
        for e in manifest["samples"]:
            if e["id"] in entries:
                log.warning(
                    "sample %d appears in %s and %s; keeping the first",
                    e["id"],
                    entries[e["id"]]["shard"],
                    name,
                )
                continue
            entries[e["id"]] = {**e, "shard": name}
    index = DatasetIndex(root, [entries[k] for k in sorted(entries)], shards, skipped)
    if write and root.is_dir():
        doc = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "shards": shards, "skipped": skipped}
        doc["samples"] = index.entries
        atomic_write_bytes(root / INDEX_FILE, json.dumps(doc).encode())
    return index


def load_index(root: str | Path) -> DatasetIndex:
    """The index from ROOT/index.json if it matches the shards on disk, else a rebuilt one."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"dataset directory {root} does not exist")
    shards = _list_shards(root)
    try:
        doc = json.loads((root / INDEX_FILE).read_text())
        if isinstance(doc, dict) and doc.get("version") == FORMAT_VERSION and doc.get("shards") == shards:
            problem = _index_problem(doc, shards)
            if problem is None:
                return DatasetIndex(root, doc["samples"], shards, doc.get("skipped", []))
            log.warning("%s: %s; rebuilding it from the shards", root / INDEX_FILE, problem)
    except FileNotFoundError:
        pass
    except (OSError, ValueError, RecursionError) as e:  # the index is a cache: rebuild it
        log.warning("%s: unreadable (%s); rebuilding it from the shards", root / INDEX_FILE, e)
    try:
        return build_index(root, write=True)
    except OSError:  # read-only dataset: keep the index in memory
        return build_index(root, write=False)


def _index_problem(doc: dict, shards: dict[str, int]) -> str | None:
    """What makes a cached index unusable, or None. Every entry must name one of the shard
    files on disk (so no entry can point outside the dataset folder)."""
    samples, skipped = doc.get("samples"), doc.get("skipped", [])
    if not isinstance(samples, list) or not isinstance(skipped, list):
        return "samples/skipped are not lists"
    seen: set[int] = set()
    for k, e in enumerate(samples):
        problem = _entry_problem(e)
        if problem is not None:
            return f"entry {k}: {problem}"
        if e.get("shard") not in shards:
            return f"entry {k}: sample {e['id']} names shard {e.get('shard')!r}, which is not in {SHARD_DIR}/"
        if e["id"] in seen:
            return f"entry {k}: sample {e['id']} listed twice"
        seen.add(e["id"])
    return None


def complete_sample_ids(root: str | Path) -> set[int]:
    """Ids of samples stored in complete, readable shards (the resume primitive)."""
    return set(build_index(root, write=False).ids()) if Path(root).is_dir() else set()


def missing_sample_ids(root: str | Path, n_samples: int) -> list[int]:
    """Ids in ``range(n_samples)`` that a resumed generation still has to produce."""
    have = complete_sample_ids(root)
    return [i for i in range(n_samples) if i not in have]


def split_of(sample_id: int, n_samples: int, train_fraction: float = 0.8) -> str:
    """Deterministic split by id: the first ``round(n * train_fraction)`` ids are 'train'.

    Depends only on (id, n, fraction), never on worker count or order, and gives the paper's
    exact counts (10,000 -> 8,000 / 2,000; 1,200 -> 1,000 / 200 with fraction 5/6).
    """
    if not 0.0 <= train_fraction <= 1.0:
        raise ValueError(f"train_fraction must be in [0, 1], got {train_fraction}")
    return "train" if sample_id < round(n_samples * train_fraction) else "eval"


def write_dataset_info(root: str | Path, info: dict) -> None:
    """Write ROOT/dataset.json (generator arguments etc.) atomically."""
    doc = {"format": FORMAT_NAME, "version": FORMAT_VERSION, **info}
    atomic_write_bytes(Path(root) / INFO_FILE, json.dumps(doc, indent=2, sort_keys=True).encode())


def read_dataset_info(root: str | Path) -> dict | None:
    p = Path(root) / INFO_FILE
    return json.loads(p.read_text()) if p.exists() else None


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------


class DatasetReader:
    """Random access to samples by id. Opens shards lazily, per process (safe across fork)."""

    def __init__(self, root: str | Path, index: DatasetIndex | None = None) -> None:
        self.root = Path(root)
        self.index = index or load_index(self.root)
        self._open: dict[str, Any] = {}
        self._pid = os.getpid()

    def _npz(self, shard: str) -> Any:
        if os.getpid() != self._pid:  # forked DataLoader worker: never share file handles
            self._open, self._pid = {}, os.getpid()
        if shard not in self._open:
            path = self.root / SHARD_DIR / shard
            try:
                self._open[shard] = np.load(path, allow_pickle=False)
            except (OSError, ValueError, zipfile.BadZipFile) as e:
                raise ShardError(f"{path}: cannot open shard ({e})") from e
        return self._open[shard]

    def _getter(self, sample_id: int) -> tuple[Any, str]:
        shard = self.index.entry(sample_id)["shard"]
        if not isinstance(shard, str) or not _SHARD_RE.fullmatch(shard):  # a name, never a path
            raise ShardError(
                f"{self.root}: sample {sample_id}: index names shard {shard!r}, not a shard file"
            )
        npz = self._npz(shard)

        def get(name: str) -> np.ndarray:
            return npz[name]

        return get, str(self.root / SHARD_DIR / shard)

    def sample(self, sample_id: int) -> Sample:
        get, where = self._getter(sample_id)
        return decode_sample(get, sample_id, where)

    def fields(self, sample_id: int, names: Iterable[str]) -> dict[str, Any]:
        """Read only some fields (cheap: e.g. the obstacle map for metrics, no image decode)."""
        get, where = self._getter(sample_id)
        out: dict[str, Any] = {}
        scalars = None
        try:
            for n in names:
                if n in _ARRAY_FIELDS:
                    out[n] = get(_member(sample_id, n))
                    if np.issubdtype(out[n].dtype, np.floating) and not np.isfinite(out[n]).all():
                        raise ShardError(f"{where}: sample {sample_id}: field '{n}' contains NaN or infinity")
                elif n == "obstacle_map":
                    out[n] = _decode(get(_member(sample_id, n)), cv2.IMREAD_UNCHANGED, n, where)
                elif n == "meta":
                    out[n] = json.loads(bytes(get(_member(sample_id, "meta"))).decode())
                elif n in _SCALAR_KEYS:
                    scalars = scalars or _read_scalars(get, sample_id, where)
                    out[n] = scalars[n]
                else:
                    out[n] = getattr(self.sample(sample_id), n)
        except ShardError:
            raise
        except (KeyError, ValueError, zipfile.BadZipFile, OSError, EOFError, RecursionError) as e:
            raise ShardError(f"{where}: sample {sample_id} is unreadable: {e}") from e
        return out

    def close(self) -> None:
        for f in self._open.values():
            f.close()
        self._open = {}


class DockingDataset(Dataset):
    """Torch Dataset over one split, returning the model's batch-dict fields for one sample.

    Fields: ``rgb`` (H,W,3) uint8, ``depth`` (H,W) uint16 raw, ``depth_scale`` () float32,
    ``K`` (3,3) float32, ``T_base_camera`` (4,4) float32, ``dist_coeffs`` (5,) float32 plumb_bob
    (``D``), ``path_xy`` (Q,2) float32 metres,
    ``path_yaw`` (Q,) float32 radians, ``sample_id`` () int64. With ``num_points`` different
    from the stored Q the path is re-derived from the recorded trajectory by
    :func:`resample_path`, so a model with another Q can train on the same files.
    """

    def __init__(
        self,
        root: str | Path,
        split: str | None = "train",
        ids: Sequence[int] | None = None,
        num_points: int | None = None,
    ) -> None:
        self.root = Path(root)
        self.reader = DatasetReader(self.root)
        if ids is None:
            ids = self.reader.index.ids(split)
        else:
            for i in ids:
                self.reader.index.entry(int(i))
        self.ids = [int(i) for i in ids]
        self.split = split
        self.num_points = num_points
        if not self.ids:
            have = sorted({e["split"] for e in self.reader.index.entries})
            raise ValueError(f"dataset {self.root}: no samples in split {split!r} (splits present: {have})")

    def __len__(self) -> int:
        return len(self.ids)

    def sample(self, i: int) -> Sample:
        """The full stored sample at position ``i`` of this dataset."""
        return self.reader.sample(self.ids[i])

    def label_fields(self, sample_id: int) -> dict:
        """What the metrics check a path against (no image decode): obstacle map and meta."""
        return self.reader.fields(sample_id, ["obstacle_map", "map_resolution_m", "map_origin_xy", "meta"])

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        sid = self.ids[i]
        s = self.reader.sample(sid)
        if self.num_points is not None and self.num_points != len(s.path_xy):
            s.path_xy, s.path_yaw = resample_path(s.traj_xy, s.traj_yaw, self.num_points)
        return batch_item(sid, s, s.rgb, s.depth, s.path_xy, s.path_yaw)


def batch_item(
    sample_id: int, cam: Any, rgb: np.ndarray, depth: np.ndarray, path_xy: np.ndarray, path_yaw: np.ndarray
) -> dict[str, torch.Tensor]:
    """One sample's batch fields (see :class:`DockingDataset`); ``cam`` has ``depth_scale``, ``K``,
    ``T_base_camera`` and ``D`` (a :class:`Sample` or its labels)."""
    return {
        "rgb": torch.from_numpy(np.ascontiguousarray(rgb)),
        "depth": torch.from_numpy(np.ascontiguousarray(depth)),
        "depth_scale": torch.tensor(cam.depth_scale, dtype=torch.float32),
        "K": torch.from_numpy(cam.K.astype(np.float32)),
        "T_base_camera": torch.from_numpy(cam.T_base_camera.astype(np.float32)),
        "dist_coeffs": torch.from_numpy(cam.D.astype(np.float32)),
        "path_xy": torch.from_numpy(path_xy.astype(np.float32)),
        "path_yaw": torch.from_numpy(path_yaw.astype(np.float32)),
        "sample_id": torch.tensor(sample_id, dtype=torch.int64),
    }


def collate(items: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Stack per-sample dicts; a size mismatch names the samples and the field."""
    out = {}
    for k in items[0]:
        shapes = {tuple(it[k].shape) for it in items}
        if len(shapes) > 1:
            ids = [int(it["sample_id"]) for it in items]
            raise ValueError(f"cannot batch field '{k}': shapes {sorted(shapes)} differ across samples {ids}")
        out[k] = torch.stack([it[k] for it in items])
    return out


class EpochSampler(Sampler[int]):
    """Seeded permutation per epoch that can start mid-epoch (for exact training resume)."""

    def __init__(self, n: int, seed: int, epoch: int, start: int = 0, shuffle: bool = True) -> None:
        self.n, self.start = n, start
        if shuffle:
            g = torch.Generator().manual_seed(int(seed) * 1_000_003 + int(epoch))
            self.order = torch.randperm(n, generator=g).tolist()
        else:
            self.order = list(range(n))

    def __iter__(self):
        return iter(self.order[self.start :])

    def __len__(self) -> int:
        return max(0, self.n - self.start)


def make_loader(
    dataset: DockingDataset,
    batch_size: int = 16,
    shuffle: bool = True,
    seed: int = 0,
    epoch: int = 0,
    start_sample: int = 0,
    num_workers: int = 0,
    drop_last: bool = False,
) -> DataLoader:
    """DataLoader with a deterministic (seed, epoch) order, optionally skipping ``start_sample``
    samples of that order (resume mid-epoch)."""
    sampler = EpochSampler(len(dataset), seed, epoch, start_sample, shuffle)
    return DataLoader(
        dataset,
        batch_size=batch_size,
        sampler=sampler,
        num_workers=num_workers,
        collate_fn=collate,
        drop_last=drop_last,
        # own generator: the loader's worker base seed must not consume the global torch RNG,
        # or a resumed run (which restores that RNG) would diverge from an uninterrupted one
        generator=torch.Generator().manual_seed(int(seed) * 1_000_003 + int(epoch) + 1),
        persistent_workers=False,
    )


# --------------------------------------------------------------------------------------------
# Synthetic samples (tests and demos)
# --------------------------------------------------------------------------------------------

DOCK_WIDTH_M = 0.5
DOCK_DEPTH_M = 0.25
DOCK_HEIGHT_M = 0.35
#: base_link to the front bumper / charging contacts (half the SCOUT Mini footprint length).
SYNTH_CONTACT_OFFSET_M = 0.306
SYNTH_VIRTUAL_POINT_M = 0.8


def _pose_mat(x: float, y: float, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, x], [s, c, y], [0, 0, 1.0]])


def _ray_box(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Slab test: entry distance (inf when missed) and the entry axis (0,1,2) per ray."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1, t2 = (lo - o) * inv, (hi - o) * inv
    tmin, tmax = np.minimum(t1, t2), np.maximum(t1, t2)
    tmin = np.nan_to_num(tmin, nan=-np.inf)
    tmax = np.nan_to_num(tmax, nan=np.inf)
    tn, tf = tmin.max(axis=1), tmax.min(axis=1)
    hit = (tn <= tf) & (tn > 1e-6)
    return np.where(hit, tn, np.inf), tmin.argmax(axis=1)


def _vpg_trajectory(goal_v: np.ndarray, goal: np.ndarray, rate_hz: float, v: float, w: float):
    """Rotate -> straight -> rotate -> straight, as the paper's VPG, sampled at ``rate_hz``."""
    poses = [np.array([0.0, 0.0, 0.0])]

    def rotate_to(target: float) -> None:
        p = poses[-1]
        d = float(wrap_angle(target - p[2]))
        n = max(1, math.ceil(abs(d) / (w / rate_hz)))
        poses.extend(np.array([p[0], p[1], p[2] + d * k / n]) for k in range(1, n + 1))

    def drive_to(xy: np.ndarray) -> None:
        p = poses[-1]
        dist = float(np.hypot(*(xy - p[:2])))
        n = max(1, math.ceil(dist / (v / rate_hz)))
        poses.extend(np.array([*(p[:2] + (xy - p[:2]) * k / n), p[2]]) for k in range(1, n + 1))

    rotate_to(math.atan2(goal_v[1], goal_v[0]))
    drive_to(goal_v[:2])
    rotate_to(goal[2])
    drive_to(goal[:2])
    arr = np.array(poses)
    return arr[:, :2].astype(np.float32), wrap_angle(arr[:, 2]).astype(np.float32)


def render_synthetic_sample(
    rng: np.random.Generator,
    width: int = 96,
    height: int = 72,
    num_points: int = DEFAULT_NUM_POINTS,
    map_resolution_m: float = 0.05,
    n_clutter: int = 2,
) -> Sample:
    """A simple ray-cast RGB-D scene (floor, back wall, dock, clutter boxes) and its VPG path.

    The image determines the path: the dock's pixel position, apparent size and the colours of
    its two face halves (left red, right blue seen from the front) fix its pose, from which the
    path follows. Start poses follow the scenario convention (distance, bearing, heading
    relative to the dock) with the dock kept in view.
    """
    # Start pose relative to the dock, then the dock pose in the start frame.
    dist = rng.uniform(1.2, 3.2)
    bearing = rng.uniform(-0.7, 0.7)
    heading = rng.uniform(-0.3, 0.3)
    rx, ry = dist * math.cos(bearing), dist * math.sin(bearing)
    ryaw = math.atan2(-ry, -rx) + heading
    T_dock_robot = _pose_mat(rx, ry, ryaw)
    T_robot_dock = np.linalg.inv(T_dock_robot)
    dock_xy = T_robot_dock[:2, 2]
    dock_yaw = math.atan2(T_robot_dock[1, 0], T_robot_dock[0, 0])

    def dock_to_start(x: float, y: float) -> np.ndarray:
        return (T_robot_dock @ np.array([x, y, 1.0]))[:2]

    goal_v = dock_to_start(SYNTH_VIRTUAL_POINT_M, 0.0)
    goal = np.array([*dock_to_start(SYNTH_CONTACT_OFFSET_M, 0.0), float(wrap_angle(dock_yaw + math.pi))])
    rate = 10.0
    traj_xy, traj_yaw = _vpg_trajectory(goal_v, goal, rate, v=0.4, w=1.0)
    path_xy, path_yaw = resample_path(traj_xy, traj_yaw, num_points)

    # Camera: 0.2 m ahead of base_link, 0.35 m up, optical z = base x, x = -base y, y = -base z.
    cam_h = 0.35
    T_bc = np.eye(4)
    T_bc[:3, :3] = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=float)
    T_bc[:3, 3] = [0.2, 0.0, cam_h]
    f = width / (2 * math.tan(math.radians(87.0) / 2))
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    rays_c = np.stack([(u - K[0, 2]) / f, (v - K[1, 2]) / f, np.ones_like(u, dtype=float)], -1).reshape(-1, 3)
    d_base = rays_c @ T_bc[:3, :3].T  # ray directions in base_link, not normalised (z_cam = 1)
    o_base = T_bc[:3, 3]

    wall_x = rng.uniform(4.0, 6.0) + max(0.0, float(dock_xy[0]))
    floor_tex = rng.uniform(90, 150)
    wall_rgb = rng.uniform(120, 220, size=3)
    best = np.full(len(d_base), np.inf)
    color = np.zeros((len(d_base), 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = np.where(d_base[:, 2] < -1e-9, -o_base[2] / d_base[:, 2], np.inf)
        t_wall = np.where(d_base[:, 0] > 1e-9, (wall_x - o_base[0]) / d_base[:, 0], np.inf)
    hit_floor = o_base[None] + np.where(np.isfinite(t_floor), t_floor, 0.0)[:, None] * d_base
    checker = ((np.floor(hit_floor[:, 0] / 0.5) + np.floor(hit_floor[:, 1] / 0.5)) % 2 == 0) * 25.0
    for t, col in (
        (t_floor, np.stack([floor_tex + checker] * 3, -1)),
        (t_wall, np.broadcast_to(wall_rgb, color.shape)),
    ):
        m = t < best
        best[m], color[m] = t[m], col[m]

    # Boxes in the start frame: (centre xy, yaw, half sizes, colour fn). The dock box sits behind its mouth.
    boxes = [
        (
            dock_to_start(-DOCK_DEPTH_M / 2, 0.0),
            dock_yaw,
            (DOCK_DEPTH_M / 2, DOCK_WIDTH_M / 2),
            DOCK_HEIGHT_M,
            "dock",
        )
    ]
    res = map_resolution_m
    origin = np.array([-1.5, -4.0])
    shape = (int(8.0 / res), int(max(6.0, wall_x + 1.0) / res + 1.5 / res))
    cx = origin[0] + (np.arange(shape[1]) + 0.5) * res
    cy = origin[1] + (np.arange(shape[0]) + 0.5) * res
    gx, gy = np.meshgrid(cx, cy)

    def box_mask(c: np.ndarray, yaw: float, half: tuple[float, float]) -> np.ndarray:
        dx, dy = gx - c[0], gy - c[1]
        lx = math.cos(yaw) * dx + math.sin(yaw) * dy
        ly = -math.sin(yaw) * dx + math.cos(yaw) * dy
        return (np.abs(lx) < half[0]) & (np.abs(ly) < half[1])

    occ = (gx >= wall_x).astype(np.uint8)
    occ |= box_mask(*boxes[0][:3]).astype(np.uint8)
    for _ in range(n_clutter):
        for _try in range(10):
            c = np.array([rng.uniform(0.3, wall_x - 0.3), rng.uniform(-2.5, 2.5)])
            half = (float(rng.uniform(0.1, 0.3)), float(rng.uniform(0.1, 0.3)))
            yaw = float(rng.uniform(-math.pi, math.pi))
            m = box_mask(c, yaw, half)
            trial = occ | m.astype(np.uint8)
            if path_collision_free(path_xy, path_yaw, trial, res, origin, margin_m=-0.05):
                occ = trial
                boxes.append((c, yaw, half, float(rng.uniform(0.2, 0.6)), "clutter"))
                break

    for c, yaw, half, h, kind in boxes:
        R = np.array([[math.cos(yaw), math.sin(yaw)], [-math.sin(yaw), math.cos(yaw)]])
        o_l = np.array([*(R @ (o_base[:2] - c)), o_base[2]])
        d_l = np.concatenate([d_base[:, :2] @ R.T, d_base[:, 2:]], axis=1)
        lo, hi = np.array([-half[0], -half[1], 0.0]), np.array([half[0], half[1], h])
        t, axis = _ray_box(o_l[None], d_l, lo, hi)
        m = t < best
        if kind == "dock":
            p = o_l[None] + t[:, None] * d_l
            front = (axis == 0) & (d_l[:, 0] < 0)
            left = p[:, 1] > 0  # dock +y half; seen from the front it is on the viewer's right
            col = np.where(
                front[:, None], np.where(left[:, None], [40.0, 60.0, 220.0], [220.0, 40.0, 40.0]), 90.0
            )
        else:
            col = np.broadcast_to(np.array([60.0, 160.0, 70.0]), color.shape)
        best[m], color[m] = t[m], col[m]

    z = best.reshape(height, width)  # z along the optical axis, since rays have z_cam = 1
    z = z + rng.normal(0.0, 1.0, z.shape) * 0.001 * z**2  # stereo-like noise grows with z^2
    depth_scale = 1000.0
    raw = np.where(np.isfinite(z) & (z < 10.0) & (rng.random(z.shape) > 0.01), np.round(z * depth_scale), 0)
    rgb = np.clip(color.reshape(height, width, 3) + rng.normal(0, 3.0, (height, width, 3)), 0, 255).astype(
        np.uint8
    )
    meta = {
        "scene": "synthetic",
        "start": {
            "distance_m": dist,
            "bearing_deg": math.degrees(bearing),
            "heading_deg": math.degrees(heading),
        },
        "dock_pose_start_frame": [float(dock_xy[0]), float(dock_xy[1]), dock_yaw],
        "success": True,
        "duration_s": (len(traj_xy) - 1) / rate,
        "source": "learning.data.render_synthetic_sample",
    }
    return Sample(
        rgb=rgb,
        depth=raw.astype(np.uint16),
        K=K,
        D=np.zeros(5),
        depth_scale=depth_scale,
        T_base_camera=T_bc,
        traj_xy=traj_xy,
        traj_yaw=traj_yaw,
        traj_rate_hz=rate,
        path_xy=path_xy,
        path_yaw=path_yaw,
        obstacle_map=occ,
        map_resolution_m=res,
        map_origin_xy=origin,
        meta=meta,
    ).validate("synthetic")


def synthetic_sample(seed: int, sample_id: int, **kwargs: Any) -> Sample:
    """Sample ``sample_id`` of the synthetic dataset with ``seed``: a pure function of both."""
    return render_synthetic_sample(np.random.default_rng([int(seed), int(sample_id)]), **kwargs)


def write_synthetic_dataset(
    root: str | Path,
    n: int,
    seed: int = 0,
    train_fraction: float = 0.8,
    chunk_size: int = 16,
    tag: str = "w000",
    ids: Iterable[int] | None = None,
    **render_kwargs: Any,
) -> DatasetIndex:
    """Write (or resume writing) ``n`` synthetic samples; only missing ids are rendered.

    Sample ``i`` depends only on ``(seed, i)``, so any split of the work over writers or
    interruptions gives the same dataset.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    cleanup_partial(root)
    todo = list(ids) if ids is not None else missing_sample_ids(root, n)
    info = {"generator": "synthetic", "samples": n, "seed": seed, "train_fraction": train_fraction}
    write_dataset_info(root, {**info, "render": render_kwargs})
    with ShardWriter(root, tag=tag, chunk_size=chunk_size) as w:
        for i in todo:
            w.add(i, synthetic_sample(seed, i, **render_kwargs), split_of(i, n, train_fraction))
    return build_index(root)
