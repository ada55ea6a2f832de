"""``cosim replay``: a recording comes back onto Zenoh byte-exact, in order, filtered, at its timing;
compressed camera images come back as the raw images of the live run (depth exact)."""

from __future__ import annotations

import logging
import re
import threading
import time

import cv2
import numpy as np
import pytest
import zenoh

from bridge import messages as msgs
from bridge.record import McapRecorder, read_mcap
from bridge.transport import zenoh_config
from runtime.replay import replay

SPEED = 4.0
# (topic, type, message, log time in s): irregular gaps so pacing errors show.
RECORDING = [
    ("/scout/cmd_vel", msgs.TWIST, msgs.twist(0.1, 0.0), 0.0),
    ("/scout/odom", msgs.ODOMETRY, msgs.odometry(0.2, 0.5, -0.2, 0.1, 0.3, 0.05, "odom", "base_link"), 0.2),
    ("/scout/cmd_vel", msgs.TWIST, msgs.twist(0.2, 0.1), 0.6),
    ("/sim/clock", msgs.CLOCK, msgs.clock(0.9), 0.9),
    ("/scout/cmd_vel", msgs.TWIST, msgs.twist(0.3, -0.4), 1.6),
    ("/scout/odom", msgs.ODOMETRY, msgs.odometry(1.7, 0.9, -0.1, 0.2, 0.3, 0.0, "odom", "base_link"), 2.0),
]
T0_NS = 1_700_000_000_000_000_000


@pytest.fixture
def recording(tmp_path):
    path = tmp_path / "rec.mcap"
    with McapRecorder(path) as rec:
        for topic, msgtype, msg, t in RECORDING:
            rec.write(topic, msgtype, msgs.serialize(msg, msgtype), log_time_ns=T0_NS + int(t * 1e9))
    return path


class Tap:
    """A client session that records (key, payload, arrival time) of everything it sees."""

    def __init__(self, endpoint: str):
        self.session = zenoh.open(zenoh_config(mode="client", connect=[endpoint]))
        self.got: list[tuple[str, bytes, float]] = []
        self.probe = threading.Event()
        self.lock = threading.Lock()
        self.sub = self.session.declare_subscriber("**", self._on)

    def _on(self, sample) -> None:
        key = str(sample.key_expr)
        if key.startswith("_probe"):
            self.probe.set()
            return
        with self.lock:
            self.got.append((key, sample.payload.to_bytes(), time.monotonic()))

    def wait_routed(self, publisher_session, timeout_s: float = 10.0) -> None:
        """Until a put from ``publisher_session`` reaches us: our subscription is known to the router."""
        deadline = time.monotonic() + timeout_s
        while not self.probe.is_set():
            assert time.monotonic() < deadline, "subscriber never became reachable"
            publisher_session.put("_probe/x", b"")
            self.probe.wait(0.05)

    def wait_count(self, n: int, timeout_s: float = 10.0) -> list[tuple[str, bytes, float]]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                if len(self.got) >= n:
                    return list(self.got)
            time.sleep(0.01)
        with self.lock:
            return list(self.got)

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def expected(topics: set[str] | None = None, prefix: str = "") -> list[tuple[str, bytes, float]]:
    out = []
    for topic, msgtype, msg, t in RECORDING:
        if topics is None or topic in topics:
            key = topic.lstrip("/")
            out.append((f"{prefix}/{key}" if prefix else key, msgs.serialize(msg, msgtype), t))
    return out


def test_replay_is_byte_exact_in_order_and_paced(recording, zenoh_router):
    endpoint, rsession = zenoh_router
    tap = Tap(endpoint)
    try:
        tap.wait_routed(rsession)
        n = replay(recording, connect=[endpoint], speed=SPEED)
        got = tap.wait_count(len(RECORDING))
    finally:
        tap.close()
    want = expected()
    assert n == len(RECORDING)
    assert [(k, p) for k, p, _ in got] == [(k, p) for k, p, _ in want]
    # Arrival gaps follow the recorded log_time gaps divided by the speed (0.6 s in all).
    arrived = [t - got[0][2] for _, _, t in got]
    planned = [t / SPEED for _, _, t in want]
    # Pacing is against one start time, so a message delayed by a busy CPU is never early and
    # the ones after it catch up: never before the plan, at most 0.1 s behind it, and the whole
    # replay ends on time (an unpaced replay would deliver everything at once).
    for a, p in zip(arrived, planned, strict=True):
        assert p - 0.02 <= a <= p + 0.1, (arrived, planned)
    assert arrived[-1] == pytest.approx(planned[-1], abs=0.05), (arrived, planned)


