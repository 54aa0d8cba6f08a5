"""service.frame_source: directory, listing, glob and video sources on generated images."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from service.frame_source import FrameSourceError, open_frame_source


def _write_frames(folder, n=5, shape=(24, 32)):
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    frames = []
    for i in range(n):
        img = rng.integers(0, 255, size=(*shape, 3), dtype=np.uint8)
        cv2.imwrite(str(folder / f"f{i:03d}.png"), img)
        frames.append(img)
    return frames


def test_directory_is_sorted_by_name(tmp_path):
    frames = _write_frames(tmp_path / "d")
    (tmp_path / "d" / "notes.md").write_text("not an image")
    src = open_frame_source(tmp_path / "d")
    assert len(src) == 5
    out = list(src)
    assert [i for i, _, _ in out] == list(range(5))
    assert [n for _, n, _ in out] == [f"f{i:03d}.png" for i in range(5)]
    for (_, _, img), ref in zip(out, frames, strict=True):
        np.testing.assert_array_equal(img, ref)


def test_listing_relative_paths_comments_and_grey(tmp_path):
    _write_frames(tmp_path / "a", n=3)
    cv2.imwrite(str(tmp_path / "a" / "grey.png"), np.full((10, 12), 7, np.uint8))
    (tmp_path / "sequence.txt").write_text("# comment\na/f002.png\n\na/f000.png\na/grey.png\n")
    src = open_frame_source(tmp_path / "sequence.txt")
    names = [n for _, n, _ in src]
    assert names == ["a/f002.png", "a/f000.png", "a/grey.png"]
    grey = list(src)[2][2]
    assert grey.shape == (10, 12, 3) and grey.dtype == np.uint8 and int(grey[0, 0, 0]) == 7
    # a directory holding only a listing reads the listing
    assert len(open_frame_source(tmp_path)) == 3


def test_glob(tmp_path):
    _write_frames(tmp_path / "g", n=4)
    src = open_frame_source(str(tmp_path / "g" / "f00[13].png"))
    assert len(src) == 2


def test_unreadable_frame_is_named_or_skipped(tmp_path):
    _write_frames(tmp_path / "b", n=3)
    (tmp_path / "b" / "f001.png").write_bytes(b"not a png")
    with pytest.raises(FrameSourceError, match="f001.png"):
        list(open_frame_source(tmp_path / "b"))
    src = open_frame_source(tmp_path / "b", skip_unreadable=True)
    assert [i for i, _, _ in src] == [0, 2]  # indices keep their positions in the listing
    (tmp_path / "list.txt").write_text("b/missing.png\n")
    with pytest.raises(FrameSourceError, match="missing.png"):
        list(open_frame_source(tmp_path / "list.txt"))


def test_missing_and_empty_sources(tmp_path):
    with pytest.raises(FrameSourceError, match="not found"):
        open_frame_source(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FrameSourceError, match="no image files"):
        open_frame_source(tmp_path / "empty")
    with pytest.raises(FrameSourceError, match="glob"):
        open_frame_source(str(tmp_path / "*.png"))


def test_video_file(tmp_path):
    path = tmp_path / "v.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (32, 24))
    if not writer.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG video")
    for i in range(6):
        writer.write(np.full((24, 32, 3), i * 40, np.uint8))
    writer.release()
    src = open_frame_source(path)
    out = list(src)
    assert len(out) == 6 and len(src) == 6
    assert out[3][1] == "v.avi#3" and out[3][2].shape == (24, 32, 3)
    (tmp_path / "bad.mp4").write_bytes(b"junk")
    with pytest.raises(FrameSourceError, match="bad.mp4"):
        open_frame_source(tmp_path / "bad.mp4")
