"""``cosim suite --workers N``: scenarios side by side give what one at a time gives, and a
SIGTERM to the suite leaves no process behind."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from cosim.cli import main

pytestmark = pytest.mark.process

REPO = Path(__file__).resolve().parents[1]

# Short docking episodes with small images; "tight" cannot dock within its 2 s limit (a FAIL).
SCENARIO = """
name: {name}
seed: {seed}
episodes: 1
world: {{scene: bedroom}}
robot: {{start: {{distance_m: [1.2, 1.3], bearing_deg: [-5, 5], heading_deg: [-5, 5]}}}}
sensors: {{camera: {{width: 160, height: 120, rate_hz: 5}}}}
policy: expert
pass: {{success_rate_min: 1.0, timeout_s: {timeout_s}}}
"""
WALL_CLOCK_KEYS = {"wall_time_s"}


def _write_scenarios(folder: Path, timeout_s: float = 30.0) -> None:
    folder.mkdir()
    (folder / "a_near.yaml").write_text(SCENARIO.format(name="near", seed=3, timeout_s=timeout_s))
    (folder / "b_tight.yaml").write_text(SCENARIO.format(name="tight", seed=4, timeout_s=2))
    (folder / "c_broken.yaml").write_text("name: broken\nseed: !!int abc\n")


def _cases(junit: Path) -> list[tuple[str, str]]:
    verdicts = []
    for case in ET.parse(junit).getroot().iter("testcase"):
        kind = (
            "error"
            if case.find("error") is not None
            else "failure"
            if case.find("failure") is not None
            else "pass"
        )
        verdicts.append((case.get("name"), kind))
    return verdicts


def _episodes(run_dir: Path) -> list[dict]:
    lines = (run_dir / "episodes.jsonl").read_text().splitlines()
    return [{k: v for k, v in json.loads(line).items() if k not in WALL_CLOCK_KEYS} for line in lines]


def test_two_workers_give_the_verdicts_and_episodes_of_one(tmp_path):
    scenarios = tmp_path / "scenarios"
    _write_scenarios(scenarios)
    runs = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        argv = ["suite", str(scenarios), "--in-process", "--workers", str(workers), "--out", str(out)]
        assert main([*argv, "--junit", str(out / "junit.xml")]) == 2  # the broken file is an error case
        runs[workers] = out
    assert _cases(runs[1] / "junit.xml") == [("c_broken", "error"), ("near", "pass"), ("tight", "failure")]
    assert _cases(runs[2] / "junit.xml") == _cases(runs[1] / "junit.xml")
    for name in ("near", "tight"):
        assert _episodes(runs[2] / name) == _episodes(runs[1] / name), name


def test_workers_below_one_is_a_clear_error(tmp_path, capsys):
    scenarios = tmp_path / "scenarios"
    _write_scenarios(scenarios)
    assert main(["suite", str(scenarios), "--workers", "0", "--out", str(tmp_path / "out")]) == 2
    assert "--workers must be >= 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def _processes_marked(mark: str) -> list[int]:
    """Every live process whose environment carries ``COSIM_SUITE_TEST=mark``."""
    needle = f"COSIM_SUITE_TEST={mark}".encode()
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/environ", "rb") as f:
                if needle in f.read().split(b"\0"):
                    found.append(int(entry))
        except OSError:  # gone meanwhile, or not ours to read
            continue
    return found


def _world_processes(pids: list[int]) -> int:
    count = 0
    for pid in pids:
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                count += b"cosim.sim.world_process" in f.read()
        except OSError:
            continue
    return count


def test_sigterm_to_a_suite_on_two_workers_leaves_no_process(tmp_path):
    scenarios = tmp_path / "scenarios"
    _write_scenarios(scenarios, timeout_s=60.0)
    (scenarios / "c_broken.yaml").unlink()
    mark = uuid.uuid4().hex
    suite = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cosim.cli",
            "suite",
            str(scenarios),
            "--workers",
            "2",
            "--out",
            str(tmp_path / "o"),
        ],
        cwd=REPO,
        env={**os.environ, "COSIM_SUITE_TEST": mark},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 120
        while _world_processes(_processes_marked(mark)) < 2:  # both runs are up, nodes and all
            assert suite.poll() is None, suite.stderr.read().decode()
            assert time.monotonic() < deadline, "the two runs never both started"
            time.sleep(0.2)
        suite.send_signal(signal.SIGTERM)
        rc = suite.wait(timeout=60)
    finally:
        if suite.poll() is None:
            os.killpg(suite.pid, signal.SIGKILL)
            suite.wait()
    assert rc == 128 + signal.SIGTERM
    deadline = time.monotonic() + 10  # the kernel reaps the last exits just after the suite's
    while (left := _processes_marked(mark)) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not left, f"processes outlived the suite: {left}"
