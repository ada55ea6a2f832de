"""The kinematic head: paths plausible by construction, one decoding three ways, old checkpoints load."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from dvdp_tiny import TINY, one_torch_thread  # noqa: F401 (autouse fixture)

from learning import metrics as M
from policies.dvdp import build_model, config_from_dict, config_to_dict, get_config, synthetic_batch
from policies.dvdp.modeling_dvdp import KIN_MAX_STEP_M, KIN_MAX_TURN_RAD, integrate_steps


def _model(**kw):
    torch.manual_seed(0)
    return build_model(get_config("dvdp_compact_kinematic", **{**TINY, **kw}))


def test_integration_of_known_steps():
    # a quarter turn in place (lam = 1 after the turn is irrelevant: ds = 0), then 0.3 m straight
    # ahead in the new heading: ends at (0, 0.3) facing +y
    a = math.atanh(0.3 / KIN_MAX_STEP_M)
    b = math.atanh((math.pi / 4) / KIN_MAX_TURN_RAD)
    raw = torch.tensor([[[0.0, b, 0.0], [0.0, b, 0.0], [a, 0.0, 0.0]]], dtype=torch.float64)
    xy, cs, theta = integrate_steps(raw)
    torch.testing.assert_close(xy[0, -1], torch.tensor([0.0, 0.3], dtype=torch.float64), atol=1e-12, rtol=0)
    torch.testing.assert_close(
        theta[0, -1], torch.tensor(math.pi / 2, dtype=torch.float64), atol=1e-12, rtol=0
    )
    # lam = 1 turns first, then drives: one step of 0.2 m with a 60 deg turn travels at 60 deg
    b60 = math.atanh(math.radians(60) / KIN_MAX_TURN_RAD)
    xy, _, _ = integrate_steps(
        torch.tensor([[[math.atanh(0.2 / KIN_MAX_STEP_M), b60, 50.0]]], dtype=torch.float64)
    )
    want = 0.2 * torch.tensor([math.cos(math.radians(60)), math.sin(math.radians(60))], dtype=torch.float64)
    torch.testing.assert_close(xy[0, 0], want, atol=1e-9, rtol=0)


def test_any_increments_give_a_plausible_path():
    rng = torch.Generator().manual_seed(1)
    raw = torch.randn(200, 32, 3, generator=rng) * 4.0  # far into tanh's saturation too
    xy, cs, _ = integrate_steps(raw)
    yaw = M.yaw_from_cs(cs.numpy())
    bad = [M.plausibility_violation(xy[i].numpy(), yaw[i]) for i in range(len(xy))]
    assert [b for b in bad if b] == []
    # the pose head's paths are not: the same rule rejects a sideways first step
    assert M.plausibility_violation(np.array([[0.0, 0.1]]), np.array([0.0])) is not None


def test_decoding_with_and_without_cache_and_teacher_forcing_on_its_own_path_agree():
    m = _model().eval()
    b = synthetic_batch(np.random.default_rng(0), 2, (48, 64), TINY["num_points"])
    with torch.no_grad():
        mem = m.encode(b)
        xy, cs = m.pos_decoder.generate(mem, use_cache=True)
        xy_ref, cs_ref = m.pos_decoder.generate(mem, use_cache=False)
        torch.testing.assert_close(xy, xy_ref, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(cs, cs_ref, rtol=1e-5, atol=1e-5)
        # fed its own path, the teacher-forced pass reproduces it step for step
        xy_tf, cs_tf = m.teacher_forced(mem, xy, cs)
        torch.testing.assert_close(xy_tf, xy, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(cs_tf, cs, rtol=1e-5, atol=1e-5)
        out = m.predict(b)
    torch.testing.assert_close(out["xy"], xy)
    torch.testing.assert_close(out["cs"].norm(dim=-1), torch.ones(2, TINY["num_points"]))


def test_the_loss_trains_the_increments_towards_the_expert_path():
    m = _model()
    b = synthetic_batch(np.random.default_rng(3), 4, (48, 64), TINY["num_points"])
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    first = None
    for _ in range(40):
        loss, parts = m.loss(b, rollout_mix=0.3)
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = first or parts["pos_l1"]
    assert parts["pos_l1"] < 0.5 * first


def test_checkpoints_older_than_the_head_field_load_as_the_pose_head():
    d = config_to_dict(get_config("dvdp_compact"))
    del d["head"]
    assert config_from_dict(d).head == "pose"
    with pytest.raises(ValueError, match="head='wheels'"):
        get_config("dvdp_compact", head="wheels")


def test_a_pose_head_checkpoint_starts_a_kinematic_model_with_its_encoder(tmp_path):
    from learning.train import _init_from, save_checkpoint
    from policies.checkpoint import CheckpointError

    torch.manual_seed(1)
    pose = build_model(get_config("dvdp_compact", **TINY))
    ckpt = save_checkpoint(tmp_path / "pose.safetensors", pose, pose.cfg)
    kin = _model()
    got = _init_from(ckpt, kin, config_to_dict(kin.cfg))
    own = kin.state_dict()
    for k, v in pose.state_dict().items():
        if k.startswith("encoder.") or k.startswith("pos_decoder.layers."):
            assert torch.equal(own[k], v), k
    assert {"pos_decoder.inp.weight", "pos_decoder.head.weight", "pos_decoder.head.bias"} <= set(got["fresh"])
    assert got["loaded"] > 0 and got["model"] == "dvdp_compact"
    other = build_model(get_config("dvdp_compact_kinematic", **{**TINY, "d_model": 64}))
    with pytest.raises(CheckpointError, match=r"differs in \['d_model'"):
        _init_from(ckpt, other, config_to_dict(other.cfg))
