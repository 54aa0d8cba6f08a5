"""Recorded robot data as a frame source: rosbag2 folders (MCAP or sqlite3 storage), single ``.mcap`` / ``.db3``
files and ROS 1 ``.bag`` files, read with the ``rosbags`` library (``rosbags.highlevel.AnyReader``).

* Images: ``sensor_msgs/msg/Image`` (the encodings of ``service.ros2_cdr.PIXEL_FORMATS``) and
  ``sensor_msgs/msg/CompressedImage`` (anything OpenCV decodes); the default topic is the bag's only image topic,
  else ``FrameSourceError`` lists them.
* Stamps: the message's ``header.stamp`` (the bag's record time when the header stamp is zero).
* Poses (``odom_topic``): ``nav_msgs/msg/Odometry`` on that topic, or, when the name is no topic of the bag, the
  ``tf2_msgs/msg/TFMessage`` transforms (``/tf``) whose ``child_frame_id`` is that name (the transform from its
  parent frame, not a chain). Each frame gets the pose nearest in time (x, y, z, yaw), None beyond
  ``max_pose_gap_s``.

``frame_info(i)`` gives the stamp and pose of frame ``i`` once iteration has yielded it.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from service import frame_decoding as fd
from service import ros2_cdr
from service.frame_source import FrameInfo, FrameSource, FrameSourceError, _to_bgr

log = logging.getLogger(__name__)

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
ODOMETRY = "nav_msgs/msg/Odometry"
TF = "tf2_msgs/msg/TFMessage"
BAG_SUFFIXES = frozenset({".mcap", ".db3", ".bag"})


def is_bag(path: Path) -> bool:
    """A rosbag2 folder (``metadata.yaml``, or ``.mcap`` / ``.db3`` files) or a ``.mcap`` / ``.db3`` / ``.bag``."""
    if path.is_dir():
        return (path / "metadata.yaml").is_file() or any(p.suffix in (".mcap", ".db3") for p in path.iterdir())
    return path.is_file() and path.suffix.lower() in BAG_SUFFIXES


def _yaw(q) -> float:
    """Yaw (rad) of a quaternion (ZYX convention)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _stamp(msg, record_ns: int) -> float:
    s = msg.header.stamp
    t = s.sec + s.nanosec * 1e-9
    return t if t > 0 else record_ns * 1e-9


