"""The dvdp policy node: a checkpoint from `cosim train` turns one RGB-D frame into a docking plan."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from bridge import messages as msgs
from bridge.node import Input, Node, NodeRuntime, Output
from bridge.transport import LocalBus
from policies.nodes import PolicyNode


class _Feeder(Node):
    name = "feeder"
    outputs = [
        Output("camera/color/image_raw", msgs.IMAGE),
        Output("camera/color/camera_info", msgs.CAMERA_INFO),
        Output("camera/aligned_depth_to_color/image_raw", msgs.IMAGE),
        Output("dock/start", msgs.DOCK_COMMAND),
    ]
    inputs = [Input("dock/plan", msgs.PATH)]

    def __init__(self, rgb, depth, K):
        self.rgb, self.depth, self.K = rgb, depth, K
        self.plans = []

    def step(self, io):
        self.plans += io.take("dock/plan")
        io.publish("camera/color/image_raw", msgs.image_from_array(self.rgb, io.now, "cam"))
        io.publish("camera/color/camera_info", msgs.camera_info(io.now, "cam", 64, 48, self.K))
        io.publish(
            "camera/aligned_depth_to_color/image_raw", msgs.image_from_array(self.depth, io.now, "cam")
        )
        if io.tick == 1:
            io.publish(
                "dock/start", msgs.make(msgs.DOCK_COMMAND, header=io.now, command="start", request_id=1)
            )


def test_checkpoint_becomes_a_plan_on_the_bus(tmp_path):
    from learning.train import save_checkpoint
    from policies.dvdp import build_model, get_config
    from policies.mirror import predict_mirror_averaged

    torch.manual_seed(0)
    cfg = get_config("dvdp_compact")
    model = build_model(cfg).eval()
    ckpt = save_checkpoint(tmp_path / "model.safetensors", model, cfg)
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    depth = rng.integers(500, 3000, (48, 64), dtype=np.uint16)
    K = np.array([[40.0, 0, 31.5], [0, 40.0, 23.5], [0, 0, 1]])
    bus = LocalBus()
    feeder = _Feeder(rgb, depth, K)
    pol = PolicyNode(policy="dvdp", policy_args={"ckpt": str(ckpt)})
    rts = [NodeRuntime(feeder, bus.transport()), NodeRuntime(pol, bus.transport())]
    for k in range(8):
        for rt in rts:
            rt.handle_tick(k, k * 0.04, {}, k + 1)
    assert len(feeder.plans) == 1  # planned once per start request
    xy, yaw = msgs.path_to_arrays(feeder.plans[0])
    assert xy.ndim == 2 and xy.shape[1] == 2 and np.all(np.isfinite(xy))
    assert xy[0].tolist() == [0.0, 0.0]  # the plan starts at the robot, in base_link
    # The node's plan is exactly the network's mirror-averaged prediction for that frame, its final
    # approach straightened onto the predicted end heading and, where it still turns within the
    # last 1.3 m, staged (policies.final_approach).
    from policies.final_approach import stage_off_axis_approach, straighten_final_approach

    batch = {
        "rgb": torch.from_numpy(rgb)[None],
        "depth": torch.from_numpy(depth.astype(np.float32))[None],
        "depth_scale": torch.tensor([1000.0]),
        "K": torch.from_numpy(K.astype(np.float32))[None],
        "T_base_camera": torch.from_numpy(pol.T_base_camera.astype(np.float32))[None],
    }
    with torch.no_grad():
        averaged = predict_mirror_averaged(model, batch)
        plain = model.predict(batch)
    for out, plan in ((averaged, (xy, yaw)), (plain, _plan_of(ckpt, feeder_args=(rgb, depth, K)))):
        cs = out["cs"][0].numpy()
        net_xy = np.concatenate([[[0.0, 0.0]], out["xy"][0].numpy().astype(np.float64)])
        net_yaw = np.concatenate([[0.0], np.arctan2(cs[:, 1], cs[:, 0])])
        want_xy, want_yaw = straighten_final_approach(net_xy, net_yaw, 0.35)
        want_xy, want_yaw, _ = stage_off_axis_approach(want_xy, want_yaw, 1.8, 1.3)
        assert plan[0].shape == want_xy.shape
        np.testing.assert_allclose(plan[0], want_xy, atol=1e-5)
        np.testing.assert_allclose(np.angle(np.exp(1j * (plan[1] - want_yaw))), 0.0, atol=1e-5)
    # final_straight_m: 0 and staging_distance_m: 0 publish the network's own path
    raw_xy, raw_yaw = _plan_of(
        ckpt, feeder_args=(rgb, depth, K), final_straight_m=0.0, staging_distance_m=0.0
    )
    assert raw_xy.shape == (cfg.num_points + 1, 2)
    np.testing.assert_allclose(raw_xy[1:], plain["xy"][0].numpy(), atol=1e-5)
    cs = plain["cs"][0].numpy()
    np.testing.assert_allclose(raw_yaw[1:], np.arctan2(cs[:, 1], cs[:, 0]), atol=1e-5)
    assert not np.allclose(averaged["xy"].numpy(), plain["xy"].numpy(), atol=1e-3)  # they differ


def _plan_of(ckpt, feeder_args, **policy_args):
    """The first plan a dvdp node with ``mirror_average: false`` publishes for one frame."""
    bus = LocalBus()
    feeder = _Feeder(*feeder_args)
    pol = PolicyNode(policy="dvdp", policy_args={"ckpt": str(ckpt), "mirror_average": False, **policy_args})
    rts = [NodeRuntime(feeder, bus.transport()), NodeRuntime(pol, bus.transport())]
    for k in range(8):
        for rt in rts:
            rt.handle_tick(k, k * 0.04, {}, k + 1)
    return msgs.path_to_arrays(feeder.plans[0])


def test_missing_checkpoint_is_a_clear_error(tmp_path, monkeypatch):
    import policies.learned as L

    with pytest.raises(FileNotFoundError, match="nope"):
        PolicyNode(policy="dvdp", policy_args={"ckpt": str(tmp_path / "nope.safetensors")})
    monkeypatch.setattr(L, "SHIPPED_CHECKPOINT", tmp_path / "models" / "dvdp_compact.safetensors")
    with pytest.raises(ValueError, match="no policy_args.ckpt and no shipped checkpoint at .*dvdp_compact"):
        PolicyNode(policy="dvdp")
    with pytest.raises(ValueError, match="unknown field.*replan_every"):
        PolicyNode(policy="dvdp", policy_args={"ckpt": "x", "replan_every": 1})


def _tiny_checkpoint(path):
    from learning.train import save_checkpoint
    from policies.dvdp import build_model, get_config

    torch.manual_seed(0)
    cfg = get_config("dvdp_compact")
    return save_checkpoint(path, build_model(cfg).eval(), cfg), cfg


def test_preflight_refuses_bad_checkpoints_before_any_process(tmp_path, monkeypatch):
    """`cosim run` / `scenario validate` exit 2 naming the file, and spawn nothing."""
    import contextlib
    import io

    import policies.learned as L
    from cosim import cli

    good, _ = _tiny_checkpoint(tmp_path / "good.safetensors")
    corrupt = tmp_path / "corrupt.safetensors"
    corrupt.write_bytes(good.read_bytes()[: len(good.read_bytes()) // 2])
    not_ckpt = tmp_path / "weights.safetensors"
    from safetensors.torch import save_file

    save_file({"w": torch.zeros(2)}, str(not_ckpt))
    monkeypatch.setattr(L, "SHIPPED_CHECKPOINT", tmp_path / "absent.safetensors")
    spawned = []
    monkeypatch.setattr("cosim.run.command.run_scenario", lambda *a, **k: spawned.append(a))

    def scenario(args: str) -> str:
        f = tmp_path / f"s{len(list(tmp_path.glob('s*.yaml')))}.yaml"
        f.write_text(f"name: x\nepisodes: 1\npolicy: dvdp\n{args}")
        return str(f)

    cases = {
        "": "no shipped checkpoint",
        f"policy_args: {{ckpt: {tmp_path / 'missing.safetensors'}}}\n": "does not exist",
        f"policy_args: {{ckpt: {corrupt}}}\n": "not a readable safetensors",
        f"policy_args: {{ckpt: {not_ckpt}}}\n": "not a policy checkpoint",
        f"policy_args: {{ckpt: {good}, replan_period_s: -1}}\n": "replan_period_s",
    }
    for args, why in cases.items():
        path = scenario(args)
        for argv in (["run", path, "--in-process"], ["scenario", "validate", path]):
            err = io.StringIO()
            with contextlib.redirect_stderr(err):
                assert cli.main(argv) == 2, (argv, args)
            assert why in err.getvalue() and path in err.getvalue(), (argv, err.getvalue())
    assert not spawned
    assert cli.main(["scenario", "validate", scenario(f"policy_args: {{ckpt: {good}}}\n")]) == 0


@pytest.mark.integration
def test_receding_horizon_replans_on_the_newest_frame_that_shows_the_dock(tmp_path):
    """Re-plans come every replan_period_s from the frame current then, only from frames in which
    the plates detector sees the dock within 30 deg of the heading, and stop once the plan ends
    within replan_min_remaining_m."""
    from test_dock_sighting import T_BC, _frame
    from test_dock_sighting import K as K_FULL  # tests/ is on sys.path (as for dvdp_tiny)

    from policies.dock_sighting import DockSightingDetector

    ckpt, cfg = _tiny_checkpoint(tmp_path / "model.safetensors")
    to_mm = lambda d: (d * 1000).astype(np.uint16)  # noqa: E731
    dock, dock_depth = _frame([(0.06, 0.16, 1.0), (-0.06, 0.16, 1.0)])
    side_y = 2.0 * math.tan(math.radians(33.0))  # the dock 33 deg off the heading, still in view
    side, side_depth = _frame([(side_y + 0.06, 0.16, 1.0), (side_y - 0.06, 0.16, 1.0)])
    seen_side = DockSightingDetector().detect(side, side_depth, K_FULL, T_BC)
    assert seen_side.visible and math.degrees(seen_side.bearing_rad) > 30.0
    wall, wall_depth = _frame([])
    views = [(dock, to_mm(dock_depth)), (wall, to_mm(wall_depth)), (side, to_mm(side_depth))]
    view_of = lambda tick: (tick // 3) % 3  # noqa: E731  # 0.12 s each: dock ahead, turned away, dock aside
    dock_view = lambda tick: view_of(tick) == 0  # noqa: E731

    class Approach(_Feeder):  # the docking server is approaching; odometry stands still at 0
        outputs = [
            *_Feeder.outputs,
            Output("dock/status", msgs.DOCK_STATUS),
            Output("odometry/filtered", msgs.ODOMETRY),
        ]

        def step(self, io):
            self.rgb, self.depth = views[view_of(io.tick)]
            super().step(io)
            phase = "approach" if io.tick >= 2 else "waiting_for_plan"
            io.publish(
                "dock/status",
                msgs.make(
                    msgs.DOCK_STATUS,
                    header=io.now,
                    request_id=1,
                    phase=phase,
                    result_code="",
                    message="",
                    retries=0,
                    plan_request=1,
                ),
            )
            io.publish("odometry/filtered", msgs.odometry(io.now, 0.0, 0.0, 0.0, 0.0, 0.0))

    def run(policy_args, ticks=90):
        bus = LocalBus()
        feeder = Approach(dock, to_mm(dock_depth), K_FULL)
        pol = PolicyNode(policy="dvdp", policy_args={"ckpt": str(ckpt), **policy_args})
        rts = [NodeRuntime(feeder, bus.transport()), NodeRuntime(pol, bus.transport())]
        for k in range(ticks):
            for rt in rts:
                rt.handle_tick(k, round(k * 0.04, 6), {}, k + 1)
        return [msgs.stamp_s(p.header) for p in feeder.plans], feeder.plans

    single, _ = run({"replan_period_s": 0})
    assert len(single) == 1  # the paper: one frame, one path
    stamps, plans = run({"replan_period_s": 0.4, "replan_min_remaining_m": 0.0})
    assert len(stamps) >= 4 and all(b - a >= 0.4 - 1e-6 for a, b in zip(stamps, stamps[1:], strict=False))
    assert stamps == sorted(set(stamps))  # each plan from the frame current when it was made
    ticks = [round(s / 0.04) for s in stamps]
    assert all(dock_view(k) for k in ticks), f"a re-plan from a frame without the dock: ticks {ticks}"
    blind, _ = run(
        {"replan_period_s": 0.4, "replan_min_remaining_m": 0.0, "replan_needs_dock_in_view": False}
    )
    assert {view_of(round(s / 0.04)) for s in blind} == {0, 1, 2}  # the gate is what kept those out
    # no re-plan once the plan's end is closer than replan_min_remaining_m (the robot "stands" at 0)
    end = float(np.hypot(*msgs.path_to_arrays(plans[0])[0][-1]))
    few, _ = run({"replan_period_s": 0.4, "replan_min_remaining_m": end + 1.0})
    assert len(few) == 1


def test_while_the_controller_searches_the_policy_reports_the_dock_and_does_not_plan(tmp_path):
    """Acquire phase: the learned policy reports what its plates detector sees on each new frame
    and plans only once the controller waits for a plan (from the frame that shows the dock). The
    dock at the image's edge (33 deg off the heading) is not yet in view: the turn goes on."""
    import json

    from test_dock_sighting import K as K_FULL  # tests/ is on sys.path (as for dvdp_tiny)
    from test_dock_sighting import _frame

    ckpt, _ = _tiny_checkpoint(tmp_path / "model.safetensors")
    wall, wall_depth = _frame([])
    side_y = 2.0 * math.tan(math.radians(33.0))
    edge, edge_depth = _frame([(side_y + 0.06, 0.16, 1.0), (side_y - 0.06, 0.16, 1.0)])
    dock, dock_depth = _frame([(0.06, 0.16, 1.0), (-0.06, 0.16, 1.0)])
    to_mm = lambda d: (d * 1000).astype(np.uint16)  # noqa: E731

    class Searching(_Feeder):
        inputs = [Input("dock/plan", msgs.PATH), Input("dock/policy_event", msgs.STRING, queue_size=64)]
        outputs = [*_Feeder.outputs, Output("dock/status", msgs.DOCK_STATUS)]

        def __init__(self, plan_from_tick):
            super().__init__(wall, to_mm(wall_depth), K_FULL)
            self.plan_from_tick = plan_from_tick
            self.events = []

        def step(self, io):
            self.events += [json.loads(e.data) for e in io.take("dock/policy_event")]
            if io.tick == 3:  # the turn brings the dock in at the image's edge ...
                self.rgb, self.depth = edge, to_mm(edge_depth)
            if io.tick == 6:  # ... then nearer the middle
                self.rgb, self.depth = dock, to_mm(dock_depth)
            super().step(io)
            phase = "waiting_for_plan" if io.tick >= self.plan_from_tick else "acquiring"
            io.publish(
                "dock/status",
                msgs.make(
                    msgs.DOCK_STATUS,
                    header=io.now,
                    request_id=1,
                    phase=phase,
                    result_code="",
                    message="",
                    retries=0,
                    plan_request=1,
                ),
            )

    def run(plan_from_tick, ticks=12):
        bus = LocalBus()
        feeder = Searching(plan_from_tick)
        pol = PolicyNode(policy="dvdp", policy_args={"ckpt": str(ckpt)})
        rts = [NodeRuntime(feeder, bus.transport()), NodeRuntime(pol, bus.transport())]
        for k in range(ticks):
            for rt in rts:
                rt.handle_tick(k, round(k * 0.04, 6), {}, k + 1)
        return feeder

    searching = run(plan_from_tick=100)
    seen = [e["visible"] for e in searching.events]
    assert not searching.plans
    assert seen[0] is False and seen[-1] is True and seen == sorted(seen)  # wall first, then the dock
    failures = [e["failure"] for e in searching.events if not e["visible"]]
    assert "dock_plates_not_seen" in failures and "dock_off_axis" in failures
    first_seen = searching.events[seen.index(True)]
    assert first_seen["failure"] is None
    planned = run(plan_from_tick=9)
    assert len(planned.plans) == 1 and msgs.stamp_s(planned.plans[0].header) >= 0.24


