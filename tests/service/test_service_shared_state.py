"""Two daemons' Mappers writing one PostgreSQL map at once (issue 11, item 1): each keeps its ART network and
patch memory under its own owner, and the map always reopens, whatever the interleaving."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from service.config import load_settings
from service.mapper import Mapper
from storage import open_map_store
from tests.storage.conftest import _fresh_schema_url, pg_server  # noqa: F401  (the PostgreSQL fixture)

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.postgres


def _start(url: str, daemon_id: str | None, robot: str, seed: int, frames: int) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen([sys.executable, "-m", "tests.service._state_writer", url, daemon_id or "-", robot,
                             str(seed), str(frames)], cwd=REPO, env=env, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _claimed(proc: subprocess.Popen) -> str:
    """The owner the writer claimed (it then holds it until told to go)."""
    line = proc.stdout.readline()
    assert line, proc.stderr.read()[-3000:] if proc.poll() is not None else "no claim"
    return json.loads(line)["claimed"]


def _go(*procs: subprocess.Popen) -> None:
    for p in procs:
        p.stdin.write("go\n")
        p.stdin.flush()


def _owner(proc: subprocess.Popen) -> str:
    out, err = proc.communicate(timeout=120)  # stdin is closed here (the writer has had its go)
    assert proc.returncode == 0, err[-3000:]
    return json.loads(out.strip().splitlines()[-1])["owner"]


def test_two_daemons_writing_at_once_never_break_the_map(pg_server):  # noqa: F811
    url = _fresh_schema_url(pg_server)
    # configured ids, unconfigured ones (the first takes `default`, the other falls back to its own id), mixed
    rounds = [("d1", "d2"), (None, None), ("d1", "d2"), (None, "d2"), ("d1", None)]
    owners: set[str] = set()
    for k, (a, b) in enumerate(rounds):
        pa, pb = _start(url, a, "rA", 10 + k, 10), _start(url, b, "rB", 20 + k, 10)
        claims = {_claimed(pa), _claimed(pb)}  # both alive and holding their owners
        _go(pa, pb)
        got = {_owner(pa), _owner(pb)}
        assert got == claims
        assert len(got) == 2, f"round {k}: both daemons used owner {got}"
        assert a is None or a in got and (b is None or b in got)
        owners |= got
        # restart each: the map opens, and every owner's state loads consistently
        store = open_map_store(url)
        try:
            for owner in got:
                m = Mapper(store, load_settings(storage={"frame_sample_every": 1}), owner=owner)
                state = store.load_art_state(owner)
                assert state is not None and m.pipeline.art.n_categories == len(state["counts"]) > 0
        finally:
            store.close()
    assert {"d1", "d2", "default"} <= owners
    store = open_map_store(url)
    try:
        assert store.count_frames() == 10 * 2 * len(rounds)
        assert {r.robot_id for r in store.list_robots()} == {"rA", "rB"}
    finally:
        store.close()


def test_bad_stored_state_is_a_clear_error_and_bad_keyframes_are_skipped(tmp_path):
    """Item 1: what is stored in another format gives an error naming it (ART state), or is left out with a
    warning (one keyframe's vectors), never a numpy reshape error at start."""
    from storage import FrameRecord, StoredStateError

    url = f"sqlite:///{tmp_path / 'map.db'}"
    store = open_map_store(url)
    try:
        settings = load_settings(storage={"frame_sample_every": 1})
        with store.write() as w:
            pid = w.add_place("r1", 1.0)
            w.add_frame(FrameRecord(robot_id="r1", seq=1, stamp=1.0, place_id=pid, kind="place",
                                    vectors={"meta": b'{"robot": "r1", "seq": 1}', "words": b"\x01\x02\x03",
                                             "gradient": b"\x00" * 12}))
            w.add_frame(FrameRecord(robot_id="r1", seq=2, stamp=2.0, place_id=pid, vectors={"meta": b"[1, 2]"}))
            good = w.add_frame(FrameRecord(robot_id="r1", seq=3, stamp=3.0, place_id=pid, vectors={
                "meta": b'{"robot": "r1", "seq": 3}', "gradient": b"\x00" * 12}))  # a 3-d gradient: left out
        m = Mapper(store, settings, owner="d1")
        assert list(m.detector.keys) == [good] and m.detector.index.gradient.valid[:1].tolist() == [False]
        m.close()
        with store.write() as w:  # an ART state whose weights are not (n, 2 * dim)
            w.save_art_state({"version": 1, "dim": 3, "vigilance": 0.9, "alpha": 1e-6, "beta": 1.0,
                              "weights": [[0.5] * 5] * 4, "counts": [1] * 4}, owner="d2")
        with pytest.raises(StoredStateError, match=r"owner 'd2'.*\[4, 5\] are not \(n, 6\)"):
            Mapper(store, settings, owner="d2")
    finally:
        store.close()
