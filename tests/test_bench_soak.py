"""Soak and chaos: the /proc measurements, the random kill fault, and a short chaos run."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import tempfile

import pytest

from cosim.bench import soak as bench_soak
from cosim.bench.soak import ProcSample, processes_in_groups, sample_process, summarize_growth
from cosim.scenario import parse_scenario

CHAOS_SCENARIO = """
name: chaos_unit
seed: 1
episodes: 4
world: {scene: bedroom}
robot: {start: {distance_m: [1.2, 1.4], bearing_deg: [-10, 10], heading_deg: [-15, 15]}}
policy: expert
faults:
  - {at_s: 1.0, node: {kill: random, window_s: 6.0, restart: true}}
  - {at_s: 2.0, node: {kill: lidar}}
"""


def test_sample_process_counts_descriptors_and_memory():
    before = sample_process(os.getpid())
    with contextlib.ExitStack() as stack:
        for _ in range(5):
            stack.enter_context(tempfile.TemporaryFile())
        during = sample_process(os.getpid())
    assert before is not None and during is not None
    assert during.fds == before.fds + 5
    assert before.rss_kb > 10_000  # a Python process with numpy holds well over 10 MB
    assert sample_process(2**22 + 12345) is None  # above pid_max: no such process


@pytest.mark.process
def test_orphans_are_found_by_process_group_until_they_are_gone():
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"], start_new_session=True)
    try:
        found = processes_in_groups({child.pid})
        assert [p["pid"] for p in found] == [child.pid]
    finally:
        os.killpg(child.pid, signal.SIGKILL)
        child.wait(timeout=10)
    assert processes_in_groups({child.pid}) == []
    assert bench_soak.wait_for_no_orphans({child.pid}, timeout_s=1.0) == []


def _rows(series: dict[str, list[tuple[int, int]]]) -> list[dict]:
    episodes = sorted({e for s in series.values() for e, _ in s})
    return [
        {
            "episodes": e,
            "procs": {n: ProcSample(rss, fds) for n, s in series.items() for ee, (rss, fds) in s if ee == e},
        }
        for e in episodes
    ]


def test_growth_is_measured_from_the_warm_up_sample_and_projected():
    rows = _rows(
        {
            # grows 1 MB an episode from 100 MB at episode 2: +4 % by episode 6, +98 % projected to 100
            "leaky": [(e, (100_000 + 1_000 * max(0, e - 2), 20)) for e in range(1, 7)],
            "steady": [(e, (80_000 + (5_000 if e == 1 else 0), 30 + (e == 6))) for e in range(1, 7)],
            # the world exits with its last line: no sample at episode 6
            "world": [(e, (50_000, 12)) for e in range(1, 6)],
        }
    )
    got = summarize_growth(rows, warmup=2)
    assert got["leaky"]["rss_growth"] == pytest.approx(0.04)
    assert got["leaky"]["rss_kb_per_episode"] == pytest.approx(1_000)
    assert got["leaky"]["rss_growth_projected_100"] == pytest.approx(0.98)
    assert got["steady"]["rss_growth"] == 0.0  # the warm-up sample, not episode 1's, is the baseline
    assert (got["steady"]["fds_warm"], got["steady"]["fds_last"]) == (30, 31)
    assert got["world"]["last_sample_after_episodes"] == 5
    assert "error" in summarize_growth(rows[:2], warmup=2)


def test_random_kill_draws_a_process_and_time_per_episode_from_the_seed():
    sc = parse_scenario(CHAOS_SCENARIO, "chaos_unit.yaml")
    chaos, fixed = (f.params for f in sc.faults_of("node"))
    draws = [chaos.draw(sc.seed, ep, 0, 1.0) for ep in range(40)]
    assert draws == [chaos.draw(sc.seed, ep, 0, 1.0) for ep in range(40)]  # a function of the seed
    assert draws != [chaos.draw(sc.seed + 1, ep, 0, 1.0) for ep in range(40)]
    assert {name for name, _ in draws} == {"camera", "lidar", "policy", "controller"}
    assert all(1.0 <= t <= 7.0 for _, t in draws) and len({t for _, t in draws}) == 40
    assert fixed.draw(sc.seed, 3, 1, 2.0) == ("lidar", 2.0)


def test_random_kill_restarts_every_candidate_as_often_as_there_are_episodes(tmp_path):
    from cosim.run.command import launch_specs
    from cosim.run.graph import GraphSpec

    sc = parse_scenario(CHAOS_SCENARIO, "chaos_unit.yaml").with_overrides(episodes=30)
    specs = {s.name: s for s in launch_specs(GraphSpec(sc, "expert", None), tmp_path, record=True)}
    for name in ("camera", "policy", "controller"):
        assert (specs[name].restart, specs[name].max_restarts) == ("on_failure", 30)
    # lidar is also the fixed fault's, which does not restart; the random one's restart wins.
    assert specs["lidar"].restart == "on_failure"
    assert specs["world"].restart == "never" and specs["recorder"].restart == "never"


@pytest.mark.parametrize("among", ["camera,bogus", "", "policy,policy"], ids=["unknown", "empty", "repeated"])
def test_random_kill_refuses_a_bad_among(among):
    from cosim.scenario import ScenarioError

    text = CHAOS_SCENARIO.replace("restart: true}", f"restart: true, among: '{among}'}}")
    with pytest.raises(ScenarioError, match="among"):
        parse_scenario(text, "bad.yaml")


@pytest.mark.process
def test_chaos_run_kills_a_node_every_episode_and_every_episode_ends_typed(tmp_path):
    """Two short episodes with a random kill each (a projection of what N episodes do: each
    episode is independent, the kill drawn anew)."""
    result = bench_soak.chaos(2, seed=4, out=tmp_path / "chaos")
    assert result["goals"] == {
        "every_episode_typed": True,
        "no_hang": True,
        "report_complete": True,
        "kills_as_drawn": True,
        "no_orphans": True,
    }, result
    # Seed 4 draws kills in both episodes early enough that each is reached.
    assert [(k["episode"], k["node"]) for k in result["kills"]] == [
        (d["episode"], d["node"]) for d in result["drawn_kills"]
    ]
    assert [k["episode"] for k in result["kills"]] == [0, 1]
    # A killed node shows in its episode's result, or it came back in time to dock.
    for r in result["results"]:
        assert r["success"] or r["failure"]


def test_soak_output_renders_on_the_results_page_with_the_command_that_made_it(tmp_path):
    import argparse
    import json

    from cosim.bench import figure
    from cosim.bench import results as br

    result = {
        "episodes": 100,
        "warmup_episodes": 10,
        "passed": False,
        "figures": [
            figure("soak_rss_growth_worst", 0.061, "fraction", None, "none", goal="< 0.05", met=False)
        ],
    }
    args = argparse.Namespace(seed=3, scenario=None)
    out = bench_soak.bench_output("soak", args, result)
    assert out["passed"] is False and out["sections"]["soak"] is result
    path = tmp_path / "soak.json"
    path.write_text(json.dumps(out))
    page = br.render([(str(path), br.load_bench(path))])
    assert "- command: `cosim bench soak --episodes 100 --seed 3 --warmup 10 --json`" in page
    assert "| `soak_rss_growth_worst` | 0.061 | fraction |" in page and "Goals met: 0; missed: 1" in page


def test_a_shared_memory_pool_mapped_mid_run_is_told_apart_from_private_growth():
    """VmRSS jumps by a pool's 64 MB when a process maps a Zenoh SHM pool; the private part stays."""
    pool_kb = 64 * 1024
    rows = [
        {
            "episodes": e,
            "procs": {
                "lidar": ProcSample(180_000 + (pool_kb if e >= 4 else 0), 20, pool_kb if e >= 4 else 0)
            },
        }
        for e in range(1, 7)
    ]
    got = summarize_growth(rows, warmup=2)["lidar"]
    assert got["rss_growth"] == pytest.approx(pool_kb / 180_000, abs=1e-4)  # the goal's figure: 36 %
    assert got["private_growth"] == 0.0
    assert (got["shmem_mb_warm"], got["shmem_mb_last"]) == (0.0, 64.0)


def test_sample_process_reads_shared_memory_apart():
    import mmap

    before = sample_process(os.getpid())
    shared = mmap.mmap(-1, 8 << 20, flags=mmap.MAP_SHARED)
    shared.write(b"x" * (8 << 20))  # touch every page
    during = sample_process(os.getpid())
    shared.close()
    assert before is not None and during is not None
    assert during.shmem_kb - before.shmem_kb >= 8 * 1024 - 64
