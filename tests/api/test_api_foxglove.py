"""Foxglove: `semslam export --mcap` read back with the mcap reader and its protobuf decoder (readers we did not
write), and the live foxglove-sdk WebSocket server read by a plain WebSocket client speaking the Foxglove protocol
(subscribe, binary message data, protobuf schema from the advertisement)."""

from __future__ import annotations

import base64
import json
import re
import struct
import time

import cv2
import numpy as np
import pytest

from api.foxglove_transport import FoxgloveServer
from service import cli
from storage import open_map_store


def _mcap_messages(path):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    factory = DecoderFactory()
    decoders: dict[int, object] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        out = []
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            if channel.message_encoding == "json":
                decoded = json.loads(message.data)
            else:
                if schema.id not in decoders:
                    decoders[schema.id] = factory.decoder_for(channel.message_encoding, schema)
                decoded = decoders[schema.id](message.data)
            out.append((channel.topic, schema.name if schema else None, message.log_time, decoded))
        summary = reader.get_summary()
    return out, summary


def test_export_mcap(map_template, tmp_path, gen, capsys):
    src, _ = map_template
    out = tmp_path / "map.mcap"
    assert cli.main(["export", f"sqlite:///{src}", "--mcap", str(out)]) == 0
    assert "places" in capsys.readouterr().err
    msgs, summary = _mcap_messages(out)
    assert summary.statistics.message_count == len(msgs)
    topics = {t: s for t, s, _, _ in msgs}
    assert set(topics) == {"/semslam/r1/image", "/semslam/r1/events", "/semslam/map/scene", "/semslam/map/counts"}
    assert topics["/semslam/r1/image"] == "foxglove.CompressedImage"
    assert topics["/semslam/map/scene"] == "foxglove.SceneUpdate"
    images = [d for t, _, _, d in msgs if t == "/semslam/r1/image"]
    events = [d for t, _, _, d in msgs if t == "/semslam/r1/events"]
    assert len(images) == len(events) == len(gen.frames)
    first = cv2.imdecode(np.frombuffer(images[0].data, np.uint8), cv2.IMREAD_COLOR)
    assert images[0].format == "jpeg" and first.shape == (120, 160, 3)
    assert [e["frame_id"] for e in events] == gen.frames  # in time order
    assert [e["place_id"] for e in events] == gen.frame_places
    assert sum(e["type"] == "new_place" for e in events) == len(gen.places)
    times = [lt for _, _, lt, _ in msgs]
    assert times == sorted(times) and times[0] == int(1_700_000_000.0 * 1e9)
    scenes = [d for t, _, _, d in msgs if t == "/semslam/map/scene"]
    assert len(scenes) == len(gen.places)  # one scene per new place
    last = {e.id: e for e in scenes[-1].entities}
    assert {f"place/{p}" for p in gen.places} <= set(last)
    n_edges = sum(len(e.lines[0].points) // 2 for k, e in last.items() if k.startswith("edges/"))
    assert n_edges == sum(len(v) for v in gen.edges.values())
    centres = np.array([[last[f"place/{p}"].spheres[0].pose.position.x, last[f"place/{p}"].spheres[0].pose.position.y]
                        for p in gen.places])
    diameter = last[f"place/{gen.places[0]}"].spheres[0].size.x
    gaps = np.hypot(*(centres[:, None] - centres[None]).transpose(2, 0, 1))[np.triu_indices(len(centres), 1)]
    assert gaps.min() > diameter * 0.9  # no two places drawn on top of each other
    counts = [d for t, _, _, d in msgs if t == "/semslam/map/counts"]
    assert counts[-1] == {"places": len(gen.places), "frames": len(gen.frames),
                          "edges": sum(len(v) for v in gen.edges.values()), "robots": 1}
    # a missing map is refused and nothing is created; an existing MCAP file is not overwritten
    assert cli.main(["export", f"sqlite:///{tmp_path / 'none.db'}", "--mcap", str(tmp_path / "x.mcap")]) == 2
    assert not (tmp_path / "none.db").exists() and not (tmp_path / "x.mcap").exists()
    assert cli.main(["export", f"sqlite:///{src}", "--mcap", str(out)]) == 2
    assert "exists" in capsys.readouterr().err


def test_places_sit_at_their_poses_and_the_rest_beside_them():
    import networkx as nx

    from api import foxglove_scene as fs

    g = nx.MultiGraph()
    poses = {1: (0.0, 0.0), 2: (4.0, 0.0), 3: (4.0, 3.0)}
    for p, (x, y) in poses.items():
        g.add_node(p, pose_x=x, pose_y=y)
    for p in (4, 5, 6):
        g.add_node(p, pose_x=None, pose_y=None)
    g.add_edges_from([(1, 2), (2, 3), (3, 4), (4, 5), (5, 6)])
    pos, sphere = fs.place_layout(g)
    assert {p: pos[p] for p in poses} == poses  # the robot's odometry, in metres
    assert all(pos[p][0] > 4.0 for p in (4, 5, 6))  # the places without a pose: to the right of the posed ones
    xy = np.array(list(pos.values()))
    gaps = np.hypot(*(xy[:, None] - xy[None]).transpose(2, 0, 1))[np.triu_indices(len(xy), 1)]
    assert 0.05 <= sphere <= 0.8 * gaps.min() + 1e-9  # no two spheres touch
    # no pose at all: the viewer's layout scaled to scale_m metres
    bare = g.subgraph([4, 5, 6]).copy()
    pos2, _ = fs.place_layout(bare, scale_m=10.0)
    assert all(0.0 <= x <= 10.0 and 0.0 <= y <= 10.0 for x, y in pos2.values())


def test_export_mcap_uses_frame_poses(map_template, tmp_path, gen):
    import shutil

    import sqlalchemy as sa

    src, _ = map_template
    db = tmp_path / "posed.db"
    shutil.copy(src, db)
    engine = sa.create_engine(f"sqlite:///{db}")
    with engine.begin() as conn:
        refs = conn.execute(sa.text("SELECT id, reference_frame_id FROM place ORDER BY id")).all()
        for i, (_pid, fid) in enumerate(refs):
            conn.execute(sa.text("UPDATE frame SET pose_x = :x, pose_y = :y, pose_z = 0, pose_yaw = 0 "
                                 "WHERE id = :f"), {"x": 3.0 * i, "y": -1.5 * i, "f": fid})
    engine.dispose()
    out = tmp_path / "posed.mcap"
    assert cli.main(["export", f"sqlite:///{db}", "--mcap", str(out)]) == 0
    msgs, _ = _mcap_messages(out)
    last = {e.id: e for e in [d for t, _, _, d in msgs if t == "/semslam/map/scene"][-1].entities}
    for i, (pid, _fid) in enumerate(refs):
        at = last[f"place/{pid}"].spheres[0].pose.position
        assert (at.x, at.y) == pytest.approx((3.0 * i, -1.5 * i))


class _FoxgloveClient:
    """The Foxglove WebSocket protocol from the client side (spec: foxglove/ws-protocol), on `websockets`."""

    def __init__(self, url: str) -> None:
        from websockets.sync.client import connect

        self._conn = connect(url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], open_timeout=10)
        self.ws = self._conn.__enter__()
        self.channels: dict[str, dict] = {}
        self.subs: dict[int, dict] = {}
        self.status: list[dict] = []

    def pump(self, until, timeout: float = 20.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                raw = self.ws.recv(timeout=0.5)
            except TimeoutError:
                raw = None
            if raw is None:
                got = None
            elif isinstance(raw, str):
                msg = json.loads(raw)
                if msg.get("op") == "advertise":
                    for ch in msg["channels"]:
                        self.channels[ch["topic"]] = ch
                elif msg.get("op") == "unadvertise":
                    gone = set(msg["channelIds"])
                    self.channels = {k: v for k, v in self.channels.items() if v["id"] not in gone}
                elif msg.get("op") == "status":
                    self.status.append(msg)
                    m = re.search(r"Unknown channel ID: (\d+)", msg.get("message", ""))
                    if m:  # the SDK can advertise a new channel a moment before it accepts subscriptions to it
                        self.subs = {k: v for k, v in self.subs.items() if v["id"] != int(m.group(1))}
                got = None
            else:
                assert raw[0] == 1, f"opcode {raw[0]}"
                sub_id, log_time = struct.unpack_from("<IQ", raw, 1)
                got = (self.subs[sub_id], log_time, raw[13:])
            result = until(got)
            if result:
                return result
        raise AssertionError(f"the Foxglove server did not send what was expected; channels {self.channels}, "
                             f"subscriptions {self.subs}, status {self.status}")

    def close(self) -> None:
        self._conn.__exit__(None, None, None)

    def subscribe(self, topic: str) -> int:
        self._next_sub = getattr(self, "_next_sub", 0) + 1
        sub_id = self._next_sub
        self.subs[sub_id] = self.channels[topic]
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": sub_id,
                                                                        "channelId": self.channels[topic]["id"]}]}))
        return sub_id

    @staticmethod
    def decode(channel: dict, payload: bytes):
        if channel["encoding"] == "json":
            return json.loads(payload)
        from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

        fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
        pool = descriptor_pool.DescriptorPool()
        for fd in fds.file:
            pool.Add(fd)
        cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))
        return cls.FromString(payload)


