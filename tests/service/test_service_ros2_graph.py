"""ROS 2 over rmw_zenoh: the daemon's graph presence (liveliness tokens read by a plain zenoh-python session) and a
fleet on one `{robot}` topic, with CDR from the rosbags serializer and rmw attachments from zenoh-ext."""

from __future__ import annotations

import time

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from service import ros2_graph
from service.config import load_settings
from service.daemon import Daemon
from service.zenoh_session import client_settings, open_session
from tests.conftest import free_port
from tests.service._fakes import FakeProcessor, FakeStore

TS = get_typestore(Stores.ROS2_JAZZY)
IMAGE_HASH = TS.hash_rihs01("sensor_msgs/msg/Image")


def _tokens(session) -> list[list[str]]:
    return sorted(str(r.ok.key_expr).split("/") for r in session.liveliness().get("@ros2_lv/**", timeout=2.0)
                  if r.ok)


def _image_cdr(seq: int) -> bytes:
    m = TS.types
    img = np.full((16, 24, 3), seq * 10 % 255, np.uint8)
    msg = m["sensor_msgs/msg/Image"](
        header=m["std_msgs/msg/Header"](stamp=m["builtin_interfaces/msg/Time"](sec=100 + seq, nanosec=500_000_000),
                                        frame_id="cam"),
        height=16, width=24, encoding="rgb8", is_bigendian=0, step=72, data=img.reshape(-1))
    return bytes(TS.serialize_cdr(msg, "sensor_msgs/msg/Image"))


def test_graph_tokens_and_a_fleet_on_one_topic():
    from zenoh.ext import Int64, z_serialize

    ep = f"tcp/127.0.0.1:{free_port()}"
    ros2 = [{"topic": "/robot1/camera/image_raw"},
            {"topic": "/fleet/{robot}/camera/image_raw", "domain_id": 3}]
    settings = load_settings(zenoh={"listen": [ep]}, http={"enabled": False}, daemon={"stats_log_interval_s": 0},
                             ingest={"queue_size": 100, "ros2": ros2, "native_frames": False})
    proc = FakeProcessor()
    d = Daemon(settings, processor=proc, store=FakeStore()).start()
    try:
        zid = str(d.session.info.zid())
        with open_session(client_settings(ep)) as robot:
            # the robot's own publisher token (as rmw_zenoh declares it) for one fleet member
            pub_token = robot.liveliness().declare_token(
                f"@ros2_lv/3/{robot.info.zid()}/0/10/MP/%/%/camera_driver/%fleet%robot7%camera%image_raw/"
                f"sensor_msgs::msg::dds_::Image_/{IMAGE_HASH}/::,7:,:,:,,")
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:
                tokens = [t for t in _tokens(robot) if t[2] == zid]
                if len(tokens) == 4:
                    break
                time.sleep(0.05)
            nodes = [t for t in tokens if t[5] == "NN"]
            subs = [t for t in tokens if t[5] == "MS"]
            assert sorted(t[1] for t in nodes) == ["0", "3"]  # one node per ROS domain used
            for t in nodes:
                assert t[0] == "@ros2_lv" and t[3] == t[4] == "0" and t[6:] == ["%", "%", "semslam"]
            assert len(subs) == 2
            by_topic = {t[9]: t for t in subs}
            assert set(by_topic) == {"%robot1%camera%image_raw", "%fleet%robot7%camera%image_raw"}
            for t in subs:
                assert len(t) == 13 and t[0] == "@ros2_lv" and t[3] == "0" and t[4] not in ("0", t[3])
                assert t[6:9] == ["%", "%", "semslam"]
                assert t[10] == "sensor_msgs::msg::dds_::Image_" and t[11] == IMAGE_HASH
                assert t[12] == ros2_graph.qos_string(depth=100) == "2:2:1,100:,:,:,,"
            assert by_topic["%robot1%camera%image_raw"][1] == "0"
            assert by_topic["%fleet%robot7%camera%image_raw"][1] == "3"
            assert len({t[4] for t in subs}) == 2  # distinct entity ids

            # frames from two fleet members: 33-byte and 77-byte (rmw_zenoh 0.2.0-0.2.3) attachments
            gid = bytes(range(16))
            for seq in range(3):
                robot.put(f"3/fleet/robot7/camera/image_raw/sensor_msgs::msg::dds_::Image_/{IMAGE_HASH}",
                          _image_cdr(seq), attachment=z_serialize((Int64(50 + seq), Int64(0), gid)).to_bytes())
                robot.put(f"3/fleet/robot8/camera/image_raw/sensor_msgs::msg::dds_::Image_/{IMAGE_HASH}",
                          _image_cdr(seq), attachment=z_serialize(
                              ("sequence_number", Int64(7 + seq), "source_timestamp", Int64(0), "source_gid", gid)
                          ).to_bytes())
            robot.put("3/fleet/robot9/camera/image_raw/sensor_msgs::msg::dds_::Image_/x", _image_cdr(0),
                      attachment=b"\x01\x02")  # an attachment that does not parse: counted per robot instead
            deadline = time.monotonic() + 10
            while len(proc.calls) < 7 and time.monotonic() < deadline:
                time.sleep(0.01)
            pub_token.undeclare()
    finally:
        d.request_stop()
        d.run()
    calls = [(r, s) for r, s, _ in proc.calls]
    assert [s for r, s in calls if r == "robot7"] == [50, 51, 52]
    assert [s for r, s in calls if r == "robot8"] == [7, 8, 9]
    assert [s for r, s in calls if r == "robot9"] == [0]
    snap = d.stats.snapshot()
    assert snap["warnings"] == {"bad_rmw_attachment": 1} and snap["rejected_total"] == 0
    assert set(snap["robots"]) == {"robot7", "robot8", "robot9"} and snap["missing"] == 0


