"""Seeded, composable sensor imperfections (in the spirit of dm_control's observable corruptors).

Every corruptor is a small callable object that owns its own ``numpy.random.Generator``.
Owning the generator (instead of sharing one) is deliberate: switching one corruptor off,
or changing its ``scale``, never shifts the random stream of any other, so a scenario's
faults stay comparable between runs with the same seed.

Two run-time knobs exist on every corruptor, so that a fault injector can change them while
a run is going on:

- ``enabled``: ``False`` makes ``__call__`` return its input unchanged (bit-exact).
- ``scale``: multiplies the corruptor's strength (noise sigma, dropout rate, blur length,
  tint strength, ...). ``scale == 0`` is also an exact pass-through.

Depth corruptors work on float32 depth in metres where ``0`` means "no data", colour
corruptors on H x W x 3 uint8 ``rgb8`` images, LiDAR corruptors on ray directions and ranges.
Frame-dependent inputs (focal length, baseline, camera motion) come in a ``FrameContext``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

log = logging.getLogger(__name__)

__all__ = [
    "FrameContext",
    "Corruptor",
    "Chain",
    "NoiseBank",
    "DepthRange",
    "StereoOcclusion",
    "IRDropout",
    "StereoDepthNoise",
    "MotionBlur",
    "ColorCast",
    "ExposureGain",
    "ShotReadNoise",
    "FrameDrop",
    "RangeNoise",
    "AngularNoise",
    "ReturnDropout",
]


@dataclass
class FrameContext:
    """What a corruptor may need to know about the frame it corrupts.

    ``fx`` is the focal length (px) of the image being corrupted; ``depth_fx`` the focal
    length of the depth imager at the depth mode (the stereo noise model uses it);
    ``baseline_m`` the stereo baseline; ``left_offset_m`` / ``right_offset_m`` the x offsets
    (optical frame, metres) of the left and right IR imagers relative to the image's own
    optical centre; ``exposure_s`` the exposure time; ``omega_opt`` the camera's angular
    velocity in its optical frame (rad/s) for motion blur.
    """

    fx: float = 1.0
    depth_fx: float = 1.0
    baseline_m: float = 0.095
    left_offset_m: float = 0.0
    right_offset_m: float = 0.095
    exposure_s: float = 0.0
    omega_opt: np.ndarray = field(default_factory=lambda: np.zeros(3))


class Corruptor:
    """Base class: holds the generator and the ``enabled`` / ``scale`` run-time knobs."""

    def __init__(self, rng: np.random.Generator | int | None = None, *, scale: float = 1.0, enabled=True):
        if rng is None:
            rng = 0
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        if scale < 0:
            raise ValueError(f"{type(self).__name__}: scale must be >= 0, got {scale}")
        self.scale = float(scale)
        self.enabled = bool(enabled)

    @property
    def active(self) -> bool:
        """True when the corruptor would change its input at all."""
        return self.enabled and self.scale > 0.0

    def __call__(self, x: np.ndarray, ctx: FrameContext | None = None) -> np.ndarray:
        if not self.active:
            return x
        return self.apply(x, ctx if ctx is not None else FrameContext())

    def apply(self, x: np.ndarray, ctx: FrameContext) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}(enabled={self.enabled}, scale={self.scale})"


class Chain:
    """Applies corruptors in order; ``chain["name"]`` finds one for a fault injector."""

    def __init__(self, corruptors: Iterable[tuple[str, Corruptor]] = ()):
        self._items: dict[str, Corruptor] = dict(corruptors)

    def __call__(self, x: np.ndarray, ctx: FrameContext | None = None) -> np.ndarray:
        for c in self._items.values():
            x = c(x, ctx)
        return x

    def __getitem__(self, name: str) -> Corruptor:
        try:
            return self._items[name]
        except KeyError:
            raise KeyError(f"no corruptor named {name!r}; have {sorted(self._items)}") from None

    def __contains__(self, name: str) -> bool:
        return name in self._items

    def names(self) -> list[str]:
        return list(self._items)

    def set_enabled(self, enabled: bool) -> None:
        """Switch every corruptor on or off (off gives the clean signal exactly)."""
        for c in self._items.values():
            c.enabled = enabled

    @property
    def active(self) -> bool:
        return any(c.active for c in self._items.values())

    def __repr__(self) -> str:
        return f"Chain({self._items!r})"


class NoiseBank:
    """Standard-normal float32 samples drawn once, read at a random offset per frame.

    Drawing 0.9 M fresh normals costs about 10 ms per 640 x 480 colour frame on these
    machines, more than the software render itself. A bank twice the frame size read at a
    seeded random offset with a random sign costs a slice and keeps per-pixel statistics
    exactly standard normal; consecutive frames are correlated only through the shared bank,
    which no downstream consumer can exploit at the frame rates used here.
    """

    def __init__(self, rng: np.random.Generator, n: int):
        self.rng = rng
        self.n = int(n)
        self._bank = rng.standard_normal(2 * self.n + 1, dtype=np.float32)

    def draw(self, n: int) -> np.ndarray:
        if n > self.n:
            self.n = int(n)
            self._bank = self.rng.standard_normal(2 * self.n + 1, dtype=np.float32)
        off = int(self.rng.integers(0, len(self._bank) - n))
        out = self._bank[off : off + n]
        return -out if self.rng.random() < 0.5 else out


# --------------------------------------------------------------------------- depth


class DepthRange(Corruptor):
    """Invalid (0) depth below ``min_m`` and beyond ``max_m``, as the D4xx reports.

    The D455's minimum distance comes from its disparity search range (126 px by default in
    the D4 ASIC): ``z_min = f_depth * B / 126``; ``min_m=None`` uses that. ``scale`` does not
    change the limits (it only acts as on/off when 0).
    """

    def __init__(
        self, rng=None, *, min_m: float | None = None, max_m: float = 10.0, max_disparity_px=126.0, **kw
    ):
        super().__init__(rng, **kw)
        self.min_m = min_m
        self.max_m = float(max_m)
        self.max_disparity_px = float(max_disparity_px)

    def min_range(self, ctx: FrameContext) -> float:
        if self.min_m is not None:
            return float(self.min_m)
        return ctx.depth_fx * ctx.baseline_m / self.max_disparity_px

    def apply(self, x, ctx):
        lo = self.min_range(ctx)
        bad = (x < lo) | (x > self.max_m)
        if not bad.any():
            return x
        out = x.copy()
        out[bad] = 0.0
        return out


class StereoOcclusion(Corruptor):
    """Holes at depth discontinuities where one of the two IR imagers cannot see the surface.

    In the colour image a point at column ``u`` and depth ``z`` appears, in a parallel camera
    offset by ``b`` along x, at column ``r = u - f b / z``. It is hidden from that camera
    when a point on the side towards the camera maps to the same or a further column there.
    For the right imager (b > 0) that is a running minimum from the right, for the left
    imager (b < 0) a running maximum from the left: two vectorised ``accumulate`` passes per
    frame instead of a per-pixel search. Only horizontal offsets are modelled (the D455's
    imagers and colour camera lie on one horizontal line). ``scale`` widens the band.
    """

    def apply(self, x, ctx):
        h, w = x.shape
        valid = x > 0
        inv_z = np.zeros_like(x)
        np.divide(1.0, x, out=inv_z, where=valid)
        u = np.arange(w, dtype=np.float32)[None, :]
        hidden = np.zeros(x.shape, dtype=bool)
        for b in (ctx.left_offset_m, ctx.right_offset_m):
            if b == 0.0:
                continue
            r = u - (ctx.fx * b * self.scale) * inv_z
            if b > 0:  # occluders lie to the right: strict suffix minimum
                smin = np.minimum.accumulate(r[:, ::-1], axis=1)[:, ::-1]
                hidden[:, :-1] |= smin[:, 1:] < r[:, :-1] - 1e-3
            else:  # occluders to the left: strict prefix maximum
                pmax = np.maximum.accumulate(r, axis=1)
                hidden[:, 1:] |= pmax[:, :-1] > r[:, 1:] + 1e-3
        hidden &= valid
        if not hidden.any():
            return x
        out = x.copy()
        out[hidden] = 0.0
        return out


class IRDropout(Corruptor):
    """Blob-shaped dropouts from IR interference (sunlight, other projectors, dark/shiny spots).

    A coarse random mask (one cell per ``blob_px`` x ``blob_px`` pixels) is upsampled so that
    holes come in clusters as on the device. ``rate`` (times ``scale``) is the expected
    fraction of pixels lost.
    """

    def __init__(self, rng=None, *, rate: float = 0.01, blob_px: int = 8, **kw):
        super().__init__(rng, **kw)
        if not 0.0 <= rate <= 1.0:
            raise ValueError(f"IRDropout: rate must be in [0, 1], got {rate}")
        self.rate = float(rate)
        self.blob_px = max(1, int(blob_px))

    def apply(self, x, ctx):
        p = min(1.0, self.rate * self.scale)
        if p <= 0.0:
            return x
        h, w = x.shape
        b = self.blob_px
        coarse = self.rng.random(((h + b - 1) // b, (w + b - 1) // b)) < p
        mask = np.repeat(np.repeat(coarse, b, axis=0), b, axis=1)[:h, :w]
        out = x.copy()
        out[mask] = 0.0
        return out


class StereoDepthNoise(Corruptor):
    """Stereo depth error: disparity noise of ``sigma_px`` plus subpixel quantisation.

    Depth comes from disparity ``d = f B / z``. Gaussian disparity noise of sigma ``sigma_px``
    gives, to first order, ``sigma_z = z^2 sigma_px / (f B)`` (Intel, "Tuning depth cameras
    for best performance", RMS error formula with subpixel 0.08). The D4 ASIC reports
    disparity in steps of ``1 / subpixel_steps`` px (1/32), so the noisy disparity is rounded
    to that grid, which reproduces the depth "terracing" seen at range. ``scale`` multiplies
    sigma (quantisation stays).
    """

    def __init__(self, rng=None, *, sigma_px: float = 0.08, subpixel_steps: int = 32, **kw):
        super().__init__(rng, **kw)
        self.sigma_px = float(sigma_px)
        self.subpixel_steps = int(subpixel_steps)
        self._bank: NoiseBank | None = None

    def model_sigma(self, z: np.ndarray | float, ctx: FrameContext) -> np.ndarray | float:
        """The first-order model sigma_z (metres) at depth z, for tests and reports."""
        return np.asarray(z) ** 2 * self.sigma_px * self.scale / (ctx.depth_fx * ctx.baseline_m)

    def apply(self, x, ctx):
        valid = x > 0
        fb = np.float32(ctx.depth_fx * ctx.baseline_m)
        if self._bank is None:
            self._bank = NoiseBank(self.rng, x.size)
        n = self._bank.draw(x.size).reshape(x.shape)
        disp = np.zeros_like(x)
        np.divide(fb, x, out=disp, where=valid)
        disp += np.float32(self.sigma_px * self.scale) * n
        if self.subpixel_steps > 0:
            q = np.float32(self.subpixel_steps)
            disp *= q
            np.rint(disp, out=disp)
            disp /= q
        out = np.zeros_like(x)
        np.divide(fb, disp, out=out, where=valid & (disp > 0))
        return out


# --------------------------------------------------------------------------- colour


class MotionBlur(Corruptor):
    """Blur along the image motion caused by camera rotation during the exposure.

    Rotation about the optical y axis moves the image along x by ``fx * omega_y * T`` pixels,
    about x along y by ``fx * omega_x * T``. Translation blur (depth dependent) is ignored:
    at docking speeds (< 0.5 m/s, > 0.3 m) rotation dominates. Below one pixel nothing is done.
    """

    def __init__(self, rng=None, *, max_len_px: int = 31, **kw):
        super().__init__(rng, **kw)
        self.max_len_px = int(max_len_px)

    def blur_vector_px(self, ctx: FrameContext) -> np.ndarray:
        w = np.asarray(ctx.omega_opt, dtype=float)
        return ctx.fx * ctx.exposure_s * self.scale * np.array([w[1], -w[0]])

    def apply(self, x, ctx):
        v = self.blur_vector_px(ctx)
        length = float(np.hypot(*v))
        if length < 1.0:
            return x
        n = int(min(self.max_len_px, np.ceil(length))) | 1
        k = np.zeros((n, n), np.float32)
        c = n // 2
        d = v / length * (n - 1) / 2.0
        cv2.line(
            k,
            (int(round(c - d[0])), int(round(c - d[1]))),
            (int(round(c + d[0])), int(round(c + d[1]))),
            1.0,
            1,
        )
        k /= k.sum()
        return cv2.filter2D(x, -1, k, borderType=cv2.BORDER_REFLECT)


class ColorCast(Corruptor):
    """Colour cast: global white-balance error plus the purple infrared tint of the paper.

    The paper (DVDP, Fig. of real images) shows regions that "appear purple due to infrared
    interference": the D455 colour imager has no IR-cut filter over its whole band, so strong
    near-IR (sunlight, the IR projector of another camera) raises red and blue. ``gains``
    multiplies R, G, B everywhere; ``purple`` (0..1) adds a soft elliptical purple patch at a
    seeded place that moves every ``hold_frames`` frames. ``scale`` scales both effects.
    """

    PURPLE = np.array([1.35, 0.8, 1.45], np.float32)

    def __init__(
        self,
        rng=None,
        *,
        gains=(1.0, 1.0, 1.0),
        purple: float = 0.0,
        patch_frac: float = 0.35,
        hold_frames: int = 30,
        **kw,
    ):
        super().__init__(rng, **kw)
        self.gains = np.asarray(gains, np.float32)
        if self.gains.shape != (3,):
            raise ValueError(f"ColorCast: gains must be 3 values (R, G, B), got {gains!r}")
        self.purple = float(purple)
        self.patch_frac = float(patch_frac)
        self.hold_frames = max(1, int(hold_frames))
        self._frame = 0
        self._patch: np.ndarray | None = None
        self._patch_shape: tuple[int, int] | None = None

    def _make_patch(self, h: int, w: int) -> np.ndarray:
        cy, cx = self.rng.uniform(0.2, 0.8) * h, self.rng.uniform(0.2, 0.8) * w
        ry, rx = self.patch_frac * h, self.patch_frac * w * self.rng.uniform(0.7, 1.3)
        yy, xx = np.ogrid[:h, :w]
        r2 = ((yy - cy) / ry) ** 2 + ((xx - cx) / rx) ** 2
        return np.exp(-2.0 * r2).astype(np.float32)[..., None]

    def apply(self, x, ctx):
        h, w = x.shape[:2]
        gains = 1.0 + (self.gains - 1.0) * self.scale
        img = x.astype(np.float32) * gains
        strength = self.purple * self.scale
        if strength > 0:
            if self._patch is None or self._frame % self.hold_frames == 0 or self._patch_shape != (h, w):
                self._patch = self._make_patch(h, w)
                self._patch_shape = (h, w)
            img *= 1.0 + (self.PURPLE - 1.0) * (strength * self._patch)
        self._frame += 1
        return np.clip(img, 0, 255, out=img).astype(np.uint8)


class ExposureGain(Corruptor):
    """Auto-exposure error: a per-frame gain ``gain * exp(N(0, jitter))`` (log-normal flicker)."""

    def __init__(self, rng=None, *, gain: float = 1.0, jitter: float = 0.0, **kw):
        super().__init__(rng, **kw)
        self.gain = float(gain)
        self.jitter = float(jitter)

    def apply(self, x, ctx):
        g = 1.0 + (self.gain - 1.0) * self.scale
        if self.jitter > 0:
            g *= float(np.exp(self.rng.normal(0.0, self.jitter * self.scale)))
        if g == 1.0:
            return x
        return cv2.convertScaleAbs(x, alpha=g)


class ShotReadNoise(Corruptor):
    """Sensor noise: variance ``shot * I + read^2`` (DN^2) per channel, I in 0..255 DN.

    Defaults (shot 0.25 DN, read 1.5 DN) give about 2.9 DN sigma at mid-grey, typical of a
    small global-shutter imager like the D455's OV9782 in indoor light; raise ``scale`` for
    night scenes.
    """

    def __init__(self, rng=None, *, shot: float = 0.25, read: float = 1.5, **kw):
        super().__init__(rng, **kw)
        self.shot = float(shot)
        self.read = float(read)
        self._bank: NoiseBank | None = None
        self._lut_key: tuple[float, float, float] | None = None
        self._lut = np.empty(0, np.float32)

    def sigma_table(self) -> np.ndarray:
        """sigma (float32) for each uint8 level at the current settings."""
        key = (self.shot, self.read, self.scale)
        if self._lut_key != key:
            s = self.scale
            levels = np.arange(256, dtype=np.float32)
            self._lut = np.sqrt(levels * np.float32(self.shot * s * s) + np.float32((self.read * s) ** 2))
            self._lut_key = key
        return self._lut

    def apply(self, x, ctx):
        if self._bank is None:
            self._bank = NoiseBank(self.rng, x.size)
        if x.dtype != np.uint8:
            img = x.astype(np.float32)
            s = self.scale
            sigma = np.sqrt(img * np.float32(self.shot * s * s) + np.float32((self.read * s) ** 2))
            img += sigma * self._bank.draw(x.size).reshape(x.shape)
            return np.clip(img, 0, 255, out=img).astype(np.uint8)
        # uint8 frames: sigma from a 256-entry table (the same float32 arithmetic per level, so
        # bit-identical to computing it per pixel) saves four full-frame float passes.
        # float32 table -> float32 frame, ~7x np.take (OpenCV needs positive strides: contiguous)
        img = cv2.LUT(np.ascontiguousarray(x), self.sigma_table())
        img *= self._bank.draw(x.size).reshape(x.shape)
        img += x
        return np.clip(img, 0, 255, out=img).astype(np.uint8)


class FrameDrop(Corruptor):
    """Whole frames lost (USB bandwidth, driver hiccups). ``dropped()`` decides per frame.

    ``__call__`` passes the frame through; the camera asks ``dropped()`` before rendering so a
    dropped frame costs nothing.
    """

    def __init__(self, rng=None, *, prob: float = 0.0, **kw):
        super().__init__(rng, **kw)
        if not 0.0 <= prob <= 1.0:
            raise ValueError(f"FrameDrop: prob must be in [0, 1], got {prob}")
        self.prob = float(prob)

    def dropped(self) -> bool:
        if not self.active or self.prob <= 0:
            return False
        return bool(self.rng.random() < min(1.0, self.prob * self.scale))

    def apply(self, x, ctx):
        return x


# --------------------------------------------------------------------------- lidar


class RangeNoise(Corruptor):
    """Gaussian range error, sigma ``sigma_m`` (MID-360 datasheet: 2 cm at 10 m, 1 sigma)."""

    def __init__(self, rng=None, *, sigma_m: float = 0.02, **kw):
        super().__init__(rng, **kw)
        self.sigma_m = float(sigma_m)
        self._bank: NoiseBank | None = None

    def apply(self, x, ctx):
        if self._bank is None:
            self._bank = NoiseBank(self.rng, max(x.size, 20_000))
        return x + (self.sigma_m * self.scale) * self._bank.draw(x.size).reshape(x.shape)


class AngularNoise(Corruptor):
    """Beam pointing error: unit directions (N x 3) tilted by N(0, sigma) about two axes.

    Applied before casting, so a perturbed beam hits what it would really hit
    (MID-360 datasheet angular precision < 0.15 deg, 1 sigma).
    """

    def __init__(self, rng=None, *, sigma_deg: float = 0.15, **kw):
        super().__init__(rng, **kw)
        self.sigma_deg = float(sigma_deg)
        self._bank: NoiseBank | None = None

    @property
    def sigma_rad(self) -> float:
        """The tilt's sigma now (0 when switched off): what :meth:`tangent` is multiplied by."""
        return math.radians(self.sigma_deg * self.scale) if self.active else 0.0

    def tangent(self, x: np.ndarray) -> np.ndarray:
        """Unit-sigma tilts for unit directions ``x`` (N x 3): ``x + sigma_rad * tangent(x)`` is
        :meth:`apply`. Split out so a sensor can draw a whole sweep's tilts at once and apply
        the current scale per slice."""
        # isotropic 3-D noise with its radial part removed = a tilt with sigma per tangent axis;
        # the length stays 1 to O(sigma^2) (< 4e-6 at 0.15 deg, 0.15 mm at 40 m): no renormalising
        # float32: the tilt is scaled by sigma (~3e-3 rad) before it meets the float64 direction
        if self._bank is None:
            self._bank = NoiseBank(self.rng, max(x.size, 60_000))
        n = self._bank.draw(x.size).reshape(x.shape).copy()
        x32 = x.astype(np.float32)
        n -= np.einsum("ij,ij->i", n, x32)[:, None] * x32
        return n

    def tangent_from_trig(self, c: np.ndarray, s: np.ndarray, ce: np.ndarray, se: np.ndarray) -> np.ndarray:
        """:meth:`tangent`'s distribution for beams given by their angles' cos/sin, ~4x cheaper.

        The beam (ce c, ce s, se) has the orthonormal tangent basis e_az = (-s, c, 0) and
        e_el = (-se c, -se s, ce); a N(0, 1) coefficient on each is exactly the isotropic
        tangent-plane noise that :meth:`tangent` gets by projecting 3-D noise. float32.
        """
        n = len(c)
        if self._bank is None:
            self._bank = NoiseBank(self.rng, max(3 * n, 60_000))
        ab = self._bank.draw(2 * n)
        a, b = ab[:n], ab[n:]
        c32, s32 = c.astype(np.float32), s.astype(np.float32)
        bse = b * se
        out = np.empty((n, 3), np.float32)
        tmp = a * s32
        tmp += bse * c32
        np.negative(tmp, out=out[:, 0])
        tmp = a * c32
        tmp -= bse * s32
        out[:, 1] = tmp
        np.multiply(b, ce, out=out[:, 2])
        return out

    def apply(self, x, ctx):
        n = self.tangent(x)
        n *= self.sigma_rad
        n += x
        return n


class ReturnDropout(Corruptor):
    """Random lost returns (fraction ``rate``): rain, dust, grazing incidence. Marks range -1."""

    def __init__(self, rng=None, *, rate: float = 0.0, **kw):
        super().__init__(rng, **kw)
        self.rate = float(rate)

    def apply(self, x, ctx):
        p = min(1.0, self.rate * self.scale)
        if p <= 0:
            return x
        out = x.copy()
        out[self.rng.random(x.shape) < p] = -1.0
        return out


def spawn(rng: np.random.Generator, names: Sequence[str]) -> dict[str, np.random.Generator]:
    """One independent child generator per corruptor name, in a fixed order."""
    return dict(zip(names, rng.spawn(len(names)), strict=True))
