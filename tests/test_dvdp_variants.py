"""Every registered DVDP variant builds, runs, exports to ONNX and behaves as its design says."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from policies.dvdp import build_model, config_to_dict, get_config, list_models, synthetic_batch
from policies.dvdp.export import export_onnx, onnx_session, run_onnx

SMALL = dict(
    input_size=64,
    dla_channels=(4, 8, 16, 16, 32, 32),
    fap_dim=64,
    z_dim=64,
    resnet_blocks=(1, 1, 1, 1),
    resnet_width=8,
    psp_dim=32,
    depth_stride=8,
    fps_points=24,
    sa_npoints=(12, 6),
    sa_nsamples=(6, 6),
    sa_mlps=((16, 16), (32, 32)),
    voxel_grid=(16, 16, 8),
    voxel_widths=(8, 8, 8),
    seed_points=6,
    d_model=32,
    score_hidden=16,
    dec_layers=1,
    dec_heads=2,
    dec_ff=64,
    num_points=4,
)
EXPECTED = [
    "dvdp",
    "dvdp_compact",
    "dvdp_no_crossatt",
    "dvdp_no_ar",
    "centerpose",
    "anygrasp",
    "pvn3d",
    "hoang",
    "dvdp_kinematic",
    "dvdp_compact_kinematic",
]
COMPACT_COPIES = [
    "dvdp_no_crossatt_compact",
    "dvdp_no_ar_compact",
    "centerpose_compact",
    "anygrasp_compact",
    "pvn3d_compact",
    "hoang_compact",
]


@pytest.fixture(autouse=True)
def _threads():
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(prev)


def _model(name: str):
    torch.manual_seed(0)
    return build_model(get_config(name, **SMALL))


def test_registry_lists_every_variant_with_the_same_q():
    assert list_models() == EXPECTED + COMPACT_COPIES
    assert {get_config(n).num_points for n in EXPECTED + COMPACT_COPIES} == {32}
    # a compact copy is its variant at dvdp_compact's sizes: only the architecture fields differ
    compact = config_to_dict(get_config("dvdp_compact"))
    for name in COMPACT_COPIES:
        c, base = config_to_dict(get_config(name)), config_to_dict(get_config(name.removesuffix("_compact")))
        arch = {k for k in ("encoder", "fusion", "decoder", "head") if base[k] != compact[k]}
        assert {k for k in c if c[k] != compact[k]} == arch | {"model"}, name
    assert (
        get_config("dvdp_no_crossatt").fusion == "sum_ln" and get_config("dvdp_no_ar").decoder == "parallel"
    )


@pytest.mark.integration
@pytest.mark.parametrize("name", EXPECTED)
def test_variant_trains_predicts_and_exports(name, tmp_path):
    m = _model(name)
    b = synthetic_batch(np.random.default_rng(0), 2, (48, 64), 4)
    loss, parts = m.loss(b)
    loss.backward()
    assert torch.isfinite(loss) and set(parts) == {"loss", "pos_l1", "ori_l1"}
    decoders = [d for d in (m.pos_decoder, m.ori_decoder) if d is not None]
    assert len(decoders) == (1 if name.endswith("kinematic") else 2)
    assert all(d.head.weight.grad.abs().sum() > 0 for d in decoders)
    m.eval()
    b1 = {k: v[:1] for k, v in b.items()}
    with torch.no_grad():
        ref = m.predict(b1)
    assert ref["xy"].shape == (1, 4, 2)
    torch.testing.assert_close(ref["cs"].norm(dim=-1), torch.ones(1, 4))
    sess = onnx_session(export_onnx(m, tmp_path / f"{name}.onnx", b1, constant_folding=False), threads=1)
    got = run_onnx(sess, b1)
    for k in ("xy", "cs"):
        np.testing.assert_allclose(got[k], ref[k].numpy(), atol=1e-4, rtol=0)


def test_modalities_of_unimodal_baselines():
    rng = np.random.default_rng(1)
    b = synthetic_batch(rng, 1, (48, 64), 4)
    other = synthetic_batch(rng, 1, (48, 64), 4)
    with torch.no_grad():
        cp = _model("centerpose").eval()
        assert torch.equal(cp.predict(b)["xy"], cp.predict({**b, "depth": other["depth"]})["xy"])
        assert not torch.equal(cp.predict(b)["xy"], cp.predict({**b, "rgb": other["rgb"]})["xy"])
        ag = _model("anygrasp").eval()
        assert torch.equal(ag.predict(b)["xy"], ag.predict({**b, "rgb": other["rgb"]})["xy"])
        assert not torch.equal(ag.predict(b)["xy"], ag.predict({**b, "depth": other["depth"]})["xy"])


def test_parallel_ablation_ignores_teacher_inputs():
    m = _model("dvdp_no_ar").eval()
    b = synthetic_batch(np.random.default_rng(2), 1, (48, 64), 4)
    with torch.no_grad():
        a = m(b, targets=True)
        c = m({**b, "path_xy": b["path_xy"] + 5, "path_yaw": b["path_yaw"] + 1}, targets=True)
        p = m.predict(b)
    assert torch.equal(a["xy"], c["xy"]) and torch.equal(a["xy"], p["xy"])
