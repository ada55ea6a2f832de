"""``cosim check-plans``: a policy's plans on a recording's frames against the driven path and the expert.

Synthetic recordings (written with the project's recorder and image codecs) where the answer is
known: the robot drives a VPG path exactly and a stand-in policy plans that very path shifted by a
known offset, so every reported error is that offset. A real one: a short lockstep episode of the
expert, recorded by the recorder, where the expert's plan is what was driven and what the expert
column recomputes.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from bridge import messages as msgs
from bridge.geometry import poses_from_frame, se2_relative
from bridge.image_transport import COMPRESSED_IMAGE as COMPRESSED
from bridge.image_transport import compress_image, transport_topic
from bridge.record import McapRecorder
from policies import registry
from policies.planners import Planner
from policies.registry import register_policy

DT = 0.02  # one odometry sample per simulation tick
HEAD, TAIL = 25, 25  # stationary samples before and after the drive
FRAME_EVERY = 5  # a colour frame every 5 samples (10 Hz)
START_WORLD = (2.0, 0.6, 3.0)
DOCK_WORLD = (0.0, 0.0, 0.0)
CONTACT_OFFSET_M = 0.314  # cosim.run.graph.contact_offset_m(): what a simulation recording is checked with
OFFSET_XY = np.array([0.06, -0.08])  # the stand-in's plan: the driven path shifted by 0.1 m ...
OFFSET_YAW = math.radians(4.0)  # ... and turned by 4 degrees
W, H = 32, 24
K = np.array([[30.0, 0.0, 15.5], [0.0, 30.0, 11.5], [0.0, 0.0, 1.0]])


def _drive() -> np.ndarray:
    """World poses, one per sample: standing, the expert's VPG path pose by pose, standing."""
    from policies.expert.vpg import plan_vpg

    xy, yaw = plan_vpg(START_WORLD, DOCK_WORLD, CONTACT_OFFSET_M)
    wxy, wyaw = poses_from_frame(START_WORLD, xy, yaw)
    path = np.column_stack([wxy, wyaw])
    return np.concatenate([np.repeat(path[:1], HEAD, 0), path, np.repeat(path[-1:], TAIL, 0)])


DRIVE = _drive()
MOTION_END = len(DRIVE) - TAIL  # index of the first pose of the stationary tail
SEEN: list[dict] = []  # what the stand-in's node handed it, frame by frame


def _index(stamp: float) -> int:
    """The pose of DRIVE a stamp belongs to (pose k is stamped (k + 1) * DT, as the world stamps its
    state after the tick's physics)."""
    return int(round(stamp / DT)) - 1


class OffsetPlanner(Planner):
    """Plans the path the robot drives after the frame (known here), shifted by the offset."""

    def step(self, io, status, wanted) -> None:
        node = self.node
        frames = node.camera_frames(io)
        if frames is None or node.planned_for_request == wanted:
            return
        color, info, depth = frames
        stamp = msgs.stamp_s(color.header)
        SEEN.append(
            {
                "stamp": stamp,
                "rgb": np.array(msgs.image_to_array(color)),
                "depth": None if depth is None else np.array(msgs.image_to_array(depth)),
                "K": np.asarray(info.k).reshape(3, 3),
            }
        )
        k = _index(stamp)
        rel = np.array([se2_relative(DRIVE[k], p) for p in DRIVE[k:]])
        node.publish_plan(io, stamp, rel[:, :2] + OFFSET_XY, rel[:, 2] + OFFSET_YAW)
        node.planned_for_request = wanted


@dataclass(frozen=True)
class OffsetStandInConfig:
    """A stand-in policy for these tests (camera inputs, no arguments)."""


@pytest.fixture(autouse=True)
def offset_stand_in(monkeypatch):
    """The stand-in is registered for each test only: a registry copy is restored afterwards, so
    no other test (the generated scenario reference lists every policy) ever sees it."""
    registry.list_policies()  # the built-in policies first, into the registry that is kept
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    register_policy("offset_stand_in", OffsetStandInConfig, planner=OffsetPlanner)


