"""Simulated Intel RealSense D455: colour (rgb8) and depth aligned to colour (16UC1, mm).

No transport here: the camera node (lead) calls ``D455.step(now)`` every tick and publishes
what comes back, with ``camera_info()`` for both streams (realsense-ros publishes the colour
intrinsics on ``aligned_depth_to_color/camera_info`` too).

Geometry and sources
--------------------
- Colour field of view 90 x 65 deg (H x V), depth 87 x 58 deg, stereo baseline 95 mm:
  Intel RealSense D400 Series Product Family Datasheet (doc 337029, rev. 013+), D455 tables
  ("RGB FOV 90 x 65", "Depth FOV 87 x 58", "Baseline 95 mm"). The native colour mode is
  1280 x 800 (16:10), depth 1280 x 720.
- A mode whose aspect ratio differs from the FOV ratio (e.g. 640 x 480) is a crop of the
  sensor with square pixels: ``f = max(W/2 / tan(hfov/2), H/2 / tan(vfov/2))``, so the image
  never sees more than the device does in either direction. At 640 x 480 this gives
  fx = fy = 376.7 px (HFOV 80.7 deg), close to the 380-390 px that D455 units report.
- Principal point at the image centre in the ROS/OpenCV convention (pixel centres at
  integers): ``cx = (W - 1) / 2``; that is where MuJoCo's optical axis falls.
- Depth noise: Intel white paper "Tuning depth cameras for best performance" (Grunnet-Jepsen
  et al.), RMS error ``z^2 * subpixel / (f * B)`` with subpixel about 0.08 px; minimum
  distance from the 126 px disparity search range.
- MuJoCo renders planar z-depth (distance along the optical axis) and the far plane where no
  geometry was hit. Planar z is exactly what the RealSense reports (Z, not range), so it is
  kept; far-plane pixels become 0 ("no data") as in realsense-ros.

Rendering cost with the software rasteriser (llvmpipe via EGL) is dominated by shadow maps,
so shadows are a quality setting, off by default (see ``RenderQuality``).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import mujoco
import numpy as np

from cosim.sim.sensors import corruptors as C
from cosim.sim.sensors.offscreen import OffscreenRenderer
from robots.scout_mini.model import R_MJCAM_OPTICAL

log = logging.getLogger(__name__)

__all__ = [
    "RenderQuality",
    "D455Imperfections",
    "D455Config",
    "D455",
    "intrinsics_from_fov",
    "sample_render_quality",
    "gl_backend",
]


def intrinsics_from_fov(width: int, height: int, hfov_deg: float, vfov_deg: float) -> np.ndarray:
    """3 x 3 K for a square-pixel mode that fits inside the device's H x V field of view."""
    if width <= 0 or height <= 0:
        raise ValueError(f"intrinsics_from_fov: width/height must be positive, got {width}x{height}")
    if not (0 < hfov_deg < 180 and 0 < vfov_deg < 180):
        raise ValueError(f"intrinsics_from_fov: FOV must be in (0, 180) deg, got {hfov_deg} x {vfov_deg}")
    f = max(
        width / 2 / math.tan(math.radians(hfov_deg) / 2), height / 2 / math.tan(math.radians(vfov_deg) / 2)
    )
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


@dataclass
class RenderQuality:
    """Renderer settings that trade realism for speed.

    Measured on llvmpipe (this repo's bench, 640 x 480): shadows off costs about the same as a
    depth render; each shadow-casting light adds a shadow-map pass whose cost grows with
    ``shadow_size``^2. Default: no shadows, so lockstep runs stay fast; data generation
    should call ``sample_render_quality`` to randomise.
    """

    shadows: bool = False
    shadow_size: int = 1024
    reflections: bool = False
    skybox: bool = True


def sample_render_quality(rng: np.random.Generator, p_shadows: float = 0.5) -> RenderQuality:
    """Randomised quality for dataset generation: shadows on with ``p_shadows``, size 512..2048."""
    on = bool(rng.random() < p_shadows)
    return RenderQuality(shadows=on, shadow_size=int(rng.choice([512, 1024, 2048])))


