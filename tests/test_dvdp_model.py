"""DVDP network: paper shapes, decoder causality, AR == teacher forcing, uncertainty, fitting, I/O."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from dvdp_tiny import TINY, one_torch_thread  # noqa: F401 (autouse fixture)
from safetensors.torch import load_file, save_file

from policies.dvdp import (
    ConfigMismatchError,
    build_model,
    config_from_dict,
    config_to_dict,
    get_config,
    synthetic_batch,
)
from policies.dvdp.layers import (
    BackProjector,
    SetAbstraction,
    ball_query,
    farthest_point_sample,
    point_covariance,
)


@pytest.mark.integration
def test_paper_shapes_at_512():
    cfg = get_config("dvdp")
    torch.manual_seed(0)
    m = build_model(cfg).eval()
    b = synthetic_batch(np.random.default_rng(0), 1, (240, 320), cfg.num_points)
    enc = m.encoder
    with torch.no_grad():
        x = m.prepare(b)
        assert x.img.shape == (1, 3, 512, 512)
        f_dla = enc.rgb(x.img)
        assert f_dla.shape == (1, 64, 128, 128)  # F_DLA 128 x 128 x 64
        cells, f_gap, z = enc.fap(f_dla)
        assert f_gap.shape == (1, 2048) and z.shape == (1, 2048)
        # pooled-map identity: GAP of the piecewise-constant upsampled cells == mean of the cells
        up = torch.cat([torch.nn.functional.interpolate(c, size=(6, 6), mode="nearest") for c in cells], 1)
        torch.testing.assert_close(up.mean(dim=(2, 3)), f_gap, rtol=1e-5, atol=1e-6)
        tokens = enc.tokens(cells, z)
        assert tokens.shape == (1, 1 + 4 + 9 + 36 + 1, cfg.d_model)
        pc = enc.points(x.pc)
        assert pc["feat"].shape == (1, 64, 256)
        fused, att = enc.fuse(pc["feat"] + enc.pos_emb(pc["pts"]), tokens)
        assert fused.shape == (1, 64, cfg.d_model) and att.shape == (1, 64, 51)
        torch.testing.assert_close(att.sum(-1), torch.ones(1, 64))
        xy = m.pos_decoder.generate(fused)
        cs = m.ori_decoder.generate(fused)
    assert xy.shape == (1, 32, 2) and cs.shape == (1, 32, 2)
    torch.testing.assert_close(cs.norm(dim=-1), torch.ones(1, 32))


def _tiny_model(name: str = "dvdp", **kw):
    torch.manual_seed(0)
    return build_model(get_config(name, **{**TINY, **kw}))


def test_decoder_causality_and_ar_equals_teacher_forcing():
    m = _tiny_model().eval()
    b = synthetic_batch(np.random.default_rng(1), 2, (48, 64), 8)
    with torch.no_grad():
        mem = m.encode(b)
        for dec, tgt in ((m.pos_decoder, b["path_xy"]), (m.ori_decoder, m.targets(b)[1])):
            base = dec.teacher_forced(mem, tgt)
            k = 4
            changed = tgt.clone()
            changed[:, k] += 3.0
            out = dec.teacher_forced(mem, changed)
            # output t depends on inputs y_<t only: steps <= k are untouched, later ones move
            assert torch.equal(out[:, : k + 1], base[:, : k + 1])
            assert (out[:, k + 1 :] - base[:, k + 1 :]).abs().max() > 1e-4
            gen = dec.generate(mem)
            torch.testing.assert_close(dec.teacher_forced(mem, gen), gen, rtol=1e-5, atol=1e-5)
        pred = m.predict(b)
    torch.testing.assert_close(pred["cs"].norm(dim=-1), torch.ones(2, 8))


def test_uncertainty_matches_finite_differences_and_cache():
    cfg = get_config("dvdp", depth_stride=5)
    bp = BackProjector(cfg)
    rng = np.random.default_rng(2)
    H, W = 20, 30
    K = torch.tensor([[[40.0, 0.5, 14.5], [0.0, 42.0, 9.5], [0.0, 0.0, 1.0]]])
    depth = torch.from_numpy(rng.uniform(500, 4000, (1, H, W))).float()
    scale = torch.tensor([1000.0])
    out = bp(depth, scale, K, T_base_camera=torch.eye(4)[None])
    J = out["J"][0]  # (N,3) dX/d(raw depth)
    i, (v, u) = 7, (2 + 5 * 1, 2 + 5 * 1)  # pixel index 7 of the 4 x 6 grid is row 1, col 1
    h = 1.0
    plus, minus = depth.clone(), depth.clone()
    plus[0, v, u] += h
    minus[0, v, u] -= h
    fd = (
        bp(plus, scale, K, torch.eye(4)[None])["pts_cam"][0, i]
        - bp(minus, scale, K, torch.eye(4)[None])["pts_cam"][0, i]
    ) / (2 * h)
    torch.testing.assert_close(J[i], fd, rtol=1e-3, atol=1e-9)
    # Sigma = J sigma_d^2 J^T; its trace drives the pooling weight
    cov = point_covariance(out["J"], out["sigma_raw"])[0, i]
    z = depth[0, v, u] / 1000
    sigma_raw = (cfg.depth_sigma_a_m + cfg.depth_sigma_b_per_m * z**2) * 1000
    torch.testing.assert_close(cov, torch.outer(fd, fd) * sigma_raw**2, rtol=2e-3, atol=1e-12)
    w_expect = 1 / (1 + torch.trace(cov) / cfg.sigma_ref_m**2)
    torch.testing.assert_close(out["w"][0, i], w_expect, rtol=1e-4, atol=1e-7)
    # farther points are less certain
    far, near = depth.clone(), depth.clone()
    far[0, v, u], near[0, v, u] = 6000, 1000
    assert bp(far, scale, K)["w"][0, i] < bp(near, scale, K)["w"][0, i]
    # cached D: rebuilt only when K (or size) changes
    builds = bp.builds
    bp(depth, scale, K)
    assert bp.builds == builds
    bp(depth, scale, K * torch.tensor([[1.01], [1.0], [1.0]]))
    assert bp.builds == builds + 1


def test_uncertainty_pooling_weights_far_points_below_near_ones():
    """Two neighbourhoods of the same shape, one at 1 m and one at 4 m: the far one is damped."""
    cfg = get_config("dvdp", depth_stride=1)
    bp = BackProjector(cfg)
    H, W = 8, 16
    depth = torch.full((1, H, W), 1000.0)
    depth[0, :, W // 2 :] = 4000.0  # right half 4 m away
    K = torch.tensor([[[8.0, 0.0, W / 2 - 0.5], [0.0, 8.0, H / 2 - 0.5], [0.0, 0.0, 1.0]]])
    out = bp(depth, torch.tensor([1000.0]), K)
    w_near, w_far = out["w"][0].reshape(H, W)[:, : W // 2], out["w"][0].reshape(H, W)[:, W // 2 :]
    assert w_near.min() > 0.9 and w_far.max() < 0.5  # sigma_d(4 m) = 8.1 cm vs 6 mm at 1 m
    # Two balls, one of near points and one of far ones (each with its depth's mean weight):
    # pooling the same ReLU features must scale each ball's feature by its own weight, so the far
    # ball comes out damped against the near one (max_j w h_j = w max_j h_j for a constant w >= 0).
    near_pts = out["pts"][:, : H * W // 2]
    n = near_pts.shape[1]
    pts = torch.cat([near_pts, near_pts + torch.tensor([3.0, 0.0, 0.0])], 1)
    wn, wf = float(w_near.mean()), float(w_far.mean())
    w = torch.cat([torch.full((1, n), wn), torch.full((1, n), wf)], 1)
    pc = {"pts": pts, "valid": torch.ones(1, 2 * n, dtype=torch.bool), "w": w}
    torch.manual_seed(0)
    sa = SetAbstraction(2, 1.0, n, 0, (8, 8), weighted=True).eval()
    with torch.no_grad():
        weighted = sa(pc)
        sa.weighted = False
        plain = sa(pc)
    for i in range(2):
        far = bool(weighted["pts"][0, i, 0] > near_pts[0, :, 0].max() + 1.0)
        assert plain["feat"][0, i].abs().sum() > 0
        torch.testing.assert_close(weighted["feat"][0, i], plain["feat"][0, i] * (wf if far else wn))


def test_invalid_depth_masked_and_never_sampled():
    cfg = get_config("dvdp", depth_stride=2)
    bp = BackProjector(cfg)
    depth = torch.full((1, 10, 10), 2000.0)
    depth[0, :, :5] = 0  # left half invalid
    depth[0, 1, 9] = 60000  # beyond max depth (pixels sampled at 1, 3, 5, 7, 9)
    out = bp(depth, torch.tensor([1000.0]), torch.tensor([[[10.0, 0, 5], [0, 10.0, 5], [0, 0, 1]]]))
    valid = out["valid"][0].reshape(5, 5)
    assert not valid[:, :2].any() and valid[1:, 2:].all() and valid[0, 2:4].all() and not valid[0, 4]
    assert (out["w"][0][~out["valid"][0]] == 0).all()
    idx = farthest_point_sample(out["pts"], 8, out["valid"])
    assert out["valid"][0, idx[0]].all()


def test_fps_and_ball_query_match_reference_loops():
    g = torch.Generator().manual_seed(3)
    xyz = torch.rand(2, 50, 3, generator=g)
    valid = torch.ones(2, 50, dtype=torch.bool)
    idx = farthest_point_sample(xyz, 10, valid)
    for b in range(2):  # reference: the classic per-sample loop
        sel, dist = [0], torch.full((50,), 1e10)
        for _ in range(9):
            dist = torch.minimum(dist, ((xyz[b] - xyz[b, sel[-1]]) ** 2).sum(-1))
            sel.append(int(dist.argmax()))
        assert idx[b].tolist() == sel
    centres = xyz[:, :5]
    nbr = ball_query(xyz, centres, 0.3, 6, valid)
    d = torch.cdist(centres, xyz)
    for b in range(2):
        for s in range(5):
            inside = set(torch.nonzero(d[b, s] <= 0.3).flatten().tolist())
            got = set(nbr[b, s].tolist())
            assert got <= inside and len(got) == min(6, len(inside))


@pytest.mark.integration
def test_small_model_fits_eight_samples_through_both_streams():
    m = _tiny_model(dropout=0.0)
    b = synthetic_batch(np.random.default_rng(4), 8, (48, 64), 8)
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    loss, first = m.loss(b)
    loss.backward()
    rgb_grad = sum(p.grad.abs().sum() for p in m.encoder.rgb.parameters() if p.grad is not None)
    pts_grad = sum(p.grad.abs().sum() for p in m.encoder.points.parameters() if p.grad is not None)
    assert rgb_grad > 0 and pts_grad > 0
    opt.step()
    for _ in range(300):
        opt.zero_grad()
        loss, parts = m.loss(b)
        loss.backward()
        opt.step()
        if parts["loss"] < 0.03:
            break
    assert parts["loss"] < 0.03 < first["loss"], (first, parts)


def test_save_load_bit_identical_and_config_errors(tmp_path):
    m = _tiny_model().eval()
    b = synthetic_batch(np.random.default_rng(5), 2, (48, 64), 8)
    save_file(m.state_dict(), tmp_path / "m.safetensors")
    d = config_to_dict(m.cfg)
    assert d["model"] == "dvdp"
    m2 = build_model(config_from_dict(d)).eval()
    m2.load_state_dict(load_file(tmp_path / "m.safetensors"))
    with torch.no_grad():
        a, c = m.predict(b), m2.predict(b)
    assert torch.equal(a["xy"], c["xy"]) and torch.equal(a["cs"], c["cs"])
    with pytest.raises(ConfigMismatchError) as e:
        config_from_dict({**d, "bogus": 1})
    assert e.value.fields == ["bogus"]
    bad = dict(d)
    del bad["d_model"]
    with pytest.raises(ConfigMismatchError, match="d_model"):
        config_from_dict(bad)
    with pytest.raises(ConfigMismatchError, match="model"):
        config_from_dict({**d, "model": "nope"})
    with pytest.raises(ConfigMismatchError, match="widht"):
        get_config("dvdp", widht=3)
    with pytest.raises(ValueError, match="path_xy"):
        m.loss({**b, "path_xy": b["path_xy"][:, :4]})


def test_rollout_mix_feeds_the_decoders_their_own_rollout_and_keeps_ground_truth_targets():
    m = _tiny_model().eval()
    b = synthetic_batch(np.random.default_rng(3), 2, (48, 64), 8)
    with torch.no_grad():
        mem = m.encode(b)
        xy_t, cs_t = m.targets(b)
        roll = m.decode(mem)

        def manual(xy_in, cs_in):
            pos = (m.pos_decoder.teacher_forced(mem, xy_in) - xy_t).abs().sum(-1).mean()
            ori = (m.ori_decoder.teacher_forced(mem, cs_in) - cs_t).abs().sum(-1).mean()
            return m.cfg.loss_alpha * pos + m.cfg.loss_beta * ori

        plain, _ = m.loss(b)
        torch.testing.assert_close(plain, manual(xy_t, cs_t))  # p = 0: the paper's teacher forcing
        torch.testing.assert_close(m.loss(b, rollout_mix=1.0)[0], manual(roll["xy"], roll["cs"]))
        torch.manual_seed(5)
        half, _ = m.loss(b, rollout_mix=0.5)
        torch.manual_seed(5)
        assert torch.equal(half, m.loss(b, rollout_mix=0.5)[0])  # the draw comes from torch's RNG
        torch.manual_seed(5)
        pick = torch.rand(2, 8)[..., None] < 0.5
        want = manual(torch.where(pick, roll["xy"], xy_t), torch.where(pick, roll["cs"], cs_t))
        torch.testing.assert_close(half, want)
        assert 0 < int(pick.sum()) < 16
    # the gradient flows through the teacher-forced pass only, the rollout is a constant
    m.train()
    loss, _ = m.loss(b, rollout_mix=1.0)
    loss.backward()
    assert m.pos_decoder.inp.weight.grad is not None and m.pos_decoder.inp.weight.grad.abs().sum() > 0


def test_rollout_mix_ramps_from_zero_and_is_validated(tmp_path):
    from learning.train import TrainError, rollout_mix_at, train

    assert rollout_mix_at(0, 1000, 1.0, 0.5) == 0.0
    assert rollout_mix_at(250, 1000, 1.0, 0.5) == pytest.approx(0.5)
    assert rollout_mix_at(500, 1000, 1.0, 0.5) == rollout_mix_at(999, 1000, 1.0, 0.5) == 1.0
    assert rollout_mix_at(10, 1000, 0.4, 0.0) == 0.4
    assert rollout_mix_at(10, 1000, 0.0, 0.5) == 0.0
    with pytest.raises(TrainError, match="rollout_mix"):
        train(tmp_path, "dvdp_compact", tmp_path / "out", rollout_mix=1.5)
