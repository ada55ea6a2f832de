"""Procedural, seeded scenes built with MuJoCo's model-editing API (``MjSpec``).

``build_scene(scene, seed, randomize)`` is a pure function: the same arguments give a bit-identical
``MjModel`` on every call and in every process, which is how the sensor processes reproduce the
world without receiving it. Every random choice comes from one ``numpy.random.Generator`` seeded
from ``(scene, seed)``.

Geometry is kept cheap on purpose (boxes and cylinders, a handful of static geoms, no shadows): the
whole closed loop, camera and LiDAR included, has to run in real time on two cores.
"""

from __future__ import annotations

import hashlib
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import cv2
import mujoco
import numpy as np
from scipy import ndimage

from bridge.geometry import wrap_angle_atan2
from cosim.scenario import Randomize
from cosim.sim.rooms import ROOM_SIZE as _ROOM_SIZE
from robots.scout_mini import ScoutMiniParams, load_params
from robots.scout_mini.model import COL_GROUND, COL_PLATE, COL_WORLD, add_robot, configure_options

log = logging.getLogger(__name__)

SCENES = ("bedroom", "living_room", "dining_room", "study", "balcony", "yard")
#: Extra scene for robot-dynamics tests: flat floor, dock, no walls near the robot.
TEST_SCENES = ("empty",)

WALL_T = 0.10  # wall thickness
WALL_H = 2.5
HIDDEN_Z = -10.0  # fault-injected bodies wait far below the floor until placed
N_OBSTACLES = 4
N_OCCLUDERS = 1

# Dock geometry in the dock frame (x out of the face, origin at the face centre on the ground).
DOCK_DEPTH = 0.15
DOCK_HALF_WIDTH = 0.25
DOCK_HEIGHT = 0.45
DOCK_PLATE_HALF = (0.004, 0.03, 0.03)  # thickness, width, height (half sizes)
DOCK_PLATE_FRONT_X = 2 * DOCK_PLATE_HALF[0]  # plates stand proud of the face by this much
TAG_SIZE = 0.16  # black square edge of the AprilTag (36h11 id 0)
TAG_CENTER_Z = 0.34

# Docking corridor kept free of clutter: from the dock face this far into the room, this wide.
CORRIDOR_LENGTH = 2.4
CORRIDOR_HALF_WIDTH = 0.6
APPROACH_DISTANCE = 0.8  # the "dock reachable" goal: this far in front of the dock face


