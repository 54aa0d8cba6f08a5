"""Hostile inputs for the API tests: decompression bombs (headers claiming huge images), resident memory."""

from __future__ import annotations

import contextlib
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


class RecordingMapper:
    """A mapper stand-in whose lookup counts its calls and finds nothing (refused input must never reach it)."""

    def __init__(self) -> None:
        self.calls = 0

    def lookup(self, image=None, frame_id=None, k=5):
        self.calls += 1
        return []


def rss_mb(pid: int | str = "self") -> float:
    """Resident set size of a process in MiB, from /proc/<pid>/status (VmRSS)."""
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc status")


def raw_http(port: int, method: str, target: str, headers: dict[str, str] | None = None, body: bytes = b"",
             timeout: float = 3.0, chunked: bool = False) -> tuple[int, dict[str, str], bytes]:
    """One HTTP/1.1 request over a plain socket (any request line length, any body bytes, ``chunked``: sent with
    chunked transfer encoding; a ``Content-Length`` header given is sent as it is, whatever the body);
    (status, headers, body). ``timeout`` bounds the whole exchange (else ``TimeoutError``)."""
    import socket
    import time

    head = [f"{method} {target} HTTP/1.1", "Host: 127.0.0.1", "Connection: close"]
    head += [f"{k}: {v}" for k, v in (headers or {}).items()]
    if chunked:
        head.append("Transfer-Encoding: chunked")
        body = b"".join(b"%x\r\n%s\r\n" % (len(c), c) for c in (body[i:i + 4096] for i in range(0, len(body), 4096)))
        body += b"0\r\n\r\n"
    elif (body or method in ("POST", "PUT")) and "Content-Length" not in (headers or {}):
        head.append(f"Content-Length: {len(body)}")
    deadline = time.monotonic() + timeout
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        # the server may answer (and close) before taking the whole body
        with contextlib.suppress(BrokenPipeError, ConnectionResetError):
            s.sendall(("\r\n".join(head) + "\r\n\r\n").encode("latin-1") + body)
        data = b""
        while True:
            s.settimeout(max(0.01, deadline - time.monotonic()))
            try:
                chunk = s.recv(1 << 16)
            except ConnectionResetError:
                break
            if not chunk:
                break
            data += chunk
    head_raw, _, rest = data.partition(b"\r\n\r\n")
    lines = head_raw.decode("latin-1").split("\r\n")
    hdrs = {k.lower(): v for k, _, v in (line.partition(": ") for line in lines[1:])}
    if hdrs.get("transfer-encoding", "").lower() == "chunked":
        rest = _dechunk(rest)
    return int(lines[0].split()[1]), hdrs, rest


def _dechunk(data: bytes) -> bytes:
    out, i = b"", 0
    while True:
        j = data.index(b"\r\n", i)
        n = int(data[i:j], 16)
        if n == 0:
            return out
        out += data[j + 2:j + 2 + n]
        i = j + 4 + n
