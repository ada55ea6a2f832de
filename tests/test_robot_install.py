"""The robot computer needs no MuJoCo: the robot commands and the launch file's processes run with
``mujoco`` unimportable (``pip install .[robot]``), and the simulation commands say what to install.

A fresh virtual environment cannot be built here without a network, so the test makes MuJoCo
unimportable instead: a ``mujoco`` package first on every process's path that raises ImportError
when imported. Any import of it on the robot path, in this process or a child, fails the test.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from robot_bench import RobotUp

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.process


@pytest.fixture
def no_mujoco_env(tmp_path) -> dict[str, str]:
    blocker = tmp_path / "blocker" / "mujoco"
    blocker.mkdir(parents=True)
    (blocker / "__init__.py").write_text(
        'raise ImportError("mujoco is not installed on this robot computer")\n'
    )
    path = os.pathsep.join([str(tmp_path / "blocker"), str(ROOT)])
    return {**os.environ, "PYTHONPATH": path, "PYTHONUNBUFFERED": "1"}


def test_the_pyproject_keeps_mujoco_out_of_the_robot_install():
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert not any(d.startswith("mujoco") for d in project["dependencies"])
    assert project["optional-dependencies"]["robot"] == []
    assert any(d.startswith("mujoco") for d in project["optional-dependencies"]["sim"])
    base = {re.split(r"[<>=]", d)[0] for d in project["dependencies"]}
    assert {"torch", "eclipse-zenoh", "python-can", "rosbags", "mcap"} <= base


def test_the_robot_stack_runs_without_mujoco_and_the_simulation_says_what_it_needs(no_mujoco_env):
    cosim = [sys.executable, "-m", "cosim.cli"]
    run = subprocess.run(
        [*cosim, "run", "scenarios/nominal.yaml"], cwd=ROOT, env=no_mujoco_env, capture_output=True, text=True
    )
    assert run.returncode == 2 and "pip install '.[sim]'" in run.stderr, run.stderr[-2000:]
    up = RobotUp(["--fake-base"], no_mujoco_env)  # the launch file's DVDP with the shipped checkpoint
    try:
        assert up.endpoint, "".join(up.lines[-40:])
        rows, pf = up.preflight(timeout_s=3.0)
        assert rows.get("/scout/odom") == rows.get("/scout/base/state") == "OK", pf.stdout + pf.stderr
    finally:
        status, text = up.stop()
    assert status == 0, text[-3000:]
    assert "mujoco" not in text.lower(), text[-3000:]  # nothing on the robot path asked for it
