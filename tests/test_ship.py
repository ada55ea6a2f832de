"""`cosim ship`: a training checkpoint becomes the release file, float16 by default, checked both ways."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from dvdp_tiny import TINY, one_torch_thread  # noqa: F401 - autouse fixture

from learning.data import synthetic_sample
from learning.ship import main, ship_checkpoint
from learning.train import save_checkpoint
from policies.checkpoint import CheckpointError, load_checkpoint, read_checkpoint_meta


def _source(tmp_path):
    from policies.dvdp import build_model, get_config

    torch.manual_seed(0)
    cfg = get_config("dvdp_compact", **TINY)
    model = build_model(cfg).eval()
    return save_checkpoint(tmp_path / "best.safetensors", model, cfg, epoch=3, val_sr_pct=80.0), model


def _batch(n: int = 2) -> dict[str, torch.Tensor]:
    items = [synthetic_sample(0, i) for i in range(n)]
    return {
        "rgb": torch.from_numpy(np.stack([s.rgb for s in items])),
        "depth": torch.from_numpy(np.stack([s.depth for s in items])),
        "depth_scale": torch.tensor([s.depth_scale for s in items], dtype=torch.float32),
        "K": torch.from_numpy(np.stack([s.K for s in items]).astype(np.float32)),
        "T_base_camera": torch.from_numpy(np.stack([s.T_base_camera for s in items]).astype(np.float32)),
        "dist_coeffs": torch.from_numpy(np.stack([s.D for s in items]).astype(np.float32)),
    }


def test_float16_release_is_half_the_size_and_plans_the_same_path(tmp_path):
    src, model = _source(tmp_path)
    dst = tmp_path / "models" / "release.safetensors"
    dst.parent.mkdir()
    record = ship_checkpoint(src, dst, "float16", {"data": "dvdp-v1"})
    assert record["dtype"] == "float16" and record["source"] == "best.safetensors"
    assert 0.45 < dst.stat().st_size / src.stat().st_size < 0.55
    meta = read_checkpoint_meta(dst)
    assert json.loads(meta["info"]) == {"epoch": 3, "val_sr_pct": 80.0}  # training info carried over
    assert json.loads(meta["shipped"])["notes"] == {"data": "dvdp-v1"}
    shipped, _ = load_checkpoint(dst)
    assert all(p.dtype == torch.float32 for p in shipped.parameters())  # widened on load
    batch = _batch()
    with torch.no_grad():
        want, got = model.predict(batch), shipped.predict(batch)
    gap = (want["xy"] - got["xy"]).abs().max().item()
    assert gap < 2e-3, f"float16 release moved a path point by {gap:.4f} m"
    assert gap > 0.0  # it really is another (rounded) set of weights


def test_float32_release_keeps_the_weights_bit_for_bit(tmp_path):
    src, model = _source(tmp_path)
    ship_checkpoint(src, tmp_path / "r.safetensors", "float32")
    shipped, _ = load_checkpoint(tmp_path / "r.safetensors")
    for (name, a), (_, b) in zip(model.state_dict().items(), shipped.state_dict().items(), strict=True):
        assert torch.equal(a, b), name


def test_a_damaged_release_is_refused_on_load(tmp_path):
    src, _ = _source(tmp_path)
    dst = tmp_path / "r.safetensors"
    ship_checkpoint(src, dst)
    raw = bytearray(dst.read_bytes())
    raw[-3] ^= 0x40  # inside the last tensor's bytes
    dst.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="content hash"):
        load_checkpoint(dst)


def test_a_broken_source_is_not_shipped(tmp_path, capsys):
    from policies.dvdp import build_model, get_config

    cfg = get_config("dvdp_compact", **TINY)
    model = build_model(cfg)
    with torch.no_grad():
        next(model.parameters())[0] = float("nan")
    bad = save_checkpoint(tmp_path / "bad.safetensors", model, cfg)
    dst = tmp_path / "r.safetensors"
    assert main([str(bad), "--out", str(dst)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "NaN" in err
    assert not dst.exists()
    assert main([str(tmp_path / "missing"), "--out", str(dst)]) == 2
    assert "missing" in capsys.readouterr().err
    assert main([str(bad), "--out", str(dst), "--note", "no-equals-sign"]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err
