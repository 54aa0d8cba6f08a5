"""Frames as they arrive (native semslam frames and ROS 2 images) -> checked pending frames -> pixels.

Two steps, so that the network receive path stays light:

* ``check_native`` / ``check_ros2`` run on the receive thread: size limits, encoding, attachment, image header
  (JPEG SOF / PNG IHDR / WebP dimensions, JPEG end marker), CDR parse and raw size checks. No pixel decoding; raw
  and ROS ``Image`` pixels stay zero-copy views into the payload.
* Publishers as they are: without an encoding (or ``zenoh/bytes``, ``application/octet-stream``) the container is
  sniffed from the first bytes (``api.image_header.sniff``); the native attachment is optional (no attachment: the
  frame's ``seq`` / ``stamp`` are None and the receiver fills them in: a per-robot counter, the sample's Zenoh
  timestamp or the receive time). A raw frame (octet-stream that is no image) still needs the attachment's
  geometry.
* ``decode_pixels`` runs on a processing worker: JPEG / PNG decoding and conversion to what the mapper takes
  (BGR or grey uint8).

Every failure raises ``Rejected`` with one of ``REJECT_REASONS``.

Native attachment (optional; little endian; ``pack_attachment`` / ``parse_attachment``). Version 1 is 32 bytes;
version 2 adds the robot's pose (32 more bytes, 64 in all). Readers accept both::

    offset size type     field
    0      3    bytes    magic b"SSF"
    3      1    uint8    version (1 or 2)
    4      8    uint64   sequence number
    12     8    float64  capture stamp, seconds since the Unix epoch
    20     4    uint32   width  (raw frames; 0 for JPEG / PNG / WebP)
    24     4    uint32   height (raw frames; 0 for JPEG / PNG / WebP)
    28     1    uint8    pixel format (raw frames): 0 none, 1 mono8, 2 bgr8, 3 rgb8, 4 mono16 (LE), 5 bgra8, 6 rgba8
    29     3    -        reserved, zero
    version 2 only:
    32     8    float64  pose x (m, in the robot's odometry / map frame)
    40     8    float64  pose y (m)
    48     8    float64  pose z (m)
    56     8    float64  pose yaw (rad)
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import cv2
import numpy as np

from api import image_header
from service import ros2_cdr

__all__ = [
    "REJECT_REASONS",
    "Rejected",
    "Limits",
    "PixelFormat",
    "FrameAttachment",
    "PendingFrame",
    "pack_attachment",
    "parse_attachment",
    "check_native",
    "check_ros2",
    "WARNING_REASONS",
    "ENCODING_WEBP",
    "decode_pixels",
    "ENCODING_JPEG",
    "ENCODING_PNG",
    "ENCODING_RAW",
]

ENCODING_JPEG = "image/jpeg"
ENCODING_PNG = "image/png"
ENCODING_WEBP = "image/webp"
ENCODING_RAW = "application/octet-stream"
#: encodings that say nothing about the content: the container is sniffed from the first bytes
UNTYPED_ENCODINGS = frozenset({"", "zenoh/bytes", ENCODING_RAW})
_IMAGE_ENCODINGS = {ENCODING_JPEG: "jpeg", ENCODING_PNG: "png", ENCODING_WEBP: "webp"}

#: Why a frame was rejected (the keys of the ``rejected`` statistics).
REJECT_REASONS = (
    "empty_payload",  # zero bytes
    "payload_too_large",  # above ingest.max_payload_bytes
    "unknown_encoding",  # not an image encoding nor an untyped payload with an image's magic bytes (or raw
    #                      geometry); or a CompressedImage format we lack
    "bad_attachment",  # native attachment of the wrong length / magic / version, or a raw frame without geometry
    "corrupt_image",  # JPEG / PNG / WebP structure broken (no SOI/EOI, no SOF/IHDR, truncated) or decoding failed
    "image_too_large",  # width x height above ingest.max_image_pixels
    "raw_size_mismatch",  # raw payload length != width * height * bytes per pixel
    "unsupported_pixel_format",  # raw pixel format / ROS image encoding not supported
    "bad_cdr",  # ROS 2 CDR that does not parse, or whose step / data length do not fit
    "bad_robot_id",  # key chunk not a valid robot id
    "too_many_robots",  # above ingest.max_robots distinct robots
    "processing_failed",  # the mapper raised on a decoded frame (logged; the daemon goes on)
    "duplicate_frame",  # the map already holds this frame, written by another daemon (a hand-over): not written
    "internal_error",  # an unexpected exception while checking a frame (a bug: logged with its traceback)
)

#: Accepted with a fallback (the ``warnings`` statistics).
WARNING_REASONS = (
    "bad_rmw_attachment",  # an rmw_zenoh attachment that did not parse: per-robot sequence numbers instead
    "bad_odometry",  # an odometry message (ingest.ros2 odom_topic) that did not parse: no pose from it
)


class Rejected(Exception):  # noqa: N818 - it is an outcome, not a programming error
    """A frame that is not accepted; ``reason`` is one of ``REJECT_REASONS``."""

    def __init__(self, reason: str, detail: str, seq: int | None = None) -> None:
        assert reason in REJECT_REASONS, reason
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail
        self.seq = seq  # the frame's sequence number when it was read before the rejection


@dataclass(frozen=True)
class Limits:
    max_payload_bytes: int = 16 * 1024 * 1024
    max_image_pixels: int = 4096 * 4096


class PixelFormat(IntEnum):
    NONE = 0
    MONO8 = 1
    BGR8 = 2
    RGB8 = 3
    MONO16 = 4
    BGRA8 = 5
    RGBA8 = 6


#: pixel format -> (channels, bytes per channel)
_RAW_LAYOUT = {
    PixelFormat.MONO8: (1, 1),
    PixelFormat.BGR8: (3, 1),
    PixelFormat.RGB8: (3, 1),
    PixelFormat.MONO16: (1, 2),
    PixelFormat.BGRA8: (4, 1),
    PixelFormat.RGBA8: (4, 1),
}
_RAW_ORDER = {  # pixel format -> ROS-style encoding name used by _to_mapper_image
    PixelFormat.MONO8: "mono8",
    PixelFormat.BGR8: "bgr8",
    PixelFormat.RGB8: "rgb8",
    PixelFormat.MONO16: "mono16",
    PixelFormat.BGRA8: "bgra8",
    PixelFormat.RGBA8: "rgba8",
}

_ATTACHMENT = struct.Struct("<3sBQdIIB3x")
_POSE = struct.Struct("<dddd")
_MAGIC = b"SSF"
_SIZES = {1: _ATTACHMENT.size, 2: _ATTACHMENT.size + _POSE.size}

Pose = tuple[float, float, float, float]  # x, y, z (m), yaw (rad)


@dataclass(frozen=True)
class FrameAttachment:
    seq: int
    stamp: float
    width: int = 0
    height: int = 0
    pixel_format: int = 0
    pose: Pose | None = None


def pack_attachment(
    seq: int, stamp: float, width: int = 0, height: int = 0, pixel_format: int = PixelFormat.NONE,
    pose: Pose | None = None,
) -> bytes:
    """The native frame attachment: version 1 (32 bytes), or version 2 (64 bytes) with a pose (module docstring)."""
    head = _ATTACHMENT.pack(_MAGIC, 1 if pose is None else 2, seq, stamp, width, height, int(pixel_format))
    return head if pose is None else head + _POSE.pack(*(float(v) for v in pose))


def parse_attachment(att: bytes) -> FrameAttachment:
    """A native attachment (version 1 or 2); ``Rejected('bad_attachment')`` when it is not one."""
    n = len(att)
    if n not in _SIZES.values():
        raise Rejected("bad_attachment", f"{n} bytes, expected {_SIZES[1]} (version 1) or {_SIZES[2]} (version 2)")
    magic, version, seq, stamp, width, height, fmt = _ATTACHMENT.unpack_from(att)
    if magic != _MAGIC or _SIZES.get(version) != n:
        raise Rejected("bad_attachment", f"magic {magic!r} version {version} in {n} bytes, expected {_MAGIC!r} "
                       f"version 1 ({_SIZES[1]} bytes) or 2 ({_SIZES[2]} bytes)")
    if not np.isfinite(stamp):
        raise Rejected("bad_attachment", f"capture stamp {stamp}", seq)
    pose = None
    if version == 2:
        pose = _POSE.unpack_from(att, _ATTACHMENT.size)
        if not all(np.isfinite(pose)):
            raise Rejected("bad_attachment", f"pose {pose}", seq)
    return FrameAttachment(seq, stamp, width, height, fmt, pose)


@dataclass
class PendingFrame:
    """A checked frame waiting in its robot's queue."""

    robot_id: str
    seq: int | None  # None: the publisher sent none (the receiver assigns a per-robot counter)
    stamp: float | None  # None: the publisher sent none (the receiver uses the Zenoh timestamp / receive time)
    kind: str  # "jpeg", "png", "webp", "pixels"
    data: Any  # bytes / memoryview (jpeg, png, webp) or an (H, W[, C]) array view (pixels)
    order: str = "bgr8"  # for "pixels": a ROS-style encoding (bgr8, rgb8, mono8, mono16, bgra8, rgba8, ...)
    width: int = 0
    height: int = 0
    source: str = ""
    nbytes: int = 0
    received: float = field(default_factory=time.monotonic)
    pose: Pose | None = None
    warning: str | None = None  # one of WARNING_REASONS when accepted with a fallback
    bucket: Any = None  # the statistics bucket the sample was counted in (service.stats.RobotStats)


