"""Compressed camera images as ROS image_transport writes them, for recordings a user can keep.

A raw 640x480 RGB-D pair is 1.5 MB; at 15 Hz an episode's MCAP is mostly camera bytes. ROS
records cameras through image_transport's plugins instead, and so does the recorder:

* colour (``rgb8``, ``bgr8``, ``mono8``) -> ``sensor_msgs/CompressedImage`` on
  ``<image topic>/compressed``, JPEG, ``format`` as compressed_image_transport writes it
  (``"rgb8; jpeg compressed bgr8"``: raw encoding; codec; the pixel order inside the JPEG). Lossy.
* depth (``16UC1``, ``mono16``) -> ``sensor_msgs/CompressedImage`` on ``<image topic>/compressedDepth``,
  compressed_depth_image_transport's layout: a 12-byte ``ConfigHeader`` (int32 ``format``, 0 =
  ``INV_DEPTH``, which upstream also writes for 16-bit depth; two float32 ``depthParam``, unused
  for 16-bit depth: 0) followed by a PNG of the 16-bit image, ``format "16UC1; compressedDepth png"``.
  Lossless: unlike the upstream publisher we do not zero pixels beyond a ``depth_max``, so the
  decoded image is the recorded one bit for bit.

Any other encoding (``32FC1`` depth would need upstream's quantized inverse-depth coding, which
is lossy) is not compressed: :func:`compress_image` returns None and the caller keeps it raw.

This module must not import ``cosim`` or ``mujoco`` (sim-to-real seam): it serves recordings of
the real robot just as well.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import cv2
import numpy as np

from bridge import messages as msgs

COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
#: Transport names, the last part of the topic (image_transport's convention).
JPEG_TRANSPORT = "compressed"
DEPTH_TRANSPORT = "compressedDepth"
TRANSPORTS = (JPEG_TRANSPORT, DEPTH_TRANSPORT)

DEFAULT_JPEG_QUALITY = 90  # compressed_image_transport's default jpeg_quality is 95; see docs/transport.md
#: zlib settings of the depth PNG. Simulated D455 depth carries per-pixel noise, so zlib's string
#: matching finds little: Huffman coding alone after PNG's "sub" filter (each pixel minus its left
#: neighbour) gives the size of every heavier setting within 4 % at a fraction of the time (living-room
#: frames, 640x480: 259 KB in 8 ms a frame, against 258 KB / 15 ms with adaptive filters, 248 KB /
#: 390 ms at upstream's level 9). The decoder needs no setting: every PNG reader undoes any filter.
DEFAULT_PNG_LEVEL = 1
_PNG_STRATEGY = cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY
_PNG_FILTER = cv2.IMWRITE_PNG_FILTER_SUB

_COLOUR_ENCODINGS = {"rgb8": cv2.COLOR_RGB2BGR, "bgr8": None, "mono8": None}
_DEPTH_ENCODINGS = ("16UC1", "mono16")
_DEPTH_HEADER = struct.Struct("<iff")  # compressed_depth_image_transport::ConfigHeader
_INV_DEPTH = 0


@dataclass(frozen=True)
class CompressedFrame:
    """One compressed image: the transport it belongs to and its CompressedImage CDR bytes."""

    transport: str
    cdr: bytes


def transport_topic(topic: str, transport: str) -> str:
    """``scout/camera/color/image_raw`` + ``compressed`` -> ``scout/camera/color/image_raw/compressed``."""
    return f"{topic.rstrip('/')}/{transport}"


def split_transport_topic(topic: str) -> tuple[str, str] | None:
    """``.../image_raw/compressedDepth`` -> (``.../image_raw``, ``compressedDepth``); None otherwise."""
    base, _, last = topic.rpartition("/")
    if base and last in TRANSPORTS:
        return base, last
    return None


def jpeg_format(encoding: str) -> str:
    """compressed_image_transport's ``format`` for a JPEG of an image in ``encoding``."""
    # Colour images name the JPEG's own pixel order (bgr8 with OpenCV); mono ones name none, and
    # upstream then still writes the separating space.
    inside = "" if encoding == "mono8" else "bgr8"
    return f"{encoding}; jpeg compressed {inside}"


def depth_format(encoding: str) -> str:
    """compressed_depth_image_transport's ``format`` for a PNG of a depth image in ``encoding``."""
    return f"{encoding}; compressedDepth png"


