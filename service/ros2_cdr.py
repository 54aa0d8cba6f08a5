"""Zero-copy CDR parsing of ``sensor_msgs/msg/Image`` and ``sensor_msgs/msg/CompressedImage`` into numpy.

ROS 2 robots publish these through rmw_zenoh (CDR with a 4-byte encapsulation header and a 33- or 77-byte
attachment) or through zenoh-bridge-ros2dds (the DDS serialized payload, which starts with the same 4-byte
header). The pixel data is never copied: the returned arrays are views into the payload buffer.

Layout (XCDR1 / plain XCDR2 of final structs; alignment is relative to the byte after the encapsulation header)::

    Image:           Header(stamp: int32 sec, uint32 nanosec; frame_id: string)
                     uint32 height, uint32 width, string encoding, uint8 is_bigendian, uint32 step, sequence<uint8> data
    CompressedImage: Header, string format, sequence<uint8> data
    string:          uint32 length (including the terminating NUL), bytes, NUL
    sequence<uint8>: uint32 length, bytes
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

__all__ = [
    "CdrError",
    "RosImage",
    "RosCompressedImage",
    "RmwAttachment",
    "parse_image",
    "parse_compressed_image",
    "parse_rmw_attachment",
    "parse_odometry_pose",
    "image_array",
    "PIXEL_FORMATS",
]

#: Encapsulation identifiers (bytes 0-1, big-endian) -> byte order. PL_CDR (parameter lists) is not used by
#: sensor_msgs and is rejected.
_ENCAPSULATIONS = {0x0000: ">", 0x0001: "<", 0x0006: ">", 0x0007: "<"}  # CDR_BE, CDR_LE, CDR2_BE, CDR2_LE

#: ROS image encoding -> (channels, numpy dtype kind, bytes per channel). Bayer / YUV encodings are not supported.
PIXEL_FORMATS: dict[str, tuple[int, int]] = {
    "mono8": (1, 1),
    "8UC1": (1, 1),
    "mono16": (1, 2),
    "16UC1": (1, 2),
    "bgr8": (3, 1),
    "rgb8": (3, 1),
    "8UC3": (3, 1),
    "bgra8": (4, 1),
    "rgba8": (4, 1),
    "8UC4": (4, 1),
}

_MAX_STRING = 4096  # frame_id / encoding / format longer than this are not sensible: treated as corrupt


class CdrError(ValueError):
    """The bytes are not a CDR message of the expected type (the reason is in the message)."""


@dataclass(frozen=True)
class RosImage:
    stamp: float  # header.stamp in seconds
    frame_id: str
    height: int
    width: int
    encoding: str
    is_bigendian: bool
    step: int
    data: memoryview  # view into the payload, len == step * height checked by image_array


@dataclass(frozen=True)
class RosCompressedImage:
    stamp: float
    frame_id: str
    format: str  # e.g. "jpeg", "png", "rgb8; jpeg compressed bgr8"
    data: memoryview


@dataclass(frozen=True)
class RmwAttachment:
    sequence_number: int
    source_timestamp_ns: int
    gid: bytes


class _Reader:
    __slots__ = ("buf", "pos", "order", "order_xcdr1")

    def __init__(self, buf) -> None:
        mv = memoryview(buf).cast("B")
        if len(mv) < 4:
            raise CdrError(f"CDR payload of {len(mv)} bytes is shorter than the 4-byte encapsulation header")
        rep = (mv[0] << 8) | mv[1]
        order = _ENCAPSULATIONS.get(rep)
        if order is None:
            raise CdrError(f"unsupported CDR encapsulation 0x{rep:04x}")
        self.buf = mv[4:]
        self.pos = 0
        self.order = order
        self.order_xcdr1 = rep in (0x0000, 0x0001)

    def _need(self, n: int) -> None:
        if self.pos + n > len(self.buf):
            raise CdrError(f"CDR truncated: need {n} bytes at offset {self.pos + 4}, have {len(self.buf) - self.pos}")

    def u32(self) -> int:
        self.pos = (self.pos + 3) & ~3
        self._need(4)
        (v,) = struct.unpack_from(self.order + "I", self.buf, self.pos)
        self.pos += 4
        return v

    def i32(self) -> int:
        self.pos = (self.pos + 3) & ~3
        self._need(4)
        (v,) = struct.unpack_from(self.order + "i", self.buf, self.pos)
        self.pos += 4
        return v

    def f64(self) -> float:
        align = 7 if self.order_xcdr1 else 3  # XCDR2 aligns 8-byte values to 4
        self.pos = (self.pos + align) & ~align
        self._need(8)
        (v,) = struct.unpack_from(self.order + "d", self.buf, self.pos)
        self.pos += 8
        return v

    def u8(self) -> int:
        self._need(1)
        v = self.buf[self.pos]
        self.pos += 1
        return v

    def string(self) -> str:
        n = self.u32()
        if n == 0:  # some writers emit a zero length for the empty string
            return ""
        if n > _MAX_STRING:
            raise CdrError(f"CDR string of {n} bytes at offset {self.pos} is implausible")
        self._need(n)
        raw = self.buf[self.pos : self.pos + n]
        self.pos += n
        if raw[-1] != 0:
            raise CdrError("CDR string is not NUL-terminated")
        try:
            return bytes(raw[:-1]).decode("utf-8")
        except UnicodeDecodeError:
            raise CdrError("CDR string is not UTF-8") from None

    def octets(self) -> memoryview:
        n = self.u32()
        self._need(n)
        out = self.buf[self.pos : self.pos + n]
        self.pos += n
        return out

    def header(self) -> tuple[float, str]:
        sec = self.i32()
        nanosec = self.u32()
        if nanosec >= 1_000_000_000:
            raise CdrError(f"header.stamp.nanosec {nanosec} out of range")
        return sec + nanosec * 1e-9, self.string()


def parse_image(buf) -> RosImage:
    """``sensor_msgs/msg/Image`` from CDR bytes (with the encapsulation header); pixel data stays in ``buf``."""
    r = _Reader(buf)
    stamp, frame_id = r.header()
    height = r.u32()
    width = r.u32()
    encoding = r.string()
    is_bigendian = r.u8()
    step = r.u32()
    data = r.octets()
    if is_bigendian > 1:
        raise CdrError(f"is_bigendian = {is_bigendian}")
    return RosImage(stamp, frame_id, height, width, encoding, bool(is_bigendian), step, data)


def parse_compressed_image(buf) -> RosCompressedImage:
    """``sensor_msgs/msg/CompressedImage`` from CDR bytes; the compressed data stays in ``buf``."""
    r = _Reader(buf)
    stamp, frame_id = r.header()
    fmt = r.string()
    data = r.octets()
    return RosCompressedImage(stamp, frame_id, fmt, data)


def parse_odometry_pose(buf) -> tuple[float, tuple[float, float, float, float]]:
    """``nav_msgs/msg/Odometry`` CDR -> (header stamp, (x, y, z, yaw)) of ``pose.pose`` (the rest is not read).

    Layout: Header, string child_frame_id, PoseWithCovariance(Pose(Point x y z, Quaternion x y z w), ...)."""
    r = _Reader(buf)
    stamp, _frame_id = r.header()
    r.string()  # child_frame_id
    x, y, z = r.f64(), r.f64(), r.f64()
    qx, qy, qz, qw = r.f64(), r.f64(), r.f64(), r.f64()
    values = (x, y, z, qx, qy, qz, qw)
    if not all(np.isfinite(values)):
        raise CdrError(f"odometry pose {values} is not finite")
    yaw = float(np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz)))
    return stamp, (x, y, z, yaw)


def image_array(msg: RosImage) -> np.ndarray:
    """The pixels of ``msg`` as an (H, W) or (H, W, C) uint8 / uint16 view (no copy); channel order as encoded.

    Raises ``CdrError`` for an unsupported encoding or when ``step`` / the data length do not match the size."""
    fmt = PIXEL_FORMATS.get(msg.encoding)
    if fmt is None:
        raise CdrError(f"unsupported image encoding {msg.encoding!r}")
    channels, depth = fmt
    row = msg.width * channels * depth
    if msg.width == 0 or msg.height == 0:
        raise CdrError(f"empty image {msg.width}x{msg.height}")
    if msg.step < row:
        raise CdrError(f"step {msg.step} < width * bytes per pixel {row}")
    if len(msg.data) != msg.step * msg.height:
        raise CdrError(f"data has {len(msg.data)} bytes, step * height = {msg.step * msg.height}")
    rows = np.frombuffer(msg.data, dtype=np.uint8).reshape(msg.height, msg.step)[:, :row]
    if depth == 2:
        rows = rows.view(">u2" if msg.is_bigendian else "<u2")
    return rows.reshape(msg.height, msg.width, channels) if channels > 1 else rows


_RMW_ATTACHMENT = struct.Struct("<qqB16s")  # seq, source timestamp (ns), gid length (16), gid: 33 bytes
_KEYED_FIELDS = ("sequence_number", "source_timestamp", "source_gid")


def _varint(b: bytes, pos: int) -> tuple[int, int]:
    """A LEB128 length (zenoh-ext serialization) at ``pos``: (value, next position)."""
    value = shift = 0
    while pos < len(b) and shift < 64:
        byte = b[pos]
        value |= (byte & 0x7F) << shift
        pos += 1
        if not byte & 0x80:
            return value, pos
        shift += 7
    raise CdrError("rmw_zenoh attachment: truncated length")


def _parse_keyed(b: bytes) -> RmwAttachment:
    """rmw_zenoh 0.2.0-0.2.3 (Jazzy): zenoh-ext serialized (key, value) pairs, string keys "sequence_number",
    "source_timestamp" (int64 LE each) and "source_gid" (16 length-prefixed bytes): 77 bytes."""
    values: dict[str, object] = {}
    pos = 0
    while pos < len(b):
        n, pos = _varint(b, pos)
        key = b[pos : pos + n].decode("ascii", "replace")
        pos += n
        if key in ("sequence_number", "source_timestamp"):
            if pos + 8 > len(b):
                raise CdrError(f"rmw_zenoh attachment: truncated {key}")
            values[key] = struct.unpack_from("<q", b, pos)[0]
            pos += 8
        elif key == "source_gid":
            n, pos = _varint(b, pos)
            values[key] = b[pos : pos + n]
            pos += n
        else:
            raise CdrError(f"rmw_zenoh attachment: unknown key {key[:32]!r}")
    if set(values) != set(_KEYED_FIELDS) or pos != len(b):
        raise CdrError(f"rmw_zenoh keyed attachment with fields {sorted(values)}")
    return RmwAttachment(int(values["sequence_number"]), int(values["source_timestamp"]), bytes(values["source_gid"]))


def parse_rmw_attachment(att) -> RmwAttachment:
    """An rmw_zenoh publisher's attachment (zenoh-ext serialization), in either form:

    * 33 bytes (rmw_zenoh >= 0.2.4 Jazzy, Kilted, Rolling; ``attachment_helpers.cpp`` since ros2/rmw_zenoh#605):
      int64 LE sequence number, int64 LE source timestamp (ns), length byte (16), 16-byte publisher GID;
    * 77 bytes (rmw_zenoh 0.2.0-0.2.3): the same three values, each after its string key."""
    b = bytes(att)
    if len(b) == _RMW_ATTACHMENT.size:
        seq, ts, n, gid = _RMW_ATTACHMENT.unpack(b)
        if n != 16:
            raise CdrError(f"rmw_zenoh attachment GID length byte is {n}, expected 16")
        return RmwAttachment(seq, ts, gid)
    if b[:1] == b"\x0f" and b[1:16] == b"sequence_number":
        return _parse_keyed(b)
    raise CdrError(f"rmw_zenoh attachment has {len(b)} bytes, expected 33 (or the 77-byte keyed form)")


def build_rmw_attachment(seq: int, source_timestamp_ns: int, gid: bytes = bytes(16)) -> bytes:
    """The 33-byte rmw_zenoh attachment for a publisher (used by tests and ``semslam replay --ros2``)."""
    return _RMW_ATTACHMENT.pack(seq, source_timestamp_ns, 16, gid.ljust(16, b"\0")[:16])


# --- writing (robot side: `semslam replay --ros2`, tests) -----------------------------------------------------------


class _Writer:
    def __init__(self) -> None:
        self.parts: list[bytes] = [b"\x00\x01\x00\x00"]  # CDR_LE encapsulation
        self.pos = 0

    def _put(self, b: bytes) -> None:
        self.parts.append(b)
        self.pos += len(b)

    def _align(self, n: int) -> None:
        pad = (-self.pos) % n
        if pad:
            self._put(bytes(pad))

    def u32(self, v: int) -> None:
        self._align(4)
        self._put(struct.pack("<I", v))

    def i32(self, v: int) -> None:
        self._align(4)
        self._put(struct.pack("<i", v))

    def u8(self, v: int) -> None:
        self._put(bytes((v,)))

    def string(self, s: str) -> None:
        b = s.encode("utf-8") + b"\0"
        self.u32(len(b))
        self._put(b)

    def octets(self, b: bytes) -> None:
        self.u32(len(b))
        self._put(b)

    def header(self, stamp: float, frame_id: str) -> None:
        sec = int(np.floor(stamp))
        self.i32(sec)
        self.u32(min(int(round((stamp - sec) * 1e9)), 999_999_999))
        self.string(frame_id)

    def bytes(self) -> bytes:
        return b"".join(self.parts)


def serialize_image(image: np.ndarray, encoding: str, stamp: float, frame_id: str = "camera") -> bytes:
    """``sensor_msgs/msg/Image`` CDR (little endian, with the encapsulation header) of an (H, W[, C]) array."""
    if encoding not in PIXEL_FORMATS:
        raise ValueError(f"unsupported image encoding {encoding!r}")
    channels, depth = PIXEL_FORMATS[encoding]
    arr = np.ascontiguousarray(image, dtype="<u2" if depth == 2 else np.uint8)
    h, w = arr.shape[:2]
    if (arr.shape[2] if arr.ndim == 3 else 1) != channels:
        raise ValueError(f"{encoding} needs {channels} channel(s), got shape {arr.shape}")
    wr = _Writer()
    wr.header(stamp, frame_id)
    wr.u32(h)
    wr.u32(w)
    wr.string(encoding)
    wr.u8(0)
    wr.u32(w * channels * depth)
    wr.octets(arr.tobytes())
    return wr.bytes()


def serialize_compressed_image(data: bytes, fmt: str, stamp: float, frame_id: str = "camera") -> bytes:
    """``sensor_msgs/msg/CompressedImage`` CDR (little endian, with the encapsulation header)."""
    wr = _Writer()
    wr.header(stamp, frame_id)
    wr.string(fmt)
    wr.octets(bytes(data))
    return wr.bytes()
