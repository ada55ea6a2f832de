"""Offscreen colour and depth rendering on GL contexts that outlive a model.

``mujoco.Renderer`` makes a new OpenGL context for every model. With the software rasteriser
(Mesa llvmpipe via EGL) a fresh context then JIT-compiles its pipeline on first use: on the
development box making the renderer plus its first colour and depth frame cost ~400 ms per
dataset scene, against ~70 ms in a context that has rendered before. Dataset generation builds
a new scene model every episode, so :class:`OffscreenRenderer` keeps the GL contexts of closed
renderers in a per-thread pool and gives the next model a warm one (with its own
``MjrContext``, the per-model textures and buffers).

The rendering itself is mujoco.Renderer's, call for call (``mjv_updateScene``, ``mjr_render``,
``mjr_readPixels``, the same depth linearisation and flip): ``tests/test_sensors_camera.py``
checks colour and depth bit for bit against ``mujoco.Renderer`` on the same scene.
"""

from __future__ import annotations

import atexit
import contextlib
import threading

import mujoco
import numpy as np

# (thread id, width, height) -> idle GL contexts. A context is current in one thread at a time,
# so it is only handed back to the thread that made it.
_POOL: dict[tuple[int, int, int], list] = {}
_POOL_LOCK = threading.Lock()
_ALL: list = []


def _acquire(width: int, height: int):
    key = (threading.get_ident(), width, height)
    with _POOL_LOCK:
        free = _POOL.get(key)
        if free:
            return free.pop()
    ctx = mujoco.GLContext(width, height)
    _ALL.append(ctx)
    return ctx


def _release(ctx, width: int, height: int) -> None:
    with _POOL_LOCK:
        _POOL.setdefault((threading.get_ident(), width, height), []).append(ctx)


@atexit.register
def _free_all() -> None:  # before interpreter teardown, while EGL is still loaded
    with _POOL_LOCK:
        _POOL.clear()
        while _ALL:
            ctx = _ALL.pop()
            with contextlib.suppress(Exception):  # already gone with the display
                ctx.free()


def pooled_contexts(width: int | None = None, height: int | None = None) -> int:
    """Idle GL contexts in the pool (all threads; of one size if given)."""
    with _POOL_LOCK:
        return sum(len(v) for (_, w, h), v in _POOL.items() if width in (None, w) and height in (None, h))


class OffscreenRenderer:
    """The subset of ``mujoco.Renderer`` the D455 uses, on a pooled GL context."""

    def __init__(self, model: mujoco.MjModel, height: int, width: int, max_geom: int = 10000):
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise ValueError(
                f"OffscreenRenderer: {width}x{height} exceeds the model's offscreen buffer "
                f"{model.vis.global_.offwidth}x{model.vis.global_.offheight} "
                "(visual/global offwidth, offheight)"
            )
        self.model = model
        self.width, self.height = width, height
        self.scene = mujoco.MjvScene(model=model, maxgeom=max_geom)
        self._option = mujoco.MjvOption()
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._depth = False
        self._gl = _acquire(width, height)
        self._gl.make_current()
        self._con: mujoco.MjrContext | None = mujoco.MjrContext(
            model, mujoco.mjtFontScale.mjFONTSCALE_150.value
        )
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._con)
        self._con.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR

    def enable_depth_rendering(self) -> None:
        self._depth = True

    def disable_depth_rendering(self) -> None:
        self._depth = False

    def update_scene(self, data: mujoco.MjData, camera: int = -1) -> None:
        if not -1 <= camera < self.model.ncam:
            raise ValueError(f"OffscreenRenderer: camera id {camera} out of range [-1, {self.model.ncam})")
        cam = mujoco.MjvCamera()
        cam.fixedcamid = camera
        if camera == -1:
            cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            mujoco.mjv_defaultFreeCamera(self.model, cam)
        else:
            cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        mujoco.mjv_updateScene(
            self.model, data, self._option, None, cam, mujoco.mjtCatBit.mjCAT_ALL.value, self.scene
        )

    def render(self) -> np.ndarray:
        """rgb8 (H, W, 3), or in depth mode planar depth in metres (H, W) float32."""
        if self._con is None:
            raise RuntimeError("OffscreenRenderer: render() after close()")
        flags = self.scene.flags
        saved = flags.copy()
        try:
            if self._depth:  # flat colours: what mujoco.Renderer does for depth
                flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
                flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
            self._gl.make_current()
            mujoco.mjr_render(self._rect, self.scene, self._con)
            if self._depth:
                buf = np.empty((self.height, self.width), np.float32)
                mujoco.mjr_readPixels(None, buf, self._rect, self._con)
                extent = self.model.stat.extent
                zfar = np.float32(self.model.vis.map.zfar * extent)
                znear = np.float32(self.model.vis.map.znear * extent)
                z64 = buf.astype(np.float64)
                if self.scene.camera[0].orthographic:
                    z64 = zfar - z64 * (zfar - znear)
                else:
                    c_coef = -(zfar + znear) / (zfar - znear)
                    d_coef = -(np.float32(2) * zfar * znear) / (zfar - znear)
                    c_coef = np.float32(-0.5) * c_coef - np.float32(0.5)
                    d_coef = np.float32(-0.5) * d_coef
                    z64 = d_coef / (z64 + c_coef)
                buf[:] = z64.astype(np.float32)
            else:
                buf = np.empty((self.height, self.width, 3), np.uint8)
                mujoco.mjr_readPixels(buf, None, self._rect, self._con)
            buf[:] = np.flipud(buf)
            return buf
        finally:
            np.copyto(flags, saved)

    def close(self) -> None:
        """Free this model's GL resources and hand the context back to the pool."""
        if self._con is None:
            return
        self._gl.make_current()
        self._con.free()
        self._con = None
        _release(self._gl, self.width, self.height)

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # interpreter teardown: the pool is gone already
            self.close()
