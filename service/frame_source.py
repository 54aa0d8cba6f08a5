"""Frame sources for the offline tools (``run-sequence``, ``replay``): one way to read a sequence of frames.

``open_frame_source(src)`` accepts

- a directory: every image file in it (by extension), in sorted file-name order;
- a ``sequence.txt`` (or any ``*.txt``) listing: one path per line, relative to the listing's folder
  (absolute paths allowed; blank lines and lines starting with ``#`` are ignored);
- a glob pattern (``frames/*.png``): the matching image files, sorted;
- a video file (anything OpenCV's ``VideoCapture`` opens: ``.mp4``, ``.avi``, ...);
- a bag (``service.bag_source``): a rosbag2 folder (MCAP or sqlite3 storage), a ``.mcap`` / ``.db3`` file or a
  ROS 1 ``.bag``; ``topic`` picks the image topic (default: the only one), ``odom_topic`` attaches poses.

``frame_info(i)`` gives frame ``i``'s recorded stamp and pose (bags; None elsewhere) once it was yielded.

Frames come out as BGR ``uint8`` (grey images are converted to 3 channels).

Unreadable frames: a listed image that is missing or that OpenCV cannot decode raises ``FrameSourceError``
naming the file (a sequence with a silent hole would shift every later frame index against the ground truth).
``skip_unreadable=True`` logs a warning and skips it instead; indices then still count positions in the listing,
so ``frame`` indices keep matching ``sequence.txt``.
"""

from __future__ import annotations

import glob as globlib
import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

log = logging.getLogger(__name__)

IMAGE_EXTENSIONS = frozenset({".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp"})
VIDEO_EXTENSIONS = frozenset({".mp4", ".avi", ".mov", ".mkv", ".webm", ".mpg", ".mpeg", ".m4v", ".wmv"})


class FrameSourceError(ValueError):
    """A frame source cannot be opened, or one of its frames cannot be read (the message names it)."""


def _to_bgr(image: np.ndarray) -> np.ndarray:
    if image.dtype != np.uint8:
        # 16-bit PNG / TIFF: scale to 8 bit
        image = cv2.convertScaleAbs(image, alpha=255.0 / max(float(image.max()), 1.0))
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return image


def read_image(path: str | Path) -> np.ndarray:
    """One image file as BGR uint8; ``FrameSourceError`` naming the file when it is missing or undecodable."""
    p = Path(path)
    if not p.is_file():
        raise FrameSourceError(f"frame not found: {p}")
    data = np.fromfile(str(p), dtype=np.uint8)
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if image is None:
        raise FrameSourceError(f"cannot decode image: {p}")
    return _to_bgr(image)


@dataclass(frozen=True)
class FrameInfo:
    """What a recording knows about a frame besides its pixels."""

    stamp: float | None = None  # capture stamp, seconds since the epoch
    pose: tuple[float, float, float, float] | None = None  # x, y, z (m), yaw (rad)


class FrameSource:
    """A finite, re-iterable sequence of frames: ``len()`` and iteration over ``(index, source_name, bgr)``."""

    def __len__(self) -> int:  # pragma: no cover - abstract
        raise NotImplementedError

    def frame_info(self, i: int) -> FrameInfo:
        """Stamp and pose of frame ``i`` when the source records them (bags), else empty."""
        return FrameInfo()

    def __iter__(self) -> Iterator[tuple[int, str, np.ndarray]]:  # pragma: no cover - abstract
        raise NotImplementedError


@dataclass
class ImageListSource(FrameSource):
    """A list of image files (from a directory, a listing or a glob). ``names`` are what the JSONL reports."""

    paths: list[Path]
    names: list[str]
    skip_unreadable: bool = False
    skipped: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, i: int) -> np.ndarray:
        return read_image(self.paths[i])

    def __iter__(self) -> Iterator[tuple[int, str, np.ndarray]]:
        for i, (path, name) in enumerate(zip(self.paths, self.names, strict=True)):
            try:
                image = read_image(path)
            except FrameSourceError as exc:
                if not self.skip_unreadable:
                    raise
                log.warning("skipping frame %d: %s", i, exc)
                self.skipped.append(name)
                continue
            yield i, name, image


@dataclass
class VideoSource(FrameSource):
    """A video file read with OpenCV; source names are ``<file>#<frame index>``."""

    path: Path
    _length: int = -1

    def __post_init__(self) -> None:
        cap = cv2.VideoCapture(str(self.path))
        try:
            if not cap.isOpened():
                raise FrameSourceError(f"cannot open video: {self.path}")
            self._length = max(int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), 0)
        finally:
            cap.release()

    def __len__(self) -> int:
        return self._length

    def __iter__(self) -> Iterator[tuple[int, str, np.ndarray]]:
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise FrameSourceError(f"cannot open video: {self.path}")
        try:
            i = 0
            while True:
                ok, image = cap.read()
                if not ok or image is None:
                    break
                yield i, f"{self.path.name}#{i}", _to_bgr(image)
                i += 1
        finally:
            cap.release()


def _is_image(p: Path) -> bool:
    return p.suffix.lower() in IMAGE_EXTENSIONS


def _listing(path: Path, skip_unreadable: bool) -> ImageListSource:
    base = path.parent
    paths: list[Path] = []
    names: list[str] = []
    for line in path.read_text().splitlines():
        entry = line.strip()
        if not entry or entry.startswith("#"):
            continue
        p = Path(entry)
        paths.append(p if p.is_absolute() else base / p)
        names.append(entry)
    if not paths:
        raise FrameSourceError(f"frame listing is empty: {path}")
    return ImageListSource(paths, names, skip_unreadable)


def open_frame_source(src: str | Path, skip_unreadable: bool = False, topic: str | None = None,
                      odom_topic: str | None = None) -> FrameSource:
    """Open ``src`` (directory, ``*.txt`` listing, glob, video file or bag); ``FrameSourceError`` when nothing
    fits. ``topic`` / ``odom_topic`` are for bags only."""
    from service.bag_source import BagSource, is_bag

    s = str(src)
    path = Path(s)
    if path.exists() and is_bag(path):
        return BagSource(path, topic, odom_topic, skip_unreadable)
    if topic is not None or odom_topic is not None:
        raise FrameSourceError(f"--topic / --odom-topic are for bags (rosbag2 folder, .mcap, .db3, .bag): {s}")
    if path.is_dir():
        listing = path / "sequence.txt"
        files = sorted((p for p in path.iterdir() if p.is_file() and _is_image(p)), key=lambda p: p.name)
        if not files and listing.is_file():
            return _listing(listing, skip_unreadable)
        if not files:
            raise FrameSourceError(f"no image files in directory: {path}")
        return ImageListSource(files, [p.name for p in files], skip_unreadable)
    if path.is_file():
        suffix = path.suffix.lower()
        if suffix == ".txt":
            return _listing(path, skip_unreadable)
        if suffix in VIDEO_EXTENSIONS:
            return VideoSource(path)
        if _is_image(path):
            return ImageListSource([path], [path.name], skip_unreadable)
        return VideoSource(path)  # let OpenCV try; raises FrameSourceError naming it
    if globlib.has_magic(s):
        files = sorted(Path(p) for p in globlib.glob(s, recursive=True) if _is_image(Path(p)))
        if not files:
            raise FrameSourceError(f"glob matches no image files: {s}")
        return ImageListSource(files, [str(p) for p in files], skip_unreadable)
    raise FrameSourceError(f"frame source not found: {s}")