def test_a_new_request_plans_from_a_frame_taken_after_it(tmp_path):
    """The newest frame when a request arrives may be from before it (in a multi-episode run: the
    previous episode's scene, still within the input's staleness): the plan waits for a new one."""
    ckpt, _ = _tiny_checkpoint(tmp_path / "model.safetensors")
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    depth = rng.integers(500, 3000, (48, 64), dtype=np.uint16)
    K = np.array([[40.0, 0, 31.5], [0, 40.0, 23.5], [0, 0, 1]])

    class LateCamera(_Feeder):  # a frame at tick 0, the request at tick 1, the next frame at tick 5
        def step(self, io):
            self.plans += io.take("dock/plan")
            if io.tick in (0, 5):
                io.publish("camera/color/image_raw", msgs.image_from_array(self.rgb, io.now, "cam"))
                io.publish("camera/color/camera_info", msgs.camera_info(io.now, "cam", 64, 48, self.K))
                io.publish(
                    "camera/aligned_depth_to_color/image_raw",
                    msgs.image_from_array(self.depth, io.now, "cam"),
                )
            if io.tick == 1:
                io.publish(
                    "dock/start", msgs.make(msgs.DOCK_COMMAND, header=io.now, command="start", request_id=1)
                )

    bus = LocalBus()
    feeder = LateCamera(rgb, depth, K)
    pol = PolicyNode(policy="dvdp", policy_args={"ckpt": str(ckpt), "replan_period_s": 0})
    rts = [NodeRuntime(feeder, bus.transport()), NodeRuntime(pol, bus.transport())]
    for k in range(10):
        for rt in rts:
            rt.handle_tick(k, round(k * 0.04, 6), {}, k + 1)
    assert len(feeder.plans) == 1
    assert msgs.stamp_s(feeder.plans[0].header) == pytest.approx(0.2)  # the tick-5 frame, not tick 0's


