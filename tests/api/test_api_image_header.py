"""api.image_header: container sniffing and width x height from header bytes, checked against OpenCV's encoders."""

from __future__ import annotations

import struct

import cv2
import numpy as np
import pytest

from api import image_header as ih


def _encode(ext: str, w: int, h: int, params=()) -> bytes:
    rng = np.random.default_rng(w * 7 + h)
    img = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    ok, buf = cv2.imencode(ext, img, list(params))
    assert ok
    return buf.tobytes()


@pytest.mark.parametrize("ext,kind,params", [
    (".jpg", "jpeg", ()),
    (".png", "png", ()),
    (".webp", "webp", (cv2.IMWRITE_WEBP_QUALITY, 80)),     # lossy: VP8
    (".webp", "webp", (cv2.IMWRITE_WEBP_QUALITY, 101)),    # lossless: VP8L
])
@pytest.mark.parametrize("w,h", [(1, 1), (64, 32), (641, 479), (4000, 3)])
def test_dimensions_match_the_encoder(ext, kind, params, w, h):
    data = _encode(ext, w, h, params)
    assert ih.sniff(data) == kind
    assert ih.dimensions(data) == (kind, w, h)


def test_vp8x_extended_header():
    # VP8X chunk: flags (4 bytes), canvas width-1 and height-1 as 24-bit little endian
    chunk = b"VP8X" + struct.pack("<I", 10) + b"\x00\x00\x00\x00" + (29999).to_bytes(3, "little") + \
        (19999).to_bytes(3, "little")
    data = b"RIFF" + struct.pack("<I", 4 + len(chunk)) + b"WEBP" + chunk
    assert ih.dimensions(data) == ("webp", 30000, 20000)


def test_jpeg_bomb_header_read_without_decoding():
    small = _encode(".jpg", 16, 16)
    sof = small.index(b"\xff\xc0")
    bomb = bytearray(small)
    bomb[sof + 5: sof + 9] = struct.pack(">HH", 30000, 30000)
    assert ih.dimensions(bytes(bomb)) == ("jpeg", 30000, 30000)


@pytest.mark.parametrize("data", [b"", b"\xff\xd8\xff", b"GIF89a" + b"\0" * 20, b"RIFF\xff\xff\xff\x00WEBPVP8 ",
                                  b"\x89PNG\r\n\x1a\n" + b"\0" * 30])
def test_malformed_headers_raise(data):
    with pytest.raises(ih.HeaderError):
        ih.dimensions(data)


def test_truncated_files_raise():
    for ext in (".jpg", ".png", ".webp"):
        data = _encode(ext, 32, 32)
        with pytest.raises(ih.HeaderError):
            ih.dimensions(data[: len(data) // 2])
