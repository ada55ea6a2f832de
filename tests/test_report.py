"""Run report: report.json keys exactly as docs/architecture.md, the verdict can fail and says
why, plots are real images, JUnit parses with one test case per scenario."""

from __future__ import annotations

import json
import math
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from cosim.run.report import (
    EPISODE_KEYS,
    REPORT_KEYS,
    CameraView,
    EpisodeResult,
    EpisodeTrace,
    RunReport,
    SuiteCase,
    evaluate_pass,
    strip_wall_clock,
    write_junit,
    write_report,
)
from cosim.scenario import PassCriteria, parse_scenario

ARCH = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"
ARCH_REPORT = (
    '{"scenario": "drift_yaw_bias", "policy": "expert", "seed": 7, "mode": "lockstep",'
    ' "episodes": [{"index": 0, "seed": 7, "success": true, "final_position_error_m": 0.012,'
    ' "final_heading_error_deg": 1.3, "sim_time_s": 23.4, "path_length_m": 4.1,'
    ' "collisions": 0, "failure": null}],'
    ' "success_rate": 1.0, "passed": true, "wall_time_s": 41.2, "realtime_factor": 0.57}'
)


def _arch_report() -> dict:
    """The report.json example of docs/architecture.md (so a change there is seen)."""
    m = re.search(r"### `report\.json`.*?```json\n(.*?)```", ARCH.read_text(), re.S)
    assert m, f"{ARCH}: no report.json example"
    ref = json.loads(m.group(1))
    assert ref == json.loads(ARCH_REPORT)
    return ref


def _ep(i: int, ok: bool = True, pos: float = 0.02, yaw: float = 1.0, **kw) -> EpisodeResult:
    return EpisodeResult(
        index=i,
        seed=100 + i,
        success=ok,
        final_position_error_m=pos,
        final_heading_error_deg=yaw,
        sim_time_s=kw.pop("sim_time_s", 20.0),
        path_length_m=3.0,
        collisions=kw.pop("collisions", 0),
        failure=kw.pop("failure", None if ok else "timeout"),
        **kw,
    )


CRIT = PassCriteria(
    success_rate_min=0.8, final_position_error_m=0.05, final_heading_error_deg=5, timeout_s=90
)


def test_report_json_has_exactly_the_architecture_keys_in_order():
    ref = _arch_report()
    rep = RunReport.build(
        scenario="drift_yaw_bias",
        policy="expert",
        seed=7,
        mode="lockstep",
        episodes=[_ep(0)],
        criteria=CRIT,
        wall_time_s=41.2,
        realtime_factor=0.57,
    )
    d = rep.to_dict()
    assert list(d)[: len(REPORT_KEYS)] == list(ref) == list(REPORT_KEYS)
    assert list(d["episodes"][0]) == list(ref["episodes"][0]) == list(EPISODE_KEYS)
    # additional keys only after the fixed ones, never replacing them
    assert set(d) - set(REPORT_KEYS) == {"reasons", "criteria"}
    json.loads(rep.to_json())
    # the reference report reads back and writes out identically
    assert RunReport.from_dict(ref).to_dict() == ref
    with pytest.raises(ValueError, match="replace a fixed"):
        EpisodeResult(**{**_ep(0).__dict__, "extra": {"success": False}}).to_dict()


def test_realtime_factor_defaults_to_sim_over_wall_and_nan_becomes_null():
    rep = RunReport.build(
        scenario="s",
        policy="expert",
        seed=0,
        mode="lockstep",
        episodes=[_ep(0, sim_time_s=10.0), _ep(1, ok=False, pos=float("nan"), sim_time_s=30.0)],
        criteria=CRIT,
        wall_time_s=80.0,
    )
    d = json.loads(rep.to_json())
    assert d["realtime_factor"] == pytest.approx(0.5)
    assert d["episodes"][1]["final_position_error_m"] is None
    assert d["success_rate"] == 0.5 and d["passed"] is False


def test_pass_evaluation_passes_and_fails_for_the_right_reasons():
    good = [_ep(i) for i in range(10)]
    assert evaluate_pass(CRIT, good) == (True, [])
    # 2 of 10 failures still meets 0.8; 3 does not, and the reasons say so
    two_bad = good[:8] + [_ep(8, ok=False), _ep(9, ok=False, failure="node_died:controller")]
    passed, reasons = evaluate_pass(CRIT, two_bad)
    assert passed and len(reasons) == 2 and "node_died:controller" in reasons[1]
    three_bad = [_ep(0, ok=False, failure="collision", collisions=1)] + two_bad[1:]
    passed, reasons = evaluate_pass(CRIT, three_bad)
    assert not passed
    assert reasons[0] == "success rate 0.700 < required 0.8"
    assert any("episode 0 (seed 100): collision" in r for r in reasons)


