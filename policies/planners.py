"""What :class:`policies.nodes.PolicyNode` runs for each registered policy.

A planner gets the node (its odometry history, camera frames, plan and event outputs) and the
policy's config, and is stepped while a docking request runs. Each policy names its planner in
its registration (:mod:`policies.registry`); the node builds it by that name, so the node itself
has no branch on a policy's name. A planner's heavy imports (OpenCV's tag detector, torch) happen
in its constructor, when a node for that policy is built.
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from bridge import messages as msgs
from bridge.geometry import se2_compose, se2_relative, wrap_angle_exact
from bridge.node import NodeIO

if TYPE_CHECKING:
    from policies.nodes import PolicyNode

log = logging.getLogger(__name__)


class Planner:
    """One policy's planning inside the policy node.

    ``step`` runs on every node step of a docking request that is neither finished nor
    cancelled; ``wanted`` is ``(request_id, plan_request)``, and a planner that published the
    plan for it sets ``node.planned_for_request = wanted``.
    """

    def __init__(self, node: PolicyNode, config: Any) -> None:
        self.node = node
        self.config = config

    def reset(self) -> None:
        """A new docking request starts."""

    def step(self, io: NodeIO, status: Any, wanted: tuple[int, int]) -> None:
        raise NotImplementedError

    def live_skip(self, io: NodeIO) -> str | None:
        """Why the live node would not plan from the newest frame (None: it would). A recording's
        plan check (``cosim check-plans``) scores the frames it would use apart from the others."""
        return None

    def live_min_remaining_m(self) -> float:
        """No re-plan once the current plan ends closer than this (0: no such limit)."""
        return 0.0


class ExpertPlanner(Planner):
    """VPG on the privileged dock pose (``oracle/dock_pose``), re-planned from the true pose."""

    def step(self, io: NodeIO, status: Any, wanted: tuple[int, int]) -> None:
        node = self.node
        if node.planned_for_request != wanted:
            if self._plan(io):
                node.planned_for_request = wanted
                node._last_replan = io.now
        elif (
            status is not None
            and status.phase in ("approach", "final_alignment")
            and io.now - node._last_replan >= node.replan_period_s - 1e-9
        ):
            # The privileged expert closes the loop on the true pose: it re-plans from where the
            # robot really is, so wheel/EKF drift does not decide whether it docks.
            node._last_replan = io.now
            self._plan(io, replan=True)

    def _plan(self, io: NodeIO, replan: bool = False) -> bool:
        from policies.expert.vpg import plan_vpg
        from policies.nodes import ORACLE_TOPIC, replan_from

        item = io.latest_with_time(ORACLE_TOPIC)
        if item is None:
            return False
        msg, stamp = item
        dock = (msg.pose.position.x, msg.pose.position.y, msgs.yaw_from_quat(msg.pose.orientation))
        params = self.config.vpg_params()
        if replan:
            plan = replan_from(dock, self.config.contact_offset_m, params)
            if plan is None:
                return False
            xy, yaw = plan
        else:
            xy, yaw = plan_vpg((0.0, 0.0, 0.0), dock, self.config.contact_offset_m, params)
        self.node.publish_plan(io, stamp, xy, yaw)
        return True


class MarkerPlanner(Planner):
    """The AprilTag baseline: every new colour frame through :class:`policies.marker.MarkerPolicy`."""

    def __init__(self, node: PolicyNode, config: Any) -> None:
        from policies.marker import MarkerConfig, MarkerPolicy

        super().__init__(node, config)
        self.marker = MarkerPolicy(config if isinstance(config, MarkerConfig) else MarkerConfig())
        self._stamp: float | None = None
        self._event: dict[str, Any] | None = None

    def reset(self) -> None:
        self.marker.reset()
        self._stamp = self._event = None

    def step(self, io: NodeIO, status: Any, wanted: tuple[int, int]) -> None:
        from policies.nodes import _pose_at

        node = self.node
        frames = node.camera_frames(io)
        if frames is None:
            return
        color, info, depth = frames
        stamp = msgs.stamp_s(color.header)
        if stamp == self._stamp:
            # The node steps at 25 Hz, the camera sends 10 frames/s: fusing a frame again would
            # weigh it twice or three times in the filter (and run the detector again). The
            # controller still hears what that frame showed on every step.
            if self._event is not None:
                node.event(io, **self._event)
            return
        self._stamp = stamp
        odom = _pose_at(node.odom_history, stamp) or (0.0, 0.0, 0.0)
        K = np.asarray(info.k).reshape(3, 3)
        depth_m = None
        if depth is not None:
            depth_m = msgs.image_to_array(depth).astype(np.float32) / 1000.0
        result = self.marker.step(
            stamp, msgs.image_to_array(color), K, np.asarray(info.d), node.T_base_camera, odom, depth_m
        )
        force = node.planned_for_request != wanted and result.dock_pose_odom is not None
        if result.plan_xy is not None:
            node.publish_plan(io, stamp, result.plan_xy, result.plan_yaw)
            node.planned_for_request = wanted
        elif force:
            from policies.expert.vpg import VpgParams, plan_vpg

            cfg = self.marker.config
            dock_base = se2_relative(odom, result.dock_pose_odom)
            xy, yaw = plan_vpg(
                (0.0, 0.0, 0.0),
                dock_base,
                cfg.contact_offset_m,
                VpgParams(standoff_m=cfg.standoff_m, step_m=cfg.step_m, step_rad=cfg.step_rad),
            )
            node.publish_plan(io, stamp, xy, yaw)
            node.planned_for_request = wanted
        # visible: true (seen), false (the held dock pose puts the tag in view, yet not seen),
        # null (not expected in view: turning away on the plan, or no pose yet).
        seen = True if result.visible else (False if result.expected_in_view else None)
        self._event = {"visible": seen, "failure": result.failure}
        node.event(io, **self._event)


class LearnedPlanner(Planner):
    """A trained checkpoint on one RGB-D frame (receding horizon when ``replan_period_s > 0``)."""

    def __init__(self, node: PolicyNode, config: Any) -> None:
        from policies.checkpoint import load_checkpoint
        from policies.dock_sighting import DockSightingDetector, default_sighting_config
        from policies.dvdp import inference_copy

        super().__init__(node, config)
        model, self.model_cfg = load_checkpoint(config.checkpoint_path())
        # Folded BatchNorm + channels_last: same outputs, faster on CPU (never saved).
        self.model = inference_copy(model.eval())
        # No tag, no privileged pose: the dock's plates say when it is in view (acquire phase).
        self.sighting = DockSightingDetector(default_sighting_config())
        self._sighting_stamp: float | None = None
        self._sighting: Any = None  # DockSighting of the frame at _sighting_stamp
        self._plan_end_odom: tuple[float, float] | None = None  # where the newest plan ends (odom)
        # A staged plan's staging pose (odom x, y, heading): no re-plan before the robot stands
        # there facing the dock (on the way it faces anywhere, and a frame without the dock, or a
        # false sighting of it, is no plan).
        self._staging_odom: tuple[float, float, float] | None = None

    def reset(self) -> None:
        self._plan_end_odom = None
        self._staging_odom = None

    def step(self, io: NodeIO, status: Any, wanted: tuple[int, int]) -> None:
        node = self.node
        if status is not None and status.phase == "acquiring":
            # The controller turns the robot until the dock is in view; the network plans from
            # the frame that shows it (waiting_for_plan), not from a view of the wall.
            self._report_sighting(io)
        elif node.planned_for_request != wanted:
            if self._plan(io):
                node.planned_for_request = wanted
                node._last_replan = io.now
        elif self._receding_due(io, status) and self._frame_shows_dock(io):
            # Receding horizon: the network again on the newest frame (see policies.learned);
            # a frame without the dock is skipped, the next one is tried.
            node._last_replan = io.now
            self._plan(io)

    def live_skip(self, io: NodeIO) -> str | None:
        """A frame without the dock's plates, or with them off axis, is never planned from live
        (``replan_needs_dock_in_view``, ``plan_max_bearing_deg``)."""
        if not self.config.replan_needs_dock_in_view:
            return None
        seen = self._newest_sighting(io)
        if seen is None:
            return "no colour frame"
        if self._on_axis(seen):
            return None
        return "dock_off_axis" if seen.visible else "dock_plates_not_seen"

    def live_min_remaining_m(self) -> float:
        return float(self.config.replan_min_remaining_m) if self.config.replan_period_s > 0 else 0.0

    def _receding_due(self, io: NodeIO, status: Any) -> bool:
        cfg, node = self.config, self.node
        if cfg.replan_period_s <= 0 or status is None or status.phase != "approach":
            return False
        if io.now - node._last_replan < cfg.replan_period_s - 1e-9:
            return False
        if self._plan_end_odom is None or not node.odom_history:
            return False
        x, y, th = node.odom_history[-1][1]
        if self._staging_odom is not None and not _at_pose(
            (x, y, th), self._staging_odom, STAGED_REPLAN_DIST_M, STAGED_REPLAN_TURN_RAD
        ):
            return False
        ex, ey = self._plan_end_odom
        return math.hypot(ex - x, ey - y) > cfg.replan_min_remaining_m

    def _frame_shows_dock(self, io: NodeIO) -> bool:
        """May the newest frame be re-planned on? Only when the plates detector sees the dock in it
        (``replan_needs_dock_in_view``) within ``plan_max_bearing_deg`` of the robot's heading."""
        if not self.config.replan_needs_dock_in_view:
            return True
        seen = self._newest_sighting(io)
        return seen is not None and self._on_axis(seen)

    def _on_axis(self, seen: Any) -> bool:
        """The dock seen where the training frames show it: every start faces it within 30 deg;
        a frame taken while the robot turns across the approach, or with the dock at the image's
        edge, is outside what the network learned, and a path predicted from it is no plan."""
        if not seen.visible or seen.bearing_rad is None:
            return False
        return abs(math.degrees(seen.bearing_rad)) <= self.config.plan_max_bearing_deg

    def _newest_sighting(self, io: NodeIO) -> Any:
        """The plates detector on the newest colour frame (run once per frame), None without one."""
        node = self.node
        frames = node.camera_frames(io)
        if frames is None:
            return None
        color, info, depth = frames
        stamp = msgs.stamp_s(color.header)
        if stamp != self._sighting_stamp:
            depth_m = None if depth is None else msgs.image_to_array(depth).astype(np.float32) / 1000.0
            K = np.asarray(info.k, dtype=np.float64).reshape(3, 3)
            self._sighting_stamp = stamp
            self._sighting = self.sighting.detect(msgs.image_to_array(color), depth_m, K, node.T_base_camera)
        return self._sighting

    def _report_sighting(self, io: NodeIO) -> None:
        """``visible`` of the newest colour frame as a policy event: the dock's plates seen within
        ``plan_max_bearing_deg``, so the acquire turn goes on until the first plan's frame is one
        like the training frames (a dock first seen at the image's edge is not yet "in view")."""
        seen = self._newest_sighting(io)
        if seen is None:
            return
        on_axis = self._on_axis(seen)
        failure = None if on_axis else ("dock_off_axis" if seen.visible else "dock_plates_not_seen")
        self.node.event(io, visible=on_axis, failure=failure)

    def _plan(self, io: NodeIO) -> bool:
        import torch

        from policies.nodes import _pose_at

        node = self.node
        frames = node.camera_frames(io)
        if frames is None or frames[2] is None:
            return False
        color, info, depth = frames
        stamp = msgs.stamp_s(color.header)
        rgb = msgs.image_to_array(color)
        dep = msgs.image_to_array(depth)
        batch = {
            "rgb": torch.from_numpy(np.array(rgb))[None],  # a copy: the wire buffer is read-only
            "depth": torch.from_numpy(dep.astype(np.float32))[None],
            "depth_scale": torch.tensor([1000.0]),
            "K": torch.from_numpy(np.asarray(info.k, dtype=np.float32).reshape(3, 3))[None],
            "T_base_camera": torch.from_numpy(node.T_base_camera.astype(np.float32))[None],
        }
        with torch.inference_mode():
            if self.config.mirror_average:
                from policies.mirror import predict_mirror_averaged

                out = predict_mirror_averaged(self.model, batch)
            else:
                out = self.model.predict(batch)
        xy = out["xy"][0].numpy().astype(np.float64)
        cs = out["cs"][0].numpy().astype(np.float64)
        yaw = np.arctan2(cs[:, 1], cs[:, 0])
        # The network predicts the path from the start pose on; the plan starts at the robot.
        xy = np.concatenate([[[0.0, 0.0]], xy])
        yaw = np.concatenate([[0.0], yaw])
        if self.config.final_straight_m > 0:
            from policies.final_approach import straighten_final_approach

            xy, yaw = straighten_final_approach(xy, yaw, self.config.final_straight_m)
        staged = False
        if self.config.staging_distance_m > 0:
            from policies.final_approach import stage_off_axis_approach

            xy, yaw, staged = stage_off_axis_approach(
                xy, yaw, self.config.staging_distance_m, self.config.replan_min_remaining_m
            )
            if staged:
                log.info(
                    "dvdp: path turns within its last %.1f m: staged", self.config.replan_min_remaining_m
                )
        node.publish_plan(io, stamp, xy, yaw)
        origin = _pose_at(node.odom_history, stamp)
        self._staging_odom = None
        if origin is not None:  # the plan's end (and staging pose) in the odometry frame, for re-plans
            c, s = math.cos(origin[2]), math.sin(origin[2])
            ex, ey = xy[-1]
            self._plan_end_odom = (origin[0] + c * ex - s * ey, origin[1] + s * ex + c * ey)
            if staged:
                from policies.final_approach import staging_pose

                self._staging_odom = se2_compose(
                    origin, staging_pose(xy, yaw, self.config.staging_distance_m)
                )
        return True


#: A staged plan is re-planned once the robot is this near its staging pose and turned onto its
#: axis within this angle (LearnedPlanner._receding_due).
STAGED_REPLAN_DIST_M = 0.3
STAGED_REPLAN_TURN_RAD = math.radians(20.0)


def _at_pose(pose, target, dist_m: float, turn_rad: float) -> bool:
    dth = wrap_angle_exact(pose[2] - target[2])
    return math.hypot(pose[0] - target[0], pose[1] - target[1]) <= dist_m and abs(dth) <= turn_rad
