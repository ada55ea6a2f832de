"""Recipes render the generator's frames again; the render cache gives the model the same inputs.

A small generated dataset (160 x 120 frames, short episodes) is exported to a label store and
rendered into a cache at a tiny model's size. The checks: the recipe reproduces every stored frame
bit for bit; a cached batch back-projects to exactly the full frame's point cloud and its image is
within half a level of the full frame's resize; the mirror of a cached batch is the cache of the
mirrored frame; a cache follows its labels (incremental, stale chunks refused) and bad caches are
named before any work.
"""

from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from dvdp_tiny import TINY, one_torch_thread  # noqa: F401 (autouse fixture)
from test_dataset import SMALL  # the short episodes and small frames of the generator's tests

from cosim.cli import main as cosim_main
from cosim.dataset.generate import generate
from cosim.dataset.recipes import RecipeError, render_start_frame
from cosim.dataset.render_cache import render_cache
from learning import cache as rc
from learning import labels as lab
from learning.data import DatasetReader, DockingDataset, collate
from policies.dvdp import build_model, get_config
from policies.dvdp.layers import IMAGENET_STD
from policies.mirror import mirror_batch

pytestmark = pytest.mark.integration

N = 4
SIZE, STRIDE = TINY["input_size"], TINY["depth_stride"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("images")
    generate(out, N, workers=1, seed=5, scenes=["study", "yard"], split=0.5, progress=False, **SMALL)
    return out


@pytest.fixture(scope="module")
def store(dataset, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("labels")
    lab.export_labels(dataset, root, range(N), chunk=2, progress=False)
    return root


@pytest.fixture(scope="module")
def cache(store, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("cache")
    render_cache(store, root, input_size=SIZE, depth_stride=STRIDE, workers=1, progress=False)
    return root


def _model():
    torch.manual_seed(0)
    return build_model(get_config("dvdp_compact", **TINY)).eval()


def _batches(dataset: Path, cache: Path) -> tuple[dict, dict]:
    ids = list(range(N))
    full = collate([DockingDataset(dataset, None, ids=ids, num_points=TINY["num_points"])[i] for i in ids])
    small = collate(
        [rc.CachedDockingDataset(cache, None, ids=ids, num_points=TINY["num_points"])[i] for i in ids]
    )
    return full, small


def test_recipes_render_the_generators_frames_bit_for_bit(dataset):
    reader = DatasetReader(dataset)
    for sid in reader.index.ids():
        s = reader.sample(sid)
        f = render_start_frame(s.meta, where=f"sample {sid}")
        for name, want in (("rgb", s.rgb), ("depth", s.depth), ("K", s.K)):
            got = f[name]
            assert got.dtype == want.dtype and got.shape == want.shape, f"sample {sid}: {name}"
            assert got.tobytes() == want.tobytes(), f"sample {sid}: {name} differs from the generator's"


def test_a_recipe_without_its_render_state_is_named():
    with pytest.raises(RecipeError, match="sample 7: no render recipe"):
        render_start_frame({"d455": {}}, where="sample 7")
    with pytest.raises(RecipeError, match="sample 7: meta.render is malformed"):
        render_start_frame({"d455": {}, "render": {"episode": {}, "state": {}}}, where="sample 7")


def test_a_cached_batch_gives_the_model_the_full_frames_inputs(dataset, cache):
    full, small = _batches(dataset, cache)
    assert small["rgb"].shape == (N, SIZE, SIZE, 3) and small["depth"].shape[1:] == (15, 20)
    model = _model()
    with torch.no_grad():
        a, b = model.prepare(full), model.prepare(small)
    for k in ("pts", "pts_cam", "w", "valid", "uv", "J", "sigma_raw"):
        assert torch.equal(a.pc[k], b.pc[k]), f"point cloud field {k} differs"
    # the cached image is the model's own resize rounded to a level: at most half a level off
    half_level = 0.5 / 255.0 / min(IMAGENET_STD)
    assert float((a.img - b.img).abs().max()) <= half_level + 1e-6
    with torch.no_grad():
        pa, pb = model.predict(full), model.predict(small)
    assert float((pa["xy"] - pb["xy"]).abs().max()) < 1e-3


def test_the_mirror_of_a_cached_batch_is_the_cache_of_the_mirrored_frames(dataset, cache):
    full, small = _batches(dataset, cache)
    flip = torch.tensor([True, False, True, True])
    mf, ms = mirror_batch(full, flip), mirror_batch(small, flip)
    model = _model()
    with torch.no_grad():
        a, b = model.prepare(mf), model.prepare(ms)
    for k in ("pts", "w", "valid", "uv"):
        assert torch.equal(a.pc[k], b.pc[k]), f"mirrored point cloud field {k} differs"
    for k in ("K", "T_base_camera", "dist_coeffs", "path_xy", "path_yaw"):
        assert torch.equal(mf[k], ms[k]), k
    # resize and flip commute up to the rounding of the taps' weights: one level at most
    assert float((a.img - b.img).abs().max()) <= 1.0 / 255.0 / min(IMAGENET_STD) + 1e-6
    back = mirror_batch(ms, flip)
    for k, v in small.items():
        assert torch.equal(back[k], v), f"mirroring twice changed {k}"


def test_the_cache_follows_its_labels_chunk_by_chunk(store, cache, tmp_path):
    again = render_cache(store, cache, input_size=SIZE, depth_stride=STRIDE, workers=1, progress=False)
    assert again["written"] == [] and len(again["unchanged"]) == 2
    # a changed label chunk makes its cache chunk stale: reading refuses it, rendering redoes it
    labels = tmp_path / "labels"
    labels.mkdir()
    for p in (store / lab.LABEL_DIR).iterdir():
        (labels / lab.LABEL_DIR).mkdir(exist_ok=True)
        (labels / lab.LABEL_DIR / p.name).write_bytes(p.read_bytes())
    first = lab.LabelStore(labels)
    recs = [first[0], first[1]]
    recs[1].path_xy = recs[1].path_xy + np.float32(0.01)
    lab.write_chunk(labels, recs, 0, 1)
    copy = tmp_path / "cache"
    copy.mkdir()
    (copy / rc.CHUNK_DIR).mkdir()
    for p in (cache / rc.CHUNK_DIR).iterdir():
        (copy / rc.CHUNK_DIR / p.name).write_bytes(p.read_bytes())
    info = json.loads((cache / rc.CACHE_INFO).read_text())
    (copy / rc.CACHE_INFO).write_text(json.dumps({**info, "labels": str(labels)}))
    with pytest.raises(rc.CacheError, match=r"ids-000000-000001\.npz.*rendered from other labels"):
        rc.RenderCache(copy)
    rep = render_cache(labels, copy, input_size=SIZE, depth_stride=STRIDE, workers=1, progress=False)
    assert rep["written"] == ["ids-000000-000001.npz"] and rep["unchanged"] == ["ids-000002-000003.npz"]
    assert rep["bytes_per_sample"] > SIZE * SIZE * 3
    assert len(rc.RenderCache(copy).ids()) == N
    # the settings of a cache are fixed: another size is another cache
    with pytest.raises(rc.CacheError, match="input_size: 64 there vs 32 now"):
        render_cache(labels, copy, input_size=32, depth_stride=STRIDE, workers=1, progress=False)


def _corrupt(cache: Path, tmp_path: Path, how: str) -> Path:
    root = tmp_path / how
    (root / rc.CHUNK_DIR).mkdir(parents=True)
    (root / rc.CACHE_INFO).write_bytes((cache / rc.CACHE_INFO).read_bytes())
    names = sorted(p.name for p in (cache / rc.CHUNK_DIR).iterdir())
    for name in names[1:]:
        (root / rc.CHUNK_DIR / name).write_bytes((cache / rc.CHUNK_DIR / name).read_bytes())
    src = (cache / rc.CHUNK_DIR / names[0]).read_bytes()
    dst = root / rc.CHUNK_DIR / names[0]
    if how == "truncated":
        dst.write_bytes(src[: len(src) // 2])
    elif how == "deflated":
        with zipfile.ZipFile(cache / rc.CHUNK_DIR / names[0]) as zin, zipfile.ZipFile(dst, "w") as zout:
            for item in zin.infolist():
                zout.writestr(item.filename, zin.read(item.filename), compress_type=zipfile.ZIP_DEFLATED)
    elif how == "reshaped":
        header, arrays = rc.read_chunk(cache / rc.CHUNK_DIR / names[0])
        arrays = {**arrays, "depth": arrays["depth"][:, :, :-1]}
        dst.write_bytes(rc.encode_chunk(header, arrays))
    return root


@pytest.mark.parametrize(
    "how, match",
    [
        ("truncated", "not a readable cache chunk"),
        ("deflated", "is compressed; cache chunks store members"),
        ("reshaped", r"member depth is <u2 \(2, 15, 19\), the header promises <u2 \(2, 15, 20\)"),
    ],
)
def test_a_bad_cache_chunk_is_named(cache, tmp_path, how, match):
    root = _corrupt(cache, tmp_path, how)
    with pytest.raises(rc.CacheError, match=match) as err:
        ds = rc.CachedDockingDataset(root, None)
        for i in range(len(ds)):
            ds[i]
    assert "ids-000000-000001.npz" in str(err.value)


def test_a_model_of_another_size_is_refused_with_the_command_that_fits_it(cache):
    ds = rc.CachedDockingDataset(cache, "train")
    with pytest.raises(rc.CacheError, match="--input-size 128 --depth-stride 10"):
        ds.check_model(128, 10)
    model = build_model(get_config("dvdp_compact", **{**TINY, "depth_stride": 4})).eval()
    batch = collate([ds[0]])
    with pytest.raises(ValueError, match="not the stride-4 Omega of a 120x160 image"):
        model.prepare(batch)


def test_cli_render_train_and_eval_from_the_cache(store, cache, tmp_path, capsys):
    assert cosim_main(["dataset", "render", str(tmp_path / "nowhere"), "--out", str(tmp_path / "c")]) == 2
    assert "not a label store" in capsys.readouterr().err
    cfg = tmp_path / "tiny.json"
    cfg.write_text(json.dumps({k: list(v) if isinstance(v, tuple) else v for k, v in TINY.items()}))
    run = tmp_path / "run"
    common = ["--policy", "dvdp_compact", "--config", str(cfg), "--out", str(run), "--no-progress"]
    assert cosim_main(["train", "--data", str(store), *common, "--epochs", "1"]) == 2
    assert "label store, which holds no images: render it first" in capsys.readouterr().err
    assert cosim_main(["train", "--data", str(cache), *common, "--epochs", "1", "--mirror-prob", "0.5"]) == 0
    hist = [json.loads(x) for x in (run / "history.jsonl").read_text().splitlines()]
    assert len(hist) == 1 and np.isfinite(hist[0]["train_loss"])
    out = tmp_path / "eval"
    argv = ["eval", "--data", str(cache), "--ckpt", str(run / "last.safetensors"), "--out", str(out)]
    assert cosim_main([*argv, "--no-progress", "--plots", "0"]) == 0
    result = json.loads((out / "eval.json").read_text())
    b = result["methods"][0]["breakdown"]
    assert b["n"] == 2 and sum(v["n"] for v in b["by_scene"].values()) == 2
    failing = {c: v["any"] for c, v in b["failing"].items()}
    assert set(failing) == {"final_position", "final_heading", "collision", "plausibility"}
    assert "SR breakdown" in (out / "eval.md").read_text()


def test_converting_the_stored_frames_gives_the_rendered_cache(dataset, store, cache, tmp_path):
    conv = tmp_path / "converted"
    rep = render_cache(
        store, conv, input_size=SIZE, depth_stride=STRIDE, workers=1, progress=False, from_images=dataset
    )
    assert rep["renderer"].startswith("stored frames of"), rep
    for name in rep["written"]:
        _, a = rc.read_chunk(conv / rc.CHUNK_DIR / name)
        _, b = rc.read_chunk(cache / rc.CHUNK_DIR / name)
        assert a.keys() == b.keys() and all(a[k].tobytes() == b[k].tobytes() for k in a), name


#: what another GL implementation may change in a re-rendered frame (docs/dataset_format.md)
GL_TOLERANCE = {"rgb_mean_abs_levels": 2.0, "depth_share_off_by_1pct": 0.01}


@pytest.mark.process
def test_another_rasteriser_stays_within_the_stated_tolerance(dataset, store, tmp_path):
    """Mesa's softpipe (not the llvmpipe the dataset was made on) renders the recipes again."""
    import os
    import subprocess
    import sys

    out = tmp_path / "softpipe"
    env = {**os.environ, "GALLIUM_DRIVER": "softpipe", "MUJOCO_GL": "egl"}
    cmd = [sys.executable, "-c", "import sys; from cosim.cli import main; sys.exit(main(sys.argv[1:]))"]
    args = [
        "dataset",
        "render",
        str(store),
        "--out",
        str(out),
        "--full-res",
        "--workers",
        "1",
        "--no-progress",
    ]
    subprocess.run([*cmd, *args], env=env, check=True, timeout=600, capture_output=True)
    assert json.loads((out / rc.CACHE_INFO).read_text())["renderer"].startswith("softpipe")
    reader = DatasetReader(dataset)
    cache = rc.RenderCache(out, store)
    differs = False
    for sid in cache.ids():
        s, img = reader.sample(sid), cache.images(sid)
        rgb_err = float(np.abs(img["rgb"].astype(int) - s.rgb.astype(int)).mean())
        d0, d1 = s.depth.astype(float), img["depth"].astype(float)
        off = float(np.mean(np.abs(d1 - d0) > 0.01 * np.maximum(d0, 1.0)))
        assert rgb_err <= GL_TOLERANCE["rgb_mean_abs_levels"], (
            f"sample {sid}: colour off by {rgb_err:.2f} levels"
        )
        assert off <= GL_TOLERANCE["depth_share_off_by_1pct"], f"sample {sid}: {off:.2%} of depth pixels off"
        differs |= rgb_err > 0
    assert differs, "softpipe rendered llvmpipe's bytes: the comparison compared nothing"


def test_render_and_labels_never_write_into_a_folder_of_something_else(dataset, store, tmp_path, capsys):
    other = tmp_path / "run"
    other.mkdir()
    (other / "report.json").write_text("{}")
    argv = ["dataset", "render", str(store), "--out", str(other), "--no-progress"]
    assert cosim_main(argv) == 2
    assert (
        "already holds files (report.json): not this command's (cache.json missing)"
        in capsys.readouterr().err
    )
    assert sorted(p.name for p in other.iterdir()) == ["report.json"]
    assert cosim_main(["dataset", "labels", str(dataset), "--out", str(other), "--no-progress"]) == 2
    assert "not this command's (labels missing)" in capsys.readouterr().err
    a_file = tmp_path / "file"
    a_file.write_text("x")
    assert cosim_main(["dataset", "render", str(store), "--out", str(a_file), "--no-progress"]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err and a_file.read_text() == "x"


def test_one_render_cache_is_shared_until_its_files_change(cache, tmp_path, monkeypatch):
    """Training's four opens (train and validation ids, two datasets) decode the labels once and
    hold each chunk once; a file written since gives a fresh reader, never a stale one."""
    import os

    copy = tmp_path / "cache"
    shutil.copytree(cache, copy)
    decoded: list[Path] = []
    real = lab.decode_chunk
    monkeypatch.setattr(lab, "decode_chunk", lambda p: decoded.append(Path(p)) or real(p))
    train = rc.open_dataset(copy, "train")
    everything = rc.open_dataset(copy, None, ids=rc.split_ids(copy, "train") + rc.split_ids(copy, "eval"))
    assert rc.splits_present(copy) == ["eval", "train"]
    assert train.cache is everything.cache
    assert torch.equal(train[0]["rgb"], everything[0]["rgb"])
    assert len(decoded) == len(train.labels.chunks)  # once for all of them
    chunk = sorted((copy / rc.CHUNK_DIR).iterdir())[0]
    st = chunk.stat()
    os.utime(chunk, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # as a re-render would
    fresh = rc.open_render_cache(copy)
    assert fresh is not train.cache and fresh is rc.open_render_cache(copy)
    assert len(fresh.labels) == N and len(decoded) == 2 * len(train.labels.chunks)  # decoded again
