"""Compressed camera images as ROS image_transport writes them: depth comes back bit for bit, colour
close and in the right channel order, format strings and the compressedDepth header as upstream."""

from __future__ import annotations

import struct

import cv2
import numpy as np
import pytest

from bridge import messages as msgs
from bridge.image_transport import (
    COMPRESSED_IMAGE,
    DEPTH_TRANSPORT,
    JPEG_TRANSPORT,
    compress_image,
    decompress_image,
    split_transport_topic,
    transport_topic,
)
from bridge.record import McapRecorder, mcap_info, read_mcap


def colour_frame(rng: np.random.Generator, h: int = 120, w: int = 160) -> np.ndarray:
    """A smooth scene with a little sensor noise: red left, blue right (a channel swap shows)."""
    x = np.linspace(0.0, 1.0, w)[None, :, None]
    base = np.concatenate([(1 - x) * 220, np.full_like(x, 60.0), x * 220], axis=2) * np.ones((h, 1, 1))
    return np.clip(base + rng.normal(0, 3, base.shape), 0, 255).astype(np.uint8)


def depth_frame(rng: np.random.Generator, h: int = 120, w: int = 160) -> np.ndarray:
    """Noisy 16-bit depth in mm with holes (0) and values beyond 10 m, which upstream would zero."""
    depth = (1500 + 30 * np.arange(w)[None, :] + rng.normal(0, 8, (h, w))).astype(np.uint16)
    depth[rng.random((h, w)) < 0.05] = 0
    depth[:5, :5] = 65535
    return depth


COLOUR_FRAME = "camera_color_optical_frame"


def _cdr(array: np.ndarray, t_s: float = 12.5, frame_id: str = COLOUR_FRAME) -> bytes:
    return msgs.serialize(msgs.image_from_array(array, t_s, frame_id), msgs.IMAGE)


def test_depth_round_trip_is_bit_exact_with_the_compressed_depth_layout():
    raw = _cdr(depth_frame(np.random.default_rng(0)), frame_id="camera_depth_optical_frame")
    frame = compress_image(raw)
    assert frame is not None and frame.transport == DEPTH_TRANSPORT
    msg = msgs.deserialize(frame.cdr, COMPRESSED_IMAGE)
    assert msg.format == "16UC1; compressedDepth png"
    data = bytes(msg.data)
    # ConfigHeader: int32 format (INV_DEPTH = 0, as upstream writes for 16-bit depth), float32[2] unused
    assert struct.unpack("<iff", data[:12]) == (0, 0.0, 0.0)
    assert data[12:20] == b"\x89PNG\r\n\x1a\n"
    assert len(frame.cdr) < 0.8 * len(raw)
    # the same Image CDR a live subscriber got: header, encoding, step and every pixel
    assert decompress_image(frame.cdr, DEPTH_TRANSPORT) == raw


def test_colour_round_trip_is_close_keeps_channel_order_and_uses_upstream_format():
    pixels = colour_frame(np.random.default_rng(1))
    raw = _cdr(pixels)
    frame = compress_image(raw, jpeg_quality=90)
    assert frame is not None and frame.transport == JPEG_TRANSPORT
    msg = msgs.deserialize(frame.cdr, COMPRESSED_IMAGE)
    assert msg.format == "rgb8; jpeg compressed bgr8"
    assert bytes(msg.data[:2]) == b"\xff\xd8"  # a JPEG stream
    assert msgs.stamp_s(msg.header) == pytest.approx(12.5) and msg.header.frame_id == COLOUR_FRAME
    assert len(frame.cdr) < 0.25 * len(raw)
    back = msgs.deserialize(decompress_image(frame.cdr, JPEG_TRANSPORT), msgs.IMAGE)
    assert (back.encoding, back.height, back.width, back.step) == ("rgb8", 120, 160, 480)
    assert back.header.frame_id == COLOUR_FRAME and msgs.stamp_s(back.header) == pytest.approx(12.5)
    got = msgs.image_to_array(back)
    assert cv2.PSNR(pixels, got) > 30.0
    assert not np.array_equal(got, pixels)  # JPEG is lossy: the test would notice a raw pass-through
    # red stays on the left, blue on the right: a swapped RGB/BGR conversion fails this
    left, right = got[:, :20].reshape(-1, 3).mean(0), got[:, -20:].reshape(-1, 3).mean(0)
    assert left[0] > 150 > left[2] and right[2] > 150 > right[0]
    # a lower quality gives a smaller file
    assert len(compress_image(raw, jpeg_quality=30).cdr) < len(frame.cdr)


