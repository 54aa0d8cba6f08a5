"""Issue 11, done-when: two `semslam serve` daemons on one PostgreSQL map, in separate Zenoh networks (their own
loopback ports, no scouting). Robot A's first corridor traversal goes into daemon 1, then robot B's second
traversal into daemon 2 while daemon 1 runs: daemon 2 recognises B's frames as revisits of A's places (one
vocabulary, live catch-up of daemon 1's keyframes); both stop with exit 0; the map reopens with both traversals.
Needs ../shared/datasets/corridor and a PostgreSQL server (skips cleanly without either)."""

from __future__ import annotations

import csv
import signal
import time

import pytest

from service import cli
from service.zenoh_session import client_settings, open_session
from storage import open_map_store
from tests.conftest import REPO
from tests.service._daemon import DaemonProcess
from tests.storage.conftest import _fresh_schema_url, pg_server  # noqa: F401  (the PostgreSQL fixture)

pytestmark = [pytest.mark.postgres, pytest.mark.timeout(600)]
CORRIDOR = REPO.parent / "shared" / "datasets" / "corridor"
N = 111  # frames per traversal
# keep every frame (the map reopens with 222), a queue that holds a whole flooded traversal
STORAGE, TOML = "frame_sample_every = 1\n", "[ingest]\nqueue_size = 200\n"


def _listing(path, lines):
    path.write_text("".join(f"{CORRIDOR / name}\n" for name in lines))
    return path


def _replay(listing, robot, endpoint):
    return cli.main(["replay", str(listing), "--robot", robot, "--fps", "0", "--connect", endpoint, "--no-progress"])


def _until(cond, timeout_s, what):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        got = cond()
        if got:
            return got
        time.sleep(0.2)
    raise AssertionError(f"{what} not within {timeout_s} s")


def test_second_daemon_recognises_the_first_daemons_places(tmp_path, pg_server):  # noqa: F811
    if not (CORRIDOR / "sequence.txt").exists():
        pytest.skip(f"no corridor dataset at {CORRIDOR}")
    names = [ln.strip() for ln in (CORRIDOR / "sequence.txt").read_text().splitlines() if ln.strip()]
    assert len(names) >= 2 * N
    truth: dict[int, set[int]] = {}
    with open(CORRIDOR / "revisits.csv") as f:
        for row in csv.DictReader(f):
            truth.setdefault(int(row["frame"]), set()).add(int(row["match"]))
    url = _fresh_schema_url(pg_server)
    runs = [_listing(tmp_path / "a.txt", names[:N]), _listing(tmp_path / "b.txt", names[N : 2 * N])]
    d1 = DaemonProcess(tmp_path, url, toml=TOML, daemon_id="d1", storage=STORAGE).start()
    d2 = DaemonProcess(tmp_path, url, toml=TOML, daemon_id="d2", storage=STORAGE).start()
    try:
        with open_session(client_settings(d1.endpoint)) as s1, open_session(client_settings(d2.endpoint)) as s2:
            d1.wait_ready(s1, timeout=120)
            d2.wait_ready(s2, timeout=120)
            for s, own in ((s1, "d1"), (s2, "d2")):  # separate networks: each session sees one daemon
                alive = [str(r.ok.key_expr) for r in s.liveliness().get("semslam/v1/alive/*", timeout=2.0) if r.ok]
                assert alive == [f"semslam/v1/alive/{own}"], alive
            assert _replay(runs[0], "rA", d1.endpoint) == 0
            snap1 = d1.wait_processed(s1, N, timeout=300)
            assert snap1["processed"] == N, snap1
            # daemon 2 follows daemon 1's keyframes (catch-up), then robot B drives the route into daemon 2
            kf = snap1["own"]["keyframes"]
            _until(lambda: (d2.stats(s2) or {}).get("catch_up", {}).get("keyframes_added", 0) >= kf, 30,
                   "daemon 2 indexing daemon 1's keyframes")
            assert _replay(runs[1], "rB", d2.endpoint) == 0
            snap2 = d2.wait_processed(s2, N, timeout=300)
            assert snap2["processed"] == N, snap2
            lag = snap2["catch_up"]["lag_ms"]
            assert snap2["places"] >= snap2["own"]["places"] + snap1["own"]["places"]  # the map's count
            print(f"\ncatch-up delay daemon 1 -> daemon 2 over {lag['count']} keyframes: p50 {lag['p50']} ms, "
                  f"p99 {lag['p99']} ms, max {lag['max']} ms")
        codes = [d1.stop(signal.SIGINT)[0], d2.stop(signal.SIGTERM)[0]]
    finally:
        d1.kill()
        d2.kill()
    assert codes == [0, 0], d1.log()[-2000:] + d2.log()[-2000:]

    store = open_map_store(url, create=False)
    try:
        assert store.count_frames() == 2 * N
        frames_a = {f.id: f for p in store.list_places(robot="rA") for f in store.frames_of_place(p.id)
                    if f.robot_id == "rA"}
        places_a = {f.place_id for f in frames_a.values()}
        index_of = {f.id: f.seq for f in frames_a.values()}  # robot A's seq = its corridor frame index
        b_frames = [f for p in store.list_places(robot="rB") for f in store.frames_of_place(p.id)
                    if f.robot_id == "rB"]
        hits = [f for f in b_frames if f.kind == "revisit" and f.place_id in places_a]
        right = [f for f in hits if f.place_id in {frames_a[m].place_id for m in frames_a
                                                   if index_of[m] in truth.get(N + f.seq, ())}]
        print(f"daemon 2 recognised {len(hits)} of robot B's {N} frames as revisits of A's places "
              f"({len(right)} at a true place)")
        assert len(hits) >= 40
        edges = [e for e in store.list_edges(kind="revisit") if e.robot_id == "rB"]
        assert edges and all({e.src, e.dst} & places_a for e in edges)
    finally:
        store.close()
