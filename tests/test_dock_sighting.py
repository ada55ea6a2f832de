"""The dock-in-view detector of policies without a tag: the charging plates, placed by depth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from policies.dock_sighting import DockSightingConfig, DockSightingDetector
from robots.scout_mini import T_base_camera

W, H, F = 640, 480, 377.0
K = np.array([[F, 0.0, W / 2], [0.0, F, H / 2], [0.0, 0.0, 1.0]])
T_BC = np.asarray(T_base_camera())  # the robot description's mount (level)
ORANGE = (217, 140, 51)  # the plates' material colour, lit


def _frame(plates: list[tuple[float, float, float]], side_m: float = 0.06, range_m: float = 2.0):
    """Grey image with orange squares at base-frame (lateral y, height z) points ``range_m`` ahead."""
    rgb = np.full((H, W, 3), 200, np.uint8)
    depth = np.full((H, W), range_m, np.float32)
    cam_x, cam_z = T_BC[0, 3], T_BC[2, 3]
    for y, z, size in plates:
        d = range_m - cam_x
        u, v = W / 2 - F * y / d, H / 2 + F * (cam_z - z) / d
        half = 0.5 * F * side_m * size / d
        rgb[int(v - half) : int(v + half) + 1, int(u - half) : int(u + half) + 1] = ORANGE
    depth[:] = range_m - cam_x
    return rgb, depth


def test_a_pair_of_plates_at_the_right_spacing_and_height_is_the_dock() -> None:
    cfg = DockSightingConfig()
    h, s = cfg.plate_height_m, cfg.plate_spacing_m / 2
    rgb, depth = _frame([(s + 0.3, h, 1.0), (-s + 0.3, h, 1.0)])
    seen = DockSightingDetector(cfg).detect(rgb, depth, K, T_BC)
    assert seen.visible
    assert seen.range_m == pytest.approx(math.hypot(2.0, 0.3), abs=0.05)
    assert seen.bearing_rad == pytest.approx(math.atan2(0.3, 2.0), abs=0.02)


@pytest.mark.parametrize(
    "plates, why",
    [
        ([(0.0, 0.16, 1.0)], "one plate-coloured square"),
        ([(0.15, 0.16, 1.0), (-0.15, 0.16, 1.0)], "spacing 0.30 m, not 0.12 m"),
        ([(0.06, 0.40, 1.0), (-0.06, 0.40, 1.0)], "at 0.40 m, not the plates' height"),
        ([(0.06, 0.16, 3.0), (-0.06, 0.16, 3.0)], "squares nine times a plate's area"),
        ([(0.06, 0.16, 1.0), (-0.06, 0.16, 0.3)], "one square a tenth of the other"),
    ],
)
def test_orange_things_that_are_not_the_plates_are_not_the_dock(plates, why) -> None:
    rgb, depth = _frame(plates)
    assert not DockSightingDetector().detect(rgb, depth, K, T_BC).visible, why


def test_without_depth_nothing_is_placed_so_nothing_is_seen() -> None:
    rgb, depth = _frame([(0.06, 0.16, 1.0), (-0.06, 0.16, 1.0)])
    det = DockSightingDetector()
    assert det.detect(rgb, depth, K, T_BC).visible
    assert not det.detect(rgb, np.zeros_like(depth), K, T_BC).visible
    assert not det.detect(rgb, None, K, T_BC).visible


def _world_facing_the_dock(sc, index: int):
    """Episode ``index``'s world of scenario ``sc`` and its start position, facing the dock."""
    from cosim.sim.world_process import EpisodeSpec, build_world

    spec = EpisodeSpec.from_scenario(sc, index)
    world = build_world(spec.scene, spec.seed, spec.randomize)
    x, y, _ = world.sample_start(
        spec.start, np.random.default_rng(np.random.SeedSequence([spec.seed, 0xD0C]))
    )
    dx, dy, _ = world.build.dock_pose
    return world, (x, y, math.atan2(dy - y, dx - x))


@pytest.mark.integration
def test_rendered_scenes_dock_in_view_seen_turned_away_not() -> None:
    """Nominal scenes (textures, lights, clutter randomized): facing the dock from the episode's
    start position it is seen; turned 90 or 180 degrees away (wood floors, warm walls) it is not."""
    from cosim.scenario import load_scenario
    from cosim.sim.sensors.d455 import D455, D455Config
    from policies.dock_sighting import default_sighting_config

    det = DockSightingDetector(default_sighting_config())
    sc = load_scenario("scenarios/nominal.yaml")
    # 1: 3.8 m from the dock; 2 and 8: scenes whose floors gave false sightings before the
    # plate-area test; 13: 1.6 m.
    for index in (1, 2, 8, 13):
        world, (x, y, facing) = _world_facing_the_dock(sc, index)
        cam = None
        try:
            for turn_deg, expected in ((0, True), (15, True), (90, False), (180, False), (-90, False)):
                world.reset((x, y, facing + math.radians(turn_deg)))
                cam = cam or D455(world.model, world.data, D455Config(), np.random.default_rng(index))
                seen = det.detect(
                    cam.render_color(), cam.render_aligned_depth_m(), cam.K, cam.T_base_camera()
                )
                assert seen.visible is expected, (index, turn_deg, seen)
        finally:
            if cam is not None:
                cam.close()


@pytest.mark.integration
def test_in_a_room_lit_at_a_quarter_the_dock_is_still_seen_and_nothing_else_is() -> None:
    """``scenarios/ci/low_light.yaml``'s lighting fault (every light and the headlight at 25 %), the
    camera without auto-exposure: the plates render dark but keep their hue and saturation."""
    from cosim.faults import WorldFaults
    from cosim.scenario import load_scenario
    from cosim.sim.sensors.d455 import D455, D455Config
    from policies.dock_sighting import default_sighting_config

    det = DockSightingDetector(default_sighting_config())
    sc = load_scenario("scenarios/ci/low_light.yaml").with_overrides(episodes=3)
    assert [f.params.intensity for f in sc.faults_of("lighting")] == [0.25]
    for index in range(3):
        world, (x, y, facing) = _world_facing_the_dock(sc, index)
        world.reset((x, y, facing))
        faults = WorldFaults(sc.faults, world, np.random.default_rng(index))
        faults.apply(0.0)
        cam = D455(world.model, world.data, D455Config(width=480, height=360), np.random.default_rng(index))
        try:
            for turn_deg, expected in ((0, True), (180, False), (90, False)):
                world.reset((x, y, facing + math.radians(turn_deg)))
                rgb = cam.render_color()
                assert float(rgb.mean()) < 40, "the fault did not darken the room"
                seen = det.detect(rgb, cam.render_aligned_depth_m(), cam.K, cam.T_base_camera())
                assert seen.visible is expected, (index, turn_deg, seen)
        finally:
            cam.close()
            faults.finish(0.0)