def test_replay_key_filter_accepts_ros_names_and_keys_and_applies_prefix(recording, zenoh_router):
    endpoint, rsession = zenoh_router
    tap = Tap(endpoint)
    try:
        tap.wait_routed(rsession)
        n = replay(
            recording, keys=["/scout/cmd_vel", "sim/clock"], connect=[endpoint], speed=20.0, prefix="run7"
        )
        got = tap.wait_count(n)
    finally:
        tap.close()
    want = expected({"/scout/cmd_vel", "/sim/clock"}, prefix="run7")
    assert n == len(want) == 4
    assert [(k, p) for k, p, _ in got] == [(k, p) for k, p, _ in want]


@pytest.mark.process
def test_replay_opens_own_router_and_logs_its_endpoint(recording, caplog):
    found = threading.Event()
    endpoint: list[str] = []

    class Catch(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            m = re.search(r"router listening on (tcp/127\.0\.0\.1:\d+)", record.getMessage())
            if m:
                endpoint.append(m.group(1))
                found.set()

    handler = Catch()
    logging.getLogger("runtime.replay").addHandler(handler)
    logging.getLogger("runtime.replay").setLevel(logging.INFO)
    result: list[int] = []
    worker = threading.Thread(
        target=lambda: result.append(replay(recording, keys=["/scout/odom"], speed=20.0, wait_s=4.0))
    )
    worker.start()
    try:
        assert found.wait(10.0), "replay never logged its router endpoint"
        tap = Tap(endpoint[0])
        got = tap.wait_count(2)
        tap.close()
    finally:
        worker.join(30.0)
        logging.getLogger("runtime.replay").removeHandler(handler)
    assert result == [2]
    assert [(k, p) for k, p, _ in got] == [(k, p) for k, p, _ in expected({"/scout/odom"})]


def test_replay_rejects_missing_file_and_bad_speed(recording, tmp_path):
    with pytest.raises(FileNotFoundError, match="no such recording"):
        replay(tmp_path / "nope.mcap", connect=["tcp/127.0.0.1:1"])
    with pytest.raises(ValueError, match="speed must be > 0"):
        replay(recording, connect=["tcp/127.0.0.1:1"], speed=0.0)


def _camera_recording(path, images: str) -> dict[str, bytes]:
    """An episode of camera frames recorded the recorder's way; returns the live (raw) frames by key."""
    from runtime.recorder import EpisodeRecorder

    rng = np.random.default_rng(5)
    x = np.linspace(0, 1, 64)[None, :, None]
    colour = np.clip(
        np.concatenate([(1 - x) * 220, np.full_like(x, 60.0), x * 220], 2) * np.ones((48, 1, 1))
        + rng.normal(0, 3, (48, 64, 3)),
        0,
        255,
    ).astype(np.uint8)
    depth = (1500 + 20 * np.arange(64)[None, :] + rng.normal(0, 8, (48, 64))).astype(np.uint16)
    live = {
        "scout/camera/color/image_raw": msgs.serialize(msgs.image_from_array(colour, 2.0, "cam"), msgs.IMAGE),
        "scout/camera/aligned_depth_to_color/image_raw": msgs.serialize(
            msgs.image_from_array(depth, 2.0, "cam"), msgs.IMAGE
        ),
        "scout/cmd_vel": msgs.serialize(msgs.twist(0.1, 0.0), msgs.TWIST),
    }
    rec = EpisodeRecorder(path, "scout", images=images)
    begin = msgs.make(msgs.EPISODE_CONTROL, header=0.0, command="begin", episode=0, seed=0, config_json="{}")
    rec.on_sample("sim/episode", msgs.serialize(begin, msgs.EPISODE_CONTROL), received_ns=T0_NS)
    for i, (key, payload) in enumerate(live.items()):
        rec.on_sample(key, payload, received_ns=T0_NS + (i + 1) * 10_000_000)
    rec.close()
    return live


@pytest.mark.parametrize("images", ["compressed", "raw"])
def test_replay_publishes_raw_images_on_the_live_topics_from_either_recording(tmp_path, zenoh_router, images):
    endpoint, rsession = zenoh_router
    live = _camera_recording(tmp_path, images)
    tap = Tap(endpoint)
    try:
        tap.wait_routed(rsession)
        keys = [
            "/scout/camera/color/image_raw",
            "scout/camera/aligned_depth_to_color/image_raw",
            "/scout/cmd_vel",
        ]
        n = replay(tmp_path / "episode_000.mcap", keys=keys, connect=[endpoint], speed=20.0)
        got = {k: p for k, p, _ in tap.wait_count(3)}
    finally:
        tap.close()
    assert n == 3 and set(got) == set(live)  # the original topics, never .../compressed
    depth_key = "scout/camera/aligned_depth_to_color/image_raw"
    assert got[depth_key] == live[depth_key]  # depth: bit for bit, also through compression
    assert got["scout/cmd_vel"] == live["scout/cmd_vel"]
    colour_key = "scout/camera/color/image_raw"
    back = msgs.deserialize(got[colour_key], msgs.IMAGE)
    sent = msgs.deserialize(live[colour_key], msgs.IMAGE)
    assert (back.encoding, back.width, back.height, back.header.frame_id) == ("rgb8", 64, 48, "cam")
    assert msgs.stamp_s(back.header) == msgs.stamp_s(sent.header)
    a, b = msgs.image_to_array(sent), msgs.image_to_array(back)
    if images == "raw":
        assert got[colour_key] == live[colour_key]
    else:
        assert cv2.PSNR(a, b) > 30.0  # JPEG: close, not exact


def test_replay_as_recorded_publishes_the_compressed_topics(tmp_path, zenoh_router):
    endpoint, rsession = zenoh_router
    _camera_recording(tmp_path, "compressed")
    recorded = {m.topic.lstrip("/"): m.data for m in read_mcap(tmp_path / "episode_000.mcap")}
    tap = Tap(endpoint)
    try:
        tap.wait_routed(rsession)
        n = replay(tmp_path / "episode_000.mcap", connect=[endpoint], speed=20.0, as_recorded=True)
        got = {k: p for k, p, _ in tap.wait_count(n)}
    finally:
        tap.close()
    assert got == recorded and "scout/camera/color/image_raw/compressed" in got


@pytest.mark.parametrize("images", ["compressed", "raw"])
def test_first_image_is_the_episode_start_frame_from_either_recording(tmp_path, images):
    from runtime.replay import first_image

    live = _camera_recording(tmp_path, images)
    frame = first_image(tmp_path / "episode_000.mcap", "/scout/camera/color/image_raw")
    sent = msgs.image_to_array(msgs.deserialize(live["scout/camera/color/image_raw"], msgs.IMAGE))
    assert frame.shape == sent.shape and cv2.PSNR(sent, frame) > 30.0
    assert first_image(tmp_path / "episode_000.mcap", "/scout/other/image_raw") is None


def test_retime_rebases_stamps_to_now_and_paces_by_them(tmp_path, zenoh_router):
    """A lockstep recording: log times 10x the stamps (a run at a tenth of realtime). Retimed, the
    stamps start at the host's clock and the messages go out at their stamps' pace, not the log's."""
    endpoint, rsession = zenoh_router
    path = tmp_path / "lockstep.mcap"
    stamps = [0.0, 0.1, 0.25, 0.4, 0.6]
    with McapRecorder(path) as rec:
        for i, s in enumerate(stamps):
            odom = msgs.odometry(s, 0.1 * i, 0.0, 0.0, 0.0, 0.0, "odom", "base_link")
            rec.write("/scout/odom", msgs.ODOMETRY, msgs.serialize(odom), log_time_ns=T0_NS + int(s * 10e9))
        rec.write(
            "/scout/cmd_vel", msgs.TWIST, msgs.serialize(msgs.twist(0.1, 0.0)), log_time_ns=T0_NS + int(7e9)
        )
    tap = Tap(endpoint)
    try:
        tap.wait_routed(rsession)
        wall0 = time.time()
        n = replay(path, connect=[endpoint], retime=True)
        got = tap.wait_count(n)
    finally:
        tap.close()
    assert n == len(stamps) + 1 and [k for k, _, _ in got] == ["scout/odom"] * len(stamps) + ["scout/cmd_vel"]
    new = [msgs.stamp_s(msgs.decode(p, msgs.ODOMETRY).header) for _, p, _ in got[:-1]]
    assert wall0 <= new[0] <= wall0 + 2.0  # "now" when the replay began
    assert [b - new[0] for b in new] == pytest.approx(stamps, abs=1e-6)  # one offset for all
    # Never early; late by a busy CPU at most 0.5 s, where pacing by the log would be 10x the stamps.
    arrived = [t - got[0][2] for _, _, t in got]
    for a, s in zip(arrived, stamps, strict=False):
        assert s - 0.02 <= a <= s + 0.5, (arrived, stamps)
    assert arrived[-1] < 2.0  # the unstamped message follows the one before it, not its log time (7 s)
