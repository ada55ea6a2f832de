"""``cosim sweep``: sweep files validated like scenarios, values applied to the base, the envelope
and its Wilson interval, resume after an interruption, the Ray path."""

from __future__ import annotations

import contextlib
import csv
import io
import json
from pathlib import Path

import pytest

from cosim import cli
from cosim.run.episodes import WALL_CLOCK_KEYS, EpisodeTask, run_episode
from cosim.run.sweep import apply_field, envelopes, load_sweep, parse_sweep, run_sweep
from cosim.scenario import ScenarioError

BASE = """\
name: tiny_base
seed: 3
episodes: 1
world:
  scene: living_room
  randomize: {textures: false, lighting: false, clutter: 0}
robot:
  start: {distance_m: [1.2, 1.6], bearing_deg: [-20, 20], heading_deg: [-20, 20]}
policy: expert
sensors:
  camera: {width: 160, height: 120, rate_hz: 5}
  lidar: {points_per_s: 20000}
pass: {timeout_s: 3}
"""

SWEEP = """\
name: tiny
base: base.yaml
policies: [expert]
parameters:
  - field: faults.odometry.wheel_scale_error
    values: [0.0, 0.3]
"""


@pytest.fixture()
def files(tmp_path) -> Path:
    (tmp_path / "base.yaml").write_text(BASE)
    (tmp_path / "tiny.yaml").write_text(SWEEP)
    return tmp_path


def _error(text: str, tmp_path: Path) -> str:
    (tmp_path / "base.yaml").write_text(BASE)
    with pytest.raises(ScenarioError) as info:
        parse_sweep(text, str(tmp_path / "s.yaml"))
    return str(info.value)


@pytest.mark.parametrize(
    "text, expected",
    [
        (SWEEP.replace("policies:", "polices:"), "s.yaml:3: polices: unknown key"),
        (SWEEP.replace("[0.0, 0.3]", "[0.0, 0.7]"), "s.yaml:6: parameters[0].values[1]: "),
        (
            SWEEP.replace("[0.0, 0.3]", "[0.0, 0.3, 0.1]"),
            "s.yaml:6: parameters[0].values: expected values in order",
        ),
        (
            SWEEP.replace("[0.0, 0.3]", "[0.0, fast]"),
            "s.yaml:6: parameters[0].values[1]: expected a finite number",
        ),
        (
            SWEEP.replace("faults.odometry.", "faults.odometer."),
            "s.yaml:5: parameters[0].field: unknown fault type",
        ),
        (SWEEP.replace("odometry.wheel_scale_error", "link.delay_ms"), "no link fault, and one needs key"),
        (SWEEP.replace("[expert]", "[expert, robot]"), "s.yaml:3: policies[1]: expected one of"),
        (SWEEP.replace("base.yaml", "nowhere.yaml"), "s.yaml:2: base: the base scenario is not valid"),
        (SWEEP + "combine: sideways\n", "s.yaml:7: combine: expected one of zip | grid"),
        (
            SWEEP + "  - field: faults.odometry.yaw_rate_bias_dps\n    values: [0, 1, 2]\n",
            "combine zip: expected as many values",
        ),
    ],
)
def test_sweep_file_errors_name_file_line_and_field(text, expected, tmp_path) -> None:
    assert expected in _error(text, tmp_path)


def test_the_cli_refuses_a_bad_sweep_file_with_exit_2(files) -> None:
    bad = files / "bad.yaml"
    bad.write_text(SWEEP.replace("[0.0, 0.3]", "[0.0, 0.9]"))
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert cli.main(["sweep", str(bad), "--out", str(files / "o")]) == 2
    assert f"{bad}:6: parameters[0].values[1]" in err.getvalue() and "[-0.5, 0.5]" in err.getvalue()
    assert not (files / "o").exists()


def test_values_land_in_the_scenario_each_level_runs(files) -> None:
    sw = parse_sweep(
        SWEEP.replace(
            "values: [0.0, 0.3]",
            "values: [0.0, 0.3]\n  - field: faults.imu.gyro_bias_dps[2]\n    values: [0.0, 4.0]",
        ),
        str(files / "s.yaml"),
    )
    odo, imu = (sw.levels[1].scenario.faults_of(k)[0].params for k in ("odometry", "imu"))
    assert odo.wheel_scale_error == 0.3 and odo.yaw_rate_bias_dps == 0.0  # the other fields: defaults
    assert imu.gyro_bias_dps == (0.0, 0.0, 4.0)
    assert sw.levels[0].scenario.faults_of("odometry")[0].params.wheel_scale_error == 0.0
    d = sw.base.to_dict()
    apply_field(d, "robot.start.distance_m", 1.5)
    assert d["robot"]["start"]["distance_m"] == [1.5, 1.5]
    with pytest.raises(ValueError, match="no field"):
        apply_field(d, "robot.start.speed", 1.0)


