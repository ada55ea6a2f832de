"""Training and evaluation commands: loss goes down, exact resume (also after kill -9),
bit-identical save -> load, clear errors for config mismatch and missing checkpoints, metrics table.

The networks of ``policies.dvdp`` are built elsewhere; these tests install a tiny stand-in model
with the same API (``install_standin``) so they stay fast and independent of the real nets.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from safetensors import safe_open
from safetensors.torch import save as st_save
from torch import nn

import policies.dvdp as dvdp_mod
from learning import data as D
from learning import evaluate as E
from learning import train as T
from policies import checkpoint as C

ROOT = Path(__file__).resolve().parents[1]
STANDIN = "tiny_standin"


class StandinMismatch(ValueError):
    pass


@dataclasses.dataclass
class TinyConfig:
    model: str = STANDIN
    num_points: int = 32
    width: int = 8
    size: int = 24
    oracle_offset: float | None = None  # predict the ground truth shifted by this (evaluation tests)


class TinyModel(nn.Module):
    """Both streams (RGB conv, metric-depth conv) -> linear head -> (xy, unit cs) per point."""

    def __init__(self, cfg: TinyConfig) -> None:
        super().__init__()
        self.cfg = cfg
        w, q = cfg.width, cfg.num_points
        self.rgb = nn.Sequential(nn.Conv2d(3, w, 3, 2, 1), nn.ReLU(), nn.AdaptiveAvgPool2d(3))
        self.depth = nn.Sequential(nn.Conv2d(1, w, 3, 2, 1), nn.ReLU(), nn.AdaptiveAvgPool2d(3))
        self.head = nn.Linear(2 * w * 9, q * 4)

    def forward(self, batch):
        s = self.cfg.size
        rgb = batch["rgb"].permute(0, 3, 1, 2).float() / 255.0
        d = (batch["depth"].float() / batch["depth_scale"].view(-1, 1, 1)).unsqueeze(1)
        rgb = F.interpolate(rgb, size=(s, s), mode="bilinear", align_corners=False)
        d = F.interpolate(d, size=(s, s), mode="nearest")
        f = torch.cat([self.rgb(rgb).flatten(1), self.depth(d).flatten(1)], 1)
        out = self.head(f).view(len(f), self.cfg.num_points, 4)
        return {"xy": out[..., :2], "cs": F.normalize(out[..., 2:], dim=-1)}

    def loss(self, batch):
        out = self(batch)
        cs = torch.stack([torch.cos(batch["path_yaw"]), torch.sin(batch["path_yaw"])], -1)
        lp, lo = F.l1_loss(out["xy"], batch["path_xy"]), F.l1_loss(out["cs"], cs)
        loss = 0.63 * lp + 0.37 * lo
        return loss, {"pos": float(lp.detach()), "ori": float(lo.detach())}

    @torch.no_grad()
    def predict(self, batch):
        if self.cfg.oracle_offset is not None:
            yaw = batch["path_yaw"]
            return {
                "xy": batch["path_xy"] + self.cfg.oracle_offset,
                "cs": torch.stack([yaw.cos(), yaw.sin()], -1),
            }
        return self(batch)


def install_standin(setattr_=setattr) -> None:
    """Expose the stand-in through the ``policies.dvdp`` API, delegating other names to the real one."""
    real = {
        n: getattr(dvdp_mod, n, None)
        for n in ("list_models", "get_config", "config_to_dict", "config_from_dict", "build_model")
    }
    mismatch = getattr(dvdp_mod, "ConfigMismatchError", StandinMismatch)
    fields = {f.name for f in dataclasses.fields(TinyConfig)}

    def list_models():
        return [STANDIN, *(real["list_models"]() if real["list_models"] else [])]

    def get_config(name, **kw):
        if name == STANDIN:
            bad = set(kw) - fields
            if bad:
                raise mismatch(f"unknown fields {sorted(bad)} for {STANDIN}")
            return TinyConfig(**kw)
        return real["get_config"](name, **kw)

    def config_to_dict(cfg):
        return dataclasses.asdict(cfg) if isinstance(cfg, TinyConfig) else real["config_to_dict"](cfg)

    def config_from_dict(d):
        if d.get("model") == STANDIN:
            if set(d) != fields:
                raise mismatch(f"fields {sorted(set(d) ^ fields)} differ between checkpoint and code")
            return TinyConfig(**d)
        return real["config_from_dict"](d)

    def build_model(cfg):
        return TinyModel(cfg) if isinstance(cfg, TinyConfig) else real["build_model"](cfg)

    for name, fn in [
        ("list_models", list_models),
        ("get_config", get_config),
        ("config_to_dict", config_to_dict),
        ("config_from_dict", config_from_dict),
        ("build_model", build_model),
        ("ConfigMismatchError", mismatch),
    ]:
        setattr_(dvdp_mod, name, fn)


@pytest.fixture(autouse=True)
def standin(monkeypatch):
    install_standin(monkeypatch.setattr)
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds")
    D.write_synthetic_dataset(root, 20, seed=5, chunk_size=8, width=48, height=36)
    return root


def weights(path: Path) -> dict[str, torch.Tensor]:
    with safe_open(str(path), framework="pt") as f:
        return {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118


KW = dict(epochs=2, batch_size=4, lr=3e-3, seed=3, device="cpu", val_fraction=0.25, progress=False)


def test_training_lowers_loss_and_writes_checkpoints(data_dir, tmp_path):
    out = tmp_path / "run"
    s = T.train(data_dir, STANDIN, out, **{**KW, "epochs": 5})
    hist = [json.loads(x) for x in (out / "history.jsonl").read_text().splitlines()]
    assert len(hist) == 5 == s["epochs_done"]
    assert hist[-1]["train_loss"] < 0.6 * hist[0]["train_loss"]
    assert {"val_loss", "val_l2_m", "val_fdpe_m", "val_sr_pct"} <= set(hist[0])
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["config"]["model"] == STANDIN and cfg["train"]["batch_size"] == 4
    assert cfg["train"]["n_train"] == 12 and cfg["train"]["n_val"] == 4  # 16 train ids, every 4th held out
    for name in ("last.safetensors", "best.safetensors", "resume.safetensors"):
        assert (out / name).is_file()
    model, _ = C.load_checkpoint(out)
    assert isinstance(model, TinyModel) and not model.training


@pytest.mark.parametrize("mirror_prob, channels_last", [(0.0, False), (0.5, False), (0.5, True)])
def test_resume_continues_exactly(data_dir, tmp_path, mirror_prob, channels_last):
    kw = {**KW, "mirror_prob": mirror_prob, "channels_last": channels_last}
    ref = tmp_path / "ref"
    T.train(data_dir, STANDIN, ref, **kw)
    cut = tmp_path / "cut"
    first = T.train(data_dir, STANDIN, cut, **kw, max_steps=5)  # 3 steps per epoch: stops mid-epoch 2
    assert first["stopped_early"] and first["epochs_done"] == 1
    T.train(data_dir, STANDIN, cut, **kw)
    a, b = weights(ref / "last.safetensors"), weights(cut / "last.safetensors")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    ha = [json.loads(x) for x in (ref / "history.jsonl").read_text().splitlines()]
    hb = [json.loads(x) for x in (cut / "history.jsonl").read_text().splitlines()]
    assert [h["train_loss"] for h in ha] == [h["train_loss"] for h in hb]


def test_mirror_prob_trains_on_mirrored_samples_and_validates_on_the_originals(
    data_dir, tmp_path, monkeypatch
):
    seen: list[tuple[bool, torch.Tensor, torch.Tensor]] = []
    real_loss = TinyModel.loss

    def loss(self, batch):
        seen.append((self.training, batch["sample_id"].clone(), batch["path_xy"][..., 1].clone()))
        return real_loss(self, batch)

    monkeypatch.setattr(TinyModel, "loss", loss)
    T.train(data_dir, STANDIN, tmp_path / "run", **{**KW, "epochs": 1, "mirror_prob": 1.0})
    ds = D.DockingDataset(data_dir, split=None)
    stored = {int(i): torch.from_numpy(ds.sample(k).path_xy[:, 1]) for k, i in enumerate(ds.ids)}
    train_rows = [(i, y) for training, ids, ys in seen if training for i, y in zip(ids, ys, strict=True)]
    val_rows = [(i, y) for training, ids, ys in seen if not training for i, y in zip(ids, ys, strict=True)]
    assert train_rows and val_rows
    assert all(torch.allclose(y, -stored[int(i)]) for i, y in train_rows)
    assert all(torch.allclose(y, stored[int(i)]) for i, y in val_rows)
    with pytest.raises(T.TrainError, match="mirror_prob"):
        T.train(data_dir, STANDIN, tmp_path / "bad", **{**KW, "mirror_prob": 1.5})


CHILD = r"""
import sys, torch
sys.path.insert(0, {root!r}); sys.path.insert(0, {tests!r})
torch.set_num_threads(1)
import test_train as tt
from learning import train as T
tt.install_standin()
calls = [0]
real_loss = tt.TinyModel.loss
def loss(self, batch):
    calls[0] += 1
    # calls: steps 1-3, validation, step 4 (checkpoint), step 5 (not saved), step 6 -> killed here
    if calls[0] == 7:
        print("blocked", flush=True)
        sys.stdin.read()
    return real_loss(self, batch)
