"""N daemons on one PostgreSQL map behind one Zenoh router (issue 11): the compose file's ``semslam-postgres``
service scales (distinct daemon ids without configuration, rendezvous among its replicas only, a host port per
replica), and the hand-over: two replicas on loopback on a real PostgreSQL map, robots publishing, kill -9 one;
its robots' frames are mapped by the other within 5 s, and no frame (robot, seq) is stored twice."""

from __future__ import annotations

import fnmatch
import os
import signal
import socket
import time
from collections import defaultdict

import pytest

from service.assignment import rendezvous_owner
from service.config import Settings
from tests.deploy._fleet import (
    Robots,
    Serve,
    compose_env,
    create_database,
    daemon_env,
    drop_database,
    free_port,
    jpeg_frames,
    open_client,
    open_router,
    robots_per_daemon,
    sql,
    stats_by_daemon,
    stop_all,
    wait_live,
)
from tests.deploy.test_deploy_files import _ports, compose  # noqa: F401  (the fixture)


def _settings(env: dict, monkeypatch, host: str) -> Settings:
    for k in list(os.environ):
        if k.startswith("SEMSLAM_"):
            monkeypatch.delenv(k)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    monkeypatch.setattr(socket, "gethostname", lambda: host)
    return Settings()


def test_postgres_service_scales(compose, monkeypatch):  # noqa: F811
    svc = compose["services"]["semslam-postgres"]
    assert "container_name" not in svc and "hostname" not in svc  # either would break --scale / the ids
    first, _, last = str(svc["ports"][0]).rpartition(":")[0].partition("-")
    assert int(last) - int(first) + 1 >= 3 and _ports(svc)[8080] != 8080  # a host port per replica
    env = compose_env("semslam-postgres")
    a = _settings(env, monkeypatch, "3f2a9c1b4d5e").daemon  # container ids are the replicas' host names
    b = _settings(env, monkeypatch, "77aa01be9c20").daemon
    assert a.daemon_id != b.daemon_id and a.assignment == b.assignment == "rendezvous"
    assert fnmatch.fnmatchcase(a.daemon_id, a.peers) and fnmatch.fnmatchcase(b.daemon_id, a.peers)
    sqlite_id = _settings(compose_env("semslam"), monkeypatch, "x").daemon
    assert sqlite_id.assignment == "all" and not fnmatch.fnmatchcase(sqlite_id.daemon_id, a.peers)  # another map
    # the health check of a replica asks for its own daemon id: the same {host} in the same container
    from service.cmd_demo import check_health  # noqa: F401  (reads settings.daemon.daemon_id)

    assert _settings(env, monkeypatch, "3f2a9c1b4d5e").daemon.daemon_id == a.daemon_id


def test_stats_query_gets_every_replicas_reply():
    """Replicas answer semslam/v1/stats on the same key: no consolidation, so a health check (which keeps its
    own daemon's reply) never loses it to another replica's."""
    import json

    from service.cmd_demo import query_stats

    port = free_port()
    router = open_router(port)
    try:
        answers = [open_client(port) for _ in range(3)]
        qbls = [s.declare_queryable("semslam/v1/stats", lambda q, i=i: q.reply(q.key_expr, json.dumps(
            {"daemon_id": f"r{i}"}))) for i, s in enumerate(answers)]
        with open_client(port) as asker:
            deadline = time.monotonic() + 10
            while len(got := query_stats(asker, timeout=1.0)) < 3:
                assert time.monotonic() < deadline, got
            assert sorted(g["daemon_id"] for g in got) == ["r0", "r1", "r2"]
            assert [g["daemon_id"] for g in query_stats(asker, timeout=1.0, daemon_id="r2")] == ["r2"]
        for q, s in zip(qbls, answers, strict=True):
            q.undeclare()
            s.close()
    finally:
        router.close()


@pytest.fixture
def postgres_map_and_router(request):
    """A fresh PostgreSQL database for the test (skipped visibly without a server) and a Zenoh router on a free
    loopback port: (database URL, router port, router session). The test closes the router; the database is
    dropped afterwards."""
    pytest.importorskip("service.mapper", reason="the daemon's mapper is not built yet")
    name = f"semslam_{request.node.name[5:25]}_{os.getpid()}".lower()
    try:
        url = create_database(name)
    except Exception as exc:  # no server: skip visibly
        pytest.skip(f"PostgreSQL not reachable: {exc}")
    port = free_port()
    try:
        yield url, port, open_router(port)
    finally:
        drop_database(name)


