"""The recorder process's recording: images compressed by default (raw on request), every other
topic byte-exact, episodes rotated, and the writer thread keeps arrival order and drains on close."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest

from bridge import messages as msgs
from bridge.image_transport import COMPRESSED_IMAGE, DEPTH_TRANSPORT, decompress_image
from bridge.record import mcap_info, read_mcap
from runtime.recorder import EpisodeRecorder, SampleQueue

COLOUR = "scout/camera/color/image_raw"
DEPTH = "scout/camera/aligned_depth_to_color/image_raw"


def _begin(episode: int) -> bytes:
    ep = msgs.make(
        msgs.EPISODE_CONTROL, header=0.0, command="begin", episode=episode, seed=episode, config_json="{}"
    )
    return msgs.serialize(ep, msgs.EPISODE_CONTROL)


def _frames(rng: np.random.Generator) -> dict[str, bytes]:
    colour = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    depth = rng.integers(400, 6000, (48, 64)).astype(np.uint16)
    return {
        COLOUR: msgs.serialize(msgs.image_from_array(colour, 1.0, "cam"), msgs.IMAGE),
        DEPTH: msgs.serialize(msgs.image_from_array(depth, 1.0, "cam"), msgs.IMAGE),
        "scout/cmd_vel": msgs.serialize(msgs.twist(0.2, -0.1), msgs.TWIST),
    }


def _record(tmp_path, images: str) -> dict[str, bytes]:
    frames = _frames(np.random.default_rng(0))
    rec = EpisodeRecorder(tmp_path, "scout", images=images)
    rec.on_sample(COLOUR, frames[COLOUR], received_ns=10)  # before any episode: not recorded
    rec.on_sample("sim/episode", _begin(0), received_ns=20)
    for i, (key, payload) in enumerate(frames.items()):
        rec.on_sample(key, payload, received_ns=30 + i)
    rec.on_sample("sim/episode", _begin(1), received_ns=40)
    rec.on_sample("scout/cmd_vel", frames["scout/cmd_vel"], received_ns=50)
    rec.close()
    return frames


def test_images_are_recorded_compressed_by_default_and_everything_else_as_received(tmp_path):
    frames = _record(tmp_path, "compressed")
    ep0 = tmp_path / "episode_000.mcap"
    channels = mcap_info(ep0)["channels"]
    assert channels[f"/{COLOUR}/compressed"]["schema"] == COMPRESSED_IMAGE
    assert channels[f"/{DEPTH}/compressedDepth"]["schema"] == COMPRESSED_IMAGE
    assert f"/{COLOUR}" not in channels and f"/{DEPTH}" not in channels
    got = {m.topic: m for m in read_mcap(ep0)}
    assert [m.log_time_ns for m in read_mcap(ep0)] == [20, 30, 31, 32]
    assert got["/scout/cmd_vel"].data == frames["scout/cmd_vel"]
    # depth is lossless through the recording
    assert decompress_image(got[f"/{DEPTH}/compressedDepth"].data, DEPTH_TRANSPORT) == frames[DEPTH]
    assert len(got[f"/{COLOUR}/compressed"].data) < len(frames[COLOUR])
    # the next episode went into its own file
    assert [m.topic for m in read_mcap(tmp_path / "episode_001.mcap")] == ["/sim/episode", "/scout/cmd_vel"]


def test_raw_recording_keeps_images_as_received(tmp_path):
    frames = _record(tmp_path, "raw")
    got = {m.topic: m for m in read_mcap(tmp_path / "episode_000.mcap")}
    assert got[f"/{COLOUR}"].msgtype == msgs.IMAGE and got[f"/{COLOUR}"].data == frames[COLOUR]
    assert got[f"/{DEPTH}"].data == frames[DEPTH]
    assert not any(t.endswith(("/compressed", "/compressedDepth")) for t in got)
    with pytest.raises(ValueError, match="images"):
        EpisodeRecorder(tmp_path, images="jpeg")


def test_an_image_that_cannot_be_compressed_is_recorded_raw(tmp_path):
    rec = EpisodeRecorder(tmp_path, "scout")
    float_depth = msgs.serialize(msgs.image_from_array(np.ones((4, 5), np.float32), 1.0, "cam"), msgs.IMAGE)
    rec.on_sample("sim/episode", _begin(0), received_ns=1)
    rec.on_sample(DEPTH, float_depth, received_ns=2)
    rec.on_sample(COLOUR, b"\x00\x01\x00\x00broken", received_ns=3)
    rec.close()
    got = [(m.topic, m.data) for m in read_mcap(tmp_path / "episode_000.mcap")][1:]
    assert got == [(f"/{DEPTH}", float_depth), (f"/{COLOUR}", b"\x00\x01\x00\x00broken")]


def test_sample_queue_keeps_order_stamps_arrival_and_drains_on_close():
    seen: list[tuple[str, bytes, int]] = []
    release = threading.Event()

    def slow_writer(key: str, payload: bytes, received_ns: int) -> None:
        release.wait()  # the writer is busy: submits must not wait for it
        seen.append((key, payload, received_ns))

    samples = SampleQueue(slow_writer, max_pending=100)
    for i in range(50):
        samples.submit(f"k{i % 3}", bytes([i]))
    assert seen == []  # every submit returned while the writer was still blocked
    release.set()
    samples.close()
    assert [p for _, p, _ in seen] == [bytes([i]) for i in range(50)]
    stamps = [t for _, _, t in seen]
    assert stamps == sorted(stamps) and samples.max_backlog >= 49


def test_metadata_names_the_image_mode(tmp_path):
    _record(tmp_path, "compressed")
    from mcap.reader import make_reader

    with open(tmp_path / "episode_000.mcap", "rb") as fh:
        meta = {m.name: dict(m.metadata) for m in make_reader(fh).iter_metadata()}
    assert meta["recording"]["images"] == "compressed" and json.loads(meta["recording"]["jpeg_quality"]) == 90


def test_foxglove_layout_shows_topics_the_recorder_writes():
    from pathlib import Path

    from bridge.image_transport import transport_topic
    from runtime.recorder import topic_types

    layout = json.loads((Path(__file__).resolve().parents[1] / "docs" / "foxglove_layout.json").read_text())
    recorded = {"/" + k for k in topic_types("scout")}
    recorded |= {
        "/" + transport_topic(k, t)
        for k, ty in topic_types("scout").items()
        if ty == msgs.IMAGE
        for t in ("compressed", "compressedDepth")
    }
    shown = []
    for cfg in layout["configById"].values():
        mode = cfg.get("imageMode", {})
        shown += [mode[k] for k in ("imageTopic", "calibrationTopic") if k in mode]
        shown += list(cfg.get("topics", {}))
        shown += [p["value"].split(".")[0] for p in cfg.get("paths", [])]
        shown += [cfg["topicPath"].split(".")[0]] if "topicPath" in cfg else []
    assert len(shown) >= 8 and set(shown) <= recorded, set(shown) - recorded
    # the default recording is compressed: the image panels show the compressed topics
    assert {
        c["imageMode"]["imageTopic"] for p, c in layout["configById"].items() if p.startswith("Image!")
    } == {
        "/scout/camera/color/image_raw/compressed",
        "/scout/camera/aligned_depth_to_color/image_raw/compressedDepth",
    }

    def panels(node):
        return [node] if isinstance(node, str) else panels(node["first"]) + panels(node["second"])

    assert sorted(panels(layout["layout"])) == sorted(layout["configById"])  # every panel placed once
