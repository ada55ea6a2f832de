"""The left-right mirror keeps a sample's geometry exact.

The check that matters: a flipped depth image, back-projected with the mirrored intrinsics,
distortion and extrinsic by the model's own back-projector, gives exactly the mirror image
(y -> -y in the base frame) of the original points, for a camera that is off-centre, yawed and
distorted, so no term of the mirror can be wrong without this failing.
"""

from __future__ import annotations

import math

import pytest
import torch

from policies.dvdp.configuration_dvdp import DVDPConfig
from policies.dvdp.layers import BackProjector
from policies.mirror import mirror_batch

H, W = 12, 16


def _rot_z(a: float) -> torch.Tensor:
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def _batch(b: int = 2, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    # optical (x right, y down, z forward) -> base (x forward, y left, z up), then a yaw and pitch
    r_body_optical = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]], dtype=torch.float64)
    pitch = torch.tensor(
        [[math.cos(0.2), 0.0, math.sin(0.2)], [0.0, 1.0, 0.0], [-math.sin(0.2), 0.0, math.cos(0.2)]],
        dtype=torch.float64,
    )
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = _rot_z(0.3) @ pitch @ r_body_optical
    T[:3, 3] = torch.tensor([0.29, 0.07, 0.3], dtype=torch.float64)  # off the centre line
    K = torch.tensor([[20.0, 0.0, 6.3], [0.0, 21.0, 5.1], [0.0, 0.0, 1.0]])  # cx off (W-1)/2
    return {
        "rgb": torch.randint(0, 256, (b, H, W, 3), generator=g, dtype=torch.uint8),
        "depth": torch.randint(500, 4000, (b, H, W), generator=g, dtype=torch.int32).to(torch.uint16),
        "depth_scale": torch.full((b,), 1000.0),
        "K": K.expand(b, 3, 3).clone(),
        "dist_coeffs": torch.tensor([0.05, -0.01, 0.002, 0.003, 0.001]).expand(b, 5).clone(),
        "T_base_camera": T.float().expand(b, 4, 4).clone(),
        "path_xy": torch.randn(b, 32, 2, generator=g),
        "path_yaw": torch.rand(b, 32, generator=g) * 2 - 1,
        "sample_id": torch.arange(b),
    }


def _points(batch: dict[str, torch.Tensor]) -> torch.Tensor:
    bp = BackProjector(DVDPConfig(depth_stride=1, min_depth_m=0.1, max_depth_m=8.0))
    out = bp(
        batch["depth"].int(), batch["depth_scale"], batch["K"], batch["T_base_camera"], batch["dist_coeffs"]
    )
    return out["pts"].reshape(-1, H, W, 3)  # (B,H,W,3) base frame


def test_flipped_depth_back_projects_to_the_mirrored_points():
    batch = _batch()
    mirrored = mirror_batch(batch, torch.tensor([True, True]))
    p, q = _points(batch), _points(mirrored)
    expect = p.flip(2) * torch.tensor([1.0, -1.0, 1.0])  # pixel (v, W-1-u) sees the mirror of (v, u)
    assert torch.allclose(q, expect, atol=1e-5), (q - expect).abs().max()
    # and the check can fail: without the intrinsics' and extrinsic's mirror the points are wrong
    naive = dict(batch, rgb=mirrored["rgb"], depth=mirrored["depth"])
    assert (_points(naive) - expect).abs().max() > 0.05


def test_the_path_is_mirrored_with_the_world():
    batch = _batch()
    m = mirror_batch(batch, torch.tensor([False, True]))
    assert torch.equal(m["path_xy"][1, :, 0], batch["path_xy"][1, :, 0])
    assert torch.equal(m["path_xy"][1, :, 1], -batch["path_xy"][1, :, 1])
    assert torch.equal(m["path_yaw"][1], -batch["path_yaw"][1])


def test_only_flagged_samples_change_and_twice_is_the_identity():
    batch = _batch(b=3)
    flip = torch.tensor([False, True, False])
    once = mirror_batch(batch, flip)
    for k, v in batch.items():
        assert torch.equal(once[k][0], v[0]) and torch.equal(once[k][2], v[2]), k
    assert not torch.equal(once["rgb"][1], batch["rgb"][1])
    assert torch.equal(once["sample_id"], batch["sample_id"])
    twice = mirror_batch(once, flip)
    for k, v in batch.items():
        assert torch.equal(twice[k], v), k


def test_a_centred_straight_camera_keeps_its_calibration():
    """The SCOUT Mini's D455: on the centre line, cx = (W-1)/2, no distortion: only pixels move."""
    b = _batch(b=1)
    T = torch.eye(4)
    T[:3, :3] = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    T[:3, 3] = torch.tensor([0.29, 0.0, 0.3])
    b.update(T_base_camera=T[None], dist_coeffs=torch.zeros(1, 5))
    b["K"][0, 0, 2] = (W - 1) / 2
    m = mirror_batch(b, torch.tensor([True]))
    for k in ("K", "dist_coeffs", "T_base_camera"):
        assert torch.allclose(m[k], b[k]), k


def test_bad_flip_masks_are_refused():
    batch = _batch()
    with pytest.raises(ValueError, match="bool"):
        mirror_batch(batch, torch.tensor([1, 0]))
    with pytest.raises(ValueError, match="rgb.*3 samples"):
        mirror_batch(_batch(b=3), torch.tensor([True, False]))


def test_mirror_averaged_prediction_is_exactly_left_right_equivariant():
    # Whatever the network's own bias, the averaged policy maps a mirrored frame to the mirrored path.
    from policies.dvdp import build_model, get_config
    from policies.mirror import predict_mirror_averaged

    torch.manual_seed(0)
    model = build_model(get_config("dvdp_compact")).eval()
    g = torch.Generator().manual_seed(1)
    batch = {
        "rgb": torch.randint(0, 255, (2, 48, 64, 3), dtype=torch.uint8, generator=g),
        "depth": torch.randint(500, 3000, (2, 48, 64), generator=g).float(),
        "depth_scale": torch.tensor([1000.0, 1000.0]),
        "K": torch.tensor([[40.0, 0, 31.5], [0, 40.0, 23.5], [0, 0, 1]]).expand(2, 3, 3).clone(),
        "T_base_camera": torch.eye(4).expand(2, 4, 4).clone(),
    }
    batch["T_base_camera"][:, :3, :3] = torch.tensor([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])
    batch["T_base_camera"][:, :3, 3] = torch.tensor([0.2, 0.0, 0.3])  # on the centre line
    flip = torch.ones(2, dtype=torch.bool)
    with torch.no_grad():
        avg = predict_mirror_averaged(model, batch)
        avg_of_mirror = predict_mirror_averaged(model, mirror_batch(batch, flip))
        plain, plain_of_mirror = model.predict(batch), model.predict(mirror_batch(batch, flip))
    sign = torch.tensor([1.0, -1.0])
    torch.testing.assert_close(avg_of_mirror["xy"], avg["xy"] * sign, atol=1e-5, rtol=0)
    torch.testing.assert_close(avg_of_mirror["cs"], avg["cs"] * sign, atol=1e-5, rtol=0)
    torch.testing.assert_close(avg["cs"].norm(dim=-1), torch.ones(2, avg["cs"].shape[1]))
    # the plain network is not equivariant, so the test above has something to prove
    assert not torch.allclose(plain_of_mirror["xy"], plain["xy"] * sign, atol=1e-3)
