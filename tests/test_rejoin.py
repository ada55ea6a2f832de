"""A participant the launcher restarts is back in the run before the next episode begins."""

from __future__ import annotations

import io
import json
import threading
import time

import pytest

from cosim.run.command import run_scenario
from cosim.scenario import parse_scenario
from cosim.sim.world_process import run_episodes, wait_for_rejoin

# Seed 416 draws the LiDAR's kill 1.67 s into episode 0 and 186 s into episode 1 (after that
# episode's end): episode 0 loses its LiDAR, episode 1 must not.
KILL_ONCE = """
name: lidar_restart
seed: 416
episodes: 2
world: {scene: bedroom}
robot: {start: {distance_m: [1.2, 1.4], bearing_deg: [-10, 10], heading_deg: [-15, 15]}}
policy: expert
faults:
  - {at_s: 1.0, node: {kill: random, among: lidar, window_s: 300.0, restart: true}}
pass: {success_rate_min: 0.5, timeout_s: 30}
"""


@pytest.mark.process
@pytest.mark.slow
def test_the_episode_after_a_restarted_lidar_docks(tmp_path):
    """End to end with real processes. Whether the restart beats the next episode's begin without
    the wait depends on the machine's speed (on a quiet one it does not); the ordering itself is
    asserted by the lockstep-loop test below."""
    sc = parse_scenario(KILL_ONCE, str(tmp_path / "lidar_restart.yaml"))
    fault = sc.faults_of("node")[0].params
    assert fault.draw(sc.seed, 0, 0, 1.0)[1] < 2.0 and fault.draw(sc.seed, 1, 0, 1.0)[1] > 100.0
    (tmp_path / "lidar_restart.yaml").write_text(KILL_ONCE)
    sc = parse_scenario(KILL_ONCE, str(tmp_path / "lidar_restart.yaml"))
    report = run_scenario(sc, policy=None, out_dir=tmp_path / "run", in_process=False, record=False)
    first, second = report.episodes
    assert not first.success and first.failure == "node_died:lidar"
    # Without the wait the restarted LiDAR misses episode 1's begin message and sends nothing.
    assert second.success, (second.failure, second.extra)
    assert second.final_position_error_m < 0.05


class _Presence:
    """The barrier's liveliness view: ``alive`` plus a wait that returns whoever is still missing."""

    def __init__(self, alive: set[str]):
        self.alive = set(alive)
        self.cond = threading.Condition()
        self.waited_for: list[list[str]] = []

    def come_back(self, name: str, after_s: float) -> None:
        def later() -> None:
            time.sleep(after_s)
            with self.cond:
                self.alive.add(name)
                self.cond.notify_all()

        threading.Thread(target=later, daemon=True).start()

    def wait_alive(self, timeout_s: float, names: list[str]) -> list[str]:
        self.waited_for.append(list(names))
        end = time.monotonic() + timeout_s
        with self.cond:
            while any(n not in self.alive for n in names) and time.monotonic() < end:
                self.cond.wait(max(0.0, end - time.monotonic()))
            return [n for n in names if n not in self.alive]


def test_waits_only_for_restarting_participants_that_are_down():
    presence = _Presence({"camera", "policy", "controller"})  # lidar down, recorder down for good
    presence.come_back("lidar", after_s=0.05)
    assert wait_for_rejoin(presence, ["lidar", "camera"], timeout_s=10.0) == []
    assert presence.waited_for == [["lidar"]]  # camera was up; the recorder is not restarted
    assert wait_for_rejoin(presence, ["lidar", "camera"], timeout_s=10.0) == []
    assert presence.waited_for == [["lidar"]]  # nobody down: no wait at all


def test_a_participant_that_never_returns_is_waited_for_at_most_the_timeout():
    presence = _Presence({"camera"})
    assert wait_for_rejoin(presence, ["lidar"], timeout_s=0.05) == ["lidar"]


class _Graph:
    """A world with two 4-tick episodes whose LiDAR dies in tick 1 of episode 0 and is restarted:
    it is back after the first wait for it (the launcher's restart finishing meanwhile)."""

    def __init__(self):
        self.alive = {"camera", "lidar"}
        self.queue = [0, 1]
        self.episode: int | None = None
        self.ticks_left = 0
        self.finished = False
        self.results: list[dict] = []
        self.begun_with: list[set[str]] = []
        self.barrier = self
        self.waits = 0

    # WorldNode side
    @property
    def episode_pending(self) -> bool:
        return self.episode is None and bool(self.queue)

    # barrier side
    def wait_alive(self, timeout_s: float, names: list[str]) -> list[str]:
        self.waits += 1
        self.alive |= set(names)
        return []

    # master side
    def step(self) -> None:
        if self.episode is None:
            if not self.queue:
                self.finished = True
                return
            self.episode, self.ticks_left = self.queue.pop(0), 4
            self.begun_with.append(set(self.alive))
        self.ticks_left -= 1
        if self.episode == 0 and self.ticks_left == 2:
            self.alive.discard("lidar")  # killed; the launcher restarts it
        if self.ticks_left == 0:
            trace = {"t": [0.1 * k for k in range(300)], "gt": [[0.0, 0.0, 0.0]] * 300}
            self.results.append({"index": self.episode, "success": True, "trace": trace, "plans": [[[0.0]]]})
            self.episode = None


def test_no_episode_begins_while_a_restarting_participant_is_down():
    graph, out = _Graph(), io.StringIO()
    run_episodes(graph, graph, threading.Event(), out, ["lidar"], rejoin_timeout_s=5.0)
    assert graph.begun_with == [{"camera", "lidar"}, {"camera", "lidar"}]
    assert graph.waits == 1  # only before episode 1, the one after the kill
    assert [json.loads(line)["index"] for line in out.getvalue().splitlines()] == [0, 1]


def test_a_participant_not_restarted_is_not_waited_for():
    graph, out = _Graph(), io.StringIO()
    run_episodes(graph, graph, threading.Event(), out, [], rejoin_timeout_s=5.0)
    assert graph.waits == 0 and graph.begun_with[1] == {"camera"}


def test_a_written_result_keeps_its_time_series_in_the_file_not_in_memory():
    """The world process runs for hundreds of episodes: what it has written it must not hold."""
    graph, out = _Graph(), io.StringIO()
    run_episodes(graph, graph, threading.Event(), out, [], rejoin_timeout_s=5.0)
    written = [json.loads(line) for line in out.getvalue().splitlines()]
    assert [len(r["trace"]["t"]) for r in written] == [300, 300] and all("plans" in r for r in written)
    assert [r["index"] for r in graph.results] == [0, 1] and all(r["success"] for r in graph.results)
    assert not any(key in r for r in graph.results for key in ("trace", "plans"))
