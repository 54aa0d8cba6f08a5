"""`semslam replay`: publish a folder / sequence.txt / glob / video as a robot would (robot side of the daemon)."""

from __future__ import annotations

import argparse

HELP = "publish a frame sequence (folder, sequence.txt, glob, video, bag) as a robot, over Zenoh"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("src", help="directory, sequence.txt, glob pattern, video file or bag (rosbag2 folder, "
                        ".mcap, .db3, ROS 1 .bag)")
    parser.add_argument("--topic", default=None, help="bags: the image topic (default: the only one)")
    parser.add_argument("--odom-topic", default=None, help="bags: nav_msgs/Odometry topic or TF child frame; the "
                        "nearest pose goes in the attachment (version 2)")
    parser.add_argument("--robot", required=True, help="robot id (one Zenoh key chunk)")
    parser.add_argument("--fps", type=float, default=10.0, help="frames per second (default 10; 0: no pacing)")
    parser.add_argument("--loop", action="store_true", help="start over at the end (until interrupted)")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT",
                        help="daemon endpoint (default: zenoh.connect, else tcp/127.0.0.1:7447)")
    parser.add_argument("-c", "--config", help="TOML settings file (its [zenoh] section)")
    parser.add_argument("--format", choices=("jpeg", "png", "raw"), default="jpeg", help="payload (default jpeg)")
    parser.add_argument("--quality", type=int, default=90, help="JPEG quality (default 90)")
    parser.add_argument("--limit", type=int, default=None, help="publish at most N frames")
    parser.add_argument("--start-seq", type=int, default=0, help="sequence number of the first frame (default 0)")
    parser.add_argument("--wait", type=float, default=10.0,
                        help="seconds to wait for a daemon subscribed to the frames, at the start and whenever it "
                        "goes away (default 10)")
    parser.add_argument("--require-subscriber", action=argparse.BooleanOptionalAction, default=True,
                        help="fail (exit 3) when no subscriber matches the frames' key for --wait seconds, at the "
                        "start or later (Zenoh matching status; default on; --no-require-subscriber publishes anyway)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    ros = parser.add_argument_group("ROS 2", "publish as a ROS 2 robot would (sensor_msgs in CDR) instead")
    ros.add_argument("--ros2", metavar="TOPIC", help="ROS 2 topic, e.g. /robot1/camera/image_raw")
    ros.add_argument("--ros2-transport", choices=("rmw_zenoh", "bridge"), default="rmw_zenoh",
                     help="key and attachment of rmw_zenoh (default) or of zenoh-bridge-ros2dds")
    ros.add_argument("--domain-id", type=int, default=0, help="ROS_DOMAIN_ID for rmw_zenoh keys (default 0)")
    ros.add_argument("--bridge-namespace", default="", help="zenoh-bridge-ros2dds namespace")
    ros.add_argument("--frame-id", default="camera", help="header.frame_id (default camera)")


def encode_frame(image, fmt: str, quality: int = 90) -> tuple[bytes, str, int, int, int]:
    """(payload, encoding, width, height, pixel format) of one BGR / grey uint8 frame."""
    import cv2

    from service.frame_decoding import ENCODING_JPEG, ENCODING_PNG, ENCODING_RAW, PixelFormat

    h, w = image.shape[:2]
    if fmt == "raw":
        pf = PixelFormat.MONO8 if image.ndim == 2 else PixelFormat.BGR8
        return image.tobytes(), ENCODING_RAW, w, h, pf
    if fmt == "png":
        ok, buf = cv2.imencode(".png", image)
        enc = ENCODING_PNG
    else:
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
        enc = ENCODING_JPEG
    if not ok:
        raise ValueError(f"cannot encode a {w}x{h} frame as {fmt}")
    return buf.tobytes(), enc, 0, 0, PixelFormat.NONE


def ros2_key_and_message(args: argparse.Namespace) -> tuple[str, str]:
    """(Zenoh key, "image" / "compressed") for ``--ros2``: raw frames go as Image (bgr8 / mono8), JPEG / PNG as
    CompressedImage. rmw_zenoh keys end with the type hash; Humble's ``TypeHashNotSupported`` is used."""
    from service.config import Ros2TopicSettings
    from service.ingest import ros2_subscription

    message = "image" if args.format == "raw" else "compressed"
    t = Ros2TopicSettings(topic=args.ros2, message=message, transport=args.ros2_transport, domain_id=args.domain_id,
                          bridge_namespace=args.bridge_namespace, robot_id=args.robot)
    key = ros2_subscription(t).key
    if key.endswith("/*"):
        key = key[:-1] + "TypeHashNotSupported"
    return key, message


def ros2_payload(image, args: argparse.Namespace, message: str, seq: int, stamp: float) -> tuple[bytes, bytes | None]:
    """(CDR payload, attachment) of one frame for ``--ros2``."""
    from service import ros2_cdr

    if message == "image":
        payload = ros2_cdr.serialize_image(image, "mono8" if image.ndim == 2 else "bgr8", stamp, args.frame_id)
    else:
        data, _enc, _w, _h, _pf = encode_frame(image, args.format, args.quality)
        payload = ros2_cdr.serialize_compressed_image(data, args.format, stamp, args.frame_id)
    att = ros2_cdr.build_rmw_attachment(seq, int(stamp * 1e9)) if args.ros2_transport == "rmw_zenoh" else None
    return payload, att


class SubscriberLostError(RuntimeError):
    """The daemon stopped matching the frames' key while frames were being published."""


def wait_for_subscriber(pub, timeout_s: float) -> bool:
    """True once a subscriber matches the publisher's key (Zenoh matching status), False after ``timeout_s``."""
    import time

    deadline = time.monotonic() + timeout_s
    while not pub.matching_status.matching:
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.05)
    return True


