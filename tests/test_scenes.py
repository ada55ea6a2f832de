"""Procedural scenes: determinism, free start, reachable dock, corridor, tag, randomization."""

from __future__ import annotations

import math

import cv2
import mujoco
import numpy as np
import pytest

from cosim.sim.scenes import SCENES, _tag_texture, build_scene, rects_overlap
from cosim.sim.world import World

START = {"distance_m": [1.0, 2.5], "bearing_deg": [-60, 60], "heading_deg": [-180, 180]}


def _robot_contacts(world: World) -> list[str]:
    d = world.data
    names = []
    for i in range(d.ncon):
        g1, g2 = d.contact.geom1[i], d.contact.geom2[i]
        n1, n2 = world.model.geom(g1).name, world.model.geom(g2).name
        robot1, robot2 = world._g.robot[g1], world._g.robot[g2]
        if robot1 != robot2 and d.contact.dist[i] < 0:
            other = n2 if robot1 else n1
            if not other.startswith(("floor", "dock_contact")):
                names.append(other)
    return names


def test_same_arguments_give_identical_models_and_seeds_differ():
    a = build_scene("living_room", 5, {"clutter": 6})
    b = build_scene("living_room", 5, {"clutter": 6})
    c = build_scene("living_room", 6, {"clutter": 6})
    for attr in ("geom_pos", "geom_size", "geom_rgba", "tex_data", "light_diffuse", "mat_rgba"):
        np.testing.assert_array_equal(getattr(a.model, attr), getattr(b.model, attr))
    assert a.dock_pose == b.dock_pose
    assert not np.array_equal(a.model.geom_pos, c.model.geom_pos) or a.dock_pose != c.dock_pose


@pytest.mark.parametrize("scene", SCENES)
def test_scene_builds_for_20_seeds_with_free_start_and_reachable_dock(scene):
    for seed in range(20):
        build = build_scene(scene, seed, {"textures": True, "lighting": True, "clutter": 5})
        world = World(build)
        corridor = build.info["corridor"]
        for fp in build.obstacles:
            if fp.name.startswith("clutter_"):
                assert not rects_overlap(fp, corridor), f"{scene}/{seed}: {fp.name} blocks the corridor"
        assert _robot_contacts(world) == [], f"{scene}/{seed}: default start in collision"
        assert build.reachable(build.info["default_start"][:2]), f"{scene}/{seed}: dock unreachable"
        pose = world.sample_start(START, np.random.default_rng(seed))
        world.reset(pose)
        assert _robot_contacts(world) == [], f"{scene}/{seed}: sampled start {pose} in collision"
        assert build.reachable(pose[:2])
        ox, oy, oyaw = build.dock_pose
        dist = math.hypot(pose[0] - ox, pose[1] - oy)
        assert 1.0 <= dist <= 2.5
        bearing = math.atan2(pose[1] - oy, pose[0] - ox) - oyaw
        assert abs(math.degrees(math.atan2(math.sin(bearing), math.cos(bearing)))) <= 60 + 1e-6


def test_sampler_rejects_impossible_spec_with_a_clear_error():
    world = World(build_scene("study", 0, {"clutter": 0}))
    with pytest.raises(ValueError, match="study"):
        world.sample_start(
            {"distance_m": [30, 40], "bearing_deg": 0, "heading_deg": 0}, np.random.default_rng(0), 50
        )
    with pytest.raises(ValueError, match="distance_m"):
        world.sample_start(
            {"distance_m": [3, 1], "bearing_deg": 0, "heading_deg": 0}, np.random.default_rng(0)
        )


def test_unknown_scene_names_the_choices():
    with pytest.raises(ValueError, match="kitchen.*bedroom"):
        build_scene("kitchen", 0)


def test_tag_texture_is_apriltag_36h11_id0_and_visible_from_the_start(monkeypatch):
    det = cv2.aruco.ArucoDetector(
        cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11), cv2.aruco.DetectorParameters()
    )
    _, ids, _ = det.detectMarkers(cv2.cvtColor(_tag_texture(), cv2.COLOR_RGB2GRAY))
    assert ids is not None and ids.ravel().tolist() == [0]
    build = build_scene("bedroom", 3, {"clutter": 3})
    d = mujoco.MjData(build.model)
    mujoco.mj_forward(build.model, d)
    with mujoco.Renderer(build.model, 360, 640) as r:
        r.update_scene(d, camera="d455_color")
        img = r.render()
    _, ids, _ = det.detectMarkers(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY))
    assert ids is not None and 0 in ids.ravel()  # rendered un-mirrored, decodes as id 0


def test_lighting_and_textures_are_randomized_only_when_asked():
    on = [build_scene("dining_room", s, {"lighting": True, "textures": True}) for s in range(6)]
    off = [build_scene("dining_room", s, {"lighting": False, "textures": False}) for s in range(3)]
    assert len({b.model.nlight for b in on}) > 1 or len({float(b.model.light_diffuse[0, 0]) for b in on}) > 1
    assert len({float(b.model.light_diffuse[0, 0]) for b in off}) == 1
    assert len({tuple(b.model.mat_rgba[b.model.material("dock_mat_" + _dock_idx(b)).id]) for b in off}) == 1


def _dock_idx(build) -> str:
    names = [build.model.material(i).name for i in range(build.model.nmat)]
    return next(n for n in names if n.startswith("dock_mat_")).split("_")[-1]


def test_yard_has_gentle_terrain_flat_at_the_dock():
    build = build_scene("yard", 4, {"clutter": 3})
    assert build.model.nhfield == 1
    x, y, _ = build.dock_pose
    assert abs(build.ground_height(x, y)) < 1e-3
    xs = np.linspace(build.room[0] + 0.5, build.room[2] - 0.5, 15)
    heights = [build.ground_height(a, b) for a in xs for b in xs]
    assert 0.005 < max(np.abs(heights)) < 0.05
    light = build.model.light("sun")
    assert build.model.light_type[light.id] == mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
