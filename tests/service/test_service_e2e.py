"""End to end: `semslam serve` in a subprocess, `semslam replay` of a generated sequence, the map in the database;
SIGTERM then restart continues the same map."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import time

import pytest

pytest.importorskip("service.mapper", reason="service.mapper (the revisit layer) not built yet")

from service import cli  # noqa: E402
from service.zenoh_session import client_settings, events_key, open_session  # noqa: E402
from storage import open_map_store  # noqa: E402
from tests.service._daemon import DaemonProcess  # noqa: E402
from tests.service._sequence import write_sequence  # noqa: E402

pytestmark = pytest.mark.timeout(240)
# replay --fps 0 floods: keep every frame. The generated layouts share one texture mix and differ in arrangement,
# which the thesis' layout comparison sees and the category resolver (by design) does not.
TOML = "[ingest]\nqueue_size = 100\n[core]\nresolver_mode = \"thesis\"\n"


def _replay(listing, endpoint, *extra):
    return cli.main(["replay", str(listing), "--robot", "r1", "--fps", "0", "--connect", endpoint,
                     "--no-progress", *extra])


PG_HOST = os.environ.get("SEMSLAM_TEST_PG", "postgres@127.0.0.1:5432")


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def db_url(request, tmp_path):
    """A fresh map: a SQLite file, or a new PostgreSQL database on 127.0.0.1:5432 (skips without a server)."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'map.db'}"
        return
    import psycopg

    name = f"semslam_service_{os.getpid()}"
    try:
        with psycopg.connect(f"postgresql://{PG_HOST}/postgres", autocommit=True, connect_timeout=3) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}"')
            conn.execute(f'CREATE DATABASE "{name}"')
    except Exception as exc:
        pytest.skip(f"PostgreSQL not reachable at {PG_HOST}: {exc}")
    yield f"postgresql+psycopg://{PG_HOST}/{name}"
    with contextlib.suppress(Exception), psycopg.connect(f"postgresql://{PG_HOST}/postgres", autocommit=True) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def test_replay_builds_the_map_and_a_restart_continues_it(tmp_path, db_url):
    url = db_url
    run1 = write_sequence(tmp_path / "run1", "aaaabbbb")
    run2 = write_sequence(tmp_path / "run2", "cccc")

    d = DaemonProcess(tmp_path, url, toml=TOML).start()
    try:
        with open_session(client_settings(d.endpoint)) as s:
            d.wait_ready(s)
            alive = [str(r.ok.key_expr) for r in s.liveliness().get("semslam/v1/alive/*", timeout=2.0) if r.ok]
            assert alive == ["semslam/v1/alive/e2e"]
            events = []
            sub = s.declare_subscriber(events_key("r1"), lambda x: events.append(json.loads(x.payload.to_bytes())))
            assert _replay(run1, d.endpoint) == 0
            snap = d.wait_processed(s, 8)
            deadline = time.monotonic() + 5
            while len(events) < 8 and time.monotonic() < deadline:
                time.sleep(0.05)
            sub.undeclare()
        assert snap["processed"] == 8 and snap["rejected_total"] == 0 and snap["dropped_total"] == 0
        assert snap["places"] == 2
        assert [e["seq"] for e in events] == list(range(8))
        assert [e["seq"] for e in events if e["new_place"]] == [0, 4]
        code, seconds = d.stop()
    finally:
        d.kill()
    assert code == 0 and seconds < 30, d.log()[-2000:]  # liveness (no hung stop), not speed

    store = open_map_store(url, create=False)
    try:
        assert store.count_places() == 2
        art1 = store.load_art_state("e2e")  # the daemon's owner: its daemon_id
        places1 = [p.id for p in store.list_places()]
        assert store.robot_state("r1").last_place_id == places1[-1]
    finally:
        store.close()
    assert art1 is not None

    d2 = DaemonProcess(tmp_path, url, toml=TOML).start()
    try:
        with open_session(client_settings(d2.endpoint)) as s:
            first = d2.wait_ready(s)
            assert first["places"] == 2  # the map is back
            assert _replay(run2, d2.endpoint, "--start-seq", "8") == 0
            snap = d2.wait_processed(s, 4)
        assert snap["processed"] == 4 and snap["places"] == 3 and snap["new_places"] == 1
        code, seconds = d2.stop(signal.SIGINT)  # Ctrl-C behaves like SIGTERM
    finally:
        d2.kill()
    assert code == 0 and seconds < 30  # liveness, not speed

    store = open_map_store(url, create=False)
    try:
        places2 = [p.id for p in store.list_places()]
        assert places2[:2] == places1 and len(places2) == 3
        assert store.robot_state("r1").last_place_id == places2[-1]
        art2 = store.load_art_state("e2e")
    finally:
        store.close()
    # ART state resumed: the categories learnt before the restart are still there and kept counting
    c1, c2 = art1["counts"], art2["counts"]
    assert len(c2) >= len(c1) > 0
    assert all(b >= a for a, b in zip(c1, c2, strict=False)) and sum(c2) > sum(c1)
