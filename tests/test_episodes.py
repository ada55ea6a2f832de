"""The parallel episode engine: resume from the per-task files, fingerprints, the Wilson interval."""

from __future__ import annotations

import dataclasses

import pytest

from cosim.run.episodes import EpisodeTask, ResultStore, run_tasks, summarize, wilson_interval
from cosim.scenario import parse_scenario

SCENARIO = parse_scenario("name: engine\nepisodes: 3\n")


def _fake_episode(task: EpisodeTask) -> dict:
    """A record that is a function of the task (as a real episode is), without a simulation."""
    return {
        "key": task.key,
        "fingerprint": task.fingerprint(),
        "labels": task.labels,
        "policy": task.policy,
        "index": task.index,
        "seed": task.scenario.seed + task.index,
        "success": task.index % 2 == 0,
        "failure": None if task.index % 2 == 0 else "timeout",
        "final_position_error_m": 0.01 * (task.index + 1),
        "final_heading_error_deg": 1.0,
    }


def _tasks(scenario=SCENARIO, n=3):
    return [EpisodeTask(f"engine__expert__{i:04d}", scenario, "expert", i) for i in range(n)]


def test_rerun_runs_only_what_is_missing_and_returns_the_same_records(tmp_path) -> None:
    calls: list[str] = []

    def runner(task):
        calls.append(task.key)
        return _fake_episode(task)

    first = run_tasks(_tasks(), out=tmp_path, runner=runner)
    assert calls == [t.key for t in _tasks()]
    # An interrupted run: the last episode's file never got written.
    ResultStore(tmp_path).path(_tasks()[2]).unlink()
    calls.clear()
    again = run_tasks(_tasks(), out=tmp_path, runner=runner)
    assert calls == ["engine__expert__0002"] and again == first
    calls.clear()
    assert run_tasks(_tasks(), out=tmp_path, runner=runner) == first and calls == []


def test_a_changed_scenario_does_not_reuse_old_results(tmp_path) -> None:
    run_tasks(_tasks(), out=tmp_path, runner=_fake_episode)
    changed = dataclasses.replace(SCENARIO, seed=7)
    calls = []
    recs = run_tasks(_tasks(changed), out=tmp_path, runner=lambda t: calls.append(t.key) or _fake_episode(t))
    assert len(calls) == 3 and [r["seed"] for r in recs] == [7, 8, 9]


def test_a_half_written_or_foreign_file_is_run_again(tmp_path) -> None:
    store = ResultStore(tmp_path)
    tasks = _tasks(n=2)
    store.path(tasks[0]).write_text('{"key": "engine__expert__0000", "fing')  # cut short
    store.path(tasks[1]).write_text('{"fingerprint": "someone else"}')
    calls = []
    run_tasks(tasks, out=tmp_path, runner=lambda t: calls.append(t.key) or _fake_episode(t))
    assert calls == [t.key for t in tasks]
    assert not list(store.dir.glob("*.tmp*"))  # writes go through a temporary name, renamed


def test_duplicate_keys_and_bad_worker_counts_are_refused(tmp_path) -> None:
    with pytest.raises(ValueError, match="unique"):
        run_tasks(_tasks()[:1] * 2, out=tmp_path, runner=_fake_episode)
    with pytest.raises(ValueError, match="--workers"):
        run_tasks(_tasks(), out=tmp_path, workers=0, runner=_fake_episode)


@pytest.mark.parametrize(
    "k, n, lo, hi",
    # Reference values of the Wilson score interval at 95 % (z = 1.96).
    [(0, 4, 0.0, 0.4899), (4, 4, 0.5101, 1.0), (8, 10, 0.4902, 0.9433), (10, 20, 0.2993, 0.7007)],
)
def test_wilson_interval_matches_reference_values(k, n, lo, hi) -> None:
    got = wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=1e-3)


def test_summary_counts_failures_and_medians() -> None:
    recs = [_fake_episode(t) for t in _tasks()]
    s = summarize(recs)
    assert (s["episodes"], s["successes"]) == (3, 2) and s["failures"] == {"timeout": 1}
    assert s["final_position_error_m"]["median"] == pytest.approx(0.02)
    assert s["final_position_error_m"]["max"] == pytest.approx(0.03)


@pytest.mark.integration
def test_link_faults_act_in_an_in_process_episode() -> None:
    """Packet loss on cmd_vel reaches the in-memory bus (the sweeps of latency and loss need it)."""
    from cosim.run.episodes import run_episode

    text = """\
name: lossy
world: {scene: living_room, randomize: {textures: false, lighting: false, clutter: 0}}
robot: {start: {distance_m: 1.4, bearing_deg: 0, heading_deg: 0}}
sensors: {camera: {width: 160, height: 120, rate_hz: 5}, lidar: {points_per_s: 20000}}
pass: {timeout_s: 4}
faults:
  - {at_s: 0, link: {key: scout/cmd_vel, drop: DROP}}
"""
    moved = {}
    for drop in (0.0, 1.0):
        sc = parse_scenario(text.replace("DROP", str(drop)))
        moved[drop] = run_episode(EpisodeTask(f"lossy{drop}", sc, "expert", 0))["path_length_m"]
    assert moved[0.0] > 0.1 and moved[1.0] < 0.01, moved
