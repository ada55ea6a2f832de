"""Runs that never collide: own output folders, own router ports, own live-view ports."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

from bridge.transport import zenoh_config
from cosim.run import command as run_cmd
from cosim.run.report import strip_wall_clock
from runtime.launcher import Launcher

pytestmark = pytest.mark.process

REPO = Path(__file__).resolve().parents[1]

# One short episode (the robot starts 1.2-1.4 m in front of the dock), small camera images.
SCENARIO = """
name: twin
seed: 5
episodes: 1
world: {scene: bedroom, randomize: {textures: true, lighting: true, clutter: 1}}
robot: {start: {distance_m: [1.2, 1.4], bearing_deg: [-10, 10], heading_deg: [-15, 15]}}
sensors: {camera: {width: 160, height: 120, rate_hz: 5}}
policy: expert
pass: {success_rate_min: 0.0, timeout_s: 30}
"""


def test_two_runs_of_one_scenario_started_at_once_keep_apart(tmp_path):
    """Two ``cosim run`` processes of the same scenario in the same second: two folders, each
    with its own complete report, one episode line and one recording; and, being the same
    scenario and seed, the same episode (nothing of one run leaked into the other)."""
    (tmp_path / "twin.yaml").write_text(SCENARIO)
    env = {**os.environ, "PYTHONPATH": str(REPO), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    cmd = [sys.executable, "-m", "cosim.cli", "run", "twin.yaml", "--json"]
    pipes = {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE, "text": True}
    procs = [subprocess.Popen(cmd, cwd=tmp_path, env=env, **pipes) for _ in range(2)]
    outputs = [p.communicate(timeout=600) for p in procs]
    for p, (_, err) in zip(procs, outputs, strict=True):
        assert p.returncode == 0, err[-3000:]
    folders = sorted((tmp_path / "runs").iterdir())
    assert len(folders) == 2 and all(f.name.startswith("twin-") for f in folders)
    # Each process reports into its own folder.
    assert sorted(out.split("-> ", 1)[1].split("/report.md")[0] for out, _ in outputs) == [
        str(Path("runs") / f.name) for f in folders
    ]
    episodes = []
    for folder in folders:
        lines = (folder / "episodes.jsonl").read_text().splitlines()
        assert len(lines) == 1
        assert (folder / "mcap" / "episode_000.mcap").stat().st_size > 0
        report = json.loads((folder / "report.json").read_text())
        assert len(report["episodes"]) == 1 and report["episodes_missing"] == 0
        episode = strip_wall_clock(report)["episodes"][0]
        episode.pop("wall_time_s", None)
        episodes.append(episode)
    assert episodes[0] == episodes[1]


def test_a_second_run_into_a_busy_folder_is_refused(tmp_path, capsys):
    from cosim.cli import main

    out = tmp_path / "shared"
    with run_cmd.run_dir_lock(out):
        rc = main(["run", "scenarios/ci/nominal.yaml", "--out", str(out), "--in-process"])
    assert rc == 2
    assert f"another run (pid {os.getpid()})" in capsys.readouterr().err
    assert not (out / "episodes.jsonl").exists()


def test_new_run_folders_are_unique_and_never_reused(tmp_path, monkeypatch):
    made = {run_cmd.new_run_dir(tmp_path, "nominal") for _ in range(20)}
    assert len(made) == 20 and all(p.is_dir() for p in made)
    # A name already taken (another run's) is skipped, not shared.
    suffixes = iter(["aaaaaa", "aaaaaa", "bbbbbb"])
    monkeypatch.setattr(run_cmd.secrets, "token_hex", lambda n: next(suffixes))
    first = run_cmd.new_run_dir(tmp_path, "x")
    second = run_cmd.new_run_dir(tmp_path, "x")
    assert first.name.endswith("-aaaaaa") and second.name.endswith("-bbbbbb")


def test_launchers_bind_port_zero_and_report_the_port_they_got():
    with Launcher([], echo_logs=False) as a, Launcher([], echo_logs=False) as b:
        assert a.port and b.port and a.port != b.port
        assert a.endpoint == f"tcp/127.0.0.1:{a.port}"
        for launcher in (a, b):
            client = zenoh.open(zenoh_config(mode="client", connect=[launcher.endpoint]))
            try:
                assert launcher.session.info.zid() in client.info.routers_zid()
            finally:
                client.close()


def test_live_view_moves_to_a_free_port_when_its_port_is_taken(tmp_path):
    from bridge.live import FoxgloveLive
    from runtime.recorder import _start_live

    with FoxgloveLive(0) as other_run:
        with pytest.raises(RuntimeError):
            _start_live(other_run.port, any_port=False, url_file=None)
        url_file = tmp_path / "live_url.txt"
        live = _start_live(other_run.port, any_port=True, url_file=str(url_file))
        try:
            assert live.port != other_run.port
            assert url_file.read_text().strip() == f"ws://127.0.0.1:{live.port}"
        finally:
            live.close()