def test_a_staged_plan_is_re_planned_only_from_its_staging_pose_facing_the_dock():
    """On the way to the staging pose the camera faces anywhere: no re-plan until the robot stands
    within 0.3 m of it, turned onto the dock axis within 20 deg (policies.planners)."""
    from types import SimpleNamespace

    from policies.learned import LearnedPolicyConfig
    from policies.planners import LearnedPlanner

    planner = object.__new__(LearnedPlanner)  # the rule only, without a network
    node = SimpleNamespace(_last_replan=-10.0, odom_history=[])
    planner.node, planner.config = node, LearnedPolicyConfig(replan_period_s=1.0)
    planner._plan_end_odom = (4.0, 0.0)  # the predicted docked pose; staging pose 1.8 m before it
    status = SimpleNamespace(phase="approach")

    def due(pose, staging):
        planner._staging_odom = staging
        node.odom_history = [(0.0, pose)]
        return planner._receding_due(SimpleNamespace(now=0.0), status)

    staging = (2.2, 0.0, 0.0)
    assert due((0.5, 1.0, -1.0), None)  # not staged: the ordinary rule (3.6 m from the end)
    assert not due((0.5, 1.0, -1.0), staging)  # on the way, facing away
    assert not due((2.2, 0.0, math.radians(90.0)), staging)  # there, not yet turned
    assert due((2.1, 0.1, math.radians(10.0)), staging)  # there, facing the dock
    assert not due((3.0, 0.0, 0.0), None)  # 1.0 m from the end: inside replan_min_remaining_m