@pytest.mark.postgres
@pytest.mark.slow
def test_handover_after_kill_9_on_postgres(tmp_path, postgres_map_and_router):
    url, port, router = postgres_map_and_router
    ida, idb = "semslam-postgres-a", "semslam-postgres-b"
    a = Serve(tmp_path, daemon_env(port, url, ida), "a")
    b = Serve(tmp_path, daemon_env(port, url, idb), "b")
    client = robots = None
    try:
        client = open_client(port)
        a.start()
        wait_live(client, [ida], procs=[a])  # one after the other: the first creates the map
        b.start()
        wait_live(client, [ida, idb], procs=[a, b])
        ids = robots_per_daemon([ida, idb], 2)
        owner = {r: rendezvous_owner(r, [ida, idb]) for r in ids}
        robots = Robots(client, ids, jpeg_frames(30)).start(hz_per_robot=2.0)
        deadline = time.monotonic() + 60
        while True:  # every robot mapped a few times, each by its owner only
            per = defaultdict(set)
            for r, _seq, d, kind, _t in robots.snapshot():
                if kind != "rejected":
                    per[r].add(d)
            n = defaultdict(int)
            for r, _seq, _d, kind, _t in robots.snapshot():
                n[r] += kind != "rejected"
            if all(n[r] >= 3 for r in ids):
                break
            assert time.monotonic() < deadline, (dict(n), a.log()[-2000:], b.log()[-2000:])
            time.sleep(0.2)
        assert {r: per[r] for r in ids} == {r: {owner[r]} for r in ids}
        assert stats_by_daemon(client)[idb]["not_assigned"] > 0  # b saw a's robots' frames and left them
        t_kill = time.time()
        a.signal(signal.SIGKILL)
        a.wait(30)
        moved = [r for r in ids if owner[r] == ida]
        first: dict[str, float] = {}
        deadline = time.monotonic() + 30
        while len(first) < len(moved):
            for r, _seq, d, kind, t in robots.snapshot():
                if r in moved and d == idb and kind != "rejected" and t > t_kill:
                    first[r] = min(first.get(r, t), t)
            assert time.monotonic() < deadline, (first, b.log()[-3000:])
            time.sleep(0.05)
        handover = max(first[r] - t_kill for r in moved)
        print(f"\nhand-over after kill -9: {handover:.2f} s (each moved robot's first frame mapped by {idb}: "
              f"{ {r: round(first[r] - t_kill, 2) for r in moved} })")
        assert handover < 5.0
        time.sleep(1.0)
        robots.stop()
        deadline = time.monotonic() + 60
        while (snap := stats_by_daemon(client).get(idb, {})).get("queued", 1) != 0:
            assert time.monotonic() < deadline, snap
            time.sleep(0.2)
        assert snap["assignment"]["daemons"] == [idb]
        b.signal(signal.SIGTERM)
        assert b.wait(60) == 0, b.log()[-3000:]
        twice = sql(url, "SELECT robot_id, seq, count(*) FROM frame GROUP BY robot_id, seq HAVING count(*) > 1")
        assert twice == []
        mapped = defaultdict(set)  # (robot, seq) -> daemons whose event says they mapped it
        for r, seq, d, kind, _t in robots.snapshot():
            if kind != "rejected":
                mapped[(r, seq)].add(d)
        assert all(len(ds) == 1 for ds in mapped.values())
        stored = dict(sql(url, "SELECT robot_id, count(*) FROM frame GROUP BY robot_id"))
        assert all(stored.get(r, 0) >= 3 for r in ids), stored
    finally:
        if robots is not None:
            robots.close()
        for p in (a, b):
            p.signal(signal.SIGKILL)
            p.wait(10)
        if client is not None:
            client.close()
        router.close()


@pytest.mark.postgres
@pytest.mark.slow
def test_two_daemons_mapping_every_robot_store_each_frame_once(tmp_path, postgres_map_and_router):
    """The worst overlap: two daemons on one map both mapping every robot (assignment = all) in one Zenoh
    network. Every frame reaches both; the second write of each is refused (rejected.duplicate_frame), so the map
    holds each (robot, seq) once and exactly the frames the daemons count as processed."""
    url, port, router = postgres_map_and_router
    ids = ["semslam-postgres-a", "semslam-postgres-b"]
    procs = [Serve(tmp_path, daemon_env(port, url, d, SEMSLAM_DAEMON__ASSIGNMENT="all"), d[-1]) for d in ids]
    client = robots = None
    try:
        client = open_client(port)
        for k, p in enumerate(procs):
            p.start()
            deadline = time.monotonic() + 120
            while not all(d in stats_by_daemon(client, timeout=1.0) for d in ids[:k + 1]):
                assert p.proc.poll() is None and time.monotonic() < deadline, p.log()[-3000:]
                time.sleep(0.2)
        robots = Robots(client, ["r1", "r2"], jpeg_frames(20))
        for _ in range(12):
            for r in robots.robots:
                robots.publish(r)
            time.sleep(0.4)
        deadline = time.monotonic() + 60
        while True:
            snaps = stats_by_daemon(client)
            if all(d in snaps and snaps[d]["received"] == 24 and snaps[d]["queued"] == 0 for d in ids):
                break
            assert time.monotonic() < deadline, snaps
            time.sleep(0.2)
        processed = sum(snaps[d]["processed"] for d in ids)
        refused = sum(snaps[d]["rejected"].get("duplicate_frame", 0) for d in ids)
        print(f"\nboth daemons mapping every robot: 24 frames, {processed} processed, {refused} refused as "
              f"duplicate_frame ({ {d: snaps[d]['processed'] for d in ids} })")
        assert refused > 0 and processed + refused + sum(snaps[d]["dropped_total"] for d in ids) == 48, snaps
        assert sql(url, "SELECT robot_id, seq FROM frame GROUP BY robot_id, seq HAVING count(*) > 1") == []
        assert sql(url, "SELECT count(*) FROM frame")[0][0] == processed
    finally:
        if robots is not None:
            robots.close()
        stop_all(procs)
        if client is not None:
            client.close()
        router.close()
