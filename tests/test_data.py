"""Dataset storage: bit-exact round trip, atomic shards, index rebuild, kill -9 resume, resampling."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from learning import data as D

ROOT = Path(__file__).resolve().parents[1]
SEED = 11


def assert_same(a: D.Sample, b: D.Sample) -> None:
    for f in ("rgb", "depth", "K", "D", "T_base_camera", "traj_xy", "traj_yaw", "path_xy", "path_yaw"):
        x, y = getattr(a, f), getattr(b, f)
        assert x.dtype == y.dtype and np.array_equal(x, y), f
    for f in ("obstacle_map", "map_origin_xy"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    for f in ("depth_scale", "traj_rate_hz", "map_resolution_m"):
        assert getattr(a, f) == getattr(b, f), f
    assert a.meta == b.meta


def shard_ids(root: Path) -> list[int]:
    ids = []
    for p in sorted((root / D.SHARD_DIR).glob("shard-*.npz")):
        ids += [e["id"] for e in D.read_manifest(p)["samples"]]
    return ids


def test_round_trip_bit_exact(tmp_path):
    samples = {i: D.synthetic_sample(SEED, i) for i in range(5)}
    with D.ShardWriter(tmp_path, chunk_size=2) as w:
        for i, s in samples.items():
            w.add(i, s, D.split_of(i, 5))
    assert len(w.written) == 3  # 2 + 2 + 1
    reader = D.DatasetReader(tmp_path)
    for i, s in samples.items():
        assert_same(reader.sample(i), s)
    assert reader.index.ids("train") == [0, 1, 2, 3] and reader.index.ids("eval") == [4]
    # depth really uses its full 16-bit range losslessly
    s = samples[0]
    s.depth[0, 0], s.depth[0, 1] = 65535, 1
    D.ShardWriter(tmp_path / "b").add(0, s, "train")  # buffered only: nothing written
    assert D.complete_sample_ids(tmp_path / "b") == set()
    with D.ShardWriter(tmp_path / "b") as w:
        w.add(0, s, "train")
    assert np.array_equal(D.DatasetReader(tmp_path / "b").sample(0).depth, s.depth)
    # a recording without occupancy information keeps its empty map
    s.obstacle_map = np.zeros((0, 0), np.uint8)
    with D.ShardWriter(tmp_path / "c") as w:
        w.add(0, s, "train")
    assert D.DatasetReader(tmp_path / "c").sample(0).obstacle_map.shape == (0, 0)


def test_jpeg_colour_is_lossy_but_depth_stays_exact(tmp_path):
    s = D.synthetic_sample(SEED, 0)
    with D.ShardWriter(tmp_path, rgb_codec="jpeg", jpeg_quality=90) as w:
        w.add(0, s, "train")
    back = D.DatasetReader(tmp_path).sample(0)
    assert np.array_equal(back.depth, s.depth)
    err = np.abs(back.rgb.astype(int) - s.rgb.astype(int))
    assert 0 < err.mean() < 8


def test_validation_names_sample_and_field():
    s = D.synthetic_sample(SEED, 1)
    s.depth = s.depth.astype(np.float32)
    with pytest.raises(D.SampleError, match=r"sample 7: field 'depth' must be uint16"):
        s.validate(7)
    s = D.synthetic_sample(SEED, 1)
    s.traj_yaw = s.traj_yaw[:-1]
    with pytest.raises(D.SampleError, match=r"sample 3: field 'traj_yaw'"):
        D.ShardWriter.__new__(D.ShardWriter)  # noqa: B018 - writer not needed for validation
        s.validate(3)
    s = D.synthetic_sample(SEED, 1)
    s.obstacle_map = s.obstacle_map * 255
    with pytest.raises(D.SampleError, match="obstacle_map"):
        s.validate(0)
    s = D.synthetic_sample(SEED, 1)
    s.K = np.zeros((3, 3))
    with pytest.raises(D.SampleError, match="'K'"):
        s.validate(0)


def test_atomic_writes_and_no_overwrite(tmp_path):
    D.write_synthetic_dataset(tmp_path, 6, seed=SEED, chunk_size=4)
    shards = sorted(p.name for p in (tmp_path / D.SHARD_DIR).iterdir())
    assert shards == ["shard-w000-000000.npz", "shard-w000-000001.npz"]  # no temporaries left
    with pytest.raises(FileExistsError):
        D.atomic_write_bytes(tmp_path / D.SHARD_DIR / shards[0], b"x", overwrite=False)
    assert D.read_manifest(tmp_path / D.SHARD_DIR / shards[0])["samples"][0]["id"] == 0
    # a new writer with the same tag continues the numbering instead of replacing a shard
    with D.ShardWriter(tmp_path) as w:
        w.add(6, D.synthetic_sample(SEED, 6), "eval")
    assert w.written[0].name == "shard-w000-000002.npz"
    assert shard_ids(tmp_path) == list(range(7))


def test_index_rebuilt_from_shards(tmp_path):
    D.write_synthetic_dataset(tmp_path, 8, seed=SEED, chunk_size=3)
    idx = D.load_index(tmp_path)
    assert idx.ids() == list(range(8))
    (tmp_path / D.INDEX_FILE).write_text("{garbage")
    assert D.load_index(tmp_path).entries == idx.entries
    (tmp_path / D.INDEX_FILE).unlink()
    assert D.load_index(tmp_path).entries == idx.entries
    # a stale index (shards added behind its back) is detected and rebuilt
    with D.ShardWriter(tmp_path, tag="w001") as w:
        w.add(8, D.synthetic_sample(SEED, 8), "eval")
    assert D.load_index(tmp_path).ids() == list(range(9))
    # a damaged shard is skipped (its samples count as missing), the rest stays readable
    victim = tmp_path / D.SHARD_DIR / "shard-w000-000001.npz"  # ids 3, 4, 5
    victim.write_bytes(victim.read_bytes()[:200])
    idx = D.load_index(tmp_path)
    assert idx.skipped == [victim.name]
    assert D.missing_sample_ids(tmp_path, 9) == [3, 4, 5]
    assert_same(D.DatasetReader(tmp_path).sample(6), D.synthetic_sample(SEED, 6))


CHILD = r"""
import os, stat, sys
sys.path.insert(0, {root!r})
from pathlib import Path
from learning import data as D
root = Path({out!r})
real_fsync = os.fsync
def fsync(fd):
    # block while writing the second shard: its temporary exists, the final name does not
    if stat.S_ISREG(os.fstat(fd).st_mode) and list((root / D.SHARD_DIR).glob("shard-*.npz")):
        print("blocked", flush=True)
        sys.stdin.read()
    real_fsync(fd)