def test_thresholds_are_checked_even_when_the_runner_says_docked():
    # success flags all true, but final errors at or beyond the scenario's thresholds
    eps = [_ep(0), _ep(1, pos=0.05), _ep(2, yaw=-7.0), _ep(3, sim_time_s=95.0), _ep(4, pos=None)]
    strict = PassCriteria(success_rate_min=0.5)
    passed, reasons = evaluate_pass(strict, eps)
    assert not passed
    joined = "\n".join(reasons)
    assert "final position error 0.050 m >= 0.05 m" in joined
    assert "final heading error 7.00 deg >= 5 deg" in joined
    assert "timeout 90 s" in joined and "final position error unknown" in joined
    assert evaluate_pass(strict, [])[0] is False
    # looser thresholds from a scenario file make the same episodes pass
    loose = parse_scenario(
        "name: l\npass: {success_rate_min: 0.8, final_position_error_m: 0.1, final_heading_error_deg: 10,"
        " timeout_s: 100}\n",
        "l.yaml",
    ).criteria
    assert evaluate_pass(loose, eps[:4]) == (True, [])


def _trace(i: int, rng: np.random.Generator) -> EpisodeTrace:
    t = np.linspace(0, 20, 200)
    x = np.linspace(3.0, 0.35, 200)
    y = 0.8 * np.exp(-t / 5) + rng.normal(0, 0.005, 200)
    gt = np.stack([x, y, np.full(200, np.pi)], axis=1)
    return EpisodeTrace(
        index=i,
        ground_truth=gt,
        times_s=t,
        dock_pose=(0.0, 0.0, 0.0),
        start_pose=tuple(gt[0]),
        executed=gt[:, :2] + 0.02,
        planned=[np.stack([x, 0.8 * np.exp(-t / 4)], axis=1)],
        obstacles=[
            np.array([[1.5, 1.0], [1.8, 1.0], [1.8, 1.3], [1.5, 1.3]]),
            {"center": (2.0, -0.8), "radius": 0.15},
            {"center": (1.0, -1.0), "size": (0.4, 0.2), "yaw": 0.3},
        ],
        faults=[(5.0, "odometry"), (12.0, "link")],
        room=np.array([[-0.5, -2.5], [5, -2.5], [5, 2.5], [-0.5, 2.5]]),
    )


@pytest.mark.integration
def test_write_report_writes_json_markdown_and_real_plots(tmp_path):
    rng = np.random.default_rng(3)
    eps = [_ep(0), _ep(1, ok=False, pos=0.3, yaw=20.0), _ep(2, pos=0.01)]
    rep = RunReport.build(
        scenario="demo",
        policy="expert",
        seed=100,
        mode="lockstep",
        episodes=eps,
        criteria=CRIT,
        wall_time_s=30.0,
    )
    written = write_report(tmp_path / "run", rep, [_trace(i, rng) for i in range(3)], criteria=CRIT)
    run = tmp_path / "run"
    on_disk = json.loads((run / "report.json").read_text())
    assert on_disk == json.loads(rep.to_json()) and on_disk["passed"] is False
    md = (run / "report.md").read_text()
    assert md.startswith("# Scenario `demo`: FAILED")
    assert sum(line.startswith("|") for line in md.splitlines()) == 1 + 1 + 3  # header, rule, 3 episodes
    assert "success rate 0.667 < required 0.8" in md and "timeout" in md
    assert "![summary](plots/summary.png)" in md and "plots/episode_001.png" in md
    for name in ("episode_000", "episode_001", "episode_002", "summary"):
        img = mpimg.imread(written[name])
        assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200
        # not a blank canvas: many distinct colours were drawn
        assert len(np.unique(img.reshape(-1, img.shape[2]), axis=0)) > 20
    # plotting draws the data: a trace with different geometry gives a different image
    other = _trace(0, rng)
    other.ground_truth = other.ground_truth * np.array([1.0, -1.0, 1.0])
    write_report(tmp_path / "run2", rep, [other], criteria=CRIT)
    a = mpimg.imread(run / "plots" / "episode_000.png")
    b = mpimg.imread(tmp_path / "run2" / "plots" / "episode_000.png")
    assert a.shape != b.shape or not np.array_equal(a, b)


def test_wall_clock_fields_are_the_only_difference_between_equal_runs():
    kw = dict(scenario="s", policy="expert", seed=1, mode="lockstep", criteria=CRIT)
    a = RunReport.build(episodes=[_ep(0)], wall_time_s=10.0, **kw).to_dict()
    b = RunReport.build(episodes=[_ep(0)], wall_time_s=12.5, **kw).to_dict()
    c = RunReport.build(episodes=[_ep(0, pos=0.021)], wall_time_s=10.0, **kw).to_dict()
    assert a != b and strip_wall_clock(a) == strip_wall_clock(b)
    assert strip_wall_clock(a) != strip_wall_clock(c)