def run(args: argparse.Namespace) -> int:
    import itertools
    import logging
    import sys
    import time

    import zenoh
    from tqdm import tqdm

    from service.config import ROBOT_ID_PATTERN, load_settings
    from service.frame_decoding import pack_attachment
    from service.frame_source import FrameSourceError, open_frame_source
    from service.zenoh_session import client_settings, frames_key, open_session

    log = logging.getLogger("semslam.replay")
    if not ROBOT_ID_PATTERN.fullmatch(args.robot):
        print(f"semslam replay: --robot {args.robot!r} must match {ROBOT_ID_PATTERN.pattern}", file=sys.stderr)
        return 2
    try:
        settings = load_settings(args.config)
        source = open_frame_source(args.src, topic=args.topic, odom_topic=args.odom_topic)
    except (ValueError, FrameSourceError) as exc:
        print(f"semslam replay: {exc}", file=sys.stderr)
        return 2
    connect = args.connect or settings.zenoh.connect or ["tcp/127.0.0.1:7447"]
    encodings = {"jpeg": zenoh.Encoding.IMAGE_JPEG, "png": zenoh.Encoding.IMAGE_PNG,
                 "raw": zenoh.Encoding.APPLICATION_OCTET_STREAM}
    period = 1.0 / args.fps if args.fps > 0 else 0.0
    sent = 0
    key = frames_key(args.robot)
    message = None
    if args.ros2:
        try:
            key, message = ros2_key_and_message(args)
        except ValueError as exc:
            print(f"semslam replay: {exc}", file=sys.stderr)
            return 2
    encoding = zenoh.Encoding.APPLICATION_CDR if message else encodings[args.format]
    with open_session(client_settings(connect, settings.zenoh)) as session:
        pub = session.declare_publisher(key, encoding=encoding, congestion_control=zenoh.CongestionControl.BLOCK)
        if not wait_for_subscriber(pub, args.wait):
            if args.require_subscriber:
                pub.undeclare()
                print(f"semslam replay: no subscriber for {key} after {args.wait:g} s (is the daemon running and "
                      f"connected to {', '.join(connect)}?); --no-require-subscriber publishes anyway", file=sys.stderr)
                return 3
            log.warning("no subscriber for %s after %.0f s: publishing anyway", key, args.wait)
        lost_since: float | None = None  # when the last matching subscriber went away
        next_check = 0.0
        total = None if args.loop else (min(len(source), args.limit) if args.limit else len(source))
        bar = tqdm(total=total, unit="frame", disable=args.no_progress, desc=f"{args.robot}")
        passes = itertools.count() if args.loop else range(1)
        seq = args.start_seq
        next_t = time.monotonic()
        try:
            for _ in passes:
                for i, _name, image in source:
                    if args.limit is not None and sent >= args.limit:
                        break
                    if period:
                        delay = next_t - time.monotonic()
                        if delay > 0:
                            time.sleep(delay)
                        next_t = max(next_t + period, time.monotonic() - period)
                    info = source.frame_info(i)  # bags: the recorded header stamp and pose
                    stamp = info.stamp if info.stamp is not None else time.time()
                    if message:
                        payload, att = ros2_payload(image, args, message, seq, stamp)
                    else:
                        payload, _enc, w, h, pf = encode_frame(image, args.format, args.quality)
                        att = pack_attachment(seq, stamp, w, h, pf, pose=info.pose)
                    if args.require_subscriber and time.monotonic() >= next_check:
                        next_check = time.monotonic() + 0.2
                        if pub.matching_status.matching:
                            lost_since = None
                        elif lost_since is None:
                            lost_since = time.monotonic()
                            log.warning("the subscriber of %s went away: waiting up to %.0f s", key, args.wait)
                        elif time.monotonic() - lost_since > args.wait:
                            raise SubscriberLostError(
                                f"no subscriber for {key} for {args.wait:g} s after {sent} frame(s)")
                    pub.put(payload, attachment=att)
                    seq += 1
                    sent += 1
                    bar.update(1)
                if args.limit is not None and sent >= args.limit:
                    break
        except KeyboardInterrupt:
            log.info("interrupted")
        except SubscriberLostError as exc:
            print(f"semslam replay: {exc}; stopping", file=sys.stderr)
            return 3
        finally:
            bar.close()
            time.sleep(0.5)  # let the last frames leave before the session closes
            pub.undeclare()
    print(f"published {sent} frame(s) to {key}")
    return 0