@dataclass
class D455Imperfections:
    """Parameters of every imperfection; ``enabled=False`` switches all of them off."""

    enabled: bool = True
    # depth
    depth_noise: bool = True
    depth_sigma_px: float = 0.08
    depth_subpixel_steps: int = 32
    depth_range: bool = True
    min_range_m: float | None = None  # None: from the 126 px disparity search range
    max_range_m: float = 10.0
    occlusion: bool = True
    ir_dropout_rate: float = 0.002
    ir_dropout_blob_px: int = 8
    depth_frame_drop: float = 0.0
    # colour
    motion_blur: bool = True
    color_gains: tuple[float, float, float] = (1.0, 1.0, 1.0)
    purple_tint: float = 0.0
    exposure_gain: float = 1.0
    exposure_jitter: float = 0.0
    shot_noise: float = 0.25
    read_noise: float = 1.5
    color_frame_drop: float = 0.0

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "imperfections") -> D455Imperfections:
        """Build from a scenario mapping; unknown keys are an error naming ``where``."""
        return _from_dict(cls, d, where)


@dataclass
class D455Config:
    """Camera configuration. Defaults: 640 x 480 colour and aligned depth at 15 Hz sim time."""

    width: int = 640
    height: int = 480
    color_rate_hz: float = 15.0
    depth_rate_hz: float = 15.0
    # No frame before this long after the sensor's first step (its episode start): dataset
    # generation wants only the frame on the docking-start tick, not one at t = 0 as well.
    first_frame_after_s: float = 0.0
    enable_color: bool = True
    enable_depth: bool = True
    color_hfov_deg: float = 90.0
    color_vfov_deg: float = 65.0
    depth_hfov_deg: float = 87.0
    depth_vfov_deg: float = 58.0
    depth_mode: tuple[int, int] | None = None  # depth imager (W, H); None: same as colour
    baseline_m: float = 0.095
    depth_scale: float = 1000.0  # raw units per metre (16UC1 millimetres)
    exposure_s: float = 0.01
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)  # k1 k2 p1 p2 k3
    camera: str = "d455_color"
    depth_site: str = "d455_depth"
    base_body: str = "base_link"
    run_kinematics: bool = True  # recompute camera poses from qpos/mocap before rendering
    quality: RenderQuality = field(default_factory=RenderQuality)
    imperfections: D455Imperfections = field(default_factory=D455Imperfections)

    def __post_init__(self):
        if self.width > 1280 or self.height > 800 or self.width <= 0 or self.height <= 0:
            raise ValueError(
                f"D455Config: {self.width}x{self.height} outside the device's 1280x800 colour modes"
            )
        for name in ("color_rate_hz", "depth_rate_hz"):
            r = getattr(self, name)
            if not 0 < r <= 90:
                raise ValueError(f"D455Config.{name}: must be in (0, 90] Hz, got {r}")
        if not (math.isfinite(self.first_frame_after_s) and self.first_frame_after_s >= 0):
            raise ValueError(
                f"D455Config.first_frame_after_s: must be finite and >= 0, got {self.first_frame_after_s!r}"
            )
        if len(self.distortion) != 5:
            raise ValueError(
                f"D455Config.distortion: 5 plumb_bob coefficients expected, got {self.distortion!r}"
            )

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "d455") -> D455Config:
        d = dict(d)
        q = d.pop("quality", None)
        imp = d.pop("imperfections", None)
        cfg = _from_dict(cls, d, where)
        if q is not None:
            cfg.quality = _from_dict(RenderQuality, q, f"{where}.quality")
        if imp is not None:
            cfg.imperfections = D455Imperfections.from_dict(imp, f"{where}.imperfections")
        return cfg


def _from_dict(cls, d: dict[str, Any], where: str):
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; expected some of {sorted(names)}")
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
    return cls(**kw)


class _Gate:
    """Fires at a fixed sim-time rate; skips missed slots instead of bursting to catch up."""

    def __init__(self, rate_hz: float, first_after_s: float = 0.0):
        self.period = 1.0 / rate_hz
        self.first_after_s = first_after_s
        self.next_t: float | None = None

    def due(self, now: float) -> bool:
        if self.next_t is None and self.first_after_s > 0:
            self.next_t = now + self.first_after_s
        if self.next_t is None or now >= self.next_t - 1e-9:
            base = now if self.next_t is None or now - self.next_t >= self.period else self.next_t
            self.next_t = base + self.period
            return True
        return False


def gl_backend() -> str:
    """The OpenGL renderer string of the current context (e.g. 'llvmpipe ...'), if readable."""
    try:
        from OpenGL import GL

        return GL.glGetString(GL.GL_RENDERER).decode() + " / " + GL.glGetString(GL.GL_VERSION).decode()
    except Exception as exc:  # no context, or PyOpenGL missing
        return f"unknown ({exc.__class__.__name__})"


