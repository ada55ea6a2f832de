"""Fast inference paths of DVDP compute what the reference paths compute.

KV-cached (and stacked) AR decoding vs the prefix-recomputing loop, NumPy FPS vs the torch loop,
the gathered resize vs F.interpolate + normalisation, the inference copy (BatchNorm folded,
channels_last) vs the training model, and the split ONNX export vs eager.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from dvdp_tiny import TINY, one_torch_thread  # noqa: F401 (autouse fixture)

from policies.dvdp import build_model, get_config, synthetic_batch
from policies.dvdp.export import SplitOnnxPolicy, export_onnx_split
from policies.dvdp.layers import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    ImagePreprocessor,
    _fps_torch,
    farthest_point_sample,
)
from policies.dvdp.modeling_dvdp import fold_batchnorm, generate_pair, inference_copy


def _tiny(**kw):
    torch.manual_seed(0)
    return build_model(get_config("dvdp", **{**TINY, **kw})).eval()


@pytest.mark.integration
def test_cached_decoding_equals_uncached_and_teacher_forcing():
    m = _tiny()
    mem = torch.randn(3, 12, TINY["d_model"], generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        for dec in (m.pos_decoder, m.ori_decoder):
            ref = dec.generate(mem, use_cache=False)
            got = dec.generate(mem, use_cache=True)
            torch.testing.assert_close(got, ref, rtol=1e-5, atol=1e-5)
            # every cached step is the causal pass over its own prefix
            torch.testing.assert_close(dec.teacher_forced(mem, got), got, rtol=1e-5, atol=1e-5)
        xy, cs = generate_pair(m.pos_decoder, m.ori_decoder, mem)
        torch.testing.assert_close(xy, m.pos_decoder.generate(mem, use_cache=False), rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(cs, m.ori_decoder.generate(mem, use_cache=False), rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(cs.norm(dim=-1), torch.ones(3, TINY["num_points"]))
        out = m.decode(mem)
    assert torch.equal(out["xy"], xy) and torch.equal(out["cs"], cs)


def test_cached_step_matches_causal_pass_at_paper_width():
    """At dvdp_compact width one cached step is the causal pass to 1e-5 (fed the same prefix).

    Over 32 free-running greedy steps an untrained unit-norm decoder amplifies 1e-7 rounding
    differences (the reference loop itself moves ~1e-4 between 1 and 2 threads), so the
    per-step identity is the one that can be asserted at this size.
    """
    torch.manual_seed(1)
    m = build_model(get_config("dvdp_compact")).eval()
    mem = torch.randn(1, 32, m.cfg.d_model, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        xy, cs = generate_pair(m.pos_decoder, m.ori_decoder, mem)
        torch.testing.assert_close(m.pos_decoder.teacher_forced(mem, xy), xy, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(m.ori_decoder.teacher_forced(mem, cs), cs, rtol=1e-5, atol=1e-5)
        ref = m.pos_decoder.generate(mem, use_cache=False)
    torch.testing.assert_close(xy[:, :8], ref[:, :8], rtol=1e-5, atol=1e-5)


def test_numpy_fps_is_bit_identical_to_torch_loop_with_invalid_points():
    g = torch.Generator().manual_seed(2)
    xyz = torch.rand(3, 400, 3, generator=g) * 4
    valid = torch.rand(3, 400, generator=g) > 0.3
    valid[2] = False
    valid[2, 7:10] = True  # fewer valid points than samples: chosen ones repeat
    xyz = torch.where(valid[..., None], xyz, torch.zeros_like(xyz))
    ref = _fps_torch(xyz, 40, valid)
    got = farthest_point_sample(xyz, 40, valid)
    assert got.dtype == torch.int64 and torch.equal(got, ref)
    assert valid.gather(1, got).all()
    assert set(got[2].tolist()) == {7, 8, 9}


@pytest.mark.parametrize("hw", [(480, 640), (64, 64), (50, 90)])
def test_preprocessor_equals_interpolate_then_normalise(hw):
    rgb = torch.randint(0, 256, (2, *hw, 3), dtype=torch.uint8, generator=torch.Generator().manual_seed(3))
    x = rgb.permute(0, 3, 1, 2).float() / 255.0
    if x.shape[-2:] != (64, 64):
        x = F.interpolate(x, size=(64, 64), mode="bilinear", align_corners=False)
    mean, std = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    ref = (x - mean) / std
    pre = ImagePreprocessor(64)
    got = pre(rgb)
    assert got.shape == (2, 3, 64, 64) and got.is_contiguous()
    torch.testing.assert_close(got, ref, rtol=0, atol=2e-6)
    cl = pre(rgb, channels_last=True)
    assert cl.is_contiguous(memory_format=torch.channels_last) and torch.equal(cl, got)


def test_inference_copy_folds_batchnorm_and_keeps_outputs():
    m = _tiny()
    b = synthetic_batch(np.random.default_rng(4), 1, (48, 64), TINY["num_points"])
    keys = set(m.state_dict())
    fast = inference_copy(m, channels_last=True, fold_bn=True)
    assert set(m.state_dict()) == keys  # original untouched (checkpoints keep their names)
    assert not any(isinstance(x, torch.nn.BatchNorm2d) for x in fast.modules())
    assert fold_batchnorm(fast) == 0
    with torch.no_grad():
        a, c = m.encode(b), fast.encode(b)
        torch.testing.assert_close(c, a, rtol=1e-5, atol=1e-5)
        pa, pc = m.decode(a), fast.decode(a)
    torch.testing.assert_close(pc["xy"], pa["xy"], rtol=1e-5, atol=1e-5)
    # training-mode BatchNorm is never folded (its batch statistics are not constants)
    assert fold_batchnorm(_tiny().train()) == 0


@pytest.mark.integration
def test_split_onnx_export_matches_eager(tmp_path):
    m = _tiny(num_points=6)
    b = synthetic_batch(np.random.default_rng(5), 1, (48, 64), 6)
    with torch.no_grad():
        ref = m.predict(b)
    enc, step = export_onnx_split(m, tmp_path, b, constant_folding=False)
    with torch.no_grad():
        again = m.predict(b)
    assert torch.equal(again["cs"], ref["cs"])  # exporting left the model (BatchNorm stats) alone
    got = SplitOnnxPolicy(enc, step, 6, threads=1).predict(b)
    for k in ("xy", "cs"):
        np.testing.assert_allclose(got[k], ref[k].numpy(), atol=1e-4, rtol=0)
    with pytest.raises(ValueError, match="no AR loop"):
        export_onnx_split(build_model(get_config("dvdp_no_ar", **TINY)), tmp_path, b)
