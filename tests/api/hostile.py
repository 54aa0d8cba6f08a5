"""Hostile inputs for the API tests: decompression bombs (headers claiming huge images), resident memory."""

from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np


def bomb_jpeg(width: int = 30000, height: int = 30000) -> bytes:
    """A valid small JPEG (a few hundred bytes) whose SOF header claims ``width`` x ``height`` pixels: libjpeg
    allocates and decodes the full claimed size (measured: 30000 x 30000 takes 25 s and 5 GB)."""
    data = bytearray(cv2.imencode(".jpg", np.full((64, 64, 3), 127, np.uint8))[1].tobytes())
    i = data.index(b"\xff\xc0")
    data[i + 5:i + 9] = struct.pack(">HH", height, width)
    return bytes(data)


def bomb_png(width: int = 30000, height: int = 30000) -> bytes:
    """A PNG with a correct IHDR (CRC included) claiming ``width`` x ``height`` grey pixels, a small IDAT and IEND."""
    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\x00" * 4096))
            + chunk(b"IEND", b""))


def bomb_webp(width: int = 16000, height: int = 16000) -> bytes:
    """A WebP (VP8X extended header) claiming ``width`` x ``height``."""
    vp8x = b"VP8X" + struct.pack("<I", 10) + b"\x00\x00\x00\x00" + (width - 1).to_bytes(3, "little") \
        + (height - 1).to_bytes(3, "little")
    body = b"WEBP" + vp8x
    return b"RIFF" + struct.pack("<I", len(body)) + body


def rss_mb(pid: int | str = "self") -> float:
    """Resident set size of a process in MiB, from /proc/<pid>/status (VmRSS)."""
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc status")
