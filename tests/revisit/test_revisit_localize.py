"""Localization mode on a saved map: ``semslam localize`` and ``[daemon] mode = "localize"`` match frames to the
map and change nothing in it (no place, no ART learning, no visual word, no write)."""

from __future__ import annotations

import hashlib
import json
import time

import cv2
import numpy as np

from service.cli import main
from service.config import load_settings
from service.mapper import Mapper
from storage import open_map_store

from .synth import two_traversals

N = 24
CORE = {"place_threshold": 6.5, "resolver_mode": "thesis"}


def _map(tmp_path, frames):
    """A saved map of the first traversal, through ``run-sequence`` (as a user makes one)."""
    src = tmp_path / "first"
    src.mkdir()
    for i, f in enumerate(frames[:N]):
        cv2.imwrite(str(src / f"{i:04d}.png"), f)
    cfg = tmp_path / "c.toml"
    cfg.write_text('[core]\nplace_threshold = 6.5\nresolver_mode = "thesis"\n')
    db = tmp_path / "map.db"
    assert main(["run-sequence", str(src), "--db", str(db), "--out", str(tmp_path / "map.jsonl"),
                 "--config", str(cfg), "--no-progress"]) == 0
    return db, cfg


def _digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _counts(db):
    store = open_map_store(f"sqlite:///{db}", read_only=True)
    try:
        art = store.load_art_state()
        return store.stats(), len(art["weights"]), len(store.words_after(-1)[0])  # the map's vocabulary
    finally:
        store.close()


def test_localize_cli_matches_the_second_traversal_and_leaves_the_map_untouched(tmp_path):
    frames, truth = two_traversals(N)
    db, cfg = _map(tmp_path, frames)
    queries = tmp_path / "second"
    queries.mkdir()
    for i, f in enumerate(frames[N:]):
        cv2.imwrite(str(queries / f"{i:04d}.png"), f)
    before, digest = _counts(db), _digest(db)
    out = tmp_path / "loc.jsonl"
    assert main(["localize", str(queries), "--db", str(db), "--out", str(out), "--config", str(cfg),
                 "--no-progress"]) == 0
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    assert [x["frame"] for x in lines] == list(range(N))
    assert set(lines[0]) == {"frame", "source", "place_id", "frame_id", "score", "verified", "map_source",
                             "candidates"}
    assert all(set(c) == {"place_id", "frame_id", "score", "verified"} for x in lines for c in x["candidates"])
    mapped = {f"{i:04d}.png": i for i in range(N)}
    right = [x for x in lines if x["map_source"] is not None and mapped[x["map_source"]] in truth[N + x["frame"]]]
    assert len(right) >= 0.8 * N  # the best stored frame is a true match
    ok = [x for x in lines if x["verified"]]
    assert len(ok) >= N // 2 and all(mapped[x["map_source"]] in truth[N + x["frame"]] for x in ok)
    assert _counts(db) == before and _digest(db) == digest  # nothing written, learned or added
    single = tmp_path / "single.jsonl"
    assert main(["localize", str(queries), "--db", str(db), "--out", str(single), "--single", "--k", "2",
                 "--config", str(cfg), "--no-progress"]) == 0
    assert all(len(json.loads(x)["candidates"]) <= 2 for x in single.read_text().splitlines())
    assert main(["localize", str(queries), "--db", str(tmp_path / "missing.db"), "--out", str(out)]) == 2


def test_localize_mode_per_robot_matches_without_learning_while_another_robot_maps(tmp_path):
    frames, truth = two_traversals(N)
    store = open_map_store(f"sqlite:///{tmp_path / 'm.db'}")
    settings = load_settings(core=CORE, daemon={"localize_robots": ["visitor"]})
    mapper = Mapper(store, settings)
    first = [mapper.process_frame("mapper", f, seq=i, stamp=float(i)) for i, f in enumerate(frames[:N])]
    frame_of = {o.frame_id: i for i, o in enumerate(first)}
    stats, cats, words = store.stats(), mapper.pipeline.art.n_categories, len(mapper.detector.vocabulary)
    outs = [mapper.process_frame("visitor", f, seq=i, stamp=float(i)) for i, f in enumerate(frames[N:])]
    assert all(o.mode == "localize" and not o.new_place for o in outs)
    assert store.stats() == stats and mapper.pipeline.art.n_categories == cats
    assert len(mapper.detector.vocabulary) == words and len(mapper.detector) == N
    hits = [(i, o) for i, o in enumerate(outs, start=N) if o.verified]
    assert len(hits) >= N // 2 and all(frame_of[o.frame_id] in truth[i] for i, o in hits)
    assert all(o.revisit is not None and o.revisit.place_id == o.place_id for _, o in hits)
    mapper.close()
    store.close()


def test_daemon_in_localize_mode_publishes_the_matched_place_and_writes_nothing(tmp_path):
    import zenoh

    from service import frame_decoding as fd
    from service.daemon import Daemon
    from service.zenoh_session import client_settings, events_key, frames_key, open_session
    from tests.conftest import free_port

    frames, truth = two_traversals(N)
    db, _ = _map(tmp_path, frames)
    places = {r.id for r in open_map_store(f"sqlite:///{db}", read_only=True).list_places()}
    before, digest = _counts(db), _digest(db)
    ep = f"tcp/127.0.0.1:{free_port()}"
    settings = load_settings(core=CORE, storage={"database_url": f"sqlite:///{db}"}, zenoh={"listen": [ep]},
                             http={"enabled": False}, ingest={"queue_size": 100},
                             daemon={"mode": "localize", "stats_log_interval_s": 0})
    d = Daemon(settings).start()
    try:
        with open_session(client_settings(ep)) as robot:
            events = []
            sub = robot.declare_subscriber(events_key("r9"), lambda s: events.append(json.loads(s.payload.to_bytes())))
            pub = robot.declare_publisher(frames_key("r9"), encoding=zenoh.Encoding.IMAGE_PNG,
                                          congestion_control=zenoh.CongestionControl.BLOCK)
            deadline = time.monotonic() + 5
            while not pub.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.01)
            for i, f in enumerate(frames[N:]):
                pub.put(cv2.imencode(".png", f)[1].tobytes(), attachment=fd.pack_attachment(i, 100.0 + i))
                time.sleep(0.02)
            deadline = time.monotonic() + 60
            while len(events) < N and time.monotonic() < deadline:
                time.sleep(0.05)
            sub.undeclare()
    finally:
        d.request_stop()
        assert d.run() == 0
    assert len(events) == N and all(e["mode"] == "localize" and not e["new_place"] for e in events)
    assert {e["place_id"] for e in events} <= places
    matched = [e for e in events if e["type"] == "revisit"]
    assert len(matched) >= N // 2 and all(e["revisit"]["place_id"] == e["place_id"] for e in matched)
    assert _counts(db) == before and _digest(db) == digest
    assert np.isfinite([e["candidates"][0]["score"] for e in events]).all()
