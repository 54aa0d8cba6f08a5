"""Recorded input: bags written by the rosbags library (rosbag2 MCAP + sqlite3, a single .mcap, ROS 1 .bag) read by
`semslam run-sequence` / `semslam replay` / open_frame_source, with header stamps and odometry / TF poses."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from service import cli
from service.frame_source import FrameSourceError, open_frame_source
from tests.conftest import REPO

TS2 = get_typestore(Stores.ROS2_JAZZY)
TS1 = get_typestore(Stores.ROS1_NOETIC)
CORRIDOR = REPO.parent / "shared" / "datasets" / "corridor"


def _header(ts, t: float, frame_id: str = "cam"):
    m = ts.types
    sec = int(t)
    stamp = m["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9)))
    return m["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id, **({"seq": 0} if ts is TS1 else {}))


def _image_msg(ts, image: np.ndarray, t: float, compressed: bool):
    m = ts.types
    if compressed:
        return m["sensor_msgs/msg/CompressedImage"](header=_header(ts, t), format="jpeg",
                                                    data=np.frombuffer(cv2.imencode(".jpg", image)[1], np.uint8))
    h, w = image.shape[:2]
    return m["sensor_msgs/msg/Image"](header=_header(ts, t), height=h, width=w, encoding="bgr8", is_bigendian=0,
                                      step=w * 3, data=image.reshape(-1).copy())


def _odom_msg(ts, t: float, x: float, yaw: float):
    m = ts.types
    q = m["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
    pose = m["geometry_msgs/msg/Pose"](position=m["geometry_msgs/msg/Point"](x=x, y=2 * x, z=0.1), orientation=q)
    cov = np.zeros(36)
    twist = m["geometry_msgs/msg/Twist"](linear=m["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                                         angular=m["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0))
    return m["nav_msgs/msg/Odometry"](header=_header(ts, t, "odom"), child_frame_id="base_link",
                                      pose=m["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
                                      twist=m["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov))


def write_bag(path: Path, images: list[np.ndarray], *, kind: str = "mcap", compressed: bool = False,
              topic: str = "/camera/image_raw", extra_image_topic: bool = False, odom: bool = False,
              t0: float = 1_700_000_000.0) -> Path:
    """A bag written by rosbags: ``kind`` mcap / sqlite3 (rosbag2 folders) or ros1 (a .bag file)."""
    msgtype = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
    if kind == "ros1":
        from rosbags.rosbag1 import Writer

        ts, ser = TS1, TS1.serialize_ros1
        writer = Writer(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        ts, ser = TS2, TS2.serialize_cdr
        writer = Writer(path, version=9,
                        storage_plugin=StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3)
    with writer:
        conn = writer.add_connection(topic, msgtype, typestore=ts)
        other = writer.add_connection("/other/image", msgtype, typestore=ts) if extra_image_topic else None
        odo = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts) if odom else None
        for i, image in enumerate(images):
            t = t0 + 0.1 * i
            if odo is not None:  # odometry at 20 Hz, offset by 20 ms
                for k in (0, 1):
                    to = t + 0.05 * k + 0.02
                    writer.write(odo, int((to + 5) * 1e9), ser(_odom_msg(ts, to, x=to - t0, yaw=0.1 * i), odo.msgtype))
            # record time differs from the header stamp: the header stamp must win
            writer.write(conn, int((t + 5) * 1e9), ser(_image_msg(ts, image, t, compressed), msgtype))
            if other is not None:
                writer.write(other, int((t + 5) * 1e9), ser(_image_msg(ts, image, t, compressed), msgtype))
    return path


IMAGES = [np.full((24, 32, 3), 20 * i, np.uint8) for i in range(5)]


@pytest.mark.parametrize("kind,compressed", [("mcap", False), ("sqlite3", True), ("ros1", False), ("ros1", True)])
def test_bags_of_every_storage_read_in_order_with_header_stamps(tmp_path, kind, compressed):
    bag = write_bag(tmp_path / ("b.bag" if kind == "ros1" else "b"), IMAGES, kind=kind, compressed=compressed)
    src = open_frame_source(bag)
    assert len(src) == 5
    got = [(i, img) for i, _name, img in src]
    assert [i for i, _ in got] == list(range(5))
    for i, img in got:
        assert img.shape == (24, 32, 3)
        assert abs(float(img.mean()) - 20 * i) <= (2 if compressed else 0)
    assert src.frame_info(4).stamp == pytest.approx(1_700_000_000.4, abs=1e-6)


def test_a_single_mcap_file_and_topic_choice(tmp_path):
    bag = write_bag(tmp_path / "two", IMAGES, extra_image_topic=True)
    with pytest.raises(FrameSourceError, match=r"2 image topics \(/camera/image_raw, /other/image\)"):
        open_frame_source(bag)
    with pytest.raises(FrameSourceError, match="no image topic '/nope'"):
        open_frame_source(bag, topic="/nope")
    mcap = next(bag.glob("*.mcap"))
    assert len(open_frame_source(mcap, topic="/other/image")) == 5
    with pytest.raises(FrameSourceError, match="for bags"):
        open_frame_source(tmp_path, topic="/camera/image_raw")


def test_odometry_gives_the_nearest_pose_in_run_sequence_jsonl(tmp_path):
    bag = write_bag(tmp_path / "odo", IMAGES, odom=True)
    out = tmp_path / "r.jsonl"
    rc = cli.main(["run-sequence", str(bag), "--out", str(out), "--odom-topic", "/odom", "--no-progress"])
    assert rc == 0
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    assert len(lines) == 5
    for i, line in enumerate(lines):  # nearest odometry: 20 ms after the frame, x = t - t0
        x, y, z, yaw = line["pose"]
        assert x == pytest.approx(0.1 * i + 0.02, abs=1e-6) and y == pytest.approx(2 * x, abs=1e-6)
        assert z == pytest.approx(0.1) and yaw == pytest.approx(0.1 * i, abs=1e-9)
    with pytest.raises(FrameSourceError, match="neither an Odometry topic nor a TF child frame"):
        open_frame_source(bag, odom_topic="base_footprint")


@pytest.mark.skipif(not CORRIDOR.is_dir(), reason="../shared/datasets/corridor not present")
@pytest.mark.parametrize("kind", ["mcap", "sqlite3"])
def test_corridor_as_a_bag_maps_every_frame(tmp_path, kind):
    listing = (CORRIDOR / "sequence.txt").read_text().split()
    images = [cv2.imread(str(CORRIDOR / p)) for p in listing]
    bag = write_bag(tmp_path / f"corridor-{kind}", images, kind=kind, compressed=kind == "sqlite3")
    out = tmp_path / "r.jsonl"
    cfg = tmp_path / "fast.toml"  # every frame mapped; revisit detection is not what this test is about
    cfg.write_text("[revisit]\nenabled = false\norb_features = 0\nthumbnail_width = 0\n")
    assert cli.main(["run-sequence", str(bag), "--out", str(out), "--no-progress", "--config", str(cfg)]) == 0
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    assert [x["frame"] for x in lines] == list(range(len(listing)))
    assert all(x["place_id"] is not None for x in lines)


def test_replay_a_bag_carries_header_stamps_and_poses_to_the_daemon(tmp_path):
    import time

    from service.config import load_settings
    from service.daemon import Daemon
    from tests.conftest import free_port
    from tests.service._fakes import FakeProcessor, FakeStore

    class PoseProcessor(FakeProcessor):
        seen: list = []

        def process_frame(self, robot_id, image, seq, stamp, source=None, pose=None):
            self.seen.append((seq, stamp, pose))
            return super().process_frame(robot_id, image, seq, stamp, source)

    bag = write_bag(tmp_path / "odo.bag", IMAGES, odom=True, kind="ros1")
    ep = f"tcp/127.0.0.1:{free_port()}"
    settings = load_settings(zenoh={"listen": [ep]}, http={"enabled": False}, daemon={"stats_log_interval_s": 0},
                             ingest={"queue_size": 10})
    proc = PoseProcessor()
    d = Daemon(settings, processor=proc, store=FakeStore()).start()
    try:
        assert cli.main(["replay", str(bag), "--robot", "bagbot", "--fps", "0", "--connect", ep, "--no-progress",
                         "--odom-topic", "/odom"]) == 0
        deadline = time.monotonic() + 10
        while len(proc.seen) < 5 and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        d.request_stop()
        d.run()
    assert [s for s, _, _ in proc.seen] == list(range(5))
    for i, (_, stamp, pose) in enumerate(proc.seen):
        assert stamp == pytest.approx(1_700_000_000.0 + 0.1 * i, abs=1e-6)
        assert pose[0] == pytest.approx(0.1 * i + 0.02, abs=1e-6) and pose[3] == pytest.approx(0.1 * i)


def test_poses_are_stored_with_keyframes_and_returned_in_place_details_and_exports(tmp_path):
    from api.query import MapQueries
    from service.config import load_settings
    from storage import PlaceGraph, open_map_store

    bag = write_bag(tmp_path / "odo", IMAGES, odom=True)
    db = tmp_path / "m.db"
    assert cli.main(["run-sequence", str(bag), "--out", str(tmp_path / "r.jsonl"), "--db", str(db),
                     "--odom-topic", "/odom", "--no-progress"]) == 0
    store = open_map_store(f"sqlite:///{db}")
    try:
        pid = store.list_places(limit=10)[0].id
        frames = store.frames_of_place(pid, newest_first=False)
        assert [f.pose[0] for f in frames] == pytest.approx([0.1 * i + 0.02 for i in range(len(frames))], abs=1e-6)
        detail = MapQueries(store, None, load_settings()).place(pid)
        assert detail.pose is not None and detail.pose.x == pytest.approx(0.02, abs=1e-6)
        assert detail.recent_frames[0].pose is not None
        node = next(n for n in PlaceGraph(store).node_link()["nodes"] if n["id"] == pid)
        assert node["pose_x"] == pytest.approx(0.02, abs=1e-6) and node["pose_yaw"] == pytest.approx(0.0)
        assert "pose_x" in PlaceGraph(store).graphml()
    finally:
        store.close()