# --- compressed image headers (api.image_header: no pixel decoding) ----------------------------------------------


def jpeg_dimensions(buf) -> tuple[int, int]:
    """(width, height) of a JPEG; ``Rejected('corrupt_image')`` if its structure is broken or truncated."""
    try:
        return image_header.jpeg_dimensions(buf)
    except image_header.HeaderError as exc:
        raise Rejected("corrupt_image", str(exc)) from None


def png_dimensions(buf) -> tuple[int, int]:
    """(width, height) of a PNG; ``Rejected('corrupt_image')`` without signature, IHDR or IEND."""
    try:
        return image_header.png_dimensions(buf)
    except image_header.HeaderError as exc:
        raise Rejected("corrupt_image", str(exc)) from None


def _check_pixels(width: int, height: int, limits: Limits) -> None:
    if width * height > limits.max_image_pixels:
        raise Rejected("image_too_large", f"{width}x{height} above {limits.max_image_pixels} pixels")


def _check_payload(payload, limits: Limits) -> int:
    n = len(payload)
    if n == 0:
        raise Rejected("empty_payload", "zero bytes")
    if n > limits.max_payload_bytes:
        raise Rejected("payload_too_large", f"{n} bytes above the limit of {limits.max_payload_bytes}")
    return n


def _compressed(robot_id, seq, stamp, kind, data, limits, source, n) -> PendingFrame:
    try:
        _, width, height = image_header.dimensions(data, kind)
    except image_header.HeaderError as exc:
        raise Rejected("corrupt_image", str(exc), seq) from None
    if width * height > limits.max_image_pixels:
        raise Rejected("image_too_large", f"{width}x{height} above {limits.max_image_pixels} pixels", seq)
    return PendingFrame(robot_id, seq, stamp, kind, data, width=width, height=height, source=source, nbytes=n)