def test_mono_uses_upstream_format_and_other_encodings_stay_raw():
    mono = (np.arange(120 * 160) % 251).astype(np.uint8).reshape(120, 160)
    frame = compress_image(_cdr(mono))
    assert msgs.deserialize(frame.cdr, COMPRESSED_IMAGE).format == "mono8; jpeg compressed "
    back = msgs.image_to_array(msgs.deserialize(decompress_image(frame.cdr, JPEG_TRANSPORT), msgs.IMAGE))
    assert back.shape == mono.shape and cv2.PSNR(mono, back) > 30.0
    # 32-bit float depth would need upstream's lossy inverse-depth quantization: not compressed
    assert compress_image(_cdr(np.ones((4, 5), np.float32))) is None
    with pytest.raises(msgs.MessageError):
        compress_image(b"\x00\x01\x00\x00garbage")


def test_old_single_word_formats_and_bad_data_are_handled_like_upstream():
    bgr = colour_frame(np.random.default_rng(2))
    ok, jpeg = cv2.imencode(".jpg", bgr)
    old = msgs.make(COMPRESSED_IMAGE, header=1.0, format="jpeg", data=jpeg.reshape(-1))
    back = msgs.deserialize(
        decompress_image(msgs.serialize(old, COMPRESSED_IMAGE), JPEG_TRANSPORT), msgs.IMAGE
    )
    assert back.encoding == "bgr8" and cv2.PSNR(bgr, msgs.image_to_array(back)) > 30.0
    broken = msgs.make(
        COMPRESSED_IMAGE, header=1.0, format="16UC1; compressedDepth png", data=np.zeros(40, np.uint8)
    )
    with pytest.raises(msgs.MessageError, match="decode"):
        decompress_image(msgs.serialize(broken, COMPRESSED_IMAGE), DEPTH_TRANSPORT)
    wrong = msgs.make(COMPRESSED_IMAGE, header=1.0, format="rgb8; theora", data=jpeg.reshape(-1))
    with pytest.raises(msgs.MessageError, match="format"):
        decompress_image(msgs.serialize(wrong, COMPRESSED_IMAGE), JPEG_TRANSPORT)


def test_topic_names_follow_image_transport():
    assert (
        transport_topic("scout/camera/color/image_raw", JPEG_TRANSPORT)
        == "scout/camera/color/image_raw/compressed"
    )
    assert split_transport_topic("/scout/camera/aligned_depth_to_color/image_raw/compressedDepth") == (
        "/scout/camera/aligned_depth_to_color/image_raw",
        DEPTH_TRANSPORT,
    )
    assert split_transport_topic("/scout/camera/color/image_raw") is None


def test_compressed_images_record_with_a_valid_ros2msg_schema(tmp_path):
    frame = compress_image(_cdr(colour_frame(np.random.default_rng(3))))
    out = tmp_path / "c.mcap"
    with McapRecorder(out) as rec:
        rec.write(
            transport_topic("scout/camera/color/image_raw", frame.transport), COMPRESSED_IMAGE, frame.cdr, 5
        )
    info = mcap_info(out)
    schema = info["schemas"][COMPRESSED_IMAGE]
    assert schema["encoding"] == "ros2msg"
    assert "string format" in schema["data"] and "uint8[] data" in schema["data"]
    assert "MSG: std_msgs/Header" in schema["data"]
    assert info["channels"]["/scout/camera/color/image_raw/compressed"]["message_encoding"] == "cdr"
    (m,) = list(read_mcap(out))
    assert m.data == frame.cdr
