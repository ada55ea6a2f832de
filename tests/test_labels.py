"""The label store: a dataset without its images, exact, chunked, bounded when read."""

from __future__ import annotations

import hashlib
import io
import json
import lzma
import os
from pathlib import Path

import numpy as np
import pytest

from learning import labels as lab
from learning.data import DatasetReader, write_synthetic_dataset

N = 12
SYNTH = dict(width=64, height=48)
LABEL_FIELDS = ("K", "D", "T_base_camera", "traj_xy", "traj_yaw", "path_xy", "path_yaw", "obstacle_map",
                "map_origin_xy")  # fmt: skip


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("images")
    write_synthetic_dataset(root, N, seed=3, train_fraction=0.75, chunk_size=5, **SYNTH)
    return root


def test_float_packing_is_exact_for_every_bit_pattern():
    rng = np.random.default_rng(0)
    special = np.array([0.0, -0.0, np.inf, -np.inf, 1e-45, -1e-45, 3.4e38], np.float32)
    nan_payloads = np.array([0x7FC00001, 0xFFC12345, 0x7F800001], np.uint32).view(np.float32)
    random_bits = rng.integers(0, 2**32, 1000, dtype=np.uint64).astype(np.uint32).view(np.float32)
    a = np.concatenate([special, nan_payloads, random_bits]).reshape(-1, 1)
    back = lab.unpack_floats(lab.pack_floats(a), a.shape)
    assert back.dtype == np.float32 and back.shape == a.shape
    assert back.view(np.uint32).tobytes() == a.view(np.uint32).tobytes()
    with pytest.raises(ValueError, match="packed bytes"):
        lab.unpack_floats(lab.pack_floats(a)[:-1], a.shape)


def test_export_round_trips_every_label_field_and_the_meta(data, tmp_path):
    rep = lab.export_labels(data, tmp_path, range(0, N), chunk=4)
    assert rep["written"] == [lab.chunk_name(0, 3), lab.chunk_name(4, 7), lab.chunk_name(8, 11)]
    store = lab.LabelStore(tmp_path)
    reader = DatasetReader(data)
    assert store.ids() == list(range(N))
    assert store.ids("eval") == reader.index.ids("eval") and store.ids("eval")
    for sid in range(N):
        want, got = reader.sample(sid), store[sid]
        for f in LABEL_FIELDS:
            x, y = getattr(want, f), getattr(got, f)
            assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), (
                f"sample {sid}: {f}"
            )
        assert (want.depth_scale, want.traj_rate_hz, want.map_resolution_m) == (
            got.depth_scale, got.traj_rate_hz, got.map_resolution_m,
        )  # fmt: skip
        assert want.meta == got.meta
        full = got.sample(want.rgb, want.depth)  # labels + images = the stored sample
        assert full.path_xy.tobytes() == want.path_xy.tobytes()
    assert json.loads((tmp_path / lab.INFO_FILE).read_text()) == json.loads(
        (data / "dataset.json").read_text()
    )


def test_content_hash_does_not_depend_on_the_chunking_and_sees_one_changed_value(data, tmp_path):
    a = lab.export_labels(data, tmp_path / "a", range(0, N), chunk=4)["content_sha256"]
    b = lab.export_labels(data, tmp_path / "b", range(0, N), chunk=6)["content_sha256"]
    assert a == b
    store = lab.LabelStore(tmp_path / "b")
    recs = [store[i] for i in range(6)]
    recs[2].path_xy = recs[2].path_xy.copy()
    recs[2].path_xy[5, 0] = np.nextafter(recs[2].path_xy[5, 0], np.float32(10))  # one ulp
    lab.write_chunk(tmp_path / "b", recs, 0, 5)
    assert lab.LabelStore(tmp_path / "b").content_sha256() != a


