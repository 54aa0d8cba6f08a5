"""service.ros2_cdr against pycdr2 on generated sensor_msgs/Image and CompressedImage messages."""

from __future__ import annotations

import contextlib

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pycdr2 import Endianness

from service import ros2_cdr
from tests.service._ros2_msgs import CompressedImage, Header, Image, Time

RNG = np.random.default_rng(5)


def _image_msg(encoding: str, h: int, w: int, pad: int = 0, big: bool = False, frame_id: str = "cam"):
    ch, depth = ros2_cdr.PIXEL_FORMATS[encoding]
    dtype = np.uint16 if depth == 2 else np.uint8
    shape = (h, w, ch) if ch > 1 else (h, w)
    pixels = RNG.integers(0, 65535 if depth == 2 else 255, size=shape, dtype=dtype)
    row = pixels.astype(">u2" if big else "<u2").tobytes() if depth == 2 else pixels.tobytes()
    rows = np.frombuffer(row, np.uint8).reshape(h, -1)
    data = np.concatenate([rows, np.full((h, pad), 0xAB, np.uint8)], axis=1).tobytes()
    step = w * ch * depth + pad
    msg = Image(Header(Time(1_700_000_000, 123_456_789), frame_id), h, w, encoding, int(big), step, data)
    return msg, pixels


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "mono8", "mono16", "bgra8", "16UC1"])
@pytest.mark.parametrize("endianness", [Endianness.Little, Endianness.Big])
@pytest.mark.parametrize("pad", [0, 3])
def test_image_matches_pycdr2(encoding, endianness, pad):
    msg, pixels = _image_msg(encoding, 7, 5, pad=pad, big=endianness == Endianness.Big)
    buf = msg.serialize(endianness=endianness)
    ref = Image.deserialize(buf)
    got = ros2_cdr.parse_image(buf)
    assert (got.height, got.width, got.encoding, got.step, got.frame_id) == (
        ref.height, ref.width, ref.encoding, ref.step, ref.header.frame_id)
    assert got.stamp == pytest.approx(ref.header.stamp.sec + ref.header.stamp.nanosec * 1e-9)
    assert bytes(got.data) == ref.data
    arr = ros2_cdr.image_array(got)
    np.testing.assert_array_equal(arr, pixels)
    # zero copy: the array's memory lies inside the payload buffer
    base = np.frombuffer(buf, np.uint8)
    start = arr.__array_interface__["data"][0] - base.__array_interface__["data"][0]
    assert 0 < start < len(buf)


def test_vga_rgb8_is_a_view():
    msg, pixels = _image_msg("rgb8", 480, 640)
    buf = msg.serialize()
    arr = ros2_cdr.image_array(ros2_cdr.parse_image(buf))
    assert arr.shape == (480, 640, 3) and not arr.flags.owndata
    np.testing.assert_array_equal(arr, pixels)