def compress_image(
    image_cdr: bytes | memoryview,
    *,
    jpeg_quality: int = DEFAULT_JPEG_QUALITY,
    png_level: int = DEFAULT_PNG_LEVEL,
) -> CompressedFrame | None:
    """A ``sensor_msgs/Image`` (CDR) -> its compressed form, or None for an encoding kept raw.

    Raises :class:`bridge.messages.MessageError` for a payload that is not a valid Image.
    """
    img = msgs.deserialize(image_cdr, msgs.IMAGE)
    pixels = msgs.image_to_array(img)
    if pixels.dtype.byteorder == ">":
        pixels = pixels.astype(pixels.dtype.newbyteorder("<"))
    if img.encoding in _COLOUR_ENCODINGS:
        conversion = _COLOUR_ENCODINGS[img.encoding]
        bgr = cv2.cvtColor(pixels, conversion) if conversion is not None else pixels
        ok, data = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        transport, fmt = JPEG_TRANSPORT, jpeg_format(img.encoding)
    elif img.encoding in _DEPTH_ENCODINGS:
        ok, png = cv2.imencode(
            ".png",
            pixels,
            [
                cv2.IMWRITE_PNG_COMPRESSION,
                int(png_level),
                cv2.IMWRITE_PNG_STRATEGY,
                _PNG_STRATEGY,
                cv2.IMWRITE_PNG_FILTER,
                _PNG_FILTER,
            ],
        )
        data = np.concatenate(
            [np.frombuffer(_DEPTH_HEADER.pack(_INV_DEPTH, 0.0, 0.0), np.uint8), png.reshape(-1)]
        )
        transport, fmt = DEPTH_TRANSPORT, depth_format(img.encoding)
    else:
        return None
    if not ok:
        raise msgs.MessageError(
            msgs.IMAGE, f"OpenCV could not encode a {img.width}x{img.height} {img.encoding}"
        )
    out = msgs.make(
        COMPRESSED_IMAGE, header=img.header, format=fmt, data=np.asarray(data, np.uint8).reshape(-1)
    )
    return CompressedFrame(transport, msgs.serialize(out, COMPRESSED_IMAGE))


def _raw_encoding(fmt: str, transport: str) -> tuple[str, str]:
    """``format`` -> (raw encoding, codec). The old single-word forms (``"jpeg"``, ``"png"``) mean
    bgr8 JPEG and 16UC1 PNG, as in image_transport's decoders."""
    if ";" not in fmt:
        codec = fmt.strip() or ("jpeg" if transport == JPEG_TRANSPORT else "png")
        return ("bgr8" if transport == JPEG_TRANSPORT else "16UC1"), codec
    raw, _, rest = fmt.partition(";")
    words = rest.split()
    if transport == DEPTH_TRANSPORT:
        if not words or words[0] != "compressedDepth":
            raise ValueError(f"not a compressedDepth format: {fmt!r}")
        return raw.strip(), words[1] if len(words) > 1 else "png"
    if len(words) < 2 or words[1] != "compressed":
        raise ValueError(f"not a compressed_image_transport format: {fmt!r}")
    return raw.strip(), words[0]


def decompress_image(compressed_cdr: bytes | memoryview, transport: str) -> bytes:
    """A ``sensor_msgs/CompressedImage`` (CDR) of ``transport`` -> the ``sensor_msgs/Image`` CDR a
    live subscriber of the raw topic would get (colour approximately, depth exactly).

    Raises :class:`bridge.messages.MessageError` for a payload that cannot be decoded.
    """
    msg = msgs.deserialize(compressed_cdr, COMPRESSED_IMAGE)
    try:
        encoding, codec = _raw_encoding(msg.format, transport)
    except ValueError as err:
        raise msgs.MessageError(COMPRESSED_IMAGE, str(err)) from None
    data = np.asarray(msg.data, np.uint8)
    if transport == DEPTH_TRANSPORT:
        if codec != "png":
            raise msgs.MessageError(COMPRESSED_IMAGE, f"compressedDepth codec {codec!r} is not supported")
        if len(data) <= _DEPTH_HEADER.size:
            raise msgs.MessageError(COMPRESSED_IMAGE, "compressedDepth data shorter than its header")
        pixels = cv2.imdecode(data[_DEPTH_HEADER.size :], cv2.IMREAD_UNCHANGED)
    else:
        mono = encoding == "mono8"
        pixels = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE if mono else cv2.IMREAD_COLOR)
        if pixels is not None and encoding == "rgb8":
            pixels = cv2.cvtColor(pixels, cv2.COLOR_BGR2RGB)
    if pixels is None:
        raise msgs.MessageError(COMPRESSED_IMAGE, f"OpenCV could not decode the {transport} data")
    image = msgs.image_from_array(pixels, 0.0, msg.header.frame_id, encoding)
    image.header = msg.header
    return msgs.serialize(image, msgs.IMAGE)
