"""service.frame_decoding: native / ROS 2 frames are checked on receive and decoded on the worker."""

from __future__ import annotations

import contextlib

import cv2
import numpy as np
import pytest

from service import frame_decoding as fd
from service import ros2_cdr
from tests.service._ros2_msgs import CompressedImage, Header, Image, Time

LIMITS = fd.Limits()
RNG = np.random.default_rng(1)
IMG = RNG.integers(0, 255, size=(48, 64, 3), dtype=np.uint8)
JPEG = cv2.imencode(".jpg", IMG)[1].tobytes()
PNG = cv2.imencode(".png", IMG)[1].tobytes()
ATT = fd.pack_attachment(7, 1700000000.25)


def test_attachment_layout():
    att = fd.pack_attachment(3, 12.5, 640, 480, fd.PixelFormat.RGB8)
    assert len(att) == 32 and att[:4] == b"SSF\x01"
    assert int.from_bytes(att[4:12], "little") == 3
    assert np.frombuffer(att[12:20], "<f8")[0] == 12.5
    assert int.from_bytes(att[20:24], "little") == 640 and int.from_bytes(att[24:28], "little") == 480
    assert att[28] == 3
    assert fd.parse_attachment(att) == fd.FrameAttachment(3, 12.5, 640, 480, 3)


@pytest.mark.parametrize("payload,encoding", [(JPEG, "image/jpeg"), (PNG, "image/png")])
def test_compressed_round_trip(payload, encoding):
    p = fd.check_native("r1", payload, encoding, ATT, LIMITS)
    assert (p.seq, p.stamp, p.width, p.height) == (7, 1700000000.25, 64, 48)
    img = fd.decode_pixels(p)
    assert img.shape == IMG.shape and img.dtype == np.uint8
    if encoding == "image/png":
        np.testing.assert_array_equal(img, IMG)


@pytest.mark.parametrize(
    "fmt,arr,expect",
    [
        (fd.PixelFormat.BGR8, IMG, IMG),
        (fd.PixelFormat.RGB8, IMG[:, :, ::-1].copy(), IMG),
        (fd.PixelFormat.MONO8, IMG[:, :, 0].copy(), IMG[:, :, 0]),
        (fd.PixelFormat.MONO16, IMG[:, :, 0].astype(np.uint16) << 8, IMG[:, :, 0]),
        (fd.PixelFormat.BGRA8, np.dstack([IMG, np.full(IMG.shape[:2], 255, np.uint8)]), IMG),
    ],
)
def test_raw_formats(fmt, arr, expect):
    att = fd.pack_attachment(1, 2.0, arr.shape[1], arr.shape[0], fmt)
    p = fd.check_native("r1", arr.astype("<u2" if arr.dtype == np.uint16 else np.uint8).tobytes(), fd.ENCODING_RAW,
                        att, LIMITS)
    np.testing.assert_array_equal(fd.decode_pixels(p), expect)


def _reason(fn, *a):
    with pytest.raises(fd.Rejected) as ei:
        p = fn(*a)
        fd.decode_pixels(p)
    return ei.value.reason