class D455:
    """Renders colour and aligned depth of camera ``config.camera`` from ``(model, data)``.

    The constructor sets the camera's ``fovy`` (and clears explicit sensor intrinsics) in
    ``model`` so that MuJoCo's projection equals the published ``K``, and sets
    ``model.vis.quality.shadowsize``: give it the sensor process's own model copy.
    ``data`` must hold the world's current state (``qpos``/mocap); with
    ``run_kinematics`` the camera pose is recomputed before each render.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        config: D455Config | None = None,
        rng: np.random.Generator | int | None = None,
    ):
        self.model, self.data = model, data
        self.config = cfg = config or D455Config()
        rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self.cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, cfg.camera)
        if self.cam_id < 0:
            raise ValueError(f"D455: model has no camera named {cfg.camera!r} (config.camera)")
        self.W, self.H = cfg.width, cfg.height
        self.K = intrinsics_from_fov(self.W, self.H, cfg.color_hfov_deg, cfg.color_vfov_deg)
        dw, dh = cfg.depth_mode or (self.W, self.H)
        self.K_depth_imager = intrinsics_from_fov(dw, dh, cfg.depth_hfov_deg, cfg.depth_vfov_deg)
        self.D = np.asarray(cfg.distortion, dtype=np.float64)
        # Make MuJoCo's projection match K: square pixels, centred, vertical FOV from fy.
        model.cam_fovy[self.cam_id] = math.degrees(2 * math.atan(self.H / 2 / self.K[1, 1]))
        if hasattr(model, "cam_sensorsize"):
            model.cam_sensorsize[self.cam_id] = 0.0
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.W)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.H)
        # Without shadows the shadow map is never drawn, but MjrContext still allocates it (a 2048^2
        # map costs ~25 ms a renderer on llvmpipe): keep it minimal then.
        model.vis.quality.shadowsize = int(cfg.quality.shadow_size) if cfg.quality.shadows else 64
        self._renderer: OffscreenRenderer | None = None
        self.left_offset_m = self._depth_site_offset()
        self.ctx = C.FrameContext(
            fx=float(self.K[0, 0]),
            depth_fx=float(self.K_depth_imager[0, 0]),
            baseline_m=cfg.baseline_m,
            left_offset_m=self.left_offset_m,
            right_offset_m=self.left_offset_m + cfg.baseline_m,
            exposure_s=cfg.exposure_s,
        )
        self.depth_chain, self.color_chain, self.depth_drop, self.color_drop = self._make_chains(rng)
        self._maps = self._distortion_maps() if np.any(self.D != 0) else None
        self._gates = {
            "color": _Gate(cfg.color_rate_hz, cfg.first_frame_after_s),
            "depth": _Gate(cfg.depth_rate_hz, cfg.first_frame_after_s),
        }
        self._last_pose: tuple[float, np.ndarray] | None = None
        self._far = 0.0

    # ------------------------------------------------------------------ setup
    def _make_chains(self, rng: np.random.Generator):
        imp = self.config.imperfections
        names = [
            "range",
            "occlusion",
            "ir_dropout",
            "noise",
            "blur",
            "cast",
            "exposure",
            "sensor",
            "drop_color",
            "drop_depth",
        ]
        g = C.spawn(rng, names)
        depth = C.Chain(
            [
                (
                    "range",
                    C.DepthRange(
                        g["range"], min_m=imp.min_range_m, max_m=imp.max_range_m, enabled=imp.depth_range
                    ),
                ),
                ("occlusion", C.StereoOcclusion(g["occlusion"], enabled=imp.occlusion)),
                (
                    "ir_dropout",
                    C.IRDropout(
                        g["ir_dropout"],
                        rate=imp.ir_dropout_rate,
                        blob_px=imp.ir_dropout_blob_px,
                        enabled=imp.ir_dropout_rate > 0,
                    ),
                ),
                (
                    "noise",
                    C.StereoDepthNoise(
                        g["noise"],
                        sigma_px=imp.depth_sigma_px,
                        subpixel_steps=imp.depth_subpixel_steps,
                        enabled=imp.depth_noise,
                    ),
                ),
            ]
        )
        color = C.Chain(
            [
                ("blur", C.MotionBlur(g["blur"], enabled=imp.motion_blur)),
                (
                    "cast",
                    C.ColorCast(
                        g["cast"],
                        gains=imp.color_gains,
                        purple=imp.purple_tint,
                        enabled=imp.purple_tint > 0 or any(x != 1.0 for x in imp.color_gains),
                    ),
                ),
                (
                    "exposure",
                    C.ExposureGain(
                        g["exposure"],
                        gain=imp.exposure_gain,
                        jitter=imp.exposure_jitter,
                        enabled=imp.exposure_gain != 1.0 or imp.exposure_jitter > 0,
                    ),
                ),
                (
                    "sensor",
                    C.ShotReadNoise(
                        g["sensor"],
                        shot=imp.shot_noise,
                        read=imp.read_noise,
                        enabled=imp.shot_noise > 0 or imp.read_noise > 0,
                    ),
                ),
            ]
        )
        drop_c = C.FrameDrop(g["drop_color"], prob=imp.color_frame_drop)
        drop_d = C.FrameDrop(g["drop_depth"], prob=imp.depth_frame_drop)
        if not imp.enabled:
            for ch in (depth, color):
                ch.set_enabled(False)
            drop_c.enabled = drop_d.enabled = False
        return depth, color, drop_d, drop_c

    def _depth_site_offset(self) -> float:
        """x offset (colour optical frame) of the left IR imager, from the model's site."""
        sid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, self.config.depth_site)
        if sid < 0:
            raise ValueError(f"D455: model has no site named {self.config.depth_site!r} (config.depth_site)")
        d = mujoco.MjData(self.model)
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_camlight(self.model, d)
        R = d.cam_xmat[self.cam_id].reshape(3, 3) @ R_MJCAM_OPTICAL
        p = R.T @ (d.site_xpos[sid] - d.cam_xpos[self.cam_id])
        if abs(p[1]) > 0.01 or abs(p[2]) > 0.01:
            log.warning(
                "D455: depth site %r is %.3f m off the colour camera's horizontal line; "
                "occlusion model uses only the x offset",
                self.config.depth_site,
                math.hypot(p[1], p[2]),
            )
        return float(p[0])

    def _distortion_maps(self):
        """For every distorted output pixel, where to sample the pinhole render."""
        u, v = np.meshgrid(np.arange(self.W, dtype=np.float64), np.arange(self.H, dtype=np.float64))
        pts = np.stack([u.ravel(), v.ravel()], axis=1)[:, None, :]
        und = cv2.undistortPoints(pts, self.K, self.D, P=self.K).reshape(self.H, self.W, 2).astype(np.float32)
        return cv2.convertMaps(und[..., 0], und[..., 1], cv2.CV_16SC2)

    @property
    def renderer(self) -> OffscreenRenderer:
        if self._renderer is None:
            # The scene buffer for the model's geoms and decor, not mujoco's default 10,000 (whose
            # allocation is ~25 ms of every episode's renderer). The GL context comes from the
            # process's pool: a warm one saves ~0.3 s per new scene on llvmpipe (see offscreen.py).
            max_geom = max(1000, 2 * self.model.ngeom + 500)
            self._renderer = OffscreenRenderer(self.model, self.H, self.W, max_geom=max_geom)
            log.info(
                "D455 renderer %dx%d, GL backend: %s, shadows=%s size=%d",
                self.W,
                self.H,
                gl_backend(),
                self.config.quality.shadows,
                self.config.quality.shadow_size,
            )
        return self._renderer

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------ geometry
    def camera_info(self) -> dict[str, Any]:
        """CameraInfo fields as plain values (colour intrinsics, also for aligned depth)."""
        P = np.zeros((3, 4))
        P[:, :3] = self.K
        return {
            "width": self.W,
            "height": self.H,
            "distortion_model": "plumb_bob",
            "D": self.D.copy(),
            "K": self.K.copy(),
            "R": np.eye(3),
            "P": P,
            "depth_scale": self.config.depth_scale,
        }

    def camera_pose_world(self) -> np.ndarray:
        """4 x 4 optical frame -> world, from the current ``data``."""
        T = np.eye(4)
        T[:3, :3] = self.data.cam_xmat[self.cam_id].reshape(3, 3) @ R_MJCAM_OPTICAL
        T[:3, 3] = self.data.cam_xpos[self.cam_id]
        return T

    def T_base_camera(self) -> np.ndarray:
        """4 x 4 camera optical frame -> ``base_link`` (rigid; read from the model's kinematics)."""
        bid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, self.config.base_body)
        if bid < 0:
            raise ValueError(f"D455: model has no body named {self.config.base_body!r} (config.base_body)")
        self._kinematics()
        Tb = np.eye(4)
        Tb[:3, :3] = self.data.xmat[bid].reshape(3, 3)
        Tb[:3, 3] = self.data.xpos[bid]
        return np.linalg.inv(Tb) @ self.camera_pose_world()

    def _kinematics(self) -> None:
        if self.config.run_kinematics:
            mujoco.mj_kinematics(self.model, self.data)
            mujoco.mj_camlight(self.model, self.data)

    def _update_motion(self, now: float | None) -> None:
        """Camera angular velocity (optical frame) from the last two rendered poses."""
        R = self.camera_pose_world()[:3, :3]
        w = np.zeros(3)
        if now is not None and self._last_pose is not None:
            t0, R0 = self._last_pose
            dt = now - t0
            if dt > 1e-6:
                rvec, _ = cv2.Rodrigues(R0.T @ R)
                w = rvec.ravel() / dt
        if now is not None:
            self._last_pose = (now, R)
        self.ctx.omega_opt = w

    def _update_scene(self) -> None:
        self._kinematics()
        r = self.renderer
        r.update_scene(self.data, camera=self.cam_id)
        q = self.config.quality
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(q.shadows)
        r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = int(q.reflections)
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = int(q.skybox)

    # ------------------------------------------------------------------ rendering
    def render_clean_color(self, *, update: bool = True) -> np.ndarray:
        """Pinhole colour render (no imperfections, no distortion) of the current state."""
        if update:
            self._update_scene()
        r = self.renderer
        r.disable_depth_rendering()
        return r.render()

    def render_clean_depth(self, *, update: bool = True) -> np.ndarray:
        """Planar depth in metres (float32), 0 where nothing was hit (far plane)."""
        if update:
            self._update_scene()
        r = self.renderer
        r.enable_depth_rendering()
        shadows = r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW]
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0  # no effect on depth, saves the shadow pass
        z = r.render()
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
        r.disable_depth_rendering()
        far = self.model.vis.map.zfar * self.model.stat.extent
        z[z >= 0.999 * far] = 0.0
        return z

    def render_color(self, now: float | None = None, *, update: bool = True) -> np.ndarray | None:
        """rgb8 H x W x 3 with imperfections and lens distortion; None if the frame is dropped."""
        if self.color_drop.dropped():
            return None
        if update:
            self._update_scene()
        self._update_motion(now)
        img = self.color_chain(self.render_clean_color(update=False), self.ctx)
        if self._maps is not None:
            img = cv2.remap(
                img, self._maps[0], self._maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
            )
        return np.ascontiguousarray(img)

    def render_aligned_depth_m(self, *, update: bool = True) -> np.ndarray | None:
        """Aligned depth in metres (float32, 0 = no data) after imperfections; None if dropped."""
        if self.depth_drop.dropped():
            return None
        if update:
            self._update_scene()
        z = self.depth_chain(self.render_clean_depth(update=False), self.ctx)
        if self._maps is not None:
            z = cv2.remap(z, self._maps[0], self._maps[1], cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT)
        return z

    def render_aligned_depth(self, *, update: bool = True) -> np.ndarray | None:
        """16UC1 aligned depth in raw units (mm by default), 0 = no data; None if dropped."""
        z = self.render_aligned_depth_m(update=update)
        if z is None:
            return None
        return self.depth_to_raw(z)

    def depth_to_raw(self, z: np.ndarray) -> np.ndarray:
        raw = z * np.float32(self.config.depth_scale)
        np.rint(raw, out=raw)
        np.clip(raw, 0, 65535, out=raw)
        return raw.astype(np.uint16)

    def step(self, now: float) -> dict[str, np.ndarray]:
        """Render the streams due at sim time ``now`` (each at its own rate; disabled: never).

        Returns ``{"color": rgb8, "depth": uint16}`` with only the streams rendered (and not
        dropped). The scene is updated once for both.
        """
        cfg = self.config
        want_c = cfg.enable_color and self._gates["color"].due(now)
        want_d = cfg.enable_depth and self._gates["depth"].due(now)
        out: dict[str, np.ndarray] = {}
        if not (want_c or want_d):
            return out
        self._update_scene()
        if want_c:
            img = self.render_color(now, update=False)
            if img is not None:
                out["color"] = img
        if want_d:
            z = self.render_aligned_depth(update=False)
            if z is not None:
                out["depth"] = z
        return out