# ------------------------------------------------------------------------------------------------
# Small geometry helpers
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Footprint:
    """Plan-view rectangle of an obstacle: centre, yaw, half extents (m, rad)."""

    name: str
    x: float
    y: float
    yaw: float
    hx: float
    hy: float
    height: float = 1.0

    def corners(self, margin: float = 0.0) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        hx, hy = self.hx + margin, self.hy + margin
        local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
        rot = np.array([[c, -s], [s, c]])
        return local @ rot.T + np.array([self.x, self.y])

    def contains(self, pts: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Boolean mask of the (N, 2) points inside the (inflated) rectangle."""
        d = np.asarray(pts, dtype=float) - np.array([self.x, self.y])
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        lx = d[..., 0] * c + d[..., 1] * s
        ly = -d[..., 0] * s + d[..., 1] * c
        return (np.abs(lx) <= self.hx + margin) & (np.abs(ly) <= self.hy + margin)


def rects_overlap(a: Footprint, b: Footprint, margin: float = 0.0) -> bool:
    """Separating-axis test for two oriented rectangles (``margin`` inflates ``a``)."""
    ca, cb = a.corners(margin), b.corners()
    for r in (a, b):
        c, s = math.cos(r.yaw), math.sin(r.yaw)
        for axis in (np.array([c, s]), np.array([-s, c])):
            pa, pb = ca @ axis, cb @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def _yaw_quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def _scene_rng(scene: str, seed: int) -> np.random.Generator:
    # Stable across processes and Python versions (no hash()): a digest of the arguments.
    digest = hashlib.sha256(f"{scene}:{int(seed)}".encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:8], "little"))


def _randomize_from(randomize: Any) -> Randomize:
    if randomize is None:
        return Randomize()
    if isinstance(randomize, Randomize):
        return randomize
    if isinstance(randomize, Mapping):
        unknown = set(randomize) - {"textures", "lighting", "clutter"}
        if unknown:
            raise ValueError(f"build_scene: unknown randomize key(s) {sorted(unknown)}")
        return Randomize(**randomize)
    try:
        return Randomize(
            textures=bool(randomize.textures),
            lighting=bool(randomize.lighting),
            clutter=int(randomize.clutter),
        )
    except AttributeError as e:
        raise TypeError(f"build_scene: randomize must be Randomize or a mapping, got {randomize!r}") from e


# ------------------------------------------------------------------------------------------------
# Result
# ------------------------------------------------------------------------------------------------


@dataclass
class SceneBuild:
    """A compiled scene plus what the rest of the system needs to know about it."""

    scene: str
    seed: int
    randomize: Randomize
    model: mujoco.MjModel
    dock_pose: tuple[float, float, float]
    room: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax of the drivable interior
    obstacles: list[Footprint]  # clutter and the dock housing (not walls)
    robot: ScoutMiniParams
    info: dict[str, Any] = field(default_factory=dict)
    heightfield: tuple[np.ndarray, tuple[float, float], float] | None = None  # heights, (rx, ry), z offset

    # ---- poses -----------------------------------------------------------------------------
    def docked_pose(self) -> tuple[float, float, float]:
        """Base pose with both charging plates touching: facing the dock, plates flush."""
        x, y, yaw = self.dock_pose
        d = DOCK_PLATE_FRONT_X + self.robot.contact_front_x_m
        ryaw = wrap_angle_atan2(yaw + math.pi)
        return (x + d * math.cos(yaw), y + d * math.sin(yaw), ryaw)

    def dock_frame_point(self, dx: float, dy: float = 0.0) -> tuple[float, float]:
        x, y, yaw = self.dock_pose
        c, s = math.cos(yaw), math.sin(yaw)
        return (x + c * dx - s * dy, y + s * dx + c * dy)

    def ground_height(self, x: float, y: float) -> float:
        """Terrain height under (x, y): 0 on flat floors, bilinear in the yard's height field."""
        if self.heightfield is None:
            return 0.0
        h, (rx, ry), z0 = self.heightfield
        nrow, ncol = h.shape
        u = np.clip((x + rx) / (2 * rx) * (ncol - 1), 0, ncol - 1)
        v = np.clip((y + ry) / (2 * ry) * (nrow - 1), 0, nrow - 1)
        c0, r0 = int(min(u, ncol - 2)), int(min(v, nrow - 2))
        fu, fv = u - c0, v - r0
        top = h[r0, c0] * (1 - fu) + h[r0, c0 + 1] * fu
        bot = h[r0 + 1, c0] * (1 - fu) + h[r0 + 1, c0 + 1] * fu
        return float(z0 + top * (1 - fv) + bot * fv)

    # ---- free space ------------------------------------------------------------------------
    def in_room(self, pts: np.ndarray, margin: float = 0.0) -> bool:
        p = np.atleast_2d(pts)
        xmin, ymin, xmax, ymax = self.room
        return bool(
            np.all(
                (p[:, 0] >= xmin + margin)
                & (p[:, 0] <= xmax - margin)
                & (p[:, 1] >= ymin + margin)
                & (p[:, 1] <= ymax - margin)
            )
        )

    def occupancy_grid(self, resolution: float = 0.05, inflate: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(grid, origin_xy): 1 = occupied (obstacle or outside the room), rows = y, cols = x."""
        xmin, ymin, xmax, ymax = self.room
        nx = int(math.ceil((xmax - xmin) / resolution))
        ny = int(math.ceil((ymax - ymin) / resolution))
        xs = xmin + (np.arange(nx) + 0.5) * resolution
        ys = ymin + (np.arange(ny) + 0.5) * resolution
        gx, gy = np.meshgrid(xs, ys)
        pts = np.stack([gx, gy], axis=-1)
        occ = np.zeros((ny, nx), dtype=np.uint8)
        for fp in self.obstacles:
            occ |= fp.contains(pts, margin=inflate).astype(np.uint8)
        occ |= (
            (gx < xmin + inflate) | (gx > xmax - inflate) | (gy < ymin + inflate) | (gy > ymax - inflate)
        ).astype(np.uint8)
        return occ, np.array([xmin, ymin])

    def reachable(self, start_xy: tuple[float, float], goal_xy: tuple[float, float] | None = None) -> bool:
        """Is there a collision-free path for the robot's half width between the two points?

        ``goal_xy`` defaults to the approach point in front of the dock. A skid-steer robot can
        turn to align with a passage, so the free space is inflated by the half width.
        """
        if goal_xy is None:
            goal_xy = self.dock_frame_point(APPROACH_DISTANCE)
        res = 0.05
        occ, origin = self.occupancy_grid(res, inflate=self.robot.footprint_half_extents[1])
        labels, _ = ndimage.label(occ == 0)

        def cell(p: tuple[float, float]) -> tuple[int, int] | None:
            c = int((p[0] - origin[0]) / res)
            r = int((p[1] - origin[1]) / res)
            if 0 <= r < occ.shape[0] and 0 <= c < occ.shape[1]:
                return r, c
            return None

        a, b = cell(start_xy), cell(goal_xy)
        if a is None or b is None:
            return False
        la, lb = labels[a], labels[b]
        return bool(la != 0 and la == lb)


# ------------------------------------------------------------------------------------------------
# Scene catalogue
# ------------------------------------------------------------------------------------------------

# name: (room x range, room y range, ceiling?, furniture catalogue)
# furniture: (kind, hx range, hy range, height range, against_wall, shape)
_FURNITURE: dict[
    str, list[tuple[str, tuple[float, float], tuple[float, float], tuple[float, float], bool, str]]
] = {
    "bedroom": [
        ("bed", (0.95, 1.05), (0.7, 0.9), (0.45, 0.6), True, "box"),
        ("nightstand", (0.2, 0.25), (0.2, 0.25), (0.45, 0.6), True, "box"),
        ("wardrobe", (0.5, 0.9), (0.28, 0.32), (1.8, 2.1), True, "box"),
        ("desk", (0.5, 0.7), (0.3, 0.35), (0.72, 0.76), True, "box"),
        ("chair", (0.22, 0.25), (0.22, 0.25), (0.8, 0.95), False, "box"),
        ("laundry_basket", (0.2, 0.25), (0.2, 0.25), (0.4, 0.6), False, "cylinder"),
    ],
    "living_room": [
        ("sofa", (0.9, 1.1), (0.4, 0.45), (0.75, 0.9), True, "box"),
        ("armchair", (0.4, 0.45), (0.4, 0.45), (0.75, 0.9), False, "box"),
        ("coffee_table", (0.5, 0.6), (0.3, 0.35), (0.4, 0.45), False, "box"),
        ("tv_stand", (0.7, 0.9), (0.2, 0.25), (0.5, 0.6), True, "box"),
        ("bookshelf", (0.4, 0.5), (0.15, 0.18), (1.6, 2.0), True, "box"),
        ("plant", (0.18, 0.25), (0.18, 0.25), (0.6, 1.2), False, "cylinder"),
    ],
    "dining_room": [
        ("dining_table", (0.7, 0.9), (0.45, 0.5), (0.74, 0.76), False, "box"),
        ("dining_chair", (0.22, 0.24), (0.22, 0.24), (0.85, 0.95), False, "box"),
        ("sideboard", (0.7, 0.9), (0.22, 0.25), (0.8, 0.9), True, "box"),
        ("plant", (0.18, 0.25), (0.18, 0.25), (0.6, 1.2), False, "cylinder"),
    ],
    "study": [
        ("desk", (0.6, 0.8), (0.35, 0.4), (0.72, 0.76), True, "box"),
        ("office_chair", (0.3, 0.32), (0.3, 0.32), (0.9, 1.1), False, "cylinder"),
        ("bookshelf", (0.4, 0.5), (0.15, 0.18), (1.6, 2.0), True, "box"),
        ("filing_cabinet", (0.22, 0.25), (0.3, 0.32), (0.7, 1.3), True, "box"),
        ("box", (0.2, 0.3), (0.15, 0.25), (0.2, 0.4), False, "box"),
    ],
    "balcony": [
        ("planter", (0.3, 0.5), (0.15, 0.2), (0.3, 0.5), True, "box"),
        ("plant_pot", (0.15, 0.22), (0.15, 0.22), (0.3, 0.8), False, "cylinder"),
        ("folding_chair", (0.22, 0.25), (0.22, 0.25), (0.8, 0.9), False, "box"),
        ("small_table", (0.3, 0.35), (0.3, 0.35), (0.7, 0.75), False, "cylinder"),
        ("drying_rack", (0.5, 0.7), (0.2, 0.25), (0.9, 1.1), True, "box"),
    ],
    "yard": [
        ("bench", (0.6, 0.8), (0.2, 0.25), (0.45, 0.5), False, "box"),
        ("rock", (0.15, 0.35), (0.15, 0.3), (0.15, 0.35), False, "box"),
        ("planter", (0.3, 0.6), (0.3, 0.6), (0.3, 0.5), False, "cylinder"),
        ("bin", (0.3, 0.35), (0.3, 0.35), (1.0, 1.1), True, "box"),
        ("shrub", (0.3, 0.5), (0.3, 0.5), (0.5, 1.2), False, "cylinder"),
    ],
    "empty": [],
}


_DEFAULT_COLOURS: dict[str, dict[str, list[float]]] = {
    "bedroom": {"floor1": [0.55, 0.42, 0.3], "floor2": [0.5, 0.38, 0.27], "wall": [0.85, 0.82, 0.78]},
    "living_room": {"floor1": [0.6, 0.5, 0.38], "floor2": [0.55, 0.45, 0.34], "wall": [0.9, 0.88, 0.84]},
    "dining_room": {"floor1": [0.75, 0.75, 0.72], "floor2": [0.65, 0.65, 0.62], "wall": [0.88, 0.85, 0.8]},
    "study": {"floor1": [0.45, 0.35, 0.25], "floor2": [0.4, 0.31, 0.22], "wall": [0.8, 0.84, 0.86]},
    "balcony": {"floor1": [0.7, 0.66, 0.6], "floor2": [0.6, 0.57, 0.52], "wall": [0.92, 0.9, 0.86]},
    "yard": {"floor1": [0.3, 0.45, 0.2], "floor2": [0.26, 0.4, 0.17], "wall": [0.75, 0.7, 0.65]},
    "empty": {"floor1": [0.6, 0.6, 0.6], "floor2": [0.5, 0.5, 0.5], "wall": [0.8, 0.8, 0.8]},
}


def _tag_texture(px_per_cell: int = 16) -> np.ndarray:
    """AprilTag 36h11 id 0 with a one-cell white quiet zone, as an RGB image (drawn by OpenCV)."""
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    marker = cv2.aruco.generateImageMarker(dictionary, 0, 8 * px_per_cell)
    img = cv2.copyMakeBorder(
        marker, px_per_cell, px_per_cell, px_per_cell, px_per_cell, cv2.BORDER_CONSTANT, value=255
    )
    return np.ascontiguousarray(np.repeat(img[:, :, None], 3, axis=2))


class _Builder:
    """Accumulates the spec and the footprints of one scene."""

    def __init__(self, scene: str, seed: int, randomize: Randomize, robot: ScoutMiniParams, timestep: float):
        self.scene, self.seed, self.rand, self.robot = scene, seed, randomize, robot
        self.rng = _scene_rng(scene, seed)
        self.spec = mujoco.MjSpec()
        self.spec.modelname = f"{scene}_{seed}"
        configure_options(self.spec, timestep)
        self.spec.visual.global_.offwidth = 1280
        self.spec.visual.global_.offheight = 720
        self.obstacles: list[Footprint] = []
        self.info: dict[str, Any] = {"scene": scene, "seed": int(seed)}
        self.heightfield: tuple[np.ndarray, tuple[float, float], float] | None = None
        self._nmat = 0

    # ---- materials ----------------------------------------------------------------------------
    def colour(self, base: list[float], spread: float = 0.25) -> list[float]:
        if not self.rand.textures:
            return [*base, 1.0]
        c = np.clip(np.asarray(base) + self.rng.uniform(-spread, spread, 3), 0.03, 0.97)
        return [*c.tolist(), 1.0]

    def material(self, prefix: str, rgba: list[float], texture: str | None = None, repeat=(1.0, 1.0)) -> str:
        name = f"{prefix}_{self._nmat}"
        self._nmat += 1
        mat = self.spec.add_material(name=name, rgba=rgba, texrepeat=list(repeat), texuniform=True)
        if texture is not None:
            mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = texture
        return name

    def builtin_texture(self, name: str, rgb1: list[float], rgb2: list[float], kind: str) -> str:
        builtin = {
            "checker": mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
            "gradient": mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
            "flat": mujoco.mjtBuiltin.mjBUILTIN_FLAT,
        }[kind]
        tex = self.spec.add_texture(
            name=name,
            type=mujoco.mjtTexture.mjTEXTURE_2D,
            builtin=builtin,
            rgb1=rgb1,
            rgb2=rgb2,
            width=256,
            height=256,
        )
        if self.rand.textures and kind != "gradient":
            tex.mark = mujoco.mjtMark.mjMARK_RANDOM
            tex.random = float(self.rng.uniform(0.005, 0.05))
            tex.markrgb = np.clip(np.asarray(rgb1) * self.rng.uniform(0.6, 1.2), 0, 1).tolist()
        return name

    # ---- geometry -----------------------------------------------------------------------------
    def static_box(self, name: str, center, half, yaw: float, material: str, collide: bool = True) -> None:
        self.spec.worldbody.add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(half),
            pos=list(center),
            quat=_yaw_quat(yaw),
            material=material,
            contype=COL_WORLD if collide else 0,
            conaffinity=COL_WORLD if collide else 0,
        )

    def walls(
        self, lx: float, ly: float, wall_rgba: list[float], heights: Mapping[str, float] | None = None
    ) -> None:
        """Four walls around the interior; ``heights`` lowers some (fences, railings)."""
        tex = self.builtin_texture(
            "wall_tex", wall_rgba[:3], (np.asarray(wall_rgba[:3]) * 0.9).tolist(), "flat"
        )
        mat = self.material("wall_mat", [1, 1, 1, 1], tex, repeat=(1.0, 1.0))
        hx, hy, t = lx / 2, ly / 2, WALL_T / 2
        hts = {n: (heights or {}).get(n, WALL_H) / 2 for n in ("wall_n", "wall_s", "wall_e", "wall_w")}
        specs = {
            "wall_n": ((0, hy + t, hts["wall_n"]), (hx + WALL_T, t, hts["wall_n"])),
            "wall_s": ((0, -hy - t, hts["wall_s"]), (hx + WALL_T, t, hts["wall_s"])),
            "wall_e": ((hx + t, 0, hts["wall_e"]), (t, hy, hts["wall_e"])),
            "wall_w": ((-hx - t, 0, hts["wall_w"]), (t, hy, hts["wall_w"])),
        }
        for name, (c, h) in specs.items():
            self.static_box(name, c, h, 0.0, mat)
        self.info["walls"] = list(specs)

    def windows(self, lx: float, ly: float, candidates: list[str], dock_wall: str) -> None:
        """Visual windows (bright panes on the inner wall face); never on the dock's wall."""
        mat = self.material("window_mat", [0.75, 0.85, 0.95, 1.0])
        self.spec.materials[-1].emission = 0.6
        n = 0
        for wall in candidates:
            if wall == dock_wall or self.rng.random() < 0.4:
                continue
            length = lx if wall in ("wall_n", "wall_s") else ly
            w = float(self.rng.uniform(0.8, min(1.8, length * 0.4)))
            off = float(self.rng.uniform(-length / 2 + w / 2 + 0.3, length / 2 - w / 2 - 0.3))
            z = float(self.rng.uniform(1.2, 1.6))
            if wall == "wall_n":
                c, h = (off, ly / 2 - 0.005, z), (w / 2, 0.004, 0.5)
            elif wall == "wall_s":
                c, h = (off, -ly / 2 + 0.005, z), (w / 2, 0.004, 0.5)
            elif wall == "wall_e":
                c, h = (lx / 2 - 0.005, off, z), (0.004, w / 2, 0.5)
            else:
                c, h = (-lx / 2 + 0.005, off, z), (0.004, w / 2, 0.5)
            self.static_box(f"window_{n}", c, h, 0.0, mat, collide=False)
            n += 1
        self.info["windows"] = n

    def floor(self, lx: float, ly: float, colours: dict[str, list[float]]) -> None:
        c1, c2 = self.colour(colours["floor1"], 0.2)[:3], self.colour(colours["floor2"], 0.2)[:3]
        kind = str(self.rng.choice(["checker", "flat", "checker"])) if self.rand.textures else "checker"
        tex = self.builtin_texture("floor_tex", c1, c2, kind)
        tile = float(self.rng.uniform(0.3, 1.2)) if self.rand.textures else 0.6
        mat = self.material("floor_mat", [1, 1, 1, 1], tex, repeat=(1 / tile, 1 / tile))
        self.spec.worldbody.add_geom(
            name="floor",
            type=mujoco.mjtGeom.mjGEOM_PLANE,
            size=[lx / 2 + 2, ly / 2 + 2, 0.1],
            material=mat,
            contype=COL_WORLD | COL_GROUND,
            conaffinity=COL_WORLD | COL_GROUND,
            friction=[1.0, 0.005, 0.0001],
        )

    def terrain(self, lx: float, ly: float, colours: dict[str, list[float]], flat_zone: Footprint) -> None:
        """Gentle uneven ground (a few cm) from a seeded sum of smooth bumps, flat at the dock."""
        rx, ry = lx / 2 + 1.0, ly / 2 + 1.0
        n = 64
        xs = np.linspace(-rx, rx, n)
        ys = np.linspace(-ry, ry, n)
        gx, gy = np.meshgrid(xs, ys)  # rows = y
        h = np.zeros_like(gx)
        amp = float(self.rng.uniform(0.015, 0.035))
        for _ in range(6):
            kx, ky = self.rng.uniform(0.3, 1.2, 2)
            ph = self.rng.uniform(0, 2 * np.pi, 2)
            h += np.sin(kx * gx + ph[0]) * np.sin(ky * gy + ph[1])
        h = h / np.abs(h).max() * amp
        # Flatten around the dock and its corridor with a smooth blend.
        inside = flat_zone.contains(np.stack([gx, gy], -1), margin=0.0)
        dist = ndimage.distance_transform_edt(~inside) * (xs[1] - xs[0])
        h *= np.clip(dist / 1.0, 0.0, 1.0)
        top = 2 * amp
        data = np.clip((h + amp) / top, 0.0, 1.0)
        self.spec.add_hfield(
            name="terrain", size=[rx, ry, top, 0.1], nrow=n, ncol=n, userdata=data.ravel().tolist()
        )
        c1, c2 = self.colour(colours["floor1"], 0.12)[:3], self.colour(colours["floor2"], 0.12)[:3]
        tex = self.builtin_texture("ground_tex", c1, c2, "checker")
        mat = self.material("ground_mat", [1, 1, 1, 1], tex, repeat=(8.0, 8.0))
        self.spec.worldbody.add_geom(
            name="floor_terrain",
            type=mujoco.mjtGeom.mjGEOM_HFIELD,
            hfieldname="terrain",
            pos=[0, 0, -amp],
            material=mat,
            contype=COL_WORLD | COL_GROUND,
            conaffinity=COL_WORLD | COL_GROUND,
            friction=[1.0, 0.005, 0.0001],
        )
        self.heightfield = (data * top, (rx, ry), -amp)
        self.info["terrain_amplitude_m"] = amp

    def dock(self, x: float, y: float, yaw: float) -> None:
        body = self.spec.worldbody.add_body(name="dock", pos=[x, y, 0.0], quat=_yaw_quat(yaw))
        housing = self.material("dock_mat", self.colour([0.85, 0.85, 0.85], 0.1))
        body.add_geom(
            name="dock_body",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[DOCK_DEPTH / 2, DOCK_HALF_WIDTH, DOCK_HEIGHT / 2],
            pos=[-DOCK_DEPTH / 2, 0, DOCK_HEIGHT / 2],
            material=housing,
            contype=COL_WORLD,
            conaffinity=COL_WORLD,
        )
        plate = self.material("dock_plate_mat", [0.85, 0.55, 0.2, 1.0])
        z = self.robot.charging_contact_z_m
        # dock_contact_l mates robot_contact_l: seen from the robot facing the dock it is on the left,
        # which is the dock's -y side.
        for side, dy in (("l", -self.robot.charging_contact_y_m), ("r", self.robot.charging_contact_y_m)):
            body.add_geom(
                name=f"dock_contact_{side}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=list(DOCK_PLATE_HALF),
                pos=[DOCK_PLATE_HALF[0], dy, z],
                material=plate,
                contype=COL_PLATE,
                conaffinity=COL_PLATE,
            )
        img = _tag_texture()
        tex = self.spec.add_texture(
            name="dock_tag_tex",
            type=mujoco.mjtTexture.mjTEXTURE_2D,
            width=img.shape[1],
            height=img.shape[0],
            nchannel=3,
        )
        tex.data = img.tobytes()
        tag_mat = self.spec.add_material(
            name="dock_tag_mat", rgba=[1, 1, 1, 1], texuniform=False, texrepeat=[1, 1]
        )
        tag_mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "dock_tag_tex"
        half = TAG_SIZE * 10 / 8 / 2  # quiet zone included
        # A flat box facing +x; its +x face carries the texture (orientation checked by a test that
        # decodes the rendered tag as id 0).
        body.add_geom(
            name="dock_tag",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.001, half, half],
            pos=[0.001, 0, TAG_CENTER_Z],
            material="dock_tag_mat",
            contype=0,
            conaffinity=0,
        )
        self.obstacles.append(
            Footprint(
                "dock_body",
                *self._dock_local(x, y, yaw, -DOCK_DEPTH / 2),
                yaw,
                DOCK_DEPTH / 2,
                DOCK_HALF_WIDTH,
                DOCK_HEIGHT,
            )
        )

    @staticmethod
    def _dock_local(x: float, y: float, yaw: float, dx: float) -> tuple[float, float]:
        return (x + dx * math.cos(yaw), y + dx * math.sin(yaw))

    def clutter(self, lx: float, ly: float, count: int, keep_out: list[Footprint], dock_wall: str) -> None:
        catalogue = _FURNITURE[self.scene]
        placed = 0
        if not catalogue or count <= 0:
            self.info["clutter_placed"] = 0
            return
        hx_room, hy_room = lx / 2, ly / 2
        for i in range(count):
            for _attempt in range(40):
                kind, hxr, hyr, hr, wall_side, shape = catalogue[int(self.rng.integers(len(catalogue)))]
                hx, hy = float(self.rng.uniform(*hxr)), float(self.rng.uniform(*hyr))
                h = float(self.rng.uniform(*hr))
                if shape == "cylinder":
                    hy = hx
                if wall_side:
                    wall = str(self.rng.choice(self.info["walls"]))
                    along = float(self.rng.uniform(-1, 1))
                    gap = 0.02
                    if wall == "wall_n":
                        x, y, yaw = along * (hx_room - hx), hy_room - hy - gap, 0.0
                    elif wall == "wall_s":
                        x, y, yaw = along * (hx_room - hx), -hy_room + hy + gap, math.pi
                    elif wall == "wall_e":
                        x, y, yaw = hx_room - hy - gap, along * (hy_room - hx), math.pi / 2
                    else:
                        x, y, yaw = -hx_room + hy + gap, along * (hy_room - hx), -math.pi / 2
                else:
                    yaw = float(self.rng.uniform(-math.pi, math.pi))
                    r = math.hypot(hx, hy)
                    x = float(self.rng.uniform(-hx_room + r, hx_room - r))
                    y = float(self.rng.uniform(-hy_room + r, hy_room - r))
                fp = Footprint(f"clutter_{i}_{kind}", x, y, yaw, hx, hy, h)
                if not np.all(np.abs(fp.corners()) <= [hx_room + 1e-6, hy_room + 1e-6]):
                    continue
                if any(rects_overlap(fp, o, margin=0.08) for o in self.obstacles + keep_out):
                    continue
                colour = self.colour([0.5, 0.4, 0.3], 0.3)
                mat = self.material("clutter_mat", colour)
                if shape == "cylinder":
                    self.spec.worldbody.add_geom(
                        name=fp.name,
                        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                        size=[hx, h / 2, 0],
                        pos=[x, y, h / 2],
                        material=mat,
                        contype=COL_WORLD,
                        conaffinity=COL_WORLD,
                    )
                else:
                    self.static_box(fp.name, (x, y, h / 2), (hx, hy, h / 2), yaw, mat)
                self.obstacles.append(fp)
                placed += 1
                break
        self.info["clutter_placed"] = placed
        if placed < count:
            log.debug(
                "scene %s seed %d: placed %d of %d clutter objects", self.scene, self.seed, placed, count
            )

    def fault_bodies(self) -> None:
        """Mocap bodies for fault injection, parked out of sight until moved in."""
        mat = self.material("obstacle_mat", [0.8, 0.3, 0.2, 1.0])
        for i in range(N_OBSTACLES):
            b = self.spec.worldbody.add_body(
                name=f"obstacle_{i}_body", mocap=True, pos=[100.0 + 2 * i, 100.0, HIDDEN_Z]
            )
            b.add_geom(
                name=f"obstacle_{i}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[0.2, 0.2, 0.3],
                material=mat,
                contype=COL_WORLD,
                conaffinity=COL_WORLD,
            )
        omat = self.material("occluder_mat", [0.3, 0.3, 0.35, 1.0])
        for i in range(N_OCCLUDERS):
            b = self.spec.worldbody.add_body(
                name=f"occluder_{i}_body", mocap=True, pos=[100.0, 110.0 + 2 * i, HIDDEN_Z]
            )
            b.add_geom(
                name=f"occluder_{i}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[0.05, 0.3, 0.3],
                material=omat,
                contype=0,
                conaffinity=0,
            )

    def lights(self, lx: float, ly: float, outdoor: bool) -> None:
        lights = []
        if outdoor:
            n = 1
        elif self.rand.lighting:
            n = int(self.rng.integers(1, 4))
        else:
            n = 2
        for i in range(n):
            if self.rand.lighting:
                intensity = float(self.rng.uniform(0.35, 0.9))
                tint = np.clip(1.0 + self.rng.normal(0, 0.08, 3), 0.7, 1.0)
            else:
                intensity, tint = 0.6, np.ones(3)
            if outdoor:
                az = float(self.rng.uniform(-math.pi, math.pi)) if self.rand.lighting else 0.8
                el = float(self.rng.uniform(0.5, 1.3)) if self.rand.lighting else 1.0
                d = [-math.cos(el) * math.cos(az), -math.cos(el) * math.sin(az), -math.sin(el)]
                self.spec.worldbody.add_light(
                    name="sun",
                    type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
                    pos=[0, 0, 10],
                    dir=d,
                    diffuse=(intensity * 1.1 * tint).tolist(),
                    specular=[0.3, 0.3, 0.3],
                    castshadow=False,
                )
                lights.append({"name": "sun", "dir": d, "intensity": intensity})
                continue
            if self.rand.lighting:
                pos = [
                    float(self.rng.uniform(-lx / 3, lx / 3)),
                    float(self.rng.uniform(-ly / 3, ly / 3)),
                    2.3,
                ]
                tilt = self.rng.normal(0, 0.35, 2)
                d = (np.array([tilt[0], tilt[1], -1.0]) / np.linalg.norm([tilt[0], tilt[1], -1.0])).tolist()
            else:
                pos = [(-1) ** i * lx / 5, 0.0, 2.3]
                d = [0.0, 0.0, -1.0]
            self.spec.worldbody.add_light(
                name=f"light_{i}",
                type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL if i == 0 else mujoco.mjtLightType.mjLIGHT_SPOT,
                pos=pos,
                dir=d,
                cutoff=80.0,
                diffuse=(intensity * tint).tolist(),
                specular=[0.2, 0.2, 0.2],
                castshadow=False,
            )
            lights.append({"name": f"light_{i}", "pos": pos, "dir": d, "intensity": intensity})
        amb = float(self.rng.uniform(0.15, 0.35)) if self.rand.lighting else 0.25
        self.spec.visual.headlight.ambient = [amb, amb, amb]
        self.spec.visual.headlight.diffuse = [0.1, 0.1, 0.1]
        self.spec.visual.headlight.specular = [0.0, 0.0, 0.0]
        self.info["lights"] = lights


def _dock_placement(b: _Builder, lx: float, ly: float, walls: list[str]) -> tuple[str, float, float, float]:
    wall = str(b.rng.choice(walls))
    hx, hy = lx / 2, ly / 2
    edge = DOCK_HALF_WIDTH + 0.7
    if wall in ("wall_n", "wall_s"):
        along = float(b.rng.uniform(-hx + edge, hx - edge))
        if wall == "wall_n":
            return wall, along, hy - DOCK_DEPTH, -math.pi / 2
        return wall, along, -hy + DOCK_DEPTH, math.pi / 2
    along = float(b.rng.uniform(-hy + edge, hy - edge))
    if wall == "wall_e":
        return wall, hx - DOCK_DEPTH, along, math.pi
    return wall, -hx + DOCK_DEPTH, along, 0.0


def build_scene(
    scene: str,
    seed: int,
    randomize: Randomize | Mapping[str, Any] | None = None,
    robot: ScoutMiniParams | None = None,
    timestep: float = 0.002,
) -> SceneBuild:
    """Build ``scene`` for ``seed``: room, dock against a wall, clutter, lights, robot, fault bodies.

    Deterministic in its arguments. The robot is parked at the default start pose (in the docking
    corridor, facing the dock); ``World.reset`` moves it.
    """
    if scene not in SCENES and scene not in TEST_SCENES:
        raise ValueError(f"build_scene: unknown scene '{scene}', expected one of {', '.join(SCENES)}")
    rand = _randomize_from(randomize)
    params = robot or load_params()
    b = _Builder(scene, int(seed), rand, params, timestep)
    (lo_x, hi_x), (lo_y, hi_y) = _ROOM_SIZE[scene]
    lx, ly = float(b.rng.uniform(lo_x, hi_x)), float(b.rng.uniform(lo_y, hi_y))
    colours = _DEFAULT_COLOURS[scene]
    wall_rgba = b.colour(colours["wall"], 0.15)
    outdoor = scene == "yard"

    if scene == "empty":
        walls: list[str] = []
        b.info["walls"] = []
        dock_wall, dx, dy, dyaw = "none", 0.0, 0.0, 0.0
    elif outdoor:
        # A house wall (dock side) on the north and low fences around the rest of the yard.
        b.walls(lx, ly, wall_rgba, heights={"wall_s": 1.0, "wall_e": 1.0, "wall_w": 1.0})
        walls = ["wall_n"]
        dock_wall, dx, dy, dyaw = _dock_placement(b, lx, ly, walls)
    elif scene == "balcony":
        # Long and narrow; the railing side (south) is a 1 m parapet with glass above it.
        b.walls(lx, ly, wall_rgba, heights={"wall_s": 1.0})
        walls = ["wall_n", "wall_e", "wall_w"]
        dock_wall, dx, dy, dyaw = _dock_placement(b, lx, ly, walls)
    else:
        b.walls(lx, ly, wall_rgba)
        walls = ["wall_n", "wall_s", "wall_e", "wall_w"]
        dock_wall, dx, dy, dyaw = _dock_placement(b, lx, ly, walls)

    dock_pose = (dx, dy, dyaw)
    # Docking corridor (kept clear of clutter; also the flat zone of the yard's terrain).
    c_len = min(CORRIDOR_LENGTH, (ly if dock_wall in ("wall_n", "wall_s") else lx) - DOCK_DEPTH - 0.3)
    cx, cy = dx + math.cos(dyaw) * c_len / 2, dy + math.sin(dyaw) * c_len / 2
    corridor = Footprint("corridor", cx, cy, dyaw, c_len / 2, CORRIDOR_HALF_WIDTH)
    dock_zone = Footprint(
        "dock_zone",
        dx - math.cos(dyaw) * DOCK_DEPTH / 2,
        dy - math.sin(dyaw) * DOCK_DEPTH / 2,
        dyaw,
        0.3,
        0.6,
    )

    if outdoor:
        flat = Footprint("flat", cx, cy, dyaw, c_len / 2 + 0.4, CORRIDOR_HALF_WIDTH + 0.4)
        b.terrain(lx, ly, colours, flat)
    else:
        b.floor(lx, ly, colours)
    if scene not in ("empty", "yard"):
        b.windows(lx, ly, walls, dock_wall)
    if scene == "balcony":
        glass = b.material("railing_glass", [0.7, 0.85, 0.9, 0.35])
        b.static_box(
            "wall_railing_glass", (0, -ly / 2 - WALL_T / 2, 1.6), (lx / 2, 0.01, 0.5), 0.0, glass, False
        )
    b.dock(dx, dy, dyaw)
    b.clutter(lx, ly, rand.clutter, [corridor, dock_zone], dock_wall)
    b.lights(lx, ly, outdoor)
    b.fault_bodies()

    # Robot parked at the default start: in the corridor, facing the dock.
    start_d = min(2.0, c_len - 0.45)
    sx, sy = dx + math.cos(dyaw) * start_d, dy + math.sin(dyaw) * start_d
    syaw = wrap_angle_atan2(dyaw + math.pi)
    add_robot(b.spec, params, pos=(sx, sy, 0.002), yaw=syaw)

    # The parked fault bodies far away would inflate the automatic extent and with it the near clip
    # plane (znear = map.znear * extent): pin both to the room.
    extent = max(lx, ly)
    b.spec.stat.extent = extent
    b.spec.stat.center = [0.0, 0.0, 0.5]
    b.spec.visual.map.znear = 0.02 / extent
    b.spec.visual.map.zfar = 60.0 / extent
    model = b.spec.compile()
    hx, hy = lx / 2, ly / 2
    b.info.update(
        {
            "room_size": (lx, ly),
            "dock_wall": dock_wall,
            "corridor": corridor,
            "default_start": (sx, sy, syaw),
            "outdoor": outdoor,
            "randomize": {"textures": rand.textures, "lighting": rand.lighting, "clutter": rand.clutter},
        }
    )
    return SceneBuild(
        scene=scene,
        seed=int(seed),
        randomize=rand,
        model=model,
        dock_pose=dock_pose,
        room=(-hx, -hy, hx, hy),
        obstacles=b.obstacles,
        robot=params,
        info=b.info,
        heightfield=b.heightfield,
    )


__all__ = ["SCENES", "TEST_SCENES", "Footprint", "Randomize", "SceneBuild", "build_scene", "rects_overlap"]