def test_native_rejections():
    raw_att = fd.pack_attachment(1, 2.0, 64, 48, fd.PixelFormat.BGR8)
    cases = {
        "empty_payload": (b"", "image/jpeg", ATT),
        "payload_too_large": (b"\xff" * 2048, "image/jpeg", ATT),
        "unknown_encoding": (JPEG, "text/plain", ATT),
        "bad_attachment": (IMG.tobytes(), fd.ENCODING_RAW, None),
        "corrupt_image": (JPEG[: len(JPEG) // 2], "image/jpeg", ATT),
        "raw_size_mismatch": (IMG.tobytes()[:-1], fd.ENCODING_RAW, raw_att),
        "unsupported_pixel_format": (IMG.tobytes(), fd.ENCODING_RAW, fd.pack_attachment(1, 2.0, 64, 48, 99)),
    }
    small = fd.Limits(max_payload_bytes=1024)
    for reason, (payload, enc, att) in cases.items():
        lim = small if reason == "payload_too_large" else LIMITS
        assert _reason(fd.check_native, "r1", payload, enc, att, lim) == reason, reason
    assert _reason(fd.check_native, "r1", JPEG, "image/jpeg", ATT[:-1], LIMITS) == "bad_attachment"
    assert _reason(fd.check_native, "r1", JPEG, "image/jpeg", b"XXX" + ATT[3:], LIMITS) == "bad_attachment"
    assert _reason(fd.check_native, "r1", PNG[:-20], "image/png", ATT, LIMITS) == "corrupt_image"
    assert _reason(fd.check_native, "r1", b"GIF89a" + bytes(64), "zenoh/bytes", None, LIMITS) == "unknown_encoding"
    with pytest.raises(fd.Rejected) as ei:
        fd.check_native("r1", JPEG[:100], "image/jpeg", ATT, LIMITS)
    assert ei.value.seq == 7  # the sequence number read before the rejection (for the missing count)
    assert _reason(fd.check_native, "r1", JPEG, "image/jpeg", ATT, fd.Limits(max_image_pixels=100)) == "image_too_large"


def test_every_jpeg_truncation_is_rejected():
    for n in range(0, len(JPEG) - 1, 37):
        assert _reason(fd.check_native, "r1", JPEG[:n], "image/jpeg", ATT, LIMITS) in ("corrupt_image", "empty_payload")


def test_random_bytes_never_raise_anything_but_rejected():
    rng = np.random.default_rng(2)
    for i in range(3000):
        blob = rng.integers(0, 256, size=int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
        if i % 3 == 0:
            blob = JPEG[:2] + blob  # starts like a JPEG
        enc = ("image/jpeg", "image/png", fd.ENCODING_RAW)[i % 3]
        with contextlib.suppress(fd.Rejected):
            fd.decode_pixels(fd.check_native("r1", blob, enc, ATT, LIMITS))


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "mono8", "mono16"])
def test_ros2_image(encoding):
    if encoding == "mono16":
        px, expect = IMG[:, :, 0].astype(np.uint16) << 8, IMG[:, :, 0]
    elif encoding == "mono8":
        px, expect = IMG[:, :, 0], IMG[:, :, 0]
    elif encoding == "rgb8":
        px, expect = IMG[:, :, ::-1], IMG
    else:
        px, expect = IMG, IMG
    ch = 1 if px.ndim == 2 else 3
    data = np.ascontiguousarray(px).astype("<u2" if px.dtype == np.uint16 else np.uint8).tobytes()
    msg = Image(Header(Time(5, 500_000_000), "cam"), 48, 64, encoding, 0, 64 * ch * px.itemsize, data)
    att = ros2_cdr.build_rmw_attachment(11, 5_500_000_000)
    p = fd.check_ros2("robot1", "image", msg.serialize(), att, LIMITS)
    assert (p.seq, p.stamp) == (11, 5.5)
    np.testing.assert_array_equal(fd.decode_pixels(p), expect)


@pytest.mark.parametrize("fmt,payload", [("jpeg", JPEG), ("png", PNG), ("rgb8; jpeg compressed bgr8", JPEG)])
def test_ros2_compressed(fmt, payload):
    msg = CompressedImage(Header(Time(1, 0), "cam"), fmt, payload)
    p = fd.check_ros2("robot1", "compressed", msg.serialize(), None, LIMITS)
    assert p.seq is None and p.stamp == 1.0 and p.warning is None
    assert fd.decode_pixels(p).shape == IMG.shape


def test_ros2_rejections():
    good = CompressedImage(Header(Time(1, 0), "cam"), "jpeg", JPEG).serialize()
    assert _reason(fd.check_ros2, "r", "compressed", good[: len(good) // 2], None, LIMITS) == "bad_cdr"
    tiff = CompressedImage(Header(Time(1, 0), "cam"), "tiff", b"II*\x00" + bytes(64)).serialize()
    assert _reason(fd.check_ros2, "r", "compressed", tiff, None, LIMITS) == "unknown_encoding"
    bayer = Image(Header(Time(1, 0), "cam"), 2, 2, "bayer_rggb8", 0, 2, bytes(4)).serialize()
    assert _reason(fd.check_ros2, "r", "image", bayer, None, LIMITS) == "unsupported_pixel_format"
    short = Image(Header(Time(1, 0), "cam"), 2, 2, "rgb8", 0, 6, bytes(11)).serialize()
    assert _reason(fd.check_ros2, "r", "image", short, None, LIMITS) == "bad_cdr"


def test_ros2_attachment_that_does_not_parse_falls_back_with_a_warning():
    good = CompressedImage(Header(Time(1, 0), "cam"), "jpeg", JPEG).serialize()
    p = fd.check_ros2("r", "compressed", good, b"\x01\x02", LIMITS)
    assert p.seq is None and p.warning == "bad_rmw_attachment"
    # a CompressedImage whose format says nothing: the container from the data's magic bytes
    p = fd.check_ros2("r", "compressed", CompressedImage(Header(Time(0, 0), "cam"), "", PNG).serialize(), None, LIMITS)
    assert p.kind == "png" and p.stamp is None


@pytest.mark.parametrize("encoding", ["", "zenoh/bytes", "application/octet-stream", "zenoh/bytes;x"])
@pytest.mark.parametrize("ext", [".jpg", ".png", ".webp"])
def test_untyped_payloads_are_sniffed_and_the_attachment_is_optional(encoding, ext):
    data = cv2.imencode(ext, IMG)[1].tobytes()
    p = fd.check_native("r1", data, encoding, None, LIMITS)
    assert p.kind == {".jpg": "jpeg", ".png": "png", ".webp": "webp"}[ext]
    assert (p.seq, p.stamp, p.width, p.height) == (None, None, 64, 48)
    assert fd.decode_pixels(p).shape == IMG.shape
    p = fd.check_native("r1", data, encoding, ATT, LIMITS)
    assert (p.seq, p.stamp) == (7, 1700000000.25)


def test_attachment_version_2_carries_a_pose_and_version_1_still_parses():
    att = fd.pack_attachment(3, 12.5, pose=(1.0, -2.0, 0.5, 0.25))
    assert len(att) == 64 and att[:4] == b"SSF\x02"
    a = fd.parse_attachment(att)
    assert (a.seq, a.stamp, a.pose) == (3, 12.5, (1.0, -2.0, 0.5, 0.25))
    assert fd.parse_attachment(fd.pack_attachment(3, 12.5)).pose is None
    assert fd.check_native("r1", JPEG, "image/jpeg", att, LIMITS).pose == (1.0, -2.0, 0.5, 0.25)
    for bad in (att[:-1], b"SSF\x01" + att[4:], b"SSF\x02" + att[4:32], att[:32] + np.array([np.nan] * 4).tobytes()):
        with pytest.raises(fd.Rejected, match="bad_attachment"):
            fd.parse_attachment(bad)


def test_readme_publisher_example_matches_the_attachment_layout():
    import re
    import struct

    import zenoh

    from tests.conftest import REPO

    doc = (REPO / "docs" / "ingest.md").read_text()
    assert 'struct.pack("<3sBQdIIB3x", b"SSF", 1, seq, time.time(), 0, 0, 0)' in doc
    assert struct.pack("<3sBQdIIB3x", b"SSF", 1, 42, 12.5, 0, 0, 0) == fd.pack_attachment(42, 12.5)
    conf = re.search(r"zenoh\.Config\.from_json5\('(.+?)'\s*\n\s*'(.+?)'\)", doc)
    zenoh.Config.from_json5(conf.group(1) + conf.group(2))