def _points(rates: list[tuple[int, int]], values: list[float]) -> list[dict]:
    from cosim.run.episodes import summarize

    pts = []
    for level, ((k, n), v) in enumerate(zip(rates, values, strict=True)):
        recs = [{"success": i < k, "failure": None if i < k else "timeout"} for i in range(n)]
        pts.append({"level": level, "values": {"x": v}, "policy": "marker", **summarize(recs)})
    return pts


def test_envelope_is_the_last_value_before_the_rate_falls_with_a_wilson_bracket(files) -> None:
    sw = load_sweep(files / "tiny.yaml")
    # 20 episodes a value: 20/20, 20/20, 17/20 (0.85 < 0.9), 20/20, 0/20.
    pts = _points([(20, 20), (20, 20), (17, 20), (20, 20), (0, 20)], [0.0, 1.0, 2.0, 3.0, 4.0])
    (e,) = envelopes(sw, pts)
    assert e["envelope"] == {"x": 1.0}  # stays >= 0.9 up to 1.0; 3.0 passes again but after a failure
    assert e["first_below_threshold"] == {"x": 2.0} and e["fails_at_last_value"]
    # Wilson 95 % of 20/20 is [0.83, 1]: the episodes cannot show >= 0.9 for sure anywhere; 17/20's
    # upper bound (0.95) does not rule it out, 0/20's (0.16) does.
    assert e["envelope_ci95"] == {"lower": None, "upper": {"x": 3.0}}
    # Few episodes, wide interval: 2 of 2 everywhere but the last.
    (few,) = envelopes(sw, _points([(2, 2), (2, 2), (0, 2)], [0.0, 1.0, 2.0]))
    assert few["envelope"] == {"x": 1.0} and few["envelope_ci95"]["upper"] == {"x": 1.0}


def _strip(records_dir: Path) -> dict[str, dict]:
    out = {}
    for p in sorted(records_dir.glob("*.json")):
        rec = json.loads(p.read_text())
        out[p.name] = {k: v for k, v in rec.items() if k not in WALL_CLOCK_KEYS}
    return out


@pytest.mark.integration
def test_an_interrupted_sweep_resumes_where_it_stopped(files) -> None:
    sw = load_sweep(files / "tiny.yaml")
    ran: list[str] = []

    def interrupted(task: EpisodeTask) -> dict:
        if ran:  # the second episode: Ctrl-C
            raise KeyboardInterrupt
        ran.append(task.key)
        return run_episode(task)

    with pytest.raises(KeyboardInterrupt):
        run_sweep(sw, out=files / "a", runner=interrupted)
    assert [p.name for p in (files / "a" / "episodes").glob("*.json")] == ["L000__expert__0000.json"]

    resumed: list[str] = []

    def counting(task: EpisodeTask) -> dict:
        resumed.append(task.key)
        return run_episode(task)

    result = run_sweep(sw, out=files / "a", runner=counting)
    assert resumed == ["L001__expert__0000"]
    fresh = run_sweep(sw, out=files / "b")
    assert _strip(files / "a" / "episodes") == _strip(files / "b" / "episodes")
    assert result["envelopes"] == fresh["envelopes"]
    with open(files / "a" / "sweep.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["faults.odometry.wheel_scale_error"] for r in rows] == ["0.0", "0.3"]
    assert (files / "a" / "sweep.png").stat().st_size > 1000


@pytest.mark.process
def test_ray_path_gives_the_records_of_local_workers(files) -> None:
    sw = load_sweep(files / "tiny.yaml")
    run_sweep(sw, out=files / "local")
    run_sweep(sw, out=files / "ray", ray_address="local", workers=1)
    assert _strip(files / "local" / "episodes") == _strip(files / "ray" / "episodes")


def test_a_policy_that_cannot_start_is_reported_not_run_and_adds_no_episodes(files, monkeypatch) -> None:
    import policies.learned
    from cosim.run.sweep import sweep_tasks

    # dvdp without policy_args and without a shipped checkpoint cannot start
    monkeypatch.setattr(policies.learned, "SHIPPED_CHECKPOINT", files / "absent.safetensors")
    sw = load_sweep(files / "tiny.yaml")
    tasks, not_run = sweep_tasks(sw, ["expert", "dvdp"], None, {})
    assert {t.policy for t in tasks} == {"expert"} and len(tasks) == 2
    assert "ckpt" in not_run["dvdp"]


def test_every_shipped_sweep_file_is_valid_and_the_stress_test_reaches_large_errors() -> None:
    shipped = sorted(Path("scenarios/sweeps").glob("*.yaml"))
    assert len(shipped) >= 9
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert cli.main(["sweep", "scenarios/sweeps", "--validate-only"]) == 0
    assert out.getvalue().count(": ok (") == len(shipped)
    stress = load_sweep("scenarios/sweeps/odometry_drift.yaml")
    last = stress.levels[-1].scenario.faults_of("odometry")[0].params
    assert stress.fields == ("faults.odometry.wheel_scale_error", "faults.odometry.yaw_rate_bias_dps")
    assert last.wheel_scale_error == 0.45 and last.yaw_rate_bias_dps == 60.0
