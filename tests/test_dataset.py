"""Dataset generation from expert rollouts (cosim/dataset/generate.py): content, determinism, resume,
Zenoh parity.

Short episodes (starts about 1 m in front of the dock) and 160 x 120 frames keep this file to a
few minutes on two cores. The reference dataset is generated once per module with
``require_success=False`` so that the storage, determinism, resume and Zenoh-parity checks do not
depend on how well the expert docks today; ``test_expert_samples_end_docked`` checks the real
(success-only) generation and the docked end pose.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cosim.dataset.generate import (
    GenSettings,
    StallWatch,
    generate,
    parse_id_range,
    plan_attempt,
    sample_from_messages,
    start_frame_map,
    trim_trajectory,
)
from learning.data import DatasetReader, DockingDataset, build_index, collate, path_collision_free

SEED = 3
N = 2
SPLIT = 0.5
SCENES = ["study", "bedroom", "living_room"]
SMALL = dict(
    width=160,
    height=120,
    distance_m=(1.0, 1.2),
    bearing_deg=(-10.0, 10.0),
    heading_deg=(-10.0, 10.0),
    timeout_s=5.0,
    chunk_size=1,
    max_attempts=2,
    require_success=False,
)
FIELDS = (
    "rgb",
    "depth",
    "K",
    "D",
    "T_base_camera",
    "traj_xy",
    "traj_yaw",
    "path_xy",
    "path_yaw",
    "obstacle_map",
    "map_origin_xy",
)


def _gen(out: Path, workers: int = 1, samples: int = N, **kw):
    return generate(
        out,
        samples,
        workers=workers,
        seed=SEED,
        scenes=SCENES,
        split=SPLIT,
        progress=False,
        **{**SMALL, **kw},
    )


def _samples(root: Path) -> dict[int, object]:
    r = DatasetReader(root)
    return {i: r.sample(i) for i in r.index.ids()}


def _assert_same(a, b, where: str) -> None:
    for f in FIELDS:
        x, y = getattr(a, f), getattr(b, f)
        assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), (
            f"{where}: field {f} differs"
        )
    assert a.meta == b.meta, f"{where}: meta differs"


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("ds_ref")
    summary = _gen(out)
    return out, summary


# ---------------------------------------------------------------------------- cheap unit checks


def test_attempt_plan_is_a_pure_function_of_seed_id_attempt():
    s = GenSettings(**SMALL)
    a, b = plan_attempt(SEED, 5, 0, SCENES, s), plan_attempt(SEED, 5, 0, SCENES, s)
    assert a == b
    assert plan_attempt(SEED, 5, 1, SCENES, s).episode_seed != a.episode_seed  # a replacement is a new draw
    assert plan_attempt(SEED + 1, 5, 0, SCENES, s).episode_seed != a.episode_seed
    assert a.d455["width"] == 160 and a.d455["height"] == 120
    # scenes round-robin over ids: balanced counts per scene type
    assert [plan_attempt(SEED, i, 0, SCENES, s).scene for i in range(6)] == SCENES * 2


def test_start_frame_map_places_footprints_in_the_start_frame():
    from cosim.sim.scenes import Footprint

    class Build:
        room = (-2.0, -2.0, 2.0, 2.0)
        obstacles = [Footprint("box", 1.0, 1.0, 0.0, 0.1, 0.1)]

    # robot at (1, 0) facing +y: the box at world (1, 1) is 1 m straight ahead (start x = 1, y = 0)
    occ, origin = start_frame_map(Build(), (1.0, 0.0, math.pi / 2))

    def cell(x: float, y: float) -> int:
        return int(occ[int((y - origin[1]) / 0.05), int((x - origin[0]) / 0.05)])

    assert cell(1.0, 0.0) == 1 and cell(0.0, 0.0) == 0 and cell(0.0, 1.0) == 0
    # the room's walls: world x = 2 is 1 m to the robot's right, world x = -2 is 3 m to its left
    assert cell(0.0, -0.9) == 0 and cell(0.0, -1.1) == 1
    assert cell(0.0, 2.9) == 0 and cell(0.0, 3.1) == 1


def test_trim_keeps_one_final_pose_of_the_stationary_tail():
    p = np.array([[0, 0, 0], [0.1, 0, 0], [0.2, 0, 0.1], [0.2, 0, 0.1], [0.2, 0, 0.1]], dtype=float)
    assert len(trim_trajectory(p)) == 3
    assert len(trim_trajectory(p[:1])) == 1


def _first_stall(watch: StallWatch, poses) -> float | None:
    for t, x, y, yaw in poses:
        if watch.update(t, x, y, yaw):
            return t
    return None


def test_stall_watch_fires_on_a_stuck_robot_and_never_on_slow_legitimate_motion():
    dt = 0.02
    ts = np.arange(0.0, 30.0, dt)

    def watch():
        return StallWatch(8.0, 0.03, math.radians(3.0))

    # Creeping into clutter and stopping (as a dataset attempt that ran to its timeout did):
    # speed decays, the pose jitters by a few mm and a fraction of a degree.
    x = 0.4 * (1.0 - np.exp(-ts / 6.0)) + 0.002 * np.sin(7.0 * ts)
    yaw = math.radians(-80.0) + math.radians(0.3) * np.sin(3.0 * ts)
    t_stall = _first_stall(watch(), zip(ts, x, np.zeros_like(ts), yaw, strict=True))
    # the last 8 s span x(t) - x(t - 8) = 1.12 e^{-t/6} m, under 3 cm (less the jitter) from
    # t = 21.7-22.6 s
    assert t_stall is not None and 21.5 <= t_stall <= 23.5, t_stall
    # The slowest legitimate motions: the 0.04 m/s final creep, a 0.1 rad/s in-place turn.
    assert _first_stall(watch(), ((t, 0.04 * t, 0.0, 0.0) for t in ts)) is None
    assert _first_stall(watch(), ((t, 1.0, 2.0, math.remainder(0.1 * t, math.tau)) for t in ts)) is None
    # Standing still: stalled exactly one window after the first pose, not a sample earlier;
    # a move just inside the window restarts the count.
    assert _first_stall(watch(), ((t, 0.0, 0.0, 3.14) for t in ts)) == pytest.approx(8.0)
    still_then_move = ((t, 0.0 if t < 7.9 else 0.1, 0.0, 0.0) for t in ts)
    assert _first_stall(watch(), still_then_move) == pytest.approx(7.9 + 8.0, abs=0.51)
    # heading wraps at +-pi: -3.14 and +3.14 are 0.18 deg apart, not 360
    assert _first_stall(watch(), ((t, 0.0, 0.0, 3.14 if int(t / 0.5) % 2 else -3.14) for t in ts)) == (
        pytest.approx(8.0)
    )


def test_a_stalled_attempt_ends_early_and_is_rejected_as_stalled(tmp_path):
    """The stall check ends the episode (world failure ``stalled``), the generator rejects it."""
    # a window of 1 s and a 5 m box: every attempt counts as stalled 1 s after docking start
    loose = dict(stall_window_s=1.0, stall_move_m=5.0, stall_turn_deg=360.0)
    kept = _gen(tmp_path / "kept", samples=1, **loose)  # require_success=False keeps it: look inside
    m = DatasetReader(tmp_path / "kept").sample(0).meta
    assert m["success"] is False and m["failure"] == "stalled"
    # ended 1 s after the docking request (+ one sampling period, + the tick that ends it), far
    # from the 5 s timeout
    assert 0.3 + 1.0 <= m["episode_sim_time_s"] <= 0.3 + 1.0 + 0.5 + 0.1, m["episode_sim_time_s"]
    assert kept["missing"] == []
    summary = _gen(tmp_path / "real", samples=1, require_success=True, max_attempts=1, **loose)
    assert summary["missing"] == [0]
    assert summary["run"]["rejected_this_run"] == {"stalled": 1}


@pytest.mark.integration
def test_the_profile_splits_the_wall_time_and_changes_nothing(tmp_path):
    """generate(step_times=...) times every node and its measured parts; the sample is the same."""
    short = dict(stall_window_s=1.0, stall_move_m=5.0, stall_turn_deg=360.0)  # ends 1 s in
    acc: dict[str, float] = {}
    t0 = time.perf_counter()
    _gen(tmp_path / "profiled", samples=1, step_times=acc, **short)
    wall = time.perf_counter() - t0
    nodes = {"world", "camera", "policy", "controller"}  # the privileged expert runs no LiDAR
    assert set(acc) == nodes | {"world.physics", "controller.docking", "writing"}, sorted(acc)
    assert all(v > 0 for v in acc.values()), acc
    assert acc["world.physics"] < acc["world"] and acc["controller.docking"] < acc["controller"]
    assert sum(acc[n] for n in nodes) + acc["writing"] < wall
    _gen(tmp_path / "plain", samples=1, **short)
    _assert_same(
        DatasetReader(tmp_path / "profiled").sample(0), DatasetReader(tmp_path / "plain").sample(0), "profile"
    )
    with pytest.raises(ValueError, match="step_times.*workers=1"):
        generate(tmp_path / "two", 2, workers=2, progress=False, step_times={})


def test_bad_arguments_are_named(tmp_path):
    with pytest.raises(ValueError, match="scenes.*kitchen"):
        generate(tmp_path, 1, scenes=["kitchen"], progress=False)
    with pytest.raises(ValueError, match="samples"):
        generate(tmp_path, 0, progress=False)
    with pytest.raises(ValueError, match="unknown setting"):
        generate(tmp_path, 1, progress=False, widht=10)
    with pytest.raises(ValueError, match="stall_window_s"):
        generate(tmp_path, 1, progress=False, stall_window_s=-1.0)


# ---------------------------------------------------------------------------- generated content


@pytest.mark.integration
def test_samples_have_the_documented_fields(reference):
    root, summary = reference
    samples = _samples(root)
    assert sorted(samples) == list(range(N))
    for i, smp in samples.items():
        m = smp.meta
        assert m["scene"] == plan_attempt(SEED, i, m["attempt"], SCENES, GenSettings(**SMALL)).scene
        assert (
            smp.rgb.shape == (120, 160, 3) and smp.depth.shape == (120, 160) and smp.depth.dtype == np.uint16
        )
        assert (smp.depth > 0).mean() > 0.5 and smp.rgb.std() > 5  # a real rendered frame, not blank
        assert smp.K[0, 2] == pytest.approx(79.5) and smp.K[1, 2] == pytest.approx(59.5)
        assert smp.depth_scale == 1000.0 and smp.traj_rate_hz == 10.0
        # camera looks forward: optical z axis = base x axis
        assert smp.T_base_camera[:3, 2] == pytest.approx([1, 0, 0], abs=0.05)
        # trajectory in the start frame starts at the identity; fixed 10 Hz rate
        assert np.abs(smp.traj_xy[0]).max() < 1e-3 and abs(smp.traj_yaw[0]) < 1e-3
        assert m["duration_s"] == pytest.approx((len(smp.traj_xy) - 1) / 10.0)
        assert 0.9 < m["start"]["distance_m"] < 1.3 and abs(m["start"]["heading_deg"]) < 10.5
        assert abs(m["start"]["bearing_deg"]) < 10.5
        # the dock, seen from the start pose, lies at the start distance straight ahead
        kx, ky, kyaw = m["dock_pose_start_frame"]
        assert math.hypot(kx, ky) == pytest.approx(m["start"]["distance_m"], abs=1e-6) and kx > 0.8
        # Q-point path: 32 points ending exactly on the final pose
        assert smp.path_xy.shape == (32, 2) and smp.path_yaw.shape == (32,)
        assert smp.path_xy[-1] == pytest.approx(smp.traj_xy[-1]) and smp.path_yaw[-1] == pytest.approx(
            smp.traj_yaw[-1]
        )
        # obstacle map in the start frame: the start is free, the dock housing behind the mouth is occupied
        _check_map(smp)
    # torch Dataset used by `cosim train`
    ds = DockingDataset(root, split="train")
    batch = collate([ds[k] for k in range(len(ds))])
    assert batch["rgb"].shape == (len(ds), 120, 160, 3) and batch["path_xy"].shape == (len(ds), 32, 2)
    # summary and its pictures
    on_disk = json.loads((root / "summary.json").read_text())
    assert on_disk["samples_present"] == N and sum(on_disk["per_scene"].values()) == N
    assert on_disk["per_split"] == {"train": 1, "eval": 1}
    for name in on_disk["plots"].values():
        assert (root / name).stat().st_size > 1000
    assert summary["missing"] == []


def _check_map(smp) -> None:
    res, org = smp.map_resolution_m, smp.map_origin_xy
    c0 = ((np.zeros(2) - org) / res).astype(int)
    assert smp.obstacle_map[c0[1], c0[0]] == 0
    kx, ky, kyaw = smp.meta["dock_pose_start_frame"]
    inside = np.array([kx - 0.07 * math.cos(kyaw), ky - 0.07 * math.sin(kyaw)])
    ci = ((inside - org) / res).astype(int)
    assert smp.obstacle_map[ci[1], ci[0]] == 1
    # the physical rollout had no collision, so it is collision-free in the map too (frames agree)
    assert path_collision_free(smp.traj_xy, smp.traj_yaw, smp.obstacle_map, res, org, margin_m=0.04)


@pytest.mark.integration
def test_expert_samples_end_docked(tmp_path):
    """Real generation keeps only successful expert episodes; their trajectories end docked."""
    summary = _gen(tmp_path, samples=1, require_success=True, timeout_s=15.0, max_attempts=4)
    assert summary["missing"] == [], f"expert never docked: {summary['run']['rejected_this_run']}"
    smp = DatasetReader(tmp_path).sample(0)
    m = smp.meta
    assert m["success"] is True and m["rejected_attempts"] == [
        {"attempt": a, "scene": plan_attempt(SEED, 0, a, SCENES, GenSettings(**SMALL)).scene, "failure": f}
        for a, f in enumerate(r["failure"] for r in m["rejected_attempts"])
    ]
    dx, dy, dyaw = m["docked_pose_start_frame"]
    assert math.hypot(smp.traj_xy[-1, 0] - dx, smp.traj_xy[-1, 1] - dy) < 0.05
    assert abs(math.remainder(float(smp.traj_yaw[-1]) - dyaw, 2 * math.pi)) < math.radians(5)
    _check_map(smp)


@pytest.mark.process
def test_same_seed_same_bytes_with_two_workers(reference, tmp_path):
    root, _ = reference
    run = _gen(tmp_path, workers=2)["run"]
    # the workers' own time per sample (what `cosim bench dataset` projects from) fits in the run
    assert 0 < run["worker_s_per_sample"] * run["generated"] <= 2 * run["wall_s"]
    ref, two = _samples(root), _samples(tmp_path)
    assert sorted(two) == sorted(ref)
    for i in ref:
        _assert_same(ref[i], two[i], f"sample {i}, 1 vs 2 workers")
    # the shards were written by two writers
    tags = {e["shard"].split("-")[1] for e in build_index(tmp_path).entries}
    assert tags == {"w000", "w001"}


@pytest.mark.process
def test_resume_after_kill_9_gives_the_uninterrupted_dataset(reference, tmp_path):
    """Three samples on two workers, so at most two shards can exist when the first one is seen."""
    root, _ = reference
    n = N + 1
    code = (
        "import sys; from pathlib import Path; from cosim.dataset.generate import generate; "
        f"generate(Path(sys.argv[1]), {n}, workers=2, seed={SEED}, scenes={SCENES!r}, split={SPLIT}, "
        f"progress=False, **{SMALL!r})"
    )
    env = {**os.environ, "MUJOCO_GL": "egl"}
    proc = subprocess.Popen(
        [sys.executable, "-c", code, str(tmp_path)],
        env=env,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    shards = tmp_path / "shards"
    deadline = time.monotonic() + 150
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if shards.is_dir() and any(p.suffix == ".npz" for p in shards.iterdir()):
                break
            time.sleep(0.05)
        alive = proc.poll() is None
        if alive:
            os.killpg(proc.pid, signal.SIGKILL)  # the generator and its workers, mid-way
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    assert alive, "generator finished (or died) before it could be killed"
    before = build_index(tmp_path, write=False)
    assert 1 <= len(before) < n
    summary = _gen(tmp_path, samples=n, workers=2)  # the same command again
    assert summary["missing"] == [] and summary["run"]["generated"] == n - len(before)
    index = build_index(tmp_path, verify=True)  # CRC of every member
    ids = [e["id"] for e in index.entries]
    assert ids == list(range(n))  # no duplicate, none missing
    ref, resumed = _samples(root), _samples(tmp_path)  # decodes every sample (PNG, JSON)
    assert sorted(resumed) == list(range(n))
    for i in ref:
        _assert_same(ref[i], resumed[i], f"sample {i}, resumed vs uninterrupted")
    assert not [p for p in shards.iterdir() if p.name.endswith(".part")]


def test_resume_refuses_other_arguments(reference):
    root, _ = reference
    with pytest.raises(ValueError, match="seed"):
        generate(root, N, seed=SEED + 1, scenes=SCENES, split=SPLIT, progress=False, **SMALL)


@pytest.mark.process
def test_in_process_sample_equals_the_multi_process_zenoh_run(tmp_path):
    """The sensor expert's in-process fast path (camera dropped after the start frame) equals the
    full process graph over Zenoh: the robot's own processes, as `cosim run` launches them."""
    import yaml

    from bridge.record import read_mcap
    from cosim.run.command import run_processes
    from cosim.run.graph import GraphSpec
    from cosim.scenario import load_scenario

    root = tmp_path / "sensors"
    _gen(root, samples=1, expert="sensors")
    ref = DatasetReader(root).sample(0)
    s = GenSettings(**{**SMALL, "expert": "sensors"})
    plan = plan_attempt(SEED, 0, ref.meta["attempt"], SCENES, s)
    path = tmp_path / "sample0.yaml"
    path.write_text(yaml.safe_dump(plan.scenario_dict(s)))
    # Raw images: the sample is rebuilt from the recorded frames and must equal the in-process one.
    sc = load_scenario(path).with_overrides(record_images="raw")
    graph = GraphSpec(sc, "expert", str(path), camera=plan.d455)
    results, failures, _ = run_processes(graph, tmp_path / "run", record=True, wall_limit_s=240)
    assert not failures and len(results) == 1
    mcap = tmp_path / "run" / "mcap" / "episode_000.mcap"
    topics = [
        "scout/camera/color/image_raw",
        "scout/camera/aligned_depth_to_color/image_raw",
        "scout/camera/color/camera_info",
        "scout/dock/start",
        "sim/episode",  # with the world state: the render recipe, as in-process generation keeps it
        "sim/state",
    ]
    msgs = [(m.topic.lstrip("/"), m.data) for m in read_mcap(mcap, topics=topics)]  # ROS names -> keys
    smp = sample_from_messages(results[0], msgs, plan, s, SEED)
    smp.meta["rejected_attempts"] = ref.meta["rejected_attempts"]
    _assert_same(ref, smp, "sample 0, in-process vs processes over Zenoh")