class BagSource(FrameSource):
    """The frames of one image topic of a bag (see the module docstring)."""

    def __init__(self, path: str | Path, topic: str | None = None, odom_topic: str | None = None,
                 skip_unreadable: bool = False, max_pose_gap_s: float = 1.0) -> None:
        from rosbags.highlevel import AnyReader, AnyReaderError
        from rosbags.typesys import Stores, get_typestore

        self.path = Path(path)
        self.skip_unreadable = skip_unreadable
        self.skipped: list[str] = []
        self.max_pose_gap_s = max_pose_gap_s
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        self._reader_cls = AnyReader
        try:
            with self._open() as reader:
                topics = {name: info.msgtype for name, info in reader.topics.items()}
                images = sorted(n for n, t in topics.items() if t in IMAGE_TYPES)
                if topic is None:
                    if len(images) != 1:
                        raise FrameSourceError(
                            f"{self.path}: {len(images)} image topics ({', '.join(images) or 'none'}); "
                            "choose one with --topic")
                    topic = images[0]
                if topic not in images:
                    raise FrameSourceError(f"{self.path}: no image topic {topic!r}; image topics: "
                                           f"{', '.join(images) or 'none'}")
                self.topic = topic
                self.msgtype = topics[topic]
                self._length = sum(c.msgcount for c in reader.connections if c.topic == topic)
                self._pose_t, self._pose = self._read_poses(reader, topics, odom_topic) if odom_topic else (None, None)
        except AnyReaderError as exc:
            raise FrameSourceError(f"cannot read bag {self.path}: {exc}") from None
        self._info: dict[int, FrameInfo] = {}

    def _open(self):
        return self._reader_cls([self.path], default_typestore=self._typestore)

    def _read_poses(self, reader, topics: dict[str, str], odom: str) -> tuple[np.ndarray, np.ndarray]:
        stamps: list[float] = []
        poses: list[tuple[float, float, float, float]] = []
        if topics.get(odom) == ODOMETRY:
            for conn, t, raw in reader.messages(connections=[c for c in reader.connections if c.topic == odom]):
                msg = reader.deserialize(raw, conn.msgtype)
                p = msg.pose.pose
                stamps.append(_stamp(msg, t))
                poses.append((p.position.x, p.position.y, p.position.z, _yaw(p.orientation)))
        elif odom in topics:
            raise FrameSourceError(f"--odom-topic {odom!r} is a {topics[odom]}, not a {ODOMETRY}")
        else:  # a TF child frame
            tf = [c for c in reader.connections if c.msgtype == TF and c.topic in ("/tf", "/tf_static")]
            for conn, t, raw in reader.messages(connections=tf) if tf else ():  # [] would mean every connection
                for tr in reader.deserialize(raw, conn.msgtype).transforms:
                    if tr.child_frame_id.lstrip("/") == odom.lstrip("/"):
                        v = tr.transform.translation
                        stamps.append(_stamp(tr, t))
                        poses.append((v.x, v.y, v.z, _yaw(tr.transform.rotation)))
            if not stamps:
                raise FrameSourceError(f"{self.path}: --odom-topic {odom!r} is neither an Odometry topic nor a TF "
                                       f"child frame in /tf (topics: {', '.join(sorted(topics))})")
        order = np.argsort(stamps, kind="stable")
        return np.asarray(stamps, np.float64)[order], np.asarray(poses, np.float64)[order]

    def pose_at(self, stamp: float) -> tuple[float, float, float, float] | None:
        """The pose nearest in time to ``stamp`` (None without poses or beyond ``max_pose_gap_s``)."""
        if self._pose_t is None or len(self._pose_t) == 0:
            return None
        j = int(np.searchsorted(self._pose_t, stamp))
        best = min((k for k in (j - 1, j) if 0 <= k < len(self._pose_t)), key=lambda k: abs(self._pose_t[k] - stamp))
        if abs(self._pose_t[best] - stamp) > self.max_pose_gap_s:
            return None
        return tuple(float(v) for v in self._pose[best])

    def __len__(self) -> int:
        return self._length

    def frame_info(self, i: int) -> FrameInfo:
        return self._info.get(i, FrameInfo())

    def _image(self, msg) -> np.ndarray:
        if self.msgtype.endswith("CompressedImage"):
            image = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_UNCHANGED)
            if image is None:
                raise FrameSourceError(f"cannot decode CompressedImage (format {msg.format!r})")
            return _to_bgr(image)
        img = ros2_cdr.RosImage(0.0, "", int(msg.height), int(msg.width), msg.encoding, bool(msg.is_bigendian),
                                int(msg.step), memoryview(np.ascontiguousarray(msg.data, np.uint8)))
        try:
            return _to_bgr(fd._to_mapper_image(ros2_cdr.image_array(img), msg.encoding))
        except (ros2_cdr.CdrError, fd.Rejected) as exc:
            raise FrameSourceError(f"image {msg.width}x{msg.height} {msg.encoding!r}: {exc}") from None

    def __iter__(self) -> Iterator[tuple[int, str, np.ndarray]]:
        with self._open() as reader:
            conns = [c for c in reader.connections if c.topic == self.topic]
            for i, (conn, t, raw) in enumerate(reader.messages(connections=conns)):
                name = f"{self.path.name}:{self.topic}#{i}"
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                    image = self._image(msg)
                except Exception as exc:  # a bad message: named, or skipped with a warning
                    if not self.skip_unreadable:
                        raise FrameSourceError(f"{name}: {exc}") from None
                    log.warning("skipping frame %d: %s", i, exc)
                    self.skipped.append(name)
                    continue
                stamp = _stamp(msg, t)
                self._info[i] = FrameInfo(stamp, self.pose_at(stamp))
                self._info.pop(i - 64, None)  # keep the memory bounded; callers read the info of the frame in hand
                yield i, name, image
