"""D455 simulation: geometry (K, planar depth, alignment), noise model, switches, determinism."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2
import mujoco
import numpy as np
import pytest

from cosim.sim.sensors import corruptors as C
from cosim.sim.sensors.d455 import D455, D455Config, D455Imperfections, intrinsics_from_fov

W, H = 320, 240  # small modes keep the software renderer fast; geometry scales exactly


def scene_xml(wall_x: float = 2.2, extra: str = "") -> str:
    """Robot with the internals.md sensor names; camera 0.2 m ahead of base, 0.3 m up, looks +x."""
    return f"""
<mujoco>
  <visual><global offwidth="1280" offheight="800"/></visual>
  <asset><material name="glow" rgba="1 0 0 1" emission="1"/></asset>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" castshadow="false"/>
    <geom name="floor" type="plane" size="10 10 0.1" rgba="0.4 0.4 0.4 1"/>
    <geom name="wall_front" type="box" pos="{wall_x + 0.05} 0 1" size="0.05 6 2" rgba="0.8 0.8 0.8 1"/>
    {extra}
    <body name="base_link" pos="0 0 0">
      <freejoint name="base_free"/>
      <geom name="chassis" type="box" size="0.15 0.1 0.05" pos="0 0 0.1" rgba="0.2 0.2 0.2 1"/>
      <camera name="d455_color" pos="0.2 0 0.3" xyaxes="0 -1 0 0 0 1" fovy="60"/>
      <site name="d455_depth" pos="0.2 0.059 0.3" xyaxes="0 -1 0 0 0 1"/>
    </body>
  </worldbody>