@pytest.mark.process
def test_ray_path_matches_local_workers(reference, tmp_path):
    root, _ = reference
    summary = generate(tmp_path, 1, seed=SEED, scenes=SCENES, progress=False, ray_address="local", **SMALL)
    assert summary["run"]["ray"] == "local" and summary["missing"] == []
    _assert_same(_samples(root)[0], _samples(tmp_path)[0], "sample 0, ray vs local")


def test_manifest_hash_is_independent_of_shard_layout_and_counts_failures(reference, tmp_path):
    """The same samples written in other shards (one per sample vs one for all) hash the same;
    any changed byte changes the hash; failures and runs come from the samples and runs.jsonl."""
    import shutil

    from cosim.dataset.manifest import dataset_manifest
    from learning.data import ShardWriter, split_of

    root, _ = reference
    m = dataset_manifest(root)
    assert m["samples_present"] == N and m["complete"] and m["per_split"] == {"eval": 1, "train": 1}
    assert m["runs"] and m["runs"][0]["workers"] == 1 and m["runs"][0]["generated"] == N
    assert m["bytes_per_sample"] > 1000
    rejected = sum(len(s.meta.get("rejected_attempts", [])) for s in _samples(root).values())
    assert sum(m["expert_failures_by_reason"].values()) == rejected and m["expert_attempts"] == N + rejected
    other = tmp_path / "one_shard"
    (other / "shards").mkdir(parents=True)
    shutil.copy(root / "dataset.json", other / "dataset.json")
    with ShardWriter(other, tag="x", chunk_size=N) as w:
        for i, smp in _samples(root).items():
            w.add(i, smp, split_of(i, N, SPLIT))
    assert dataset_manifest(other)["content_sha256"] == m["content_sha256"]
    changed = _samples(root)[0]
    changed.meta["scene"] = "elsewhere"
    again = tmp_path / "changed"
    with ShardWriter(again, tag="x", chunk_size=N) as w:
        for i, smp in {**_samples(root), 0: changed}.items():
            w.add(i, smp, split_of(i, N, SPLIT))
    assert dataset_manifest(again)["content_sha256"] != m["content_sha256"]


