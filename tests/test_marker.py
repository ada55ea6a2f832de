"""AprilTag baseline: pose from a rendered frame (homography warp of a real 36h11 tag image)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from policies.marker import (
    TAG_SIZE_M,
    MarkerConfig,
    MarkerPolicy,
    PoseFilter,
    T_dock_tag,
    TagDetector,
)

W, H = 640, 480
K = np.array([[385.0, 0, 320.0], [0, 385.0, 240.0], [0, 0, 1]])
# Camera 0.2 m ahead of base_link, 0.3 m up, looking along base x (optical z forward, x right, y down).
T_BASE_CAM = np.eye(4)
T_BASE_CAM[:3, :3] = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=np.float64)
T_BASE_CAM[:3, 3] = [0.2, 0.0, 0.3]


def _pose3(x: float, y: float, yaw: float) -> np.ndarray:
    T = np.eye(4)
    T[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    T[:2, 3] = [x, y]
    return T


def render_tag(dock_base: tuple[float, float, float], rng: np.random.Generator, ss: int = 4) -> np.ndarray:
    """Render the dock's tag (id 0, quiet zone of 2 modules) into the camera, supersampled ss x."""
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    tag_px = 800
    tex = cv2.aruco.generateImageMarker(dictionary, 0, tag_px, borderBits=1)
    pad = tag_px // 4
    tex = cv2.copyMakeBorder(tex, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
    c = tex.shape[0] / 2
    s = TAG_SIZE_M / tag_px  # metres per texture pixel
    A = np.array([[s, 0, -c * s], [0, -s, c * s], [0, 0, 1]])  # texture px -> tag-plane (X, Y, 1)
    T_cam_tag = np.linalg.inv(T_BASE_CAM) @ _pose3(*dock_base) @ T_dock_tag()
    Ks = K.copy()
    Ks[:2] *= ss
    Ks[0, 2] = K[0, 2] * ss + (ss - 1) / 2
    Ks[1, 2] = K[1, 2] * ss + (ss - 1) / 2
    Hm = Ks @ np.column_stack([T_cam_tag[:3, 0], T_cam_tag[:3, 1], T_cam_tag[:3, 3]]) @ A
    big = cv2.warpPerspective(tex, Hm, (W * ss, H * ss), flags=cv2.INTER_LINEAR, borderValue=150)
    img = cv2.resize(big, (W, H), interpolation=cv2.INTER_AREA).astype(np.float64)
    img = np.clip(img + rng.normal(0, 2.0, img.shape), 0, 255).astype(np.uint8)
    return np.repeat(img[:, :, None], 3, axis=2)


def render_depth(dock_base: tuple[float, float, float]) -> np.ndarray:
    """Ideal aligned depth (metres, optical z) of the tag's plane, everywhere in the image."""
    T = np.linalg.inv(T_BASE_CAM) @ _pose3(*dock_base) @ T_dock_tag()
    n, p0 = T[:3, 2], T[:3, 3]
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((H, W))], -1)
    return (n @ p0) / (rays @ n)


def _dock_from_detection(det) -> tuple[float, float, float]:
    from policies.marker import dock_pose_in_base

    return dock_pose_in_base(T_BASE_CAM, det.T_camera_tag)


def test_pose_head_on_at_1_5m_within_2cm_2deg() -> None:
    rng = np.random.default_rng(3)
    truth = (0.2 + 1.5, 0.0, math.pi)  # dock mouth 1.5 m ahead of the camera, facing it
    det, fail = TagDetector(MarkerConfig(use_depth=False)).detect(render_tag(truth, rng), K)
    assert fail is None and det is not None
    x, y, yaw = _dock_from_detection(det)
    assert math.hypot(x - truth[0], y - truth[1]) < 0.02
    assert abs(math.remainder(yaw - truth[2], 2 * math.pi)) < math.radians(2.0)


def test_depth_refinement_fixes_range() -> None:
    rng = np.random.default_rng(4)
    truth = (0.2 + 1.5, 0.1, math.pi - 0.2)
    rgb = render_tag(truth, rng)
    T_cam_tag = np.linalg.inv(T_BASE_CAM) @ _pose3(*truth) @ T_dock_tag()
    depth = np.full((H, W), T_cam_tag[2, 3])  # ideal depth of the (nearly fronto-parallel) plane
    det, _ = TagDetector(MarkerConfig(use_depth=True)).detect(rgb, K, None, depth)
    assert det is not None and det.depth_refined
    assert abs(det.T_camera_tag[2, 3] - T_cam_tag[2, 3]) < 0.01
    # A wildly different depth (occluder) is refused, PnP kept.
    det2, _ = TagDetector(MarkerConfig(use_depth=True)).detect(rgb, K, None, np.full((H, W), 0.3))
    assert det2 is not None and not det2.depth_refined


@pytest.mark.parametrize(
    ("dock", "reason"),
    [
        ((1.7, 0.0, 0.0), "not_visible"),  # dock faces away: tag on the far side
        ((1.7, 3.0, math.pi), "not_visible"),  # out of the field of view
        ((1.2, 0.0, math.pi - math.radians(64)), "too_foreshortened"),
        ((1.2, 0.0, math.pi - math.radians(75)), "not_visible"),
    ],
)
def test_fails_honestly(dock, reason) -> None:
    rng = np.random.default_rng(5)
    det, fail = TagDetector().detect(render_tag(dock, rng), K)
    assert det is None
    assert fail is not None and fail.value == reason


