"""A lockstep scenario is a function of scenario and seed: across runs, and in-process vs processes.

One short docking episode (the robot starts 1.3 m in front of the dock) is run twice as real
processes over Zenoh and once in-process on the in-memory bus. The reports must agree (wall
clock aside), every recorded payload must be identical between the two process runs, and the
in-process message log must equal the recording topic by topic. A different seed must give a
different start.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path

import pytest

from bridge.record import read_mcap
from bridge.transport import LocalBus
from cosim.run.command import run_scenario
from cosim.run.graph import run_in_process
from cosim.run.report import strip_wall_clock
from cosim.scenario import parse_scenario

SCENARIO = """
name: determinism
seed: 11
episodes: 1
world: {scene: bedroom, randomize: {textures: true, lighting: true, clutter: 2}}
robot: {start: {distance_m: [1.2, 1.4], bearing_deg: [-10, 10], heading_deg: [-15, 15]}}
sensors: {camera: {width: 160, height: 120, rate_hz: 5}}
# Raw images: the recording is compared byte for byte with the in-process message log.
record: {images: raw}
policy: expert
pass: {success_rate_min: 0.0, timeout_s: 30}
"""

# Topics whose payloads are a function of the run (everything but wall-clock-driven ones).
COMPARED = (
    "sim/clock",
    "sim/state",
    "sim/ground_truth",
    "sim/episode",
    "scout/odom",
    "scout/cmd_vel",
    "scout/odometry/filtered",
    "scout/dock/plan",
    "scout/dock/status",
    "scout/livox/lidar",
    "scout/livox/imu",
    "scout/camera/color/image_raw",
    "scout/camera/aligned_depth_to_color/image_raw",
)


def _scenario(tmp_path: Path, seed: int | None = None):
    path = tmp_path / "determinism.yaml"
    path.write_text(SCENARIO)
    from cosim.scenario import load_scenario

    sc = load_scenario(path)
    return sc.with_overrides(seed=seed) if seed is not None else sc


def _payloads(run_dir: Path) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = defaultdict(list)
    for rec in read_mcap(run_dir / "mcap" / "episode_000.mcap"):
        topic = rec.topic.lstrip("/")
        if topic in COMPARED:
            out[topic].append(bytes(rec.data))
    return dict(out)


def _clean(report: dict) -> dict:
    d = strip_wall_clock(report)
    d["episodes"] = [{k: v for k, v in e.items() if k != "wall_time_s"} for e in d["episodes"]]
    d.pop("realtime_factor", None)
    d.pop("in_process", None)
    d.pop("node_failures", None)  # wall-clock supervision (a heartbeat late under load), like wall_time_s
    return d


@pytest.mark.process
def test_lockstep_run_is_a_function_of_scenario_and_seed(tmp_path):
    sc = _scenario(tmp_path)
    a = run_scenario(sc, policy=None, out_dir=tmp_path / "a").to_dict()
    b = run_scenario(sc, policy=None, out_dir=tmp_path / "b").to_dict()
    assert a["episodes"][0]["sim_time_s"] > 1.0  # it really ran
    assert _clean(a) == _clean(b)
    pa, pb = _payloads(tmp_path / "a"), _payloads(tmp_path / "b")
    assert set(pa) == set(COMPARED)
    for topic in COMPARED:
        assert len(pa[topic]) > 0, topic
        assert pa[topic] == pb[topic], f"{topic}: payloads differ between two runs of one seed"

    # In-process through the same command path: the same episode records in episodes.jsonl.
    c = run_scenario(sc, policy=None, out_dir=tmp_path / "c", in_process=True).to_dict()
    assert _clean(c) == _clean(a)

    def records(run: str) -> list[dict]:
        lines = (tmp_path / run / "episodes.jsonl").read_text().splitlines()
        return [{k: v for k, v in json.loads(x).items() if k != "wall_time_s"} for x in lines]

    assert records("c") == records("a") and len(records("a")) == sc.episodes
    # the plot's obstacles: the scene's clutter and the dock housing, where the scene put them
    names = [o["name"] for o in records("a")[0]["obstacles"]]
    assert "dock_body" in names and any(n.startswith("clutter_") for n in names)

    # The same episode in-process on the in-memory bus: the same message log, topic by topic.
    bus = LocalBus()
    local: dict[str, list[bytes]] = defaultdict(list)
    bus.tap.append(lambda key, payload, tag: local[key].append(payload) if key in COMPARED else None)
    res = run_in_process(sc, bus=bus)
    assert res[0]["final_position_error_m"] == pytest.approx(
        a["episodes"][0]["final_position_error_m"], abs=0
    )
    for topic in COMPARED:
        # The recorder joins a little after the world starts publishing and is stopped when the
        # world exits; compare the common part, which must be almost everything.
        rec, mem = pa[topic], local[topic]
        assert len(rec) >= 0.9 * len(mem), topic
        start = mem.index(rec[0])
        assert mem[start : start + len(rec)] == rec, f"{topic}: in-process log differs from the recording"


def test_a_different_seed_gives_a_different_start(tmp_path):
    from cosim.sim.world_process import EpisodeSpec, build_world

    starts = []
    for seed in (11, 12):
        sc = _scenario(tmp_path, seed)
        spec = EpisodeSpec.from_scenario(sc, 0)
        world = build_world(spec.scene, spec.seed, spec.randomize)
        import numpy as np

        rng = np.random.default_rng(np.random.SeedSequence([spec.seed, 0xD0C]))
        starts.append(world.sample_start(spec.start, rng))
    assert math.dist(starts[0][:2], starts[1][:2]) > 1e-3 or abs(starts[0][2] - starts[1][2]) > 1e-3


def test_scenario_text_is_valid():
    assert parse_scenario(SCENARIO, "determinism").episodes == 1


CAN_COMPARED = (
    "scout/odom",
    "scout/cmd_vel",
    "scout/base/state",
    "scout/can0/to_can_bus",
    "scout/can0/from_can_bus",
    "sim/ground_truth",
)


@pytest.mark.process
def test_can_base_run_as_processes_equals_the_in_process_run(tmp_path):
    """``--base can``: the robot's base node and the world's virtual SCOUT, frames on the carrier.

    Across processes the frames cross Zenoh; in-process the in-memory bus. Both must give the same
    episode and the same frames, byte for byte: CAN timing is a function of the tick count.
    """
    sc = _scenario(tmp_path).with_overrides(record_images="compressed")
    a = run_scenario(sc, policy=None, out_dir=tmp_path / "can", base="can").to_dict()
    assert a["base"] == "can" and a["episodes"][0]["sim_time_s"] > 1.0
    recorded: dict[str, list[bytes]] = defaultdict(list)
    for rec in read_mcap(tmp_path / "can" / "mcap" / "episode_000.mcap"):
        if rec.topic.lstrip("/") in CAN_COMPARED:
            recorded[rec.topic.lstrip("/")].append(bytes(rec.data))
    bus = LocalBus()
    local: dict[str, list[bytes]] = defaultdict(list)
    bus.tap.append(lambda key, payload, tag: local[key].append(payload) if key in CAN_COMPARED else None)
    res = run_in_process(sc, bus=bus, base="can")
    assert res[0]["final_position_error_m"] == a["episodes"][0]["final_position_error_m"]
    assert res[0]["success"] == a["episodes"][0]["success"]
    for topic in CAN_COMPARED:
        rec, mem = recorded[topic], local[topic]
        assert len(rec) >= 0.9 * len(mem) > 0, topic
        start = mem.index(rec[0])
        assert mem[start : start + len(rec)] == rec, f"{topic}: in-process log differs from the recording"