os.fsync = fsync
D.write_synthetic_dataset(root, 12, seed={seed}, chunk_size=4)
print("finished", flush=True)
"""


@pytest.mark.process
def test_kill9_mid_shard_then_resume(tmp_path):
    out = tmp_path / "ds"
    code = CHILD.format(root=str(ROOT), out=str(out), seed=SEED)
    child = subprocess.Popen(
        [sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT
    )
    try:
        line = child.stdout.readline()
        assert line.strip() == "blocked", line
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == -signal.SIGKILL
    parts = [p.name for p in (out / D.SHARD_DIR).iterdir() if p.name.endswith(".part")]
    assert len(parts) == 1  # the half-finished shard exists only under its temporary name
    assert D.complete_sample_ids(out) == {0, 1, 2, 3}
    assert D.missing_sample_ids(out, 12) == list(range(4, 12))
    # rerun the same command: resumes, fills the gap, no duplicates, no leftovers
    D.write_synthetic_dataset(out, 12, seed=SEED, chunk_size=4)
    assert sorted(shard_ids(out)) == list(range(12)) and len(shard_ids(out)) == 12
    assert not [p for p in (out / D.SHARD_DIR).iterdir() if p.name.endswith(".part")]
    reader = D.DatasetReader(out)
    for i in (0, 3, 4, 11):
        assert_same(reader.sample(i), D.synthetic_sample(SEED, i))
    for p in (out / D.SHARD_DIR).glob("*.npz"):
        D.read_manifest(p, verify=True)  # every member passes its CRC


def test_same_seed_same_dataset_whatever_the_writers(tmp_path):
    D.write_synthetic_dataset(tmp_path / "one", 6, seed=SEED, chunk_size=4)
    for k in range(3):  # three "workers", interleaved ids
        D.write_synthetic_dataset(
            tmp_path / "three", 6, seed=SEED, chunk_size=1, tag=f"w{k:03d}", ids=range(k, 6, 3)
        )
    a, b = D.DatasetReader(tmp_path / "one"), D.DatasetReader(tmp_path / "three")
    assert a.index.ids() == b.index.ids() == list(range(6))
    for i in range(6):
        assert_same(a.sample(i), b.sample(i))
    assert not np.array_equal(D.synthetic_sample(SEED, 0).rgb, D.synthetic_sample(SEED + 1, 0).rgb)


def test_split_counts_match_the_paper():
    train = sum(D.split_of(i, 10_000) == "train" for i in range(10_000))
    assert train == 8000
    real = sum(D.split_of(i, 1200, 1000 / 1200) == "train" for i in range(1200))
    assert real == 1000


def test_resample_keeps_in_place_rotations():
    """Rotate +90 deg in place, drive 1 m along +y, rotate back to 0: 10 Hz samples."""
    rot = np.linspace(0, math.pi / 2, 11)
    xy = [np.zeros((11, 2)), np.stack([np.zeros(11), np.linspace(0, 1, 11)], 1), np.tile([0.0, 1.0], (11, 1))]
    yaw = [rot, np.full(11, math.pi / 2), rot[::-1]]
    txy, tyaw = np.concatenate(xy), np.concatenate(yaw)
    pxy, pyaw = D.resample_path(txy, tyaw, 32, turn_length_m=0.3)
    assert pxy.shape == (32, 2) and pyaw.shape == (32,) and pxy.dtype == np.float32
    # total length S = 1 + 2 * 0.3 * pi/2; point k at S (k+1)/32; the first rotation ends at 0.3 pi/2
    S = 1 + 0.3 * math.pi
    n_first = sum(S * (k + 1) / 32 <= 0.3 * math.pi / 2 for k in range(32))
    in_place = np.all(pxy[:n_first] == 0, axis=1)
    assert n_first == 7 and in_place.all()
    np.testing.assert_allclose(pyaw[:n_first], [S * (k + 1) / 32 / 0.3 for k in range(n_first)], atol=1e-5)
    on_end = np.all(np.abs(pxy - [0, 1]) < 1e-6, axis=1)
    assert on_end.sum() >= 7 and np.ptp(pyaw[on_end]) > 1.2  # final rotation sampled too
    assert np.allclose(pxy[-1], [0, 1]) and abs(pyaw[-1]) < 1e-6
    # pure arc-length resampling would drop both rotations
    axy, ayaw = D.resample_path(txy, tyaw, 32, turn_length_m=0.0)
    assert not np.any(np.all(axy == 0, axis=1))
    assert np.all(np.abs(ayaw[:-1] - math.pi / 2) < 1e-6)


def test_resample_edge_cases():
    xy, yaw = D.resample_path(np.zeros((5, 2)), np.full(5, 0.5), 4)
    assert np.array_equal(xy, np.zeros((4, 2))) and np.allclose(yaw, 0.5)
    # a pure rotation through the +-pi seam interpolates across it, not back through 0
    xy, yaw = D.resample_path(np.zeros((3, 2)), np.array([3.0, math.pi, -3.0]), 4)
    assert np.all(np.abs(yaw) > 2.9)
    with pytest.raises(ValueError, match="traj_yaw"):
        D.resample_path(np.zeros((3, 2)), np.zeros(2), 4)


def test_dataset_and_loader(tmp_path):
    D.write_synthetic_dataset(tmp_path, 10, seed=SEED, chunk_size=4, width=64, height=48)
    ds = D.DockingDataset(tmp_path, "train")
    assert len(ds) == 8
    b = next(iter(D.make_loader(ds, batch_size=4, seed=1)))
    assert b["rgb"].shape == (4, 48, 64, 3) and b["rgb"].dtype == torch.uint8
    assert b["depth"].shape == (4, 48, 64) and b["depth"].dtype == torch.uint16
    assert b["K"].shape == (4, 3, 3) and b["T_base_camera"].shape == (4, 4, 4)
    assert b["path_xy"].shape == (4, 32, 2) and b["path_yaw"].shape == (4, 32)
    assert b["depth_scale"].shape == (4,)
    s = ds.sample(0)
    assert torch.equal(ds[0]["depth"], torch.from_numpy(s.depth))
    # order: a pure function of (seed, epoch); resuming at sample k yields the same suffix
    order = [int(x) for bb in D.make_loader(ds, 2, seed=1, epoch=3) for x in bb["sample_id"]]
    again = [int(x) for bb in D.make_loader(ds, 2, seed=1, epoch=3, start_sample=4) for x in bb["sample_id"]]
    other = [int(x) for bb in D.make_loader(ds, 2, seed=1, epoch=4) for x in bb["sample_id"]]
    assert sorted(order) == ds.ids and again == order[4:] and other != order
    # another Q is re-derived from the recorded trajectory
    ds16 = D.DockingDataset(tmp_path, "eval", num_points=16)
    item = ds16[0]
    ref = D.resample_path(ds16.sample(0).traj_xy, ds16.sample(0).traj_yaw, 16)
    assert item["path_xy"].shape == (16, 2) and np.array_equal(item["path_xy"].numpy(), ref[0])
    with pytest.raises(ValueError, match="no samples in split 'val'"):
        D.DockingDataset(tmp_path, "val")


def test_synthetic_paths_are_feasible_expert_paths():
    from learning import metrics as M

    for i in range(10):
        s = D.synthetic_sample(SEED, i)
        r = M.sample_metrics(
            s.path_xy, s.path_yaw, s.path_xy, s.path_yaw, s.obstacle_map, s.map_resolution_m, s.map_origin_xy
        )
        assert r["collision_free"] and r["plausible"], (i, r)
        # the image shows the dock: its red/blue face pixels exist
        red = (s.rgb[..., 0] > 180) & (s.rgb[..., 2] < 90)
        assert red.sum() > 0, i
        # traj[0] is the start pose; the path ends on the final recorded pose
        assert np.array_equal(s.traj_xy[0], [0, 0]) and np.allclose(s.path_xy[-1], s.traj_xy[-1])
    json.dumps(s.meta)


# ---- damaged and hostile datasets: a ShardError (a ValueError) naming shard and sample ------


def _small_dataset(root: Path, n: int = 4) -> Path:
    D.write_synthetic_dataset(root, n, seed=SEED, chunk_size=n, width=32, height=24)
    return root / D.SHARD_DIR / "shard-w000-000000.npz"


def _rewrite_member(shard: Path, member: str, value: np.ndarray | None) -> None:
    """Replace (or with None drop) one member of a shard, keeping the others byte for byte."""
    with np.load(shard, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    if value is None:
        del arrays[member]
    else:
        arrays[member] = value
    np.savez(shard, **arrays)


def _json_member(obj) -> np.ndarray:
    return np.frombuffer(json.dumps(obj).encode(), dtype=np.uint8)


def test_shard_errors_are_value_errors_so_the_commands_exit_2():
    assert issubclass(D.ShardError, ValueError)


def test_a_member_failing_its_crc_names_shard_and_sample(tmp_path):
    shard = _small_dataset(tmp_path)
    import zipfile

    with zipfile.ZipFile(shard) as zf:
        info = zf.getinfo("s000000002.K.npy")
    raw = bytearray(shard.read_bytes())
    # local header: 30 bytes + name + extra field, then the stored (uncompressed) data
    name_len, extra_len = (
        int.from_bytes(raw[info.header_offset + 26 : info.header_offset + 28], "little"),
        int.from_bytes(raw[info.header_offset + 28 : info.header_offset + 30], "little"),
    )
    data_at = info.header_offset + 30 + name_len + extra_len
    raw[data_at + info.file_size - 1] ^= 0xFF  # last byte of K's float data
    shard.write_bytes(bytes(raw))
    reader = D.DatasetReader(tmp_path)
    assert_same(reader.sample(1), D.synthetic_sample(SEED, 1, width=32, height=24))
    with pytest.raises(D.ShardError, match=rf"{shard.name}: sample 2 is unreadable: .*CRC"):
        reader.sample(2)


@pytest.mark.parametrize(
    ("member", "value", "expect"),
    [
        ("K", np.full((3, 3), np.nan), "field 'K' contains NaN"),
        ("K", np.eye(4), "field 'K' must have shape 3x3, got 4x4"),
        ("traj_xy", np.zeros((5, 3), np.float32), "field 'traj_xy' must have shape Nx2"),
        (
            "scalars",
            _json_member({"depth_scale": 1000.0, "traj_rate_hz": 10.0}),
            "scalars lack map_resolution_m",
        ),
        ("scalars", _json_member([1, 2]), "scalars are not a JSON object"),
        (
            "scalars",
            _json_member({"depth_scale": "x", "traj_rate_hz": 1, "map_resolution_m": 1}),
            "'depth_scale'",
        ),
        ("meta", np.frombuffer(b"[" * 100_000, np.uint8), "unreadable"),
        ("path_yaw", None, "unreadable"),
    ],
)
def test_malformed_sample_fields_name_shard_sample_and_field(tmp_path, member, value, expect):
    shard = _small_dataset(tmp_path)
    _rewrite_member(shard, f"s000000001.{member}", value)
    with pytest.raises(D.ShardError) as info:
        D.DatasetReader(tmp_path).sample(1)
    assert str(info.value).startswith(f"{shard}: sample 1") and expect in str(info.value), str(info.value)


def test_partial_reads_refuse_non_finite_values_and_missing_scalars(tmp_path):
    shard = _small_dataset(tmp_path)
    _rewrite_member(shard, "s000000001.map_origin_xy", np.array([np.nan, 0.0]))
    _rewrite_member(shard, "s000000002.scalars", _json_member({"depth_scale": 1000.0}))
    reader = D.DatasetReader(tmp_path)
    with pytest.raises(D.ShardError, match="sample 1: field 'map_origin_xy' contains NaN"):
        reader.fields(1, ["map_origin_xy"])
    with pytest.raises(D.ShardError, match="sample 2: scalars lack"):
        reader.fields(2, ["map_resolution_m"])


@pytest.mark.parametrize(
    "doc_change",
    [
        lambda doc: [1, 2, 3],
        lambda doc: {**doc, "samples": {"0": "x"}},
        lambda doc: {**doc, "samples": [{**doc["samples"][0], "id": "0"}]},
        lambda doc: {**doc, "samples": [{k: v for k, v in doc["samples"][0].items() if k != "split"}]},
        lambda doc: {**doc, "samples": [{**e, "shard": "../../outside.npz"} for e in doc["samples"]]},
        lambda doc: {**doc, "samples": [{**e, "shard": "/etc/passwd"} for e in doc["samples"]]},
        lambda doc: {**doc, "samples": doc["samples"] * 2},
    ],
)
def test_a_malformed_or_escaping_index_is_rebuilt_from_the_shards(tmp_path, doc_change):
    _small_dataset(tmp_path)
    good = D.load_index(tmp_path).entries
    doc = json.loads((tmp_path / D.INDEX_FILE).read_text())
    (tmp_path / D.INDEX_FILE).write_text(json.dumps(doc_change(doc)))
    idx = D.load_index(tmp_path)
    assert idx.entries == good
    assert all(e["shard"] == "shard-w000-000000.npz" for e in idx.entries)
    assert D.DatasetReader(tmp_path).sample(0).rgb.shape == (24, 32, 3)


def test_a_hand_made_index_cannot_point_a_reader_outside_the_dataset(tmp_path):
    _small_dataset(tmp_path)
    outside = tmp_path.parent / "outside.npz"
    idx = D.load_index(tmp_path)
    evil = D.DatasetIndex(
        tmp_path, [{**e, "shard": f"../../{outside.name}"} for e in idx.entries], idx.shards
    )
    with pytest.raises(D.ShardError, match="not a shard file"):
        D.DatasetReader(tmp_path, evil).sample(0)


def test_malformed_manifests_are_skipped_with_their_name(tmp_path):
    shard = _small_dataset(tmp_path)
    for manifest in ([1], {"format": D.FORMAT_NAME, "version": 1, "samples": [{"id": -1}]}):
        _rewrite_member(shard, "__manifest__", _json_member(manifest))
        with pytest.raises(D.ShardError, match=shard.name):
            D.read_manifest(shard)
        assert D.build_index(tmp_path, write=False).skipped == [shard.name]


def test_temporary_files_are_created_exclusively_never_through_a_symlink(tmp_path, monkeypatch):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    target = tmp_path / "out.json"
    tokens = iter(["aaaaaaaa", "bbbbbbbb"])
    monkeypatch.setattr(D.secrets, "token_hex", lambda n: next(tokens))
    # a planted symlink on the first temporary name the writer will pick
    (tmp_path / f".out.json.{os.getpid()}.aaaaaaaa{D._TMP_SUFFIX}").symlink_to(victim)
    D.atomic_write_bytes(target, b"new")
    assert victim.read_text() == "precious" and target.read_bytes() == b"new"
    monkeypatch.setattr(D.secrets, "token_hex", lambda n: "aaaaaaaa")  # every name taken
    with pytest.raises(FileExistsError, match="no free temporary name"):
        D.atomic_write_bytes(target, b"newer")
    assert victim.read_text() == "precious" and target.read_bytes() == b"new"


def test_eval_command_exits_2_on_a_corrupt_shard(tmp_path, monkeypatch, capsys):
    import test_train as TT

    from learning import evaluate as E
    from learning import train as T

    TT.install_standin(monkeypatch.setattr)
    _small_dataset(tmp_path / "ds", n=5)  # ids 0-3 train, 4 eval
    shard = tmp_path / "ds" / D.SHARD_DIR / "shard-w000-000000.npz"
    _rewrite_member(shard, "s000000004.K", np.full((3, 3), np.nan))
    import policies.dvdp as dvdp_mod

    cfg = dvdp_mod.get_config(TT.STANDIN)
    ckpt = T.save_checkpoint(tmp_path / "m.safetensors", dvdp_mod.build_model(cfg), cfg)
    rc = E.main(["--data", str(tmp_path / "ds"), "--ckpt", str(ckpt), "--no-progress", "--plots", "0"])
    assert rc == 2
    assert f"{shard}: sample 4: field 'K' contains NaN" in capsys.readouterr().err