@pytest.mark.parametrize("fmt,ext", [("jpeg", ".jpg"), ("png", ".png")])
def test_compressed_matches_pycdr2(fmt, ext):
    img = RNG.integers(0, 255, size=(48, 64, 3), dtype=np.uint8)
    ok, enc = cv2.imencode(ext, img)
    assert ok
    msg = CompressedImage(Header(Time(12, 5), "camera_optical"), fmt, enc.tobytes())
    buf = msg.serialize()
    ref = CompressedImage.deserialize(buf)
    got = ros2_cdr.parse_compressed_image(buf)
    assert got.format == ref.format == fmt and got.frame_id == ref.header.frame_id
    assert bytes(got.data) == ref.data
    decoded = cv2.imdecode(np.frombuffer(got.data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert decoded.shape == img.shape


@settings(max_examples=60, deadline=None)
@given(
    frame_id=st.text(max_size=40),
    h=st.integers(1, 9),
    w=st.integers(1, 9),
    pad=st.integers(0, 5),
    encoding=st.sampled_from(sorted(ros2_cdr.PIXEL_FORMATS)),
    sec=st.integers(-(2**31), 2**31 - 1),
    nanosec=st.integers(0, 999_999_999),
)
def test_property_round_trip(frame_id, h, w, pad, encoding, sec, nanosec):
    msg, pixels = _image_msg(encoding, h, w, pad=pad, frame_id=frame_id)
    msg.header.stamp = Time(sec, nanosec)
    buf = msg.serialize()
    got = ros2_cdr.parse_image(buf)
    assert got.frame_id == frame_id
    assert got.stamp == pytest.approx(sec + nanosec * 1e-9)
    np.testing.assert_array_equal(ros2_cdr.image_array(got), pixels)


def test_every_truncation_is_rejected():
    msg, _ = _image_msg("mono8", 3, 4)
    buf = msg.serialize()
    for n in range(len(buf)):
        with pytest.raises(ros2_cdr.CdrError):
            ros2_cdr.image_array(ros2_cdr.parse_image(buf[:n]))


@pytest.mark.parametrize(
    "mutate,reason",
    [
        (lambda m: setattr(m, "encoding", "yuv422"), "unsupported image encoding"),
        (lambda m: setattr(m, "step", 1), "step"),
        (lambda m: setattr(m, "height", 99), "data has"),
        (lambda m: setattr(m, "width", 0), "empty"),
    ],
)
def test_bad_images_named(mutate, reason):
    msg, _ = _image_msg("rgb8", 3, 4)
    mutate(msg)
    with pytest.raises(ros2_cdr.CdrError, match=reason):
        ros2_cdr.image_array(ros2_cdr.parse_image(msg.serialize()))


def test_bad_encapsulation_and_random_bytes():
    with pytest.raises(ros2_cdr.CdrError, match="encapsulation"):
        ros2_cdr.parse_image(b"\x00\x02\x00\x00" + bytes(40))
    rng = np.random.default_rng(0)
    for _ in range(2000):
        blob = rng.integers(0, 256, size=int(rng.integers(0, 200)), dtype=np.uint8).tobytes()
        with contextlib.suppress(ros2_cdr.CdrError):
            ros2_cdr.image_array(ros2_cdr.parse_image(blob))
        with contextlib.suppress(ros2_cdr.CdrError):
            ros2_cdr.parse_compressed_image(blob)


def test_rmw_attachment_round_trip():
    att = ros2_cdr.build_rmw_attachment(42, 1_700_000_000_123_456_789, b"\x01" * 16)
    assert len(att) == 33
    parsed = ros2_cdr.parse_rmw_attachment(att)
    assert (parsed.sequence_number, parsed.source_timestamp_ns) == (42, 1_700_000_000_123_456_789)
    assert parsed.gid == b"\x01" * 16
    with pytest.raises(ros2_cdr.CdrError):
        ros2_cdr.parse_rmw_attachment(att[:-1])
    with pytest.raises(ros2_cdr.CdrError):
        ros2_cdr.parse_rmw_attachment(att[:16] + b"\x08" + att[17:])


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "mono8", "mono16"])
@pytest.mark.parametrize("frame_id", ["", "cam", "camera_optical_frame"])
def test_serialize_image_is_what_pycdr2_reads(encoding, frame_id):
    _, pixels = _image_msg(encoding, 5, 7)
    buf = ros2_cdr.serialize_image(pixels, encoding, 1700000000.5, frame_id)
    ref = Image.deserialize(buf)
    assert (ref.height, ref.width, ref.encoding, ref.header.frame_id) == (5, 7, encoding, frame_id)
    assert (ref.header.stamp.sec, ref.header.stamp.nanosec) == (1700000000, 500_000_000)
    np.testing.assert_array_equal(ros2_cdr.image_array(ros2_cdr.parse_image(buf)), pixels)
    assert buf == Image.deserialize(buf).serialize()  # byte-identical to pycdr2's own encoding


def test_serialize_compressed_is_what_pycdr2_reads():
    buf = ros2_cdr.serialize_compressed_image(b"\xff\xd8abc", "jpeg", 3.25, "c")
    ref = CompressedImage.deserialize(buf)
    assert (ref.format, ref.data, ref.header.frame_id) == ("jpeg", b"\xff\xd8abc", "c")
    assert ref.header.stamp.nanosec == 250_000_000
    assert buf == ref.serialize()


def test_rmw_attachments_of_both_forms_from_the_zenoh_ext_serializer():
    """rmw_zenoh >= 0.2.4 writes (int64, int64, 16 bytes), 0.2.0-0.2.3 the same after string keys: encoded here by
    zenoh-python's own zenoh-ext serializer, not by us."""
    from zenoh.ext import Int64, z_serialize

    gid = bytes(range(16))
    plain = z_serialize((Int64(42), Int64(1_700_000_000_123_456_789), gid)).to_bytes()
    keyed = z_serialize(("sequence_number", Int64(42), "source_timestamp", Int64(1_700_000_000_123_456_789),
                         "source_gid", gid)).to_bytes()
    assert (len(plain), len(keyed)) == (33, 77)
    assert plain == ros2_cdr.build_rmw_attachment(42, 1_700_000_000_123_456_789, gid)
    for att in (plain, keyed):
        a = ros2_cdr.parse_rmw_attachment(att)
        assert (a.sequence_number, a.source_timestamp_ns, a.gid) == (42, 1_700_000_000_123_456_789, gid)
    for bad in (keyed[:-1], keyed[:20], keyed.replace(b"source_gid", b"source_gix")):
        with pytest.raises(ros2_cdr.CdrError):
            ros2_cdr.parse_rmw_attachment(bad)