def test_token_format_pieces():
    assert ros2_graph.mangle("/a/b") == "%a%b"
    assert ros2_graph.dds_type("sensor_msgs/msg/CompressedImage") == "sensor_msgs::msg::dds_::CompressedImage_"
    assert ros2_graph.node_token(0, "abc", 0, "semslam") == "@ros2_lv/0/abc/0/0/NN/%/%/semslam"
    key = ros2_graph.subscription_token(0, "abc", 0, 1, "semslam", "/r1/cam", "sensor_msgs/msg/CompressedImage",
                                        ros2_graph.qos_string(ros2_graph.RELIABLE, depth=5))
    assert key == ("@ros2_lv/0/abc/0/1/MS/%/%/semslam/%r1%cam/sensor_msgs::msg::dds_::CompressedImage_/"
                   f"{TS.hash_rihs01('sensor_msgs/msg/CompressedImage')}/1:2:1,5:,:,:,,")


def test_odometry_topic_gives_frames_the_nearest_pose():
    from tests.service.test_service_bags import _odom_msg

    class PoseProcessor(FakeProcessor):
        seen: list = []

        def process_frame(self, robot_id, image, seq, stamp, source=None, pose=None):
            self.seen.append((robot_id, stamp, pose))
            return super().process_frame(robot_id, image, seq, stamp, source)

    ep = f"tcp/127.0.0.1:{free_port()}"
    ros2 = [{"topic": "/fleet/{robot}/camera/image_raw", "odom_topic": "/fleet/{robot}/odom"}]
    settings = load_settings(zenoh={"listen": [ep]}, http={"enabled": False}, daemon={"stats_log_interval_s": 0},
                             ingest={"queue_size": 100, "ros2": ros2, "native_frames": False})
    proc = PoseProcessor()
    d = Daemon(settings, processor=proc, store=FakeStore()).start()
    odom_hash = TS.hash_rihs01("nav_msgs/msg/Odometry")
    try:
        with open_session(client_settings(ep)) as robot:
            for k in range(10):  # odometry at 10 Hz from t = 100.0; frames at 100.5 + k (header stamps)
                msg = _odom_msg(TS, 100.0 + 0.1 * k, x=float(k), yaw=0.0)
                robot.put(f"0/fleet/r5/odom/nav_msgs::msg::dds_::Odometry_/{odom_hash}",
                          bytes(TS.serialize_cdr(msg, "nav_msgs/msg/Odometry")))
            robot.put("0/fleet/r5/odom/nav_msgs::msg::dds_::Odometry_/x", b"\x00\x01\x00\x00\x03")  # bad
            time.sleep(0.3)
            for seq in (0, 5):  # header stamps 100.5 and 105.5: the second is too far from any pose
                robot.put(f"0/fleet/r5/camera/image_raw/sensor_msgs::msg::dds_::Image_/{IMAGE_HASH}", _image_cdr(seq))
            deadline = time.monotonic() + 10
            while len(proc.seen) < 2 and time.monotonic() < deadline:
                time.sleep(0.01)
    finally:
        d.request_stop()
        d.run()
    assert [(r, s) for r, s, _ in proc.seen] == [("r5", 100.5), ("r5", 105.5)]
    assert proc.seen[0][2][0] == pytest.approx(5.0)  # the pose at 100.5
    assert proc.seen[1][2] is None
    snap = d.stats.snapshot()
    assert snap["received"] == 2 and snap["warnings"] == {"bad_odometry": 1}