</mujoco>"""


def make(extra: str = "", wall_x: float = 2.2, **cfg):
    model = mujoco.MjModel.from_xml_string(scene_xml(wall_x, extra))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    imp = cfg.pop("imperfections", D455Imperfections())
    seed = cfg.pop("seed", 0)
    cam = D455(
        model,
        data,
        D455Config(width=cfg.pop("width", W), height=cfg.pop("height", H), imperfections=imp, **cfg),
        rng=seed,
    )
    return model, data, cam


def only(**on) -> D455Imperfections:
    """Imperfections with everything off except those named."""
    off = dict(
        depth_noise=False,
        depth_range=False,
        occlusion=False,
        ir_dropout_rate=0.0,
        motion_blur=False,
        shot_noise=0.0,
        read_noise=0.0,
    )
    off.update(on)
    return D455Imperfections(**off)


def test_intrinsics_from_fov_fits_inside_device_fov():
    K = intrinsics_from_fov(640, 480, 90.0, 65.0)
    assert K[0, 0] == K[1, 1]
    hfov = 2 * np.degrees(np.arctan(320 / K[0, 0]))
    vfov = 2 * np.degrees(np.arctan(240 / K[1, 1]))
    assert vfov == pytest.approx(65.0) and hfov < 90.0
    K = intrinsics_from_fov(1280, 800, 90.0, 65.0)  # native 16:10 mode: close to both FOVs
    assert 2 * np.degrees(np.arctan(640 / K[0, 0])) == pytest.approx(90.0, abs=0.01)
    with pytest.raises(ValueError, match="FOV"):
        intrinsics_from_fov(640, 480, 190, 65)


def test_wall_at_2m_mean_and_noise_sigma_match_model():
    _, _, cam = make(imperfections=only(depth_noise=True))
    clean = cam.render_clean_depth()
    centre = clean[H // 2 - 20 : H // 2 + 20, W // 2 - 40 : W // 2 + 40]
    assert np.all(np.abs(centre - 2.0) < 2e-3)  # planar depth of a fronto-parallel wall is constant
    zs = np.stack([cam.render_aligned_depth_m() for _ in range(4)])[
        :, H // 2 - 20 : H // 2 + 20, W // 2 - 40 : W // 2 + 40
    ]
    assert np.all(zs > 0)
    assert abs(zs.mean() - 2.0) < 0.01
    model_sigma = cam.depth_chain["noise"].model_sigma(2.0, cam.ctx)
    assert model_sigma == pytest.approx(4 * 0.08 / (cam.K_depth_imager[0, 0] * 0.095))
    assert abs(zs.std() / model_sigma - 1.0) < 0.25
    raw = cam.render_aligned_depth()
    assert raw.dtype == np.uint16 and abs(np.median(raw[H // 2, W // 2 - 40 : W // 2 + 40]) - 2000) <= 20


def test_depth_at_pixel_equals_mj_ray_through_pixel():
    extra = """<geom name="clutter_ball" type="sphere" pos="1.3 0.3 0.5" size="0.25" rgba="1 0 0 1"/>
               <geom name="clutter_tilt" type="box" pos="1.6 -0.4 0.4" euler="0 0 35" size="0.2 0.2 0.4"/>"""
    model, data, cam = make(extra, imperfections=only())
    z = cam.render_clean_depth()
    T = cam.camera_pose_world()
    Kinv = np.linalg.inv(cam.K)
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "base_link")
    rng = np.random.default_rng(3)
    pix = np.c_[rng.integers(0, W, 60), rng.integers(0, H, 60)]
    checked = 0
    for u, v in pix:
        ray_opt = Kinv @ np.array([u, v, 1.0])  # z component 1: planar depth = range / |ray_opt|
        ray_w = T[:3, :3] @ (ray_opt / np.linalg.norm(ray_opt))
        gid = np.zeros(1, np.int32)
        rng_m = mujoco.mj_ray(model, data, T[:3, 3], ray_w, None, 1, bid, gid)
        if rng_m < 0:
            assert z[v, u] == 0.0
            continue
        planar = rng_m / np.linalg.norm(ray_opt)
        assert z[v, u] == pytest.approx(planar, abs=3e-3 + 1e-3 * planar), (
            u,
            v,
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, gid[0]),
        )
        assert abs(rng_m - planar) > 1e-3 or abs(u - (W - 1) / 2) < 20  # range != planar off-axis
        checked += 1
    assert checked > 40


def _blob_centroid(img: np.ndarray) -> np.ndarray:
    mask = (img[..., 0] > 90) & (img[..., 1] < 50) & (img[..., 2] < 50)
    assert mask.sum() > 5
    v, u = np.nonzero(mask)
    return np.array([u.mean(), v.mean()])


@pytest.mark.parametrize("distortion", [(0, 0, 0, 0, 0), (-0.05, 0.02, 0.001, -0.001, 0.0)])
def test_projecting_a_3d_point_with_K_lands_on_its_rendered_pixel(distortion):
    pts = [(1.5, 0.4, 0.6), (1.2, -0.5, 0.15), (1.8, 0.0, 0.3)]
    extra = "".join(  # emissive, so the whole disc is red whatever the lighting
        f'<geom name="clutter_{i}" type="sphere" pos="{x} {y} {z}" size="0.04" material="glow"/>'
        for i, (x, y, z) in enumerate(pts)
    )
    _, _, cam = make(extra, imperfections=only(), distortion=distortion)
    cam._update_scene()
    img = cam.render_color()
    info = cam.camera_info()
    T_cw = np.linalg.inv(cam.camera_pose_world())
    for p in pts:
        pc = T_cw[:3, :3] @ np.array(p) + T_cw[:3, 3]
        uv, _ = cv2.projectPoints(pc[None], np.zeros(3), np.zeros(3), info["K"], info["D"])
        # isolate this sphere: crop a window round the prediction
        u0, v0 = np.round(uv.ravel()).astype(int)
        win = img[max(v0 - 12, 0) : v0 + 13, max(u0 - 12, 0) : u0 + 13]
        c = _blob_centroid(win) + [max(u0 - 12, 0), max(v0 - 12, 0)]
        assert np.linalg.norm(c - uv.ravel()) <= 1.0, (p, c, uv)


def test_aligned_depth_and_colour_agree_at_edges():
    extra = '<geom name="clutter_box" type="box" pos="1.2 0.2 0.5" size="0.1 0.3 0.5" rgba="0 0 1 1"/>'
    _, _, cam = make(extra, imperfections=only())
    cam._update_scene()
    img = cam.render_color(update=False).astype(int)
    z = cam.render_aligned_depth_m(update=False)
    for v in (H // 2 - 10, H // 2, H // 2 + 10):
        blue = (img[v, :, 2] > 150) & (img[v, :, 0] < 80)
        near = (z[v] > 0) & (z[v] < 1.5)
        assert blue.sum() > 10
        cols_c, cols_d = np.nonzero(blue)[0], np.nonzero(near)[0]
        assert abs(cols_c.min() - cols_d.min()) <= 1 and abs(cols_c.max() - cols_d.max()) <= 1


def test_stereo_occlusion_band_width_and_side():
    """A box at 1 m before a wall at 2 m: holes beside its edges, as wide as the disparity jump."""
    extra = '<geom name="clutter_box" type="box" pos="1.3 0 0.5" size="0.1 0.15 0.5" rgba="0 0 1 1"/>'
    _, _, cam = make(extra, imperfections=only(occlusion=True))
    clean = cam.render_clean_depth()
    z = cam.render_aligned_depth_m()
    row = H // 2
    holes = np.nonzero((z[row] == 0) & (clean[row] > 0))[0]
    box = np.nonzero(np.abs(clean[row] - 1.0) < 0.01)[0]
    f = cam.K[0, 0]
    # the right imager (36 mm right of colour) cannot see the wall just left of the box, the
    # left imager (59 mm left) the wall just right of it; widths are the disparity jumps
    left_band = holes[holes < box.min()]
    right_band = holes[holes > box.max()]
    exp_left = f * abs(cam.left_offset_m + 0.095) * (1 / 1.0 - 1 / 2.0)
    exp_right = f * abs(cam.left_offset_m) * (1 / 1.0 - 1 / 2.0)
    assert abs(len(left_band) - exp_left) <= 1.5 and left_band.max() == box.min() - 1
    assert abs(len(right_band) - exp_right) <= 1.5 and right_band.min() == box.max() + 1
    assert np.array_equal(z[row][z[row] > 0], clean[row][z[row] > 0])  # only holes, nothing else


def test_imperfections_off_give_the_clean_signal_exactly():
    extra = '<geom name="clutter_box" type="box" pos="1.0 0.2 0.5" size="0.1 0.3 0.5" rgba="0 0 1 1"/>'
    imp = D455Imperfections(
        enabled=False,
        ir_dropout_rate=0.2,
        purple_tint=1.0,
        exposure_gain=1.5,
        color_frame_drop=0.5,
        depth_frame_drop=0.5,
    )
    _, _, cam = make(extra, imperfections=imp)
    cam._update_scene()
    clean_c, clean_z = cam.render_clean_color(update=False), cam.render_clean_depth(update=False)
    for _ in range(3):
        assert np.array_equal(cam.render_color(update=False), clean_c)
        assert np.array_equal(cam.render_aligned_depth(update=False), cam.depth_to_raw(clean_z))
    # every corruptor individually: on changes the signal, scale 0 restores it bit-exactly
    imp_on = D455Imperfections(
        ir_dropout_rate=0.2, purple_tint=1.0, exposure_gain=1.5, color_gains=(1.1, 0.9, 1.0)
    )
    _, _, cam = make(extra, imperfections=imp_on)
    cam._update_scene()
    cam.ctx.omega_opt = np.array([0.0, 2.0, 0.0])  # turning: blur is visible
    cam.depth_chain["range"].max_m = 1.5  # the wall at 2 m is then out of range
    for chain, clean in ((cam.depth_chain, clean_z), (cam.color_chain, clean_c)):
        for name in chain.names():
            c = chain[name]
            assert not np.array_equal(c(clean, cam.ctx), clean), name
            c.scale = 0.0
            assert c(clean, cam.ctx) is clean, name
            c.scale, c.enabled = 1.0, False
            assert c(clean, cam.ctx) is clean, name


def test_every_stream_is_deterministic_for_a_seed():
    imp = D455Imperfections(ir_dropout_rate=0.05, purple_tint=0.5, exposure_jitter=0.1, color_frame_drop=0.3)
    outs = []
    for seed in (7, 7, 8):
        _, _, cam = make(imperfections=imp, seed=seed, color_rate_hz=30.0, depth_rate_hz=30.0)
        frames = [cam.step(k / 30.0) for k in range(5)]
        outs.append(frames)
    for fa, fb in zip(outs[0], outs[1], strict=True):
        assert fa.keys() == fb.keys()
        assert all(np.array_equal(fa[k], fb[k]) for k in fa)
    assert any(
        fa.keys() != fc.keys() or any(not np.array_equal(fa[k], fc[k]) for k in fa)
        for fa, fc in zip(outs[0], outs[2], strict=True)
    )


def test_streams_render_at_their_own_sim_rate_and_not_when_disabled(monkeypatch):
    _, _, cam = make(imperfections=only(), color_rate_hz=15.0, depth_rate_hz=5.0)
    calls = {"c": 0, "d": 0}
    monkeypatch.setattr(
        cam,
        "render_clean_color",
        lambda update=True: calls.__setitem__("c", calls["c"] + 1) or np.zeros((H, W, 3), np.uint8),
    )
    monkeypatch.setattr(
        cam,
        "render_clean_depth",
        lambda update=True: calls.__setitem__("d", calls["d"] + 1) or np.zeros((H, W), np.float32),
    )
    n = {"color": 0, "depth": 0}
    for k in range(200):  # 2 s of 100 Hz ticks
        for key in cam.step(k * 0.01):
            n[key] += 1
    assert n == {"color": 30, "depth": 10} and calls == {"c": 30, "d": 10}
    cam.config.enable_depth = False
    for k in range(200, 300):
        assert "depth" not in cam.step(k * 0.01)
    assert calls["d"] == 10


def test_no_frame_before_first_frame_after_s_then_the_rate_grid_from_there():
    _, _, cam = make(imperfections=only(), color_rate_hz=10.0, depth_rate_hz=10.0, first_frame_after_s=0.3)
    stamps = [t for k in range(100) if cam.step(t := 0.02 + k * 0.01)]  # first step at 0.02 s
    assert stamps[:3] == pytest.approx([0.32, 0.42, 0.52])
    assert len(stamps) == 7  # 0.32 .. 0.92 s, nothing rendered before


def test_bad_input_names_what_and_where():
    model = mujoco.MjModel.from_xml_string(scene_xml())
    data = mujoco.MjData(model)
    with pytest.raises(ValueError, match="no camera named 'nope'"):
        D455(model, data, D455Config(camera="nope"))
    with pytest.raises(ValueError, match=r"d455\.imperfections: unknown key"):
        D455Config.from_dict({"imperfections": {"nois": 1}})
    with pytest.raises(ValueError, match="outside"):
        D455Config(width=4000)
    with pytest.raises(ValueError, match="rate"):
        C.IRDropout(rate=2.0)


def test_T_base_camera_maps_optical_axes_onto_base_frame():
    _, _, cam = make(imperfections=only())
    T = cam.T_base_camera()
    assert np.allclose(T[:3, 3], [0.2, 0.0, 0.3])
    assert np.allclose(T[:3, 2], [1, 0, 0])  # optical z -> base x (forward)
    assert np.allclose(T[:3, 0], [0, -1, 0])  # optical x (right) -> base -y
    assert np.allclose(T[:3, 1], [0, 0, -1])  # optical y (down) -> base -z
    assert cam.left_offset_m == pytest.approx(-0.059)


def test_colour_noise_table_path_is_bit_identical_to_the_per_pixel_formula():
    """ShotReadNoise on uint8 frames (sigma from a 256-level table) vs its float path."""
    from cosim.sim.sensors.corruptors import ShotReadNoise

    x = np.random.default_rng(1).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    fast = ShotReadNoise(np.random.default_rng(9), shot=0.4, read=2.0)
    plain = ShotReadNoise(np.random.default_rng(9), shot=0.4, read=2.0)
    for scale in (1.0, 1.0, 2.5, 0.3):  # the table follows a changed scale (a lighting fault)
        fast.scale = plain.scale = scale
        assert np.array_equal(fast.apply(x, None), plain.apply(x.astype(np.float32), None))
    flipped = np.flipud(x)  # a negative-stride view, as a flip in a chain would hand over
    assert np.array_equal(fast.apply(flipped, None), plain.apply(flipped.astype(np.float32), None))


TWO_SCENES = [
    """<mujoco><visual><global offwidth="160" offheight="120"/></visual>
    <asset><texture name="t" type="2d" builtin="checker" width="64" height="64" rgb1="1 0 0" rgb2="0 0 1"/>
    <material name="m" texture="t" texrepeat="4 4"/></asset>
    <worldbody><light pos="0 0 3"/><geom type="plane" size="4 4 .1" material="m"/>
    <geom type="box" size=".3 .2 .4" pos="1.5 .2 .4" rgba=".2 .8 .2 1"/>
    <camera name="c" pos="-1 0 .6" xyaxes="0 -1 0 .3 0 1"/></worldbody></mujoco>""",
    """<mujoco><visual><global offwidth="160" offheight="120"/></visual>
    <worldbody><light pos="1 1 2" dir="0 0 -1"/><geom type="plane" size="3 3 .1" rgba=".5 .5 .5 1"/>
    <geom type="sphere" size=".25" pos="1 -.3 .25" rgba="1 1 0 1"/>
    <geom type="cylinder" size=".1 .5" pos="2 .5 .5"/>
    <camera name="c" pos="-.5 0 .4" xyaxes="0 -1 0 .2 0 1"/></worldbody></mujoco>""",
]


@pytest.mark.integration
def test_pooled_offscreen_renderer_matches_mujoco_renderer_bit_for_bit_across_models():
    """The D455's renderer (GL contexts reused across models) vs a fresh mujoco.Renderer per model."""
    from cosim.sim.sensors.offscreen import OffscreenRenderer, pooled_contexts

    for xml in [*TWO_SCENES, TWO_SCENES[0]]:  # the third reuses a context that rendered another model
        model = mujoco.MjModel.from_xml_string(xml)
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        before = pooled_contexts(160, 120)
        ours = OffscreenRenderer(model, 120, 160)
        assert pooled_contexts(160, 120) == max(before - 1, 0)
        with mujoco.Renderer(model, 120, 160) as ref:
            for depth in (False, True):
                for r in (ours, ref):
                    r.update_scene(data, camera=0)
                    (r.enable_depth_rendering if depth else r.disable_depth_rendering)()
                got, want = ours.render(), ref.render()
                assert got.dtype == want.dtype and np.array_equal(got, want), (
                    "depth" if depth else "colour",
                    xml[:40],
                )
                assert np.ptp(want) > 0  # something was drawn
        ours.close()
        assert pooled_contexts(160, 120) >= 1
    with pytest.raises(RuntimeError, match="after close"):
        ours.render()