def test_an_id_range_makes_those_samples_and_another_run_completes_the_set(reference, tmp_path):
    """--ids: a shard of the ids first (the eval split, say), the rest later: the same dataset."""
    root, _ = reference
    last = generate(
        tmp_path, N, seed=SEED, scenes=SCENES, split=SPLIT, progress=False, ids=range(N - 1, N), **SMALL
    )
    assert last["missing"] == list(range(N - 1)) and last["run"]["generated"] == 1
    assert sorted(_samples(tmp_path)) == [N - 1]
    rest = _gen(tmp_path)  # no ids: the missing ones
    assert rest["missing"] == [] and rest["run"]["generated"] == N - 1
    ref, got = _samples(root), _samples(tmp_path)
    assert sorted(got) == sorted(ref)
    for i in ref:
        _assert_same(ref[i], got[i], f"sample {i}, made in two id ranges vs one run")


@pytest.mark.parametrize(
    ("text", "match"),
    [("8000", "START:STOP"), ("a:b", "START:STOP"), ("5:5", "greater than START")],
)
def test_id_range_text_errors_name_the_text(text, match):
    with pytest.raises(ValueError, match=match):
        parse_id_range(text, 10000)


def test_id_ranges_parse_with_open_ends_and_are_checked_against_the_set(tmp_path):
    assert parse_id_range("8000:10000", 10000) == range(8000, 10000)
    assert parse_id_range(":2000", 10000) == range(0, 2000)
    assert parse_id_range("8000:", 10000).start == 8000
    with pytest.raises(ValueError, match="outside the dataset's ids 0:2"):
        generate(tmp_path, 2, progress=False, ids=range(1, 3), **SMALL)
    with pytest.raises(ValueError, match="non-empty"):
        generate(tmp_path, 2, progress=False, ids=range(1, 1), **SMALL)