@pytest.fixture
def live(map_template, tmp_path):
    import shutil

    shutil.copy(map_template[0], tmp_path / "map.db")
    store = open_map_store(f"sqlite:///{tmp_path / 'map.db'}", create=False)

    class S:
        host, port, scene_interval_s, scale_m, message_backlog = "127.0.0.1", 0, 0.2, 50.0, 64

    srv = FoxgloveServer(store, S()).start()
    yield srv, store
    srv.stop()
    store.close()


def test_live_server_streams_frames_events_scene_and_counts(live, gen):
    srv, store = live
    assert srv.url.startswith("ws://127.0.0.1:") and srv.port > 0
    jpeg = cv2.imencode(".jpg", gen.images[0])[1].tobytes()
    srv.on_frame("r1", 1_700_000_100.0, "jpeg", jpeg, None)  # announces the robot's channels; nobody watches yet
    client = _FoxgloveClient(srv.url)
    try:
        client.pump(lambda _: {"/semslam/map/scene", "/semslam/map/counts", "/semslam/r1/image",
                               "/semslam/r1/events"} <= set(client.channels))
        for topic in ("/semslam/map/scene", "/semslam/map/counts", "/semslam/r1/image", "/semslam/r1/events"):
            client.subscribe(topic)
        assert client.channels["/semslam/r1/image"]["schemaName"] == "foxglove.CompressedImage"
        seen: dict[str, object] = {}
        sent: list[int] = []

        def collect(got):
            if got is not None:
                ch, log_time, payload = got
                seen[ch["topic"]] = (log_time, client.decode(ch, payload))
            if "/semslam/map/scene" in seen and "/semslam/map/counts" in seen and len(sent) < 20 and not (
                    "/semslam/r1/image" in seen and "/semslam/r1/events" in seen):
                # the map arrived (a subscription asks for a re-send): now a frame and its event, live (again
                # while the image and event subscriptions may still be on their way)
                sent.append(1)
                srv.on_frame("r1", 1_700_000_100.0, "jpeg", jpeg, {"type": "revisit", "robot_id": "r1", "seq": 7})
                srv.on_frame("r1", 1_700_000_101.0, "pixels", gen.images[1], {"type": "frame", "robot_id": "r1",
                                                                              "seq": 8})
            return {"/semslam/r1/image", "/semslam/r1/events"} <= set(seen) and \
                seen["/semslam/r1/events"][1]["seq"] == 8 and seen

        client.pump(collect, timeout=30)
        with store.write() as w:  # a change of the map is published within scene_interval_s
            w.set_label(gen.places[2], "loading dock")

        def relabelled(got):
            if got is None or got[0]["topic"] != "/semslam/map/scene":
                return None
            scene = client.decode(got[0], got[2])
            place = {e.id: e for e in scene.entities}.get(f"place/{gen.places[2]}")
            return place is not None and place.texts[0].text == "loading dock"

        client.pump(relabelled, timeout=30)
    finally:
        client.close()
    scene = seen["/semslam/map/scene"][1]
    assert {f"place/{p}" for p in gen.places} <= {e.id for e in scene.entities}
    assert seen["/semslam/map/counts"][1]["places"] == len(gen.places)
    log_time, image = seen["/semslam/r1/image"]
    assert image.format == "jpeg" and log_time == int(1_700_000_101.0 * 1e9)  # the raw frame, JPEG-encoded
    decoded = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == gen.images[1].shape
    assert seen["/semslam/r1/events"][1] == {"type": "frame", "robot_id": "r1", "seq": 8}


