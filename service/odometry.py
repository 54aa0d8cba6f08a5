"""Robot poses for frames from a ROS 2 odometry topic (``[[ingest.ros2]] odom_topic``, ``nav_msgs/msg/Odometry``).

Each robot's recent poses are kept in a short track (``PoseTracks``, the last ``TRACK_LEN`` poses, at most
``max_robots`` robots, least recently updated forgotten first); a frame without a pose of its own (native
attachment version 2) gets the pose nearest to its stamp, none when the nearest is more than ``max_gap_s`` away.
The odometry callback parses the pose (a few dozen bytes of CDR, ``ros2_cdr.parse_odometry_pose``) and appends it
under a short lock: no blocking, no Zenoh call.
"""

from __future__ import annotations

import bisect
import threading
from collections import OrderedDict, deque

from service.config import ROBOT_PLACEHOLDER, Ros2TopicSettings

TRACK_LEN = 512
Pose = tuple[float, float, float, float]


def odometry_key(t: Ros2TopicSettings) -> tuple[str, int]:
    """(key expression, index of the robot id chunk or -1) of a topic's ``odom_topic``, built like its image key."""
    parts = t.odom_topic.strip("/").split("/")
    topic = "/".join("*" if p == ROBOT_PLACEHOLDER else p for p in parts)
    ns = t.bridge_namespace.strip("/")
    if t.transport == "rmw_zenoh":
        key, offset = f"{t.domain_id}/{topic}/nav_msgs::msg::dds_::Odometry_/*", 1
    else:
        key, offset = (f"{ns}/{topic}" if ns else topic), (len(ns.split("/")) if ns else 0)
    return key, offset + parts.index(ROBOT_PLACEHOLDER) if ROBOT_PLACEHOLDER in parts else -1


class PoseTracks:
    """Recent poses per robot; ``nearest(robot, stamp)``."""

    def __init__(self, max_robots: int, max_gap_s: float = 1.0) -> None:
        self.max_robots = max_robots
        self.max_gap_s = max_gap_s
        self._tracks: OrderedDict[str, tuple[deque, deque]] = OrderedDict()  # robot -> (stamps, poses)
        self._lock = threading.Lock()

    def add(self, robot_id: str, stamp: float, pose: Pose) -> None:
        with self._lock:
            track = self._tracks.get(robot_id)
            if track is None:
                track = self._tracks[robot_id] = (deque(maxlen=TRACK_LEN), deque(maxlen=TRACK_LEN))
                while len(self._tracks) > self.max_robots:
                    self._tracks.popitem(last=False)
            self._tracks.move_to_end(robot_id)
            stamps, poses = track
            if stamps and stamp < stamps[-1]:  # out of order (or a restarted clock): start the track over
                stamps.clear()
                poses.clear()
            stamps.append(stamp)
            poses.append(pose)

    def nearest(self, robot_id: str, stamp: float) -> Pose | None:
        with self._lock:
            track = self._tracks.get(robot_id)
            if track is None or not track[0]:
                return None
            stamps, poses = list(track[0]), track[1]
            j = bisect.bisect_left(stamps, stamp)
            best = min((k for k in (j - 1, j) if 0 <= k < len(stamps)), key=lambda k: abs(stamps[k] - stamp))
            return poses[best] if abs(stamps[best] - stamp) <= self.max_gap_s else None
