"""Compressed image headers on the wire: which container (JPEG / PNG / WebP) and its width x height, read from the
header bytes alone (no pixel decoding), so that every path that decodes an image (frames, lookups, ROS 2
payloads) can refuse a decompression bomb in microseconds, before the codec allocates anything.

Used by ``service.frame_decoding`` (ingest) and ``api.query`` (lookups). Errors are ``HeaderError`` with a short
reason; the callers map it to their own error model (ingest reject reason ``corrupt_image``, HTTP / Zenoh 400).
"""

from __future__ import annotations

import struct

__all__ = ["HeaderError", "KINDS", "sniff", "dimensions", "jpeg_dimensions", "png_dimensions", "webp_dimensions"]

#: the containers semslam decodes (OpenCV's imdecode reads all three)
KINDS = ("jpeg", "png", "webp")

_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
_STANDALONE = frozenset(range(0xD0, 0xD8)) | {0x01}
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_IEND = b"\x00\x00\x00\x00IEND\xaeB`\x82"


class HeaderError(ValueError):
    """The bytes are not a well-formed image of the kind they claim (or of any kind ``sniff`` knows)."""


def sniff(buf) -> str | None:
    """``"jpeg"``, ``"png"``, ``"webp"`` from the first bytes (magic numbers), else None."""
    head = bytes(memoryview(buf)[:16])
    if head.startswith(b"\xff\xd8\xff"):
        return "jpeg"
    if head.startswith(_PNG_SIGNATURE):
        return "png"
    if len(head) >= 12 and head[:4] == b"RIFF" and head[8:12] == b"WEBP":
        return "webp"
    return None


def jpeg_dimensions(buf) -> tuple[int, int]:
    """(width, height) from the SOF segment. ``HeaderError`` if the JPEG structure is broken or truncated (no
    end-of-image marker). Walks the segment headers only (a handful per file)."""
    mv = memoryview(buf)
    n = len(mv)
    if n < 4 or mv[0] != 0xFF or mv[1] != 0xD8 or mv[2] != 0xFF:
        raise HeaderError("JPEG does not start with SOI")
    end = n
    while end > 2 and mv[end - 1] == 0:  # tolerate zero padding after EOI
        end -= 1
    if end < 4 or mv[end - 2] != 0xFF or mv[end - 1] != 0xD9:
        raise HeaderError("JPEG has no EOI marker (truncated?)")
    pos = 2
    while pos + 4 <= end:
        if mv[pos] != 0xFF:
            raise HeaderError(f"JPEG marker expected at byte {pos}")
        marker = mv[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in _STANDALONE:
            pos += 2
            continue
        length = (mv[pos + 2] << 8) | mv[pos + 3]
        if length < 2 or pos + 2 + length > end:
            raise HeaderError(f"JPEG segment 0x{marker:02x} length {length} runs past the end")
        if marker in _SOF:
            if length < 7:
                raise HeaderError("JPEG SOF segment too short")
            height = (mv[pos + 5] << 8) | mv[pos + 6]
            width = (mv[pos + 7] << 8) | mv[pos + 8]
            if width == 0 or height == 0:
                raise HeaderError(f"JPEG size {width}x{height}")
            return width, height
        if marker == 0xDA:  # start of scan before any SOF
            break
        pos += 2 + length
    raise HeaderError("JPEG has no SOF segment")


def png_dimensions(buf) -> tuple[int, int]:
    """(width, height) from IHDR; ``HeaderError`` without signature, IHDR or the final IEND chunk."""
    b = bytes(memoryview(buf)[:24])
    if len(b) < 24 or b[:8] != _PNG_SIGNATURE or b[12:16] != b"IHDR":
        raise HeaderError("PNG signature / IHDR missing")
    if bytes(memoryview(buf)[-12:]) != _PNG_IEND:
        raise HeaderError("PNG has no IEND chunk (truncated?)")
    width, height = struct.unpack(">II", b[16:24])
    if width == 0 or height == 0:
        raise HeaderError(f"PNG size {width}x{height}")
    return width, height


def webp_dimensions(buf) -> tuple[int, int]:
    """(width, height) of a WebP file (RIFF container; first chunk VP8 lossy, VP8L lossless or VP8X extended,
    per the WebP container specification). ``HeaderError`` when the RIFF size does not fit the bytes."""
    mv = memoryview(buf)
    n = len(mv)
    head = bytes(mv[:30])
    if n < 20 or head[:4] != b"RIFF" or head[8:12] != b"WEBP":
        raise HeaderError("WebP RIFF header missing")
    riff_size = struct.unpack("<I", head[4:8])[0]
    if riff_size + 8 > n:
        raise HeaderError(f"WebP RIFF size {riff_size + 8} above the {n} bytes received (truncated?)")
    chunk = head[12:16]
    if chunk == b"VP8 " and len(head) >= 30:
        if head[23:26] != b"\x9d\x01\x2a":
            raise HeaderError("WebP VP8 frame without its start code")
        width = struct.unpack("<H", head[26:28])[0] & 0x3FFF
        height = struct.unpack("<H", head[28:30])[0] & 0x3FFF
    elif chunk == b"VP8L" and len(head) >= 25:
        if head[20] != 0x2F:
            raise HeaderError("WebP VP8L chunk without its signature byte")
        bits = struct.unpack("<I", head[21:25])[0]
        width = (bits & 0x3FFF) + 1
        height = ((bits >> 14) & 0x3FFF) + 1
    elif chunk == b"VP8X" and len(head) >= 30:
        width = 1 + int.from_bytes(head[24:27], "little")
        height = 1 + int.from_bytes(head[27:30], "little")
    else:
        raise HeaderError(f"WebP first chunk {chunk!r} is not VP8 / VP8L / VP8X")
    if width == 0 or height == 0:
        raise HeaderError(f"WebP size {width}x{height}")
    return width, height


_BY_KIND = {"jpeg": jpeg_dimensions, "png": png_dimensions, "webp": webp_dimensions}


def dimensions(buf, kind: str | None = None) -> tuple[str, int, int]:
    """``(kind, width, height)`` of a compressed image; ``kind`` None: sniffed from the magic bytes.
    ``HeaderError`` for unknown or malformed containers."""
    kind = kind or sniff(buf)
    if kind not in _BY_KIND:
        raise HeaderError(f"not a JPEG, PNG or WebP image (starts with 0x{bytes(memoryview(buf)[:8]).hex()})")
    width, height = _BY_KIND[kind](buf)
    return kind, width, height