tt.TinyModel.loss = loss
T.train({data!r}, tt.STANDIN, {out!r}, checkpoint_every=4, **tt.KW)
print("finished", flush=True)
"""


@pytest.mark.process
def test_kill9_mid_epoch_then_rerun_continues(data_dir, tmp_path):
    ref = tmp_path / "ref"
    T.train(data_dir, STANDIN, ref, **KW)
    out = tmp_path / "killed"
    code = CHILD.format(root=str(ROOT), tests=str(ROOT / "tests"), data=str(data_dir), out=str(out))
    child = subprocess.Popen(
        [sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        line = child.stdout.readline()
        assert line.strip() == "blocked", line
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
    meta = C.read_checkpoint_meta(out / T.RESUME_FILE)
    assert json.loads(meta["progress"])["global_step"] == 4
    T.train(data_dir, STANDIN, out, checkpoint_every=4, **KW)  # the same command again
    a, b = weights(ref / "last.safetensors"), weights(out / "last.safetensors")
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert len((out / "history.jsonl").read_text().splitlines()) == 2  # epoch 1 line written once


def test_save_load_bit_identical(data_dir, tmp_path):
    cfg = dvdp_mod.get_config(STANDIN, width=6)
    torch.manual_seed(0)
    model = dvdp_mod.build_model(cfg).eval()
    T.save_checkpoint(tmp_path / "m.safetensors", model, cfg, note="x")
    loaded, cfg2 = C.load_checkpoint(tmp_path / "m.safetensors")
    assert cfg2 == cfg
    batch = next(iter(D.make_loader(D.DockingDataset(data_dir, "eval"), batch_size=4, shuffle=False)))
    p1, p2 = model.predict(batch), loaded.predict(batch)
    assert torch.equal(p1["xy"], p2["xy"]) and torch.equal(p1["cs"], p2["cs"])


def test_config_mismatch_gives_clear_error(tmp_path):
    cfg = dvdp_mod.get_config(STANDIN)
    model = dvdp_mod.build_model(cfg)
    sd = {k: v.contiguous() for k, v in model.state_dict().items()}

    def write(name, cfg_dict, tensors=sd):
        meta = {"format": C.CKPT_FORMAT, "version": C.CKPT_VERSION, "config": json.dumps(cfg_dict)}
        (tmp_path / name).write_bytes(st_save(tensors, metadata=meta))
        return tmp_path / name

    good = dataclasses.asdict(cfg)
    p = write("extra.safetensors", {**good, "dropout": 0.1})  # a field the config does not have
    with pytest.raises(C.CheckpointError, match=r"extra\.safetensors: its config does not match the code"):
        C.load_checkpoint(p)
    p = write("shape.safetensors", {**good, "width": 4})  # config fine, weights from another width
    with pytest.raises(C.CheckpointError, match=r"weights do not fit .* of other shape"):
        C.load_checkpoint(p)
    p = write("name.safetensors", {**good, "model": "dvdp_v0"})
    with pytest.raises(C.CheckpointError, match="'dvdp_v0', which this code does not know"):
        C.load_checkpoint(p)
    (tmp_path / "junk.safetensors").write_bytes(b"not a checkpoint at all")
    with pytest.raises(C.CheckpointError, match="junk.safetensors"):
        C.load_checkpoint(tmp_path / "junk.safetensors")


def test_missing_checkpoint_and_cli_exit_codes(data_dir, tmp_path, capsys):
    with pytest.raises(FileNotFoundError, match="nope.safetensors does not exist"):
        C.load_checkpoint(tmp_path / "nope.safetensors")
    with pytest.raises(FileNotFoundError, match="holds none of"):
        C.load_checkpoint(tmp_path)
    assert E.main(["--data", str(data_dir), "--ckpt", str(tmp_path / "nope.safetensors")]) == 2
    assert "nope.safetensors does not exist" in capsys.readouterr().err
    assert T.main(["--data", str(data_dir), "--policy", "no_such_net", "--out", str(tmp_path / "o")]) == 2
    assert "unknown policy 'no_such_net'" in capsys.readouterr().err


def test_resume_refuses_another_config_and_init_checks_model(data_dir, tmp_path):
    out = tmp_path / "run"
    T.train(data_dir, STANDIN, out, **{**KW, "epochs": 1})
    with pytest.raises(T.TrainError, match=r"another config \(differs in \['width'\]\)"):
        T.train(data_dir, STANDIN, out, **KW, overrides={"width": 4})
    cfg_file = tmp_path / "cfg.json"
    cfg_file.write_text(json.dumps({"widht": 4}))
    with pytest.raises(T.TrainError, match="cfg.json: invalid config"):
        T.train(data_dir, STANDIN, tmp_path / "x", config_file=cfg_file, **KW)
    # sim-then-real: --init starts from the other run's weights (epochs=0 leaves them untouched)
    model = dvdp_mod.build_model(dvdp_mod.get_config(STANDIN))
    T._init_from(out / "last.safetensors", model, dataclasses.asdict(dvdp_mod.get_config(STANDIN)))
    ref = weights(out / "last.safetensors")
    assert all(torch.equal(v, ref[k]) for k, v in model.state_dict().items())
    fine = T.train(data_dir, STANDIN, tmp_path / "fine", init=out / "last.safetensors", **{**KW, "epochs": 1})
    assert fine["epochs_done"] == 1
    other = dataclasses.asdict(dvdp_mod.get_config(STANDIN, width=4))
    with pytest.raises(C.CheckpointError, match="weights do not fit"):
        T._init_from(out / "last.safetensors", dvdp_mod.build_model(TinyConfig(width=4)), other)


def test_evaluate_table_json_markdown_and_plot(data_dir, tmp_path, capsys):
    paths = []
    for name, off in (("oracle", 0.0), ("shifted", 0.1)):
        cfg = dvdp_mod.get_config(STANDIN, oracle_offset=off)
        paths.append(T.save_checkpoint(tmp_path / f"{name}.safetensors", dvdp_mod.build_model(cfg), cfg))
    res = E.evaluate(data_dir, paths, split="eval", out_dir=tmp_path / "ev", n_plots=3, progress=False)
    text = capsys.readouterr().out
    assert "L2 Dis." in text and "FDOE" in text and "SR" in text
    oracle, shifted = res["methods"]
    assert oracle["n"] == 4 and oracle["l2_m"] == 0 and oracle["sr_pct"] == 100
    assert oracle["fdoe_deg"] == pytest.approx(0, abs=1e-4)  # float32 cos/sin -> atan2
    # +0.1 m in x and y: every point is off by 0.1 * sqrt(2) > 0.05 m -> no success
    assert shifted["l2_m"] == pytest.approx(0.1 * np.sqrt(2), rel=1e-5) and shifted["sr_pct"] == 0
    assert shifted["final_ok_pct"] == 0
    assert res["expert_check"] == {"collision_free_pct": 100.0, "plausible_pct": 100.0}
    expert = res["expert_row"]  # the labels scored as a method: the table's sanity row
    assert expert["l2_m"] == 0 and expert["fdpe_m"] == 0 and expert["sr_pct"] == 100 and expert["n"] == 4
    assert E.EXPERT_ROW_NAME in text and E.EXPERT_ROW_NAME in (tmp_path / "ev" / "eval.md").read_text()
    assert oracle["name"] != shifted["name"]
    saved = json.loads((tmp_path / "ev" / "eval.json").read_text())
    assert saved["methods"][1]["fdpe_m"] == pytest.approx(shifted["fdpe_m"])
    assert "| Method |" in (tmp_path / "ev" / "eval.md").read_text()
    assert (tmp_path / "ev" / "paths.png").stat().st_size > 10_000


def test_real_registered_models_round_trip(tmp_path):
    """The real dvdp_compact (the trained variant) checkpoint reloads bit-identically."""
    names = [n for n in dvdp_mod.list_models() if n == "dvdp_compact"]
    assert names, dvdp_mod.list_models()
    cfg = dvdp_mod.get_config(names[0])
    torch.manual_seed(0)
    model = dvdp_mod.build_model(cfg).eval()
    T.save_checkpoint(tmp_path / "c.safetensors", model, cfg)
    loaded, _ = C.load_checkpoint(tmp_path / "c.safetensors")
    a, b = model.state_dict(), loaded.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_cosine_schedule_warms_up_peaks_and_decays_to_the_floor():
    total, lr = 1000, 1e-3
    rates = [T.learning_rate(k, total, lr, "cosine", 0.1, 0.05) for k in range(total)]
    assert rates[0] == pytest.approx(lr / 100) and rates[99] == pytest.approx(lr)  # 100 warm-up steps
    assert all(a < b for a, b in zip(rates[:100], rates[1:100], strict=False))
    assert all(a >= b for a, b in zip(rates[100:], rates[101:], strict=False))  # then never rises
    assert rates[-1] == pytest.approx(0.05 * lr)
    assert T.learning_rate(500, total, lr, "constant", 0.1, 0.05) == lr


def _val_row(epoch, dockable, fdpe, fdoe, n=800, loss=0.05):
    return {
        "epoch": epoch,
        "train_loss": 0.1,
        "val_loss": loss,
        "val_n": n,
        "val_dockable_pct": dockable,
        "val_sr_pct": 0.0,
        "val_fdpe_m": fdpe,
        "val_fdoe_deg": fdoe,
    }


def test_selection_prefers_clearly_more_dockable_paths_over_teacher_forced_loss():
    low_loss = _val_row(1, 40.0, 0.03, 2.0, loss=0.05)
    more_dockable = _val_row(2, 60.0, 0.04, 3.0, loss=0.08)
    assert T.better_epoch(more_dockable, low_loss) and not T.better_epoch(low_loss, more_dockable)
    assert T.better_epoch(low_loss, more_dockable, "loss")


def test_a_dockable_share_within_noise_is_decided_by_the_final_pose_errors():
    # 8 of 800 dockable vs 4 of 800 is within two standard errors; the final errors decide.
    lucky = _val_row(5, 1.0, 0.237, 9.9)
    steady = _val_row(12, 0.5, 0.155, 1.9)
    assert T.better_epoch(steady, lucky) and not T.better_epoch(lucky, steady)
    assert T.select_epoch([lucky, steady]) == 12
    # The same shares over 8,000 samples are beyond noise: the share decides.
    assert T.better_epoch(_val_row(5, 1.0, 0.237, 9.9, n=8000), _val_row(12, 0.5, 0.155, 1.9, n=8000))
    # All zero: nothing to test, the final errors decide.
    flat = [_val_row(1, 0.0, 0.3, 5.0), _val_row(2, 0.0, 0.2, 5.0), _val_row(3, 0.0, 0.2, 1.0)]
    assert T.select_epoch(flat) == 3


def test_best_checkpoint_is_the_epoch_the_selection_rule_picks(data_dir, tmp_path):
    out = tmp_path / "run"
    s = T.train(data_dir, STANDIN, out, **{**KW, "epochs": 4})
    hist = [json.loads(x) for x in (out / "history.jsonl").read_text().splitlines()]
    best = T.select_epoch(hist)
    assert s["best_epoch"] == best and all(h["val_n"] > 0 and "val_dockable_pct" in h for h in hist)
    with safe_open(str(out / "best.safetensors"), framework="pt") as f:
        info = json.loads(f.metadata()["info"])
    assert info["epoch"] == best and info["selected_by"] == "sr"
    assert [round(h["lr"], 12) for h in hist] == sorted([round(h["lr"], 12) for h in hist], reverse=True)


# ---- hostile checkpoints: CheckpointError naming the file and the field, before any allocation --


def _write_ckpt(path: Path, config_text: str, tensors: dict[str, torch.Tensor] | None = None, **meta) -> Path:
    if tensors is None:
        model = dvdp_mod.build_model(dvdp_mod.get_config(STANDIN))
        tensors = {k: v.contiguous() for k, v in model.state_dict().items()}
    full = {"format": C.CKPT_FORMAT, "version": C.CKPT_VERSION, "config": config_text, **meta}
    path.write_bytes(st_save(tensors, metadata=full))
    return path


GOOD_CONFIG = dataclasses.asdict(TinyConfig())


@pytest.mark.parametrize(
    ("config_text", "expect"),
    [
        (json.dumps({**GOOD_CONFIG, "width": "8"}), "config field 'width': expected an integer, got '8'"),
        (json.dumps({**GOOD_CONFIG, "width": True}), "config field 'width': expected an integer"),
        (json.dumps({**GOOD_CONFIG, "num_points": 8.5}), "config field 'num_points': expected an integer"),
        (
            json.dumps({**GOOD_CONFIG, "oracle_offset": [0.1]}),
            "config field 'oracle_offset': expected a plain",
        ),
        (json.dumps({**GOOD_CONFIG, "model": ["x"]}), "which this code does not know"),
        ("[1, 2]", "config metadata is a JSON list, not an object"),
        ("{not json", "config metadata is not JSON"),
        ('{"model": ' + "[" * 20_000 + "]" * 20_000 + "}", "config metadata is not JSON (RecursionError"),
        (json.dumps({**GOOD_CONFIG, "extra": [[[[[[[[1]]]]]]]]}), "nested deeper than 6 levels"),
        (json.dumps({**GOOD_CONFIG, "note": "x" * 100_000}), "config metadata has 100"),
    ],
)
def test_malformed_config_metadata_fails_with_the_file_and_field(tmp_path, config_text, expect):
    p = _write_ckpt(tmp_path / "bad.safetensors", config_text)
    with pytest.raises(C.CheckpointError) as info:
        C.load_checkpoint(p)
    assert str(info.value).startswith(f"{p}: ") and expect in str(info.value), str(info.value)


def test_a_config_sizing_a_huge_model_fails_fast_without_allocating(tmp_path):
    """width 10**9 would allocate a 108 GB convolution from a file of a few kB."""
    import time

    p = _write_ckpt(tmp_path / "huge.safetensors", json.dumps({**GOOD_CONFIG, "width": 10**9}))
    t0 = time.perf_counter()
    with pytest.raises(
        C.CheckpointError, match=r"huge\.safetensors: its config describes a model with more weights"
    ):
        C.load_checkpoint(p)
    assert time.perf_counter() - t0 < 30  # the meta build stops at the first oversized parameter


def test_non_finite_weights_are_refused(tmp_path):
    model = dvdp_mod.build_model(dvdp_mod.get_config(STANDIN))
    tensors = {k: v.contiguous().clone() for k, v in model.state_dict().items()}
    tensors["head.weight"][3, 5] = float("nan")
    p = _write_ckpt(tmp_path / "nan.safetensors", json.dumps(GOOD_CONFIG), tensors)
    with pytest.raises(C.CheckpointError, match=r"nan\.safetensors: tensor 'head\.weight' holds NaN"):
        C.load_checkpoint(p)


def test_the_content_hash_is_saved_and_verified_and_older_files_still_load(tmp_path):
    cfg = dvdp_mod.get_config(STANDIN)
    model = dvdp_mod.build_model(cfg)
    p = T.save_checkpoint(tmp_path / "m.safetensors", model, cfg)
    meta = C.read_checkpoint_meta(p)
    assert meta[C.CONTENT_HASH_KEY] == C.tensors_sha256(weights(p)) == C.tensors_sha256(model.state_dict())
    C.load_checkpoint(p)
    # the same metadata over weights changed by one value: refused
    tampered = weights(p)
    tampered["head.bias"][0] += 1.0
    q = tmp_path / "tampered.safetensors"
    q.write_bytes(st_save(tampered, metadata=meta))
    with pytest.raises(
        C.CheckpointError, match=r"tampered\.safetensors: weights differ from the content hash"
    ):
        C.load_checkpoint(q)
    # a checkpoint written before the hash existed loads as before
    older = {k: v for k, v in meta.items() if k != C.CONTENT_HASH_KEY}
    r = tmp_path / "older.safetensors"
    r.write_bytes(st_save(tampered, metadata=older))
    loaded, _ = C.load_checkpoint(r)
    assert torch.equal(loaded.state_dict()["head.bias"], tampered["head.bias"])


def test_eval_command_exits_2_on_a_malformed_checkpoint(data_dir, tmp_path, capsys):
    p = _write_ckpt(tmp_path / "typed.safetensors", json.dumps({**GOOD_CONFIG, "width": "8"}))
    assert E.main(["--data", str(data_dir), "--ckpt", str(p), "--no-progress"]) == 2
    assert "typed.safetensors: config field 'width': expected an integer" in capsys.readouterr().err