def test_policy_plans_from_estimate_and_freezes_near_dock() -> None:
    rng = np.random.default_rng(6)
    truth = (1.9, 0.15, math.pi - 0.1)
    pol = MarkerPolicy(MarkerConfig(use_depth=True, contact_offset_m=0.35))
    depth = render_depth(truth)
    # no plan from a filter that has fused fewer than min_frames_to_plan (3) frames
    for k in range(2):
        early = pol.step(0.1 * k - 0.2, render_tag(truth, rng), K, None, T_BASE_CAM, (0.0, 0.0, 0.0), depth)
        assert early.visible and early.plan_xy is None
    step = pol.step(0.0, render_tag(truth, rng), K, None, T_BASE_CAM, (0.0, 0.0, 0.0), depth)
    assert step.visible and step.plan_xy is not None
    # Plan ends at the docked pose of the estimate: 0.35 m in front of the mouth, facing it.
    gx = truth[0] + 0.35 * math.cos(truth[2])
    gy = truth[1] + 0.35 * math.sin(truth[2])
    assert math.hypot(step.plan_xy[-1, 0] - gx, step.plan_xy[-1, 1] - gy) < 0.03
    # Same view again: estimate unchanged -> no re-plan.
    step2 = pol.step(0.1, render_tag(truth, rng), K, None, T_BASE_CAM, (0.0, 0.0, 0.0), depth)
    assert step2.plan_xy is None
    # Lost from view: the filtered estimate in odom survives, and the failure reason is given.
    blank = np.full((H, W, 3), 150, np.uint8)
    step3 = pol.step(0.2, blank, K, None, T_BASE_CAM, (0.0, 0.0, 0.0))
    assert not step3.visible and step3.failure == "not_visible" and step3.dock_pose_odom is not None


def test_depth_plane_resolves_ippe_ambiguity() -> None:
    """Seen 11 deg off-normal, the two IPPE solutions differ by ~22 deg in yaw; RGB alone picks the
    wrong one on this frame with OpenCV 5.1 (~22 deg off); the depth plane picks the right one."""
    rng = np.random.default_rng(3)
    truth = (1.9, 0.15, math.pi - 0.1)
    rgb = render_tag(truth, rng)
    det, _ = TagDetector(MarkerConfig(use_depth=True)).detect(rgb, K, None, render_depth(truth))
    _, _, yaw = _dock_from_detection(det)
    assert abs(math.remainder(yaw - truth[2], 2 * math.pi)) < math.radians(2.0)


def test_pose_filter_exponential_and_slerp() -> None:
    f = PoseFilter(coef=0.5, timeout_s=1.0)
    assert f.update(0.0, (0.0, 0.0, 0.0)) == (0.0, 0.0, 0.0)
    x, y, yaw = f.update(0.1, (1.0, 2.0, 1.0))
    assert (x, y) == pytest.approx((0.5, 1.0))
    assert yaw == pytest.approx(0.5)
    # Across +-pi the slerp takes the short way.
    g = PoseFilter(coef=0.5, timeout_s=1.0)
    g.update(0.0, (0.0, 0.0, math.pi - 0.1))
    assert abs(abs(g.update(0.1, (0, 0, -math.pi + 0.1))[2]) - math.pi) < 1e-6
    # After a timeout the filter restarts on the new measurement.
    assert g.update(5.0, (3.0, 3.0, 0.2)) == pytest.approx((3.0, 3.0, 0.2))


def test_missing_tag_counts_as_lost_only_where_the_held_pose_puts_it_in_view() -> None:
    """After one detection the dock pose is held in odom. A blank frame while the robot still faces
    the dock is a lost tag (expected_in_view); the same blank frame after the robot turned 90 deg
    away (the first VPG turn from a wide start) is not, nor is one after it drove past the dock."""
    rng = np.random.default_rng(8)
    truth = (1.8, 0.1, math.pi)
    pol = MarkerPolicy(MarkerConfig(use_depth=False))
    seen = pol.step(0.0, render_tag(truth, rng), K, None, T_BASE_CAM, (0.0, 0.0, 0.0))
    assert seen.visible and seen.expected_in_view
    blank = np.full((H, W, 3), 150, np.uint8)
    facing = pol.step(0.1, blank, K, None, T_BASE_CAM, (0.0, 0.0, 0.0))
    assert not facing.visible and facing.expected_in_view
    turned = pol.step(0.2, blank, K, None, T_BASE_CAM, (0.0, 0.0, math.pi / 2))
    assert not turned.visible and not turned.expected_in_view
    past = pol.step(0.3, blank, K, None, T_BASE_CAM, (2.5, 0.1, 0.0))  # dock behind the camera
    assert not past.visible and not past.expected_in_view
    # Tag ~30 px from the image edge (inside view_margin): not "should be seen" either.
    edge = pol.step(0.4, blank, K, None, T_BASE_CAM, (0.0, 0.0, math.radians(-30.0)))
    assert not edge.expected_in_view
