"""Frames as they arrive (native semslam frames and ROS 2 images) -> checked pending frames -> pixels.

Two steps, so that the network receive path stays light:

* ``check_native`` / ``check_ros2`` run on the receive thread: size limits, encoding, attachment, image header
  (JPEG SOF / PNG IHDR dimensions, JPEG end marker), CDR parse and raw size checks. No pixel decoding; raw and
  ROS ``Image`` pixels stay zero-copy views into the payload.
* ``decode_pixels`` runs on a processing worker: JPEG / PNG decoding and conversion to what the mapper takes
  (BGR or grey uint8).

Every failure raises ``Rejected`` with one of ``REJECT_REASONS``.

Native attachment (32 bytes, little endian; ``pack_attachment`` / ``parse_attachment``)::

    offset size type     field
    0      3    bytes    magic b"SSF"
    3      1    uint8    version (1)
    4      8    uint64   sequence number
    12     8    float64  capture stamp, seconds since the Unix epoch
    20     4    uint32   width  (raw frames; 0 for JPEG / PNG)
    24     4    uint32   height (raw frames; 0 for JPEG / PNG)
    28     1    uint8    pixel format (raw frames): 0 none, 1 mono8, 2 bgr8, 3 rgb8, 4 mono16 (LE), 5 bgra8, 6 rgba8
    29     3    -        reserved, zero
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
    "decode_pixels",
    "ENCODING_JPEG",
    "ENCODING_PNG",
    "ENCODING_RAW",
]

ENCODING_JPEG = "image/jpeg"
ENCODING_PNG = "image/png"
ENCODING_RAW = "application/octet-stream"

#: Why a frame was rejected (the keys of the ``rejected`` statistics).
REJECT_REASONS = (
    "empty_payload",  # zero bytes
    "payload_too_large",  # above ingest.max_payload_bytes
    "unknown_encoding",  # not image/jpeg, image/png, application/octet-stream; or a CompressedImage format we lack
    "bad_attachment",  # missing, wrong length, wrong magic / version, bad raw geometry
    "corrupt_image",  # JPEG / PNG structure broken (no SOI/EOI, no SOF/IHDR, truncated) or the decoder failed
    "image_too_large",  # width x height above ingest.max_image_pixels
    "raw_size_mismatch",  # raw payload length != width * height * bytes per pixel
    "unsupported_pixel_format",  # raw pixel format / ROS image encoding not supported
    "bad_cdr",  # ROS 2 CDR that does not parse, or whose step / data length do not fit
    "bad_robot_id",  # key chunk not a valid robot id
    "too_many_robots",  # above ingest.max_robots distinct robots
    "internal_error",  # an unexpected exception while checking a frame (a bug: logged with its traceback)
)


class Rejected(Exception):  # noqa: N818 - it is an outcome, not a programming error
    """A frame that is not accepted; ``reason`` is one of ``REJECT_REASONS``."""

    def __init__(self, reason: str, detail: str) -> None:
        assert reason in REJECT_REASONS, reason
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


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
_MAGIC = b"SSF"
_VERSION = 1


@dataclass(frozen=True)
class FrameAttachment:
    seq: int
    stamp: float
    width: int = 0
    height: int = 0
    pixel_format: int = 0


def pack_attachment(
    seq: int, stamp: float, width: int = 0, height: int = 0, pixel_format: int = PixelFormat.NONE
) -> bytes:
    """The 32-byte native frame attachment (layout in the module docstring)."""
    return _ATTACHMENT.pack(_MAGIC, _VERSION, seq, stamp, width, height, int(pixel_format))


def parse_attachment(att: bytes | None) -> FrameAttachment:
    if att is None:
        raise Rejected("bad_attachment", "no attachment (sequence number and capture stamp are required)")
    if len(att) != _ATTACHMENT.size:
        raise Rejected("bad_attachment", f"{len(att)} bytes, expected {_ATTACHMENT.size}")
    magic, version, seq, stamp, width, height, fmt = _ATTACHMENT.unpack(att)
    if magic != _MAGIC or version != _VERSION:
        raise Rejected("bad_attachment", f"magic {magic!r} version {version}, expected {_MAGIC!r} {_VERSION}")
    if not np.isfinite(stamp):
        raise Rejected("bad_attachment", f"capture stamp {stamp}")
    return FrameAttachment(seq, stamp, width, height, fmt)


@dataclass
class PendingFrame:
    """A checked frame waiting in its robot's queue."""

    robot_id: str
    seq: int
    stamp: float
    kind: str  # "jpeg", "png", "pixels"
    data: Any  # bytes / memoryview (jpeg, png) or an (H, W[, C]) array view (pixels)
    order: str = "bgr8"  # for "pixels": a ROS-style encoding (bgr8, rgb8, mono8, mono16, bgra8, rgba8, ...)
    width: int = 0
    height: int = 0
    source: str = ""
    nbytes: int = 0
    received: float = field(default_factory=time.monotonic)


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
    width, height = jpeg_dimensions(data) if kind == "jpeg" else png_dimensions(data)
    _check_pixels(width, height, limits)
    return PendingFrame(robot_id, seq, stamp, kind, data, width=width, height=height, source=source, nbytes=n)


