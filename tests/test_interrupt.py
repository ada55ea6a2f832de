"""Ctrl-C on a run: exit 130, no traceback, and the report of the episodes that finished."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from short_scenarios import short_expert

ROOT = Path(__file__).resolve().parents[1]

SCENARIO = short_expert("interrupt", seed=3, episodes=4)


@pytest.mark.process
@pytest.mark.parametrize("mode", [[], ["--in-process"]], ids=["processes", "in-process"])
def test_ctrl_c_writes_the_report_of_the_finished_episodes_and_exits_130(tmp_path, mode):
    scenario = tmp_path / "interrupt.yaml"
    scenario.write_text(SCENARIO)
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    run = subprocess.Popen(
        [sys.executable, "-m", "cosim.cli", "run", str(scenario), "--out", str(out), "--no-record", *mode],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 300
        results = out / "episodes.jsonl"
        while not (results.exists() and results.read_text().count("\n") >= 1):
            assert run.poll() is None, run.communicate()
            assert time.monotonic() < deadline, "no episode finished"
            time.sleep(0.2)
        run.send_signal(signal.SIGINT)  # what a terminal's Ctrl-C sends the command
        stdout, stderr = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
    assert run.returncode == 130, stderr[-3000:]
    assert "Traceback" not in stderr and "interrupted after" in stderr, stderr[-3000:]
    report = json.loads((out / "report.json").read_text())
    assert report["interrupted"] is True and report["passed"] is False
    failures = [e["failure"] for e in report["episodes"]]
    done = [f for f in failures if f != "interrupted"]
    assert len(failures) == 4 and 1 <= len(done) < 4, failures
    assert failures[len(done) :] == ["interrupted"] * (4 - len(done))  # the finished ones come first
    assert report["episodes"][0]["sim_time_s"] > 1.0
    assert "**Interrupted** (Ctrl-C)" in (out / "report.md").read_text()