def _rgb(k: int) -> np.ndarray:
    """Smooth (its JPEG stays close) and different in every frame (the blue level)."""
    yy, xx = np.mgrid[0:H, 0:W]
    blue = np.full((H, W), 30 + (7 * k) % 200)
    return np.stack([10 + 3 * xx + k // 2, 10 + 5 * yy + k // 3, blue], -1).astype(np.uint8)


def _depth(k: int) -> np.ndarray:
    return (1000 + 7 * k + np.arange(H * W).reshape(H, W)).astype(np.uint16)


def write_recording(
    path: Path,
    *,
    images: str = "compressed",
    ground_truth: bool = True,
    camera: bool = True,
    odom: bool = True,
    depth_offset_s: float = 0.0,
) -> Path:
    """A recording of :data:`DRIVE`: odometry (the odom frame starts at the start pose), ground
    truth (world frame, dock pose), colour + aligned depth + camera_info every FRAME_EVERY samples
    (the depth stamped ``depth_offset_s`` after its colour frame)."""
    with McapRecorder(path) as rec:

        def put(topic: str, msgtype: str, msg, t: float) -> None:
            rec.write(topic, msgtype, msgs.serialize(msg, msgtype), log_time_ns=int(round(t * 1e9)))

        def put_image(topic: str, array: np.ndarray, t: float) -> None:
            cdr = msgs.serialize(msgs.image_from_array(array, t, "camera_color_optical_frame"), msgs.IMAGE)
            frame = compress_image(cdr) if images == "compressed" else None
            if frame is None:
                rec.write(topic, msgs.IMAGE, cdr, log_time_ns=int(round(t * 1e9)))
            else:
                topic = transport_topic(topic, frame.transport)
                rec.write(topic, COMPRESSED, frame.cdr, log_time_ns=int(round(t * 1e9)))

        if ground_truth:
            begin = msgs.make(
                msgs.EPISODE_CONTROL, header=0.0, command="begin", episode=0, seed=0, config_json="{}"
            )
            put("/sim/episode", msgs.EPISODE_CONTROL, begin, 0.0)
        for k, pose in enumerate(DRIVE):
            t = (k + 1) * DT
            if odom:
                x, y, yaw = se2_relative(START_WORLD, pose)
                put(
                    "/scout/odom",
                    msgs.ODOMETRY,
                    msgs.odometry(t, x, y, yaw, 0.0, 0.0, "odom", "base_link"),
                    t,
                )
            if ground_truth:
                dock = dict(zip(("dock_x", "dock_y", "dock_yaw"), DOCK_WORLD, strict=True))
                robot = dict(zip(("robot_x", "robot_y", "robot_yaw"), pose, strict=True))
                gt = msgs.make(
                    msgs.GROUND_TRUTH,
                    header=t,
                    episode=0,
                    **robot,
                    **dock,
                    contact=False,
                    docked=False,
                    position_error_m=0.0,
                    heading_error_deg=0.0,
                    collisions=[],
                )
                put("/sim/ground_truth", msgs.GROUND_TRUTH, gt, t)
            if camera and k % FRAME_EVERY == 0:
                info = msgs.camera_info(t, "camera_color_optical_frame", W, H, K)
                put("/scout/camera/color/camera_info", msgs.CAMERA_INFO, info, t)
                put_image("/scout/camera/color/image_raw", _rgb(k), t)
                put_image("/scout/camera/aligned_depth_to_color/image_raw", _depth(k), t + depth_offset_s)
    return path


def _frame_poses() -> list[int]:
    """The pose index of every colour frame written."""
    return [k for k in range(len(DRIVE)) if k % FRAME_EVERY == 0]


def _cli(argv: list[str]) -> tuple[int, str]:
    from cosim import cli

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = cli.main(argv)
    return code, err.getvalue()


# ---- a known answer ---------------------------------------------------------------------------


@pytest.mark.parametrize("images", ["compressed", "raw"])
def test_every_error_is_the_known_offset_of_the_stand_in_plan(tmp_path, images):
    from cosim.check_plans import check_plans

    rec = write_recording(tmp_path / "rec.mcap", images=images)
    SEEN.clear()
    result = check_plans(rec, "offset_stand_in")
    report = result.report
    s = report["summary"]
    # Frames up to the last motion are planned, the rest skipped.
    expected_planned = sum(1 for k in _frame_poses() if k < MOTION_END - 1)
    assert s["planned"] == expected_planned > 10 and s["failed"] == 0
    assert s["skipped"] == len(_frame_poses()) - expected_planned
    assert set(s["skips"]) == {"the robot did not move after this frame"}
    assert report["simulation"] and report["contact_offset_m"] == pytest.approx(CONTACT_OFFSET_M)
    offset_m, offset_deg = float(np.hypot(*OFFSET_XY)), math.degrees(OFFSET_YAW)
    planned = [r for r in report["frames"] if r["status"] == "planned"]
    for row in planned:
        for ref in ("odom", "ground_truth"):
            e = row[ref]
            for key in ("l2_m", "max_m", "fdpe_m"):
                assert e[key] == pytest.approx(offset_m, abs=1e-6), (row["frame"], ref, key)
            for key in ("fdoe_deg", "aer_deg"):
                assert e[key] == pytest.approx(offset_deg, abs=1e-4), (row["frame"], ref, key)
        assert row["filtered"] is None  # no odometry/filtered in this recording
    # Before the robot moves the expert's plan from the true poses is the path it then drove.
    before = [r for r in planned if _index(r["stamp_s"]) < HEAD]
    assert len(before) >= 4
    for row in before:
        assert row["expert"]["l2_m"] == pytest.approx(offset_m, abs=1e-6)
        assert row["expert"]["fdoe_deg"] == pytest.approx(offset_deg, abs=1e-4)
    assert s["errors"]["odom"]["l2_m"]["median"] == pytest.approx(offset_m, abs=1e-6)
    assert s["errors"]["odom"]["final_ok_pct"] == 0.0  # 10 cm off: outside the paper's 5 cm
    assert s["errors"]["filtered"] is None and "filtered" in report["missing"]
    # The node handed the planner the recorded frame: depth bit for bit, colour as its JPEG gives it.
    assert [round(x["stamp"], 6) for x in SEEN] == [round(r["stamp_s"], 6) for r in planned]
    for seen in SEEN:
        k = _index(seen["stamp"])
        np.testing.assert_array_equal(seen["depth"], _depth(k))
        np.testing.assert_allclose(seen["K"], K)
        if images == "raw":
            np.testing.assert_array_equal(seen["rgb"], _rgb(k))
        else:
            assert cv2.PSNR(seen["rgb"], _rgb(k)) > 30.0 > cv2.PSNR(seen["rgb"], _rgb(k + FRAME_EVERY))


def test_every_other_frame_and_a_robot_recording_without_ground_truth(tmp_path):
    """A robot recording: no ground truth, and the driver stamps aligned depth 5 ms after colour."""
    from cosim.check_plans import check_plans

    rec = write_recording(tmp_path / "robot.mcap", ground_truth=False, depth_offset_s=0.005)
    SEEN.clear()
    result = check_plans(rec, "offset_stand_in", every=2)
    report = result.report
    rows = report["frames"]
    assert [r["frame"] for r in rows] == list(range(0, len(_frame_poses()), 2))
    assert not report["simulation"]
    assert report["contact_offset_m"] == pytest.approx(0.326)  # the robot's (policies.nodes default)
    assert report["references"]["ground_truth"] is None and report["references"]["expert"] is None
    assert "robot recording" in report["missing"]["ground_truth"]
    assert "simulation recording" in report["missing"]["expert"]
    planned = [r for r in rows if r["status"] == "planned"]
    assert planned and all(r["ground_truth"] is None and r["expert"] is None for r in planned)
    assert all(r["odom"]["fdpe_m"] == pytest.approx(0.1, abs=1e-6) for r in planned)
    assert report["summary"]["errors"]["expert"] is None
    # Each colour frame went with the depth image stamped nearest to it, and the row says how far.
    depth = "camera/aligned_depth_to_color/image_raw"
    assert all(r["image_offsets_s"] == {depth: pytest.approx(0.005, abs=1e-6)} for r in planned)
    assert len(SEEN) == len(planned)
    for seen in SEEN:
        np.testing.assert_array_equal(seen["depth"], _depth(_index(seen["stamp"])))


@pytest.mark.integration
def test_the_command_writes_json_markdown_and_plots(tmp_path):
    rec = write_recording(tmp_path / "rec.mcap")
    out = tmp_path / "check"
    code, err = _cli(
        ["check-plans", str(rec), "--policy", "offset_stand_in", "--out", str(out), "--no-progress"]
    )
    assert code == 0, err
    report = json.loads((out / "check_plans.json").read_text())
    assert report["policy"] == "offset_stand_in" and report["summary"]["planned"] > 10
    md = (out / "check_plans.md").read_text()
    assert "| driven (wheel odometry) |" in md and "0.100 / 0.100 / 0.100" in md
    assert "driven (EKF)" in md and "Not compared" in md  # no odometry/filtered recorded
    for png in ("plots/errors.png", "plots/overlay.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"]({png})" in md


@pytest.mark.integration
def test_the_learned_policy_plans_from_the_recorded_frame(tmp_path):
    """--policy dvdp --policy-arg ckpt=...: the node's own network input handling on the decoded
    frame; the reported plan is the policy's (mirror-averaged, final approach straightened)
    prediction on that frame."""
    import torch

    from cosim.check_plans import check_plans, resampled
    from learning.train import save_checkpoint
    from policies.dvdp import build_model, get_config
    from policies.mirror import predict_mirror_averaged
    from policies.nodes import default_T_base_camera

    torch.manual_seed(0)
    cfg = get_config("dvdp_compact")
    model = build_model(cfg).eval()
    ckpt = save_checkpoint(tmp_path / "model.safetensors", model, cfg)
    rec = write_recording(tmp_path / "rec.mcap", images="raw")
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        result = check_plans(rec, "dvdp", {"ckpt": str(ckpt)}, every=8)
        fr = next(f for f in result.frames if f.row["status"] == "planned")
        k = _index(fr.row["stamp_s"])
        batch = {
            "rgb": torch.from_numpy(_rgb(k))[None],
            "depth": torch.from_numpy(_depth(k).astype(np.float32))[None],
            "depth_scale": torch.tensor([1000.0]),
            "K": torch.from_numpy(K.astype(np.float32))[None],
            "T_base_camera": torch.from_numpy(np.asarray(default_T_base_camera(), np.float32))[None],
        }
        with torch.no_grad():
            out = predict_mirror_averaged(model, batch)
    finally:
        torch.set_num_threads(prev)
    assert result.report["summary"]["failed"] == 0
    cs = out["cs"][0].numpy().astype(np.float64)
    xy = np.concatenate([[[0.0, 0.0]], out["xy"][0].numpy().astype(np.float64)])
    yaw = np.concatenate([[0.0], np.arctan2(cs[:, 1], cs[:, 0])])
    from policies.final_approach import stage_off_axis_approach, straighten_final_approach

    xy, yaw = straighten_final_approach(xy, yaw, 0.35)  # as the policy publishes it
    xy, yaw, _ = stage_off_axis_approach(xy, yaw, 1.8, 1.3)
    assert fr.row["plan_poses"] == len(xy) and fr.row["points"] == len(xy) - 1
    want_xy, want_yaw = resampled(xy, yaw, len(xy) - 1)
    np.testing.assert_allclose(fr.paths["plan"][0], want_xy, atol=1e-4)
    np.testing.assert_allclose(fr.paths["plan"][1], want_yaw, atol=1e-4)


# ---- bad input ----------------------------------------------------------------------------------


def _truncated(tmp_path: Path) -> Path:
    full = write_recording(tmp_path / "full.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full[: len(full) // 2])
    return cut


BAD_INPUT = {
    "missing file": (
        lambda p: p / "absent.mcap",
        ["--policy", "offset_stand_in"],
        ["absent.mcap", "no such recording"],
    ),
    "truncated": (_truncated, ["--policy", "offset_stand_in"], ["cut.mcap", "ends early"]),
    "not an mcap": (
        lambda p: (p / "notes.mcap", (p / "notes.mcap").write_text("not a recording"))[0],
        ["--policy", "offset_stand_in"],
        ["notes.mcap", "not an MCAP recording"],
    ),
    "no camera frames": (
        lambda p: write_recording(p / "blind.mcap", camera=False),
        ["--policy", "offset_stand_in"],
        ["blind.mcap", "no camera frames", "/scout/camera/color/image_raw"],
    ),
    "no odometry": (
        lambda p: write_recording(p / "noodom.mcap", odom=False),
        ["--policy", "offset_stand_in"],
        ["noodom.mcap", "/scout/odom"],
    ),
    "expert without the oracle": (
        lambda p: write_recording(p / "rec.mcap"),
        ["--policy", "expert"],
        ["rec.mcap", "/scout/oracle/dock_pose", "privileged dock pose"],
    ),
    "unknown policy": (
        lambda p: write_recording(p / "rec.mcap"),
        ["--policy", "nope"],
        ["unknown policy 'nope'"],
    ),
    "malformed policy arg": (
        lambda p: write_recording(p / "rec.mcap"),
        ["--policy", "expert", "--policy-arg", "standoff_m"],
        ["--policy-arg 'standoff_m'", "KEY=VALUE"],
    ),
    "unknown policy arg": (
        lambda p: write_recording(p / "rec.mcap"),
        ["--policy", "offset_stand_in", "--policy-arg", "bogus=1"],
        ["unknown field", "bogus"],
    ),
    "every 0": (
        lambda p: write_recording(p / "rec.mcap"),
        ["--policy", "offset_stand_in", "--every", "0"],
        ["--every"],
    ),
    "dvdp checkpoint missing": (
        lambda p: write_recording(p / "rec.mcap"),
        ["--policy", "dvdp", "--policy-arg", "ckpt=/nowhere/model.safetensors"],
        ["/nowhere/model.safetensors"],
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUT))
def test_bad_input_exits_2_naming_the_file_topic_or_argument(tmp_path, case):
    make, args, words = BAD_INPUT[case]
    path = make(tmp_path)
    out = tmp_path / "out"
    code, err = _cli(["check-plans", str(path), *args, "--out", str(out), "--no-progress"])
    assert code == 2, (case, err)
    for word in words:
        assert word in err, (case, word, err)
    assert not (out / "check_plans.json").exists()


def test_dvdp_without_ckpt_names_the_missing_shipped_checkpoint(tmp_path, monkeypatch):
    import policies.learned as learned

    shipped = tmp_path / "models" / "dvdp_compact.safetensors"
    monkeypatch.setattr(learned, "SHIPPED_CHECKPOINT", shipped)
    rec = write_recording(tmp_path / "rec.mcap")
    code, err = _cli(
        ["check-plans", str(rec), "--policy", "dvdp", "--out", str(tmp_path / "o"), "--no-progress"]
    )
    assert code == 2
    assert "no shipped checkpoint" in err and str(shipped) in err


def test_policy_args_are_typed_yaml_scalars():
    from cosim.check_plans import CheckPlansError, parse_policy_args

    got = parse_policy_args(["ckpt=runs/a b/best.safetensors", "replan_period_s=1.5", "x=true", "n=3", "s="])
    assert got == {"ckpt": "runs/a b/best.safetensors", "replan_period_s": 1.5, "x": True, "n": 3, "s": ""}
    for bad in ("=3", "no_value", "two words=1"):
        with pytest.raises(CheckPlansError, match="KEY=VALUE"):
            parse_policy_args([bad])


def test_every_option_of_check_plans_has_a_help_string():
    import argparse

    from cosim import cli

    sub = next(a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    parser = sub.choices["check-plans"]
    options = [a for a in parser._actions if not isinstance(a, argparse._HelpAction)]
    assert {a.dest for a in options} >= {"recording", "policy", "policy_arg", "every", "out", "no_progress"}
    for action in options:
        assert action.help, action.dest


# ---- a real recording -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def expert_recording(tmp_path_factory) -> Path:
    """One lockstep episode of the expert (scenarios/ci/nominal.yaml: 1.2-2 m start, 160 x 120 camera
    at 5 Hz) in-process, every topic through the recorder as ``cosim run`` records it (LiDAR, IMU
    and sim/state left out: nothing here reads them, and they are most of the bytes)."""
    from bridge.transport import LocalBus
    from cosim.run.graph import run_in_process
    from cosim.scenario import load_scenario
    from runtime.recorder import EpisodeRecorder

    out = tmp_path_factory.mktemp("expert_run")
    sc = load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "ci" / "nominal.yaml")
    bus = LocalBus()
    rec = EpisodeRecorder(out, "scout", skip=("sim/state", "scout/livox/lidar", "scout/livox/imu"))
    bus.tap.append(lambda key, payload, tag: rec.on_sample(key, payload))
    try:
        results = run_in_process(sc, bus=bus)
    finally:
        rec.close()
    assert results[0]["success"], results[0]
    return out / "episode_000.mcap"


@pytest.mark.integration
def test_the_expert_drives_its_own_plans(expert_recording, tmp_path):
    """The expert follows its own plan: against the driven path the errors are within the docking
    tolerance, and against the expert recomputed from ground truth they vanish."""
    out = tmp_path / "check"
    code, err = _cli(
        ["check-plans", str(expert_recording), "--policy", "expert", "--out", str(out), "--no-progress"]
    )
    assert code == 0, err
    report = json.loads((out / "check_plans.json").read_text())
    s = report["summary"]
    assert s["failed"] == 0 and s["planned"] >= 20
    assert set(s["skips"]) <= {"the robot did not move after this frame"}
    planned = [r for r in report["frames"] if r["status"] == "planned"]
    # The oracle is the true dock pose in the robot frame of the same world tick as ground truth:
    # the expert column recomputes the very plan (float rounding only).
    for row in planned:
        assert row["expert"]["max_m"] < 1e-3 and row["expert"]["fdoe_deg"] < 0.1, row
    # Until the final alignment a plan is the rest of the docking path, and the controller drives it:
    # it docks within the pass thresholds (5 cm, 5 deg; the plan's end aims 12 mm past plate contact,
    # where the controller stops), and DWA holds the robot on the plan on the way (its EKF pose,
    # re-planned from the true pose every second). Bound: the docking tolerance, 5 cm / 5 deg.
    early = [r for r in planned if r["phase"] in ("idle", "waiting_for_plan", "approach")]
    assert len(early) >= 10
    for row in early:
        for ref in ("filtered", "ground_truth"):
            e = row[ref]
            assert e["l2_m"] < 0.05 and e["fdpe_m"] < 0.05 and e["fdoe_deg"] < 5.0, (ref, row)
    # Wheel odometry alone drifts on a skid-steer base (heading from wheel speeds): reported, larger.
    assert s["errors"]["odom"]["fdoe_deg"]["median"] > s["errors"]["ground_truth"]["fdoe_deg"]["median"]
    assert not report["missing"]


@pytest.mark.integration
def test_the_frames_the_live_policy_would_skip_are_scored_apart(expert_recording, tmp_path):
    """DVDP on a docked expert episode: the frames its live node would never plan from (the dock's
    plates not seen or off axis, or within replan_min_remaining_m of the end, where it drives on
    odometry) are reported apart, and the headline errors are over the others only."""
    import math

    from cosim.check_plans import check_plans
    from cosim.check_plans.recording import scan_recording

    result = check_plans(expert_recording, "dvdp", {}, every=4)
    s = result.report["summary"]
    planned = [r for r in result.report["frames"] if r["status"] == "planned"]
    live = [r for r in planned if r["live"]]
    other = [r for r in planned if not r["live"]]
    assert live and other and s["not_live"] == len(other)
    assert s["errors"]["odom"]["frames"] == len(live)
    assert s["errors_not_live"]["odom"]["frames"] == len(other)
    assert sum(s["not_live_reasons"].values()) == len(other)
    scan = scan_recording(Path(expert_recording), "scout")
    end = scan.odom.pose_at(scan.odom.motion_end())
    first = live[0]  # the request's plan: made wherever the request finds the robot
    for row in planned:
        if row is first:
            continue
        here = scan.odom.pose_at(row["stamp_s"])
        close = math.hypot(end[0] - here[0], end[1] - here[1]) <= 1.3
        if close:
            assert not row["live"], row
        if row["live"]:
            assert row["live_skip"] is None
    assert any("within 1.3 m of the end" in why for why in s["not_live_reasons"])