def test_rerun_leaves_unchanged_chunks_alone(data, tmp_path):
    lab.export_labels(data, tmp_path, range(0, N), chunk=4)
    path = tmp_path / lab.LABEL_DIR / lab.chunk_name(0, 3)
    before = path.stat().st_mtime_ns
    rep = lab.export_labels(data, tmp_path, range(0, N), chunk=4)
    assert rep["written"] == [] and len(rep["unchanged"]) == 3
    assert path.stat().st_mtime_ns == before


def test_a_chunk_still_being_generated_is_skipped_and_a_given_up_id_is_recorded(tmp_path):
    root = tmp_path / "images"
    write_synthetic_dataset(root, 8, seed=1, ids=[0, 1, 2, 4, 5, 6, 7], **SYNTH)  # id 3 absent
    rep = lab.export_labels(root, tmp_path / "l", range(0, 8), chunk=4)
    assert rep["written"] == [lab.chunk_name(4, 7)] and len(rep["skipped"]) == 1
    (root / "runs.jsonl").write_text(json.dumps({"event": "end", "gave_up": [3]}) + "\n{partial")
    rep = lab.export_labels(root, tmp_path / "l", range(0, 8), chunk=4)
    assert rep["written"] == [lab.chunk_name(0, 3)]
    store = lab.LabelStore(tmp_path / "l")
    assert store.ids() == [0, 1, 2, 4, 5, 6, 7] and store.missing == [3]


def test_ranges_must_be_whole_chunks(data, tmp_path):
    with pytest.raises(ValueError, match="whole chunks"):
        lab.export_labels(data, tmp_path, range(2, N), chunk=4)
    with pytest.raises(ValueError, match="not a generated dataset"):
        lab.export_labels(tmp_path, tmp_path / "x", range(0, 4), chunk=4)


# ------------------------------------------------------------------------- bad chunks, by class


@pytest.fixture
def chunk(data, tmp_path) -> Path:
    lab.export_labels(data, tmp_path, range(0, 4), chunk=4)
    return tmp_path / lab.LABEL_DIR / lab.chunk_name(0, 3)


def _npz_members(path: Path) -> dict[str, np.ndarray]:
    with np.load(io.BytesIO(lzma.decompress(path.read_bytes()))) as z:
        return {k: z[k] for k in z.files}


def _rewrite(path: Path, members: dict[str, np.ndarray]) -> None:
    buf = io.BytesIO()
    np.savez(buf, **members)
    path.write_bytes(lzma.compress(buf.getvalue()))