def check_native(
    robot_id: str, payload, encoding: str, attachment: bytes | None, limits: Limits, source: str = ""
) -> PendingFrame:
    """A frame from ``semslam/v1/robots/<robot_id>/frames``: checked, not decoded. ``Rejected.seq`` is set when
    the attachment was read before the rejection."""
    att = parse_attachment(attachment) if attachment is not None else None
    seq, stamp = (att.seq, att.stamp) if att is not None else (None, None)
    try:
        frame = _check_native(robot_id, payload, encoding, att, limits, source, seq, stamp)
    except Rejected as exc:
        exc.seq = seq
        raise
    frame.pose = att.pose if att is not None else None
    return frame


def _check_native(robot_id, payload, encoding, att, limits, source, seq, stamp) -> PendingFrame:
    n = _check_payload(payload, limits)
    enc = encoding.split(";", 1)[0].strip().lower()
    kind = _IMAGE_ENCODINGS.get(enc)
    if kind is None and enc in UNTYPED_ENCODINGS:
        kind = image_header.sniff(payload)
        if kind is None and enc != ENCODING_RAW:
            raise Rejected("unknown_encoding", f"encoding {encoding!r} and the payload starts with no JPEG, PNG or "
                           f"WebP signature (0x{bytes(memoryview(payload)[:8]).hex()})")
    elif kind is None:
        raise Rejected("unknown_encoding", f"encoding {encoding!r}")
    if kind is not None:
        return _compressed(robot_id, seq, stamp, kind, payload, limits, source, n)
    if att is None:
        raise Rejected("bad_attachment", "a raw frame (application/octet-stream that is no JPEG / PNG / WebP) needs "
                       "the native attachment's width, height and pixel format")
    try:
        fmt = PixelFormat(att.pixel_format)
    except ValueError:
        raise Rejected("unsupported_pixel_format", f"raw pixel format {att.pixel_format}") from None
    if fmt == PixelFormat.NONE or att.width == 0 or att.height == 0:
        raise Rejected("bad_attachment", f"raw frame needs width, height, pixel format (got {att})")
    _check_pixels(att.width, att.height, limits)
    channels, depth = _RAW_LAYOUT[fmt]
    expected = att.width * att.height * channels * depth
    if n != expected:
        raise Rejected("raw_size_mismatch", f"{n} bytes for {att.width}x{att.height} {fmt.name} ({expected})")
    arr = np.frombuffer(payload, dtype=np.uint8 if depth == 1 else "<u2")
    arr = arr.reshape((att.height, att.width, channels) if channels > 1 else (att.height, att.width))
    return PendingFrame(
        robot_id, att.seq, att.stamp, "pixels", arr, order=_RAW_ORDER[fmt],
        width=att.width, height=att.height, source=source, nbytes=n,
    )  # fmt: skip