def check_native(
    robot_id: str, payload, encoding: str, attachment: bytes | None, limits: Limits, source: str = ""
) -> PendingFrame:
    """A frame from ``semslam/v1/robots/<robot_id>/frames``: checked, not decoded."""
    n = _check_payload(payload, limits)
    enc = encoding.split(";", 1)[0].strip().lower()
    if enc not in (ENCODING_JPEG, ENCODING_PNG, ENCODING_RAW):
        raise Rejected("unknown_encoding", f"encoding {encoding!r}")
    att = parse_attachment(attachment)
    if enc == ENCODING_JPEG:
        return _compressed(robot_id, att.seq, att.stamp, "jpeg", payload, limits, source, n)
    if enc == ENCODING_PNG:
        return _compressed(robot_id, att.seq, att.stamp, "png", payload, limits, source, n)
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
    robot_id: str,
    message: str,
    payload,
    attachment: bytes | None,
    limits: Limits,
    fallback_seq: int,
    source: str = "",
) -> PendingFrame:
    """A ``sensor_msgs`` Image (``message='image'``) or CompressedImage (``'compressed'``) in CDR. The sequence
    number comes from the rmw_zenoh attachment when there is one, else ``fallback_seq``; the stamp from the
    message header."""
    n = _check_payload(payload, limits)
    seq = fallback_seq
    if attachment is not None:
        try:
            seq = ros2_cdr.parse_rmw_attachment(attachment).sequence_number
        except ros2_cdr.CdrError as exc:
            raise Rejected("bad_attachment", str(exc)) from None
    try:
        if message == "compressed":
            msg = ros2_cdr.parse_compressed_image(payload)
        else:
            img = ros2_cdr.parse_image(payload)
    except ros2_cdr.CdrError as exc:
        raise Rejected("bad_cdr", str(exc)) from None
    if message == "compressed":
        fmt = msg.format.lower()
        if "compresseddepth" in fmt:
            raise Rejected("unknown_encoding", f"CompressedImage format {msg.format!r}")
        if "png" in fmt:
            kind = "png"
        elif "jpeg" in fmt or "jpg" in fmt:
            kind = "jpeg"
        else:
            raise Rejected("unknown_encoding", f"CompressedImage format {msg.format!r}")
        if len(msg.data) == 0:
            raise Rejected("empty_payload", "CompressedImage with no data")
        return _compressed(robot_id, seq, msg.stamp, kind, msg.data, limits, source, n)
    if img.encoding not in ros2_cdr.PIXEL_FORMATS:
        raise Rejected("unsupported_pixel_format", f"image encoding {img.encoding!r}")
    _check_pixels(img.width, img.height, limits)
    try:
        arr = ros2_cdr.image_array(img)
    except ros2_cdr.CdrError as exc:
        raise Rejected("bad_cdr", str(exc)) from None
    return PendingFrame(
        robot_id, seq, img.stamp, "pixels", arr, order=img.encoding,
        width=img.width, height=img.height, source=source, nbytes=n,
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