def test_truncated_or_foreign_bytes_name_the_file(chunk):
    data = chunk.read_bytes()
    chunk.write_bytes(data[: len(data) // 2])
    with pytest.raises(lab.LabelError, match=f"{chunk.name}.*truncated"):
        lab.decode_chunk(chunk)
    chunk.write_bytes(b"PK\x03\x04 not xz at all")
    with pytest.raises(lab.LabelError, match=f"{chunk.name}.*not an xz stream"):
        lab.decode_chunk(chunk)


def test_size_bounds_hold_before_parsing(chunk, monkeypatch):
    monkeypatch.setattr(lab, "MAX_CHUNK_BYTES", chunk.stat().st_size - 1)
    with pytest.raises(lab.LabelError, match="more than a label chunk may be"):
        lab.decode_chunk(chunk)
    monkeypatch.setattr(lab, "MAX_CHUNK_BYTES", 64 * 2**20)
    # an xz bomb: 1 GB of zeros is a few hundred KB stored; the reader stops at the bound
    monkeypatch.setattr(lab, "MAX_CHUNK_DECOMPRESSED", 2**20)
    chunk.write_bytes(lzma.compress(bytes(4 * 2**20)))
    with pytest.raises(lab.LabelError, match="unpacks to more than"):
        lab.decode_chunk(chunk)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_a_fifo_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / lab.chunk_name(0, 3)
    os.mkfifo(fifo)
    with pytest.raises(lab.LabelError, match="not a regular file"):
        lab.decode_chunk(fifo)
    with pytest.raises(lab.LabelError, match="no such file"):
        lab.decode_chunk(tmp_path / "absent.npz.xz")


@pytest.mark.parametrize(
    "field, corrupt",
    [
        ("K", lambda m: m["K"][:-1]),  # one camera model short
        ("offsets", lambda m: m["traj_offsets"] + 1),  # offsets past the trajectory array
        ("traj", lambda m: m["traj"][:-4]),  # float planes of the wrong size
        ("meta", lambda m: np.frombuffer(b"{not json", np.uint8)),
        (
            "__header__",
            lambda m: np.frombuffer(json.dumps({"format": "other", "version": 1}).encode(), np.uint8),
        ),
    ],
)
def test_inconsistent_members_name_the_field(chunk, field, corrupt):
    members = _npz_members(chunk)
    key = {"offsets": "traj_offsets"}.get(field, field)
    members[key] = corrupt(members)
    _rewrite(chunk, members)
    with pytest.raises(lab.LabelError, match=f"{chunk.name}: {field}"):
        lab.decode_chunk(chunk)


def test_a_label_that_fails_sample_validation_is_refused(chunk):
    members = _npz_members(chunk)
    hdr = json.loads(bytes(members["__header__"]).decode())
    traj = lab.unpack_floats(members["traj"], tuple(hdr["traj_shape"])).copy()
    traj[3, 0] = np.nan
    members["traj"] = lab.pack_floats(traj)
    _rewrite(chunk, members)
    with pytest.raises(lab.LabelError, match=f"{chunk.name}: sample 0"):
        lab.decode_chunk(chunk)


def test_a_sample_in_two_chunks_is_refused(data, tmp_path):
    lab.export_labels(data, tmp_path, range(0, 8), chunk=4)
    store = lab.LabelStore(tmp_path)
    lab.write_chunk(tmp_path, [store[5]], 4, 11)  # overlaps ids-4-7
    with pytest.raises(lab.LabelError, match="also in another chunk"):
        len(lab.LabelStore(tmp_path))


def test_cli_exports_and_refuses_a_folder_that_is_no_dataset(data, tmp_path, capsys):
    from cosim.cli import main

    assert (
        main(["dataset", "labels", str(data), "--out", str(tmp_path / "l"), "--chunk", "6", "--no-progress"])
        == 0
    )
    assert "2 chunk(s) written" in capsys.readouterr().out
    assert lab.LabelStore(tmp_path / "l").ids() == list(range(N))
    assert main(["dataset", "labels", str(tmp_path / "nothing"), "--out", str(tmp_path / "m")]) == 2
    assert "not a dataset folder" in capsys.readouterr().err
    assert not (tmp_path / "m").exists()


def test_the_manifest_counts_the_store_and_hashes_each_chunk(data, tmp_path):
    rep = lab.export_labels(data, tmp_path, range(0, N), chunk=4)
    m = json.loads((tmp_path / lab.MANIFEST_FILE).read_text())
    reader = DatasetReader(data)
    assert m["present"] == N and m["content_sha256"] == rep["content_sha256"]
    assert m["by_split"] == {s: len(reader.index.ids(s)) for s in ("eval", "train")}
    assert sum(m["by_scene"].values()) == N
    assert [c["file"] for c in m["chunks"]] == rep["written"]
    for c in m["chunks"]:
        blob = (tmp_path / lab.LABEL_DIR / c["file"]).read_bytes()
        assert c["bytes"] == len(blob) and c["sha256"] == hashlib.sha256(blob).hexdigest()
    assert m["bytes"] == sum(c["bytes"] for c in m["chunks"])


def test_the_last_chunk_of_a_set_may_be_short_and_no_other(data, tmp_path):
    rep = lab.export_labels(data, tmp_path, range(0, N), chunk=5)
    assert rep["written"] == [lab.chunk_name(0, 4), lab.chunk_name(5, 9), lab.chunk_name(10, 11)]
    assert lab.LabelStore(tmp_path).ids() == list(range(N))
    with pytest.raises(ValueError, match="whole chunks of 5 ids"):
        lab.export_labels(data, tmp_path / "b", range(0, 7), chunk=5)