def check_ros2(
    robot_id: str, message: str, payload, attachment: bytes | None, limits: Limits, source: str = ""
) -> PendingFrame:
    """A ``sensor_msgs`` Image (``message='image'``) or CompressedImage (``'compressed'``) in CDR. The sequence
    number comes from the rmw_zenoh attachment (33-byte or 77-byte keyed form, ``ros2_cdr.parse_rmw_attachment``);
    without one, or when it does not parse (``warning='bad_rmw_attachment'``), ``seq`` is None and the receiver
    counts per robot. The stamp is the message header's (None when it is zero)."""
    seq = None
    warning = None
    if attachment is not None:
        try:
            seq = ros2_cdr.parse_rmw_attachment(attachment).sequence_number
        except ros2_cdr.CdrError:
            warning = "bad_rmw_attachment"
    try:
        frame = _check_ros2(robot_id, message, payload, limits, source, seq)
    except Rejected as exc:
        exc.seq = seq
        raise
    frame.warning = warning
    return frame


def _compressed_kind(fmt: str, data) -> str:
    """jpeg / png / webp from a CompressedImage ``format`` ("jpeg", "rgb8; png compressed bgr8", ...), else from
    the data's magic bytes."""
    f = fmt.lower()
    if "compresseddepth" in f:
        raise Rejected("unknown_encoding", f"CompressedImage format {fmt!r}")
    for kind, words in (("png", ("png",)), ("jpeg", ("jpeg", "jpg")), ("webp", ("webp",))):
        if any(w in f for w in words):
            return kind
    kind = image_header.sniff(data)
    if kind is None:
        raise Rejected("unknown_encoding", f"CompressedImage format {fmt!r} and no JPEG / PNG / WebP signature")
    return kind