def test_daemon_with_foxglove_enabled_streams_its_frames(map_template, tmp_path, gen):
    """`[foxglove] enabled`: the daemon's own server shows a robot's frames as they are processed (Zenoh in,
    Foxglove WebSocket out), and stops with the daemon."""
    import shutil

    import zenoh

    from service import frame_decoding as fd
    from service.config import load_settings
    from service.daemon import Daemon
    from service.zenoh_session import client_settings, frames_key, open_session
    from tests.conftest import free_port
    from tests.service._fakes import FakeProcessor

    shutil.copy(map_template[0], tmp_path / "map.db")
    store = open_map_store(f"sqlite:///{tmp_path / 'map.db'}", create=False)
    ep = f"tcp/127.0.0.1:{free_port()}"
    settings = load_settings(zenoh={"listen": [ep]}, http={"enabled": False}, daemon={"stats_log_interval_s": 0},
                             foxglove={"enabled": True, "port": 0, "scene_interval_s": 0.2})
    d = Daemon(settings, processor=FakeProcessor(), store=store).start()
    jpeg = cv2.imencode(".jpg", gen.images[5])[1].tobytes()
    try:
        assert d.foxglove is not None and d.foxglove.port > 0
        with open_session(client_settings(ep)) as robot:
            pub = robot.declare_publisher(frames_key("r7"), encoding=zenoh.Encoding.IMAGE_JPEG,
                                          congestion_control=zenoh.CongestionControl.BLOCK)
            client = _FoxgloveClient(d.foxglove.url)
            sent = [0]
            try:
                def frame_arrives(got):
                    ch = client.channels.get("/semslam/r7/image")
                    if ch is not None and not any(c["id"] == ch["id"] for c in client.subs.values()):
                        client.subscribe("/semslam/r7/image")  # (again if the server advertised it anew)
                    if got is None and sent[0] < 400:  # frames until the robot's channel exists and is watched
                        pub.put(jpeg, attachment=fd.pack_attachment(sent[0], 1_700_000_000.0 + sent[0]))
                        sent[0] += 1
                    return got is not None and got[0]["topic"] == "/semslam/r7/image" and got
                ch, _t, payload = client.pump(frame_arrives, timeout=120)
            finally:
                client.close()
        image = client.decode(ch, payload)
        assert image.format == "jpeg" and bytes(image.data) == jpeg  # the robot's JPEG as it came in
        assert d.foxglove.published["images"] >= 1
    finally:
        d.request_stop()
        d.run()
        store.close()
    assert d.foxglove._server is None  # stopped with the daemon
