"""`semslam replay` publishes a generated sequence as a robot would (JPEG / PNG / raw), into an in-process daemon."""

from __future__ import annotations

import numpy as np
import pytest

from service import cli
from service.config import load_settings
from service.daemon import Daemon
from tests.conftest import free_port
from tests.service._fakes import FakeProcessor
from tests.service._sequence import frames, write_sequence


class _Store:
    def count_places(self):
        return 0

    def close(self):
        pass


@pytest.mark.parametrize("fmt", ["jpeg", "png", "raw"])
def test_replay_formats(tmp_path, fmt):
    listing = write_sequence(tmp_path / "seq", "abc")
    ep = f"tcp/127.0.0.1:{free_port()}"
    settings = load_settings(zenoh={"listen": [ep]}, http={"enabled": False}, daemon={"stats_log_interval_s": 0},
                             ingest={"queue_size": 10})
    proc = FakeProcessor()

    class Keep(FakeProcessor):
        images: list = []

        def process_frame(self, robot_id, image, seq, stamp, source=None):
            self.images.append(image)
            return proc.process_frame(robot_id, image, seq, stamp, source)

    keep = Keep()
    d = Daemon(settings, processor=keep, store=_Store()).start()
    try:
        rc = cli.main(["replay", str(listing), "--robot", "rp", "--fps", "50", "--connect", ep, "--no-progress",
                       "--format", fmt, "--start-seq", "5"])
        assert rc == 0
        assert d.queues.wait_idle(10)
        import time

        deadline = time.monotonic() + 5
        while len(proc.calls) < 3 and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        d.request_stop()
        d.run()
    assert [(r, s) for r, s, _ in proc.calls] == [("rp", 5), ("rp", 6), ("rp", 7)]
    if fmt != "jpeg":  # lossless: the daemon sees exactly the frames
        for got, want in zip(keep.images, frames("abc"), strict=True):
            np.testing.assert_array_equal(got, want)


def test_replay_bad_arguments(tmp_path):
    assert cli.main(["replay", str(tmp_path / "nothing"), "--robot", "r1", "--no-progress"]) == 2
    assert cli.main(["replay", str(tmp_path), "--robot", "a/b", "--no-progress"]) == 2


@pytest.mark.parametrize(
    "transport,fmt,extra",
    [("rmw_zenoh", "raw", []), ("rmw_zenoh", "jpeg", []), ("bridge", "png", ["--bridge-namespace", "bot1"])],
)
def test_replay_as_a_ros2_robot(tmp_path, transport, fmt, extra):
    listing = write_sequence(tmp_path / "seq", "ab")
    ep = f"tcp/127.0.0.1:{free_port()}"
    topic = {"topic": "/cam/image", "transport": transport, "robot_id": "rosbot",
             "message": "image" if fmt == "raw" else "compressed", "bridge_namespace": "bot1" if extra else ""}
    settings = load_settings(zenoh={"listen": [ep]}, http={"enabled": False}, daemon={"stats_log_interval_s": 0},
                             ingest={"queue_size": 10, "native_frames": False, "ros2": [topic]})
    proc = FakeProcessor()
    d = Daemon(settings, processor=proc, store=_Store()).start()
    try:
        rc = cli.main(["replay", str(listing), "--robot", "rosbot", "--fps", "50", "--connect", ep, "--no-progress",
                       "--format", fmt, "--ros2", "/cam/image", "--ros2-transport", transport, *extra])
        assert rc == 0
        assert d.queues.wait_idle(10)
    finally:
        d.request_stop()
        d.run()
    assert d.stats.snapshot()["rejected_total"] == 0
    seqs = [s for r, s, _ in proc.calls if r == "rosbot"]
    assert seqs == [0, 1]  # rmw_zenoh: from the attachment; bridge: counted on arrival