def _check_ros2(robot_id, message, payload, limits, source, seq) -> PendingFrame:
    n = _check_payload(payload, limits)
    try:
        msg = ros2_cdr.parse_compressed_image(payload) if message == "compressed" else ros2_cdr.parse_image(payload)
    except ros2_cdr.CdrError as exc:
        raise Rejected("bad_cdr", str(exc)) from None
    stamp = msg.stamp or None
    if message == "compressed":
        if len(msg.data) == 0:
            raise Rejected("empty_payload", "CompressedImage with no data")
        return _compressed(robot_id, seq, stamp, _compressed_kind(msg.format, msg.data), msg.data, limits, source, n)
    if msg.encoding not in ros2_cdr.PIXEL_FORMATS:
        raise Rejected("unsupported_pixel_format", f"image encoding {msg.encoding!r}")
    _check_pixels(msg.width, msg.height, limits)
    try:
        arr = ros2_cdr.image_array(msg)
    except ros2_cdr.CdrError as exc:
        raise Rejected("bad_cdr", str(exc)) from None
    return PendingFrame(
        robot_id, seq, stamp, "pixels", arr, order=msg.encoding,
        width=msg.width, height=msg.height, source=source, nbytes=n,
    )  # fmt: skip


# --- worker side --------------------------------------------------------------------------------------------------

_TO_BGR = {
    "rgb8": cv2.COLOR_RGB2BGR,
    "bgra8": cv2.COLOR_BGRA2BGR,
    "rgba8": cv2.COLOR_RGBA2BGR,
    "8UC4": cv2.COLOR_BGRA2BGR,
}


def _to_mapper_image(arr: np.ndarray, order: str) -> np.ndarray:
    """BGR or grey uint8 (what ``Mapper.process_frame`` takes) from decoded pixels."""
    if arr.dtype == np.uint16:
        arr = (arr >> 8).astype(np.uint8)
    elif arr.dtype != np.uint8:
        raise Rejected("unsupported_pixel_format", f"pixel type {arr.dtype}")
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim == 2:
        return np.ascontiguousarray(arr)
    code = _TO_BGR.get(order)
    if code is None and arr.shape[2] == 4:
        code = cv2.COLOR_BGRA2BGR
    if code is None:
        return np.ascontiguousarray(arr)
    return cv2.cvtColor(np.ascontiguousarray(arr), code)


def decode_pixels(frame: PendingFrame) -> np.ndarray:
    """The frame's pixels as BGR or grey uint8; ``Rejected('corrupt_image')`` when the codec fails."""
    if frame.kind == "pixels":
        return _to_mapper_image(frame.data, frame.order)
    buf = np.frombuffer(frame.data, dtype=np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        raise Rejected("corrupt_image", f"{frame.kind.upper()} decoder failed")
    if img.shape[0] != frame.height or img.shape[1] != frame.width:
        got = f"{img.shape[1]}x{img.shape[0]}"
        raise Rejected("corrupt_image", f"decoded {got}, header said {frame.width}x{frame.height}")
    order = "bgra8" if img.ndim == 3 and img.shape[2] == 4 else "bgr8"
    if img.ndim == 3 and img.shape[2] == 2:  # grey + alpha PNG
        img = img[:, :, 0]
    return _to_mapper_image(img, order)