def test_junit_has_one_testcase_per_scenario_with_failures_marked(tmp_path):
    kw = dict(policy="expert", seed=0, mode="lockstep", criteria=CRIT, wall_time_s=3.0)
    ok = RunReport.build(scenario="nominal", episodes=[_ep(0), _ep(1)], **kw)
    bad = RunReport.build(scenario="packet_loss", episodes=[_ep(0, ok=False), _ep(1, ok=False)], **kw)
    broken = SuiteCase(name="typo", passed=False, error="scenarios/ci/typo.yaml:3: mode: expected one of ...")
    out = write_junit(tmp_path / "junit.xml", [ok, bad, broken])
    root = ET.parse(out).getroot()
    cases = root.findall("./testsuite/testcase")
    assert [c.get("name") for c in cases] == ["nominal", "packet_loss", "typo"]
    suite = root.find("testsuite")
    assert (suite.get("tests"), suite.get("failures"), suite.get("errors")) == ("3", "1", "1")
    assert cases[0].find("failure") is None and cases[0].find("error") is None
    fail = cases[1].find("failure")
    assert fail is not None and fail.get("message") == "success rate 0.000 < required 0.8"
    assert "episode 1 (seed 101): timeout" in fail.text
    err = cases[2].find("error")
    assert err is not None and "typo.yaml:3" in err.get("message")
    assert float(cases[0].get("time")) == 3.0


def _colour_fraction(img: np.ndarray, rgb: tuple[float, float, float], tol: float = 0.08) -> float:
    return float((np.abs(img[..., :3] - np.asarray(rgb)) < tol).all(axis=2).mean())


def test_episode_plot_draws_footprints_camera_view_and_the_start_frame(tmp_path):
    rng = np.random.default_rng(4)
    rep = RunReport.build(
        scenario="demo",
        policy="expert",
        seed=100,
        mode="lockstep",
        episodes=[_ep(0)],
        criteria=CRIT,
        wall_time_s=1,
    )
    bare = _trace(0, rng)
    write_report(tmp_path / "bare", rep, [bare], criteria=CRIT)
    full = _trace(0, rng)
    full.ground_truth = bare.ground_truth
    full.footprint = (0.612, 0.58)
    full.camera = CameraView(x=0.29, y=0.0, yaw=0.0, hfov_rad=math.radians(80))
    magenta = np.zeros((48, 64, 3), np.uint8)
    magenta[..., 0] = magenta[..., 2] = 255
    full.start_frame = magenta
    written = write_report(tmp_path / "full", rep, [full], criteria=CRIT)
    a = mpimg.imread(tmp_path / "bare" / "plots" / "episode_000.png")
    b = mpimg.imread(written["episode_000"])
    # the start frame sits beside the map: a wider figure with the frame's colour in it
    assert b.shape[1] > a.shape[1] * 1.4
    assert _colour_fraction(a, (1.0, 0.0, 1.0)) == 0.0 and _colour_fraction(b, (1.0, 0.0, 1.0)) > 0.05
    # the camera's wedge is drawn (translucent gold) only when the trace has a camera
    gold = mpimg.imread(written["episode_000"])[..., :3]
    assert _colour_fraction(gold, (1.0, 0.95, 0.75), tol=0.06) > _colour_fraction(
        a, (1.0, 0.95, 0.75), tol=0.06
    )
    md = (tmp_path / "full" / "report.md").read_text()
    assert "| [top-down](plots/episode_000.png) |" in md  # the episode's row links its plot


def test_fault_obstacles_are_drawn_apart_from_the_scene_ones(tmp_path):
    rng = np.random.default_rng(5)
    rep = RunReport.build(
        scenario="demo",
        policy="expert",
        seed=100,
        mode="lockstep",
        episodes=[_ep(0)],
        criteria=CRIT,
        wall_time_s=1,
    )
    scene = _trace(0, rng)
    scene.obstacles = [{"center": (2.0, -1.5), "size": (0.6, 0.6), "yaw": 0.0}]
    fault = _trace(0, rng)
    fault.ground_truth = scene.ground_truth
    fault.obstacles = [
        {"kind": "obstacle", "center": (2.0, -1.5), "size": (0.6, 0.6), "yaw": 0.0, "at_s": 3.0}
    ]
    write_report(tmp_path / "scene", rep, [scene], criteria=CRIT)
    write_report(tmp_path / "fault", rep, [fault], criteria=CRIT)

    def reddish(img: np.ndarray) -> float:  # the fault's salmon fill; a grey box has none
        return float((img[..., 0] - img[..., 1] > 0.2).mean())

    grey = mpimg.imread(tmp_path / "scene" / "plots" / "episode_000.png")
    red = mpimg.imread(tmp_path / "fault" / "plots" / "episode_000.png")
    assert reddish(red) > reddish(grey) + 0.002
