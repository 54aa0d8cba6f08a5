"""Scale-out benchmark (issue 11): frames/s in total with 1, 2 and 3 `semslam serve` on one PostgreSQL map behind
one Zenoh router, and the catch-up delay between daemons. Through the public interface only: robots publish JPEG
frames over Zenoh (native attachment: sequence number + capture stamp), figures from semslam/v1/stats and the
events.

Topology: docker/compose.yaml's ``semslam-postgres`` replicas on loopback (tests/deploy/_fleet.py: a Zenoh router
session, each daemon with the service's environment, ``assignment = rendezvous``), a fresh PostgreSQL database per
daemon count (127.0.0.1:5432, trust auth; ``SEMSLAM_TEST_PG`` to change it). ``--robots`` robot ids are picked so
that every daemon owns the same number (rendezvous over the daemon ids), each robot a simulated tour of its own.

* throughput: every robot keeps ``--window`` frames in flight (the next one is published when an event of an
  earlier one arrives, or after 5 s without one), so no daemon idles and nothing is dropped; frames/s in total =
  the sum over the daemons of ``processed`` (stats) over ``--seconds`` after ``--warmup`` s.
* catch-up (2+ daemons): the robots stop; one robot of the first daemon publishes one frame at a time; for each
  keyframe (its event names the frame id) the time from the event's arrival until every other daemon reports it.
  What "reports it" means is printed: the other daemon's catch-up counter in its stats when the daemons expose
  one (live catch-up of other daemons' keyframes into the retrieval index, issue 11 item 3), else the map's frame
  count read by that daemon's HTTP ``/api/v1/info`` (the keyframe visible in the map to the other process, not
  yet a revisit candidate there).

The machine has 2 cores: N daemons share them (and the publisher, the router and PostgreSQL), so the ratio is
bounded by the cores, not by the daemons' lock. Run it with ``nice``:

    nice -n 10 .venv/bin/python benchmarks/bench_scaleout.py [--daemons 1,2,3] [--robots 6] [--seconds 20]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from service.assignment import rendezvous_owner  # noqa: E402
from tests.deploy._fleet import (  # noqa: E402
    Serve,
    create_database,
    daemon_env,
    drop_database,
    free_port,
    open_client,
    open_router,
    robots_per_daemon,
    stats_by_daemon,
    stop_all,
    wait_live,
)


def tour_jpegs(robots: list[str], frames: int, size: tuple[int, int]) -> dict[str, list[bytes]]:
    import cv2

    from simulator import iter_frames

    out = {}
    for k, r in enumerate(robots):
        out[r] = [cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes()
                  for _i, img, _t, _w in iter_frames(k, frames, size)]
    return out


class ClosedLoop:
    """Robots keeping ``window`` frames in flight each; events recorded as (robot, seq, daemon, frame_id, t)."""

    def __init__(self, session, jpegs: dict[str, list[bytes]], window: int) -> None:
        import zenoh

        from service.zenoh_session import frames_key

        self.jpegs, self.window = jpegs, window
        self.robots = list(jpegs)
        self.seq = dict.fromkeys(self.robots, 0)
        self.inflight = dict.fromkeys(self.robots, 0)
        self.last_event = dict.fromkeys(self.robots, time.monotonic())
        self.events: list[tuple] = []
        self.cond = threading.Condition()
        self.pubs = {r: session.declare_publisher(frames_key(r), encoding=zenoh.Encoding.IMAGE_JPEG,
                                                  congestion_control=zenoh.CongestionControl.BLOCK)
                     for r in self.robots}
        self.sub = session.declare_subscriber("semslam/v1/robots/*/events", self._on_event)
        self.active = set(self.robots)
        self._stop = threading.Event()

    def _on_event(self, sample) -> None:
        try:
            e = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        r = e.get("robot_id")
        with self.cond:
            if r in self.inflight:
                self.inflight[r] = max(0, self.inflight[r] - 1)
                self.last_event[r] = time.monotonic()
            self.events.append((r, e.get("seq"), e.get("daemon_id"), e.get("frame_id"), e.get("type"), time.time()))
            self.cond.notify_all()

    def publish(self, r: str) -> int:
        from service.frame_decoding import pack_attachment

        s = self.seq[r]
        frames = self.jpegs[r]
        self.pubs[r].put(frames[s % len(frames)], attachment=pack_attachment(s, time.time()))
        self.seq[r] = s + 1
        return s

    def run(self) -> None:
        while not self._stop.is_set():
            todo = []
            with self.cond:
                now = time.monotonic()
                for r in self.active:
                    if now - self.last_event[r] > 5.0:  # a frame lost (dropped / refused): do not stall
                        self.inflight[r], self.last_event[r] = 0, now
                    while self.inflight[r] < self.window:
                        self.inflight[r] += 1
                        todo.append(r)
                if not todo:
                    self.cond.wait(0.05)
            for r in todo:
                self.publish(r)

    def start(self) -> ClosedLoop:
        self._thread = threading.Thread(target=self.run, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)


def processed_total(session, ids: list[str]) -> int:
    snaps = stats_by_daemon(session, timeout=2.0)
    missing = [d for d in ids if d not in snaps]
    if missing:
        raise RuntimeError(f"no stats from {missing}")
    return sum(snaps[d]["processed"] for d in ids)


def catchup_reading(snap: dict, http: str | None) -> tuple[str, int | None]:
    """What another daemon knows of the map's keyframes: its catch-up counter if its stats have one, else the
    map's frame count read by it over HTTP."""
    for path in (("follow", "keyframes_added"), ("catch_up", "keyframes_added"), ("map_follow", "keyframes_added")):
        v = snap
        for k in path:
            v = v.get(k) if isinstance(v, dict) else None
        if isinstance(v, int):
            return "stats " + ".".join(path), v
    if http is None:
        return "none", None
    with urllib.request.urlopen(f"{http}/api/v1/info", timeout=5) as r:
        return "HTTP /api/v1/info frames", int(json.loads(r.read())["frames"])


def measure_catchup(session, loop: ClosedLoop, writer: str, others: list[str], http: dict[str, str],
                    samples: int) -> tuple[str, list[float]]:
    robot = next(r for r in loop.robots if rendezvous_owner(r, [writer, *others]) == writer)
    loop.active = set()
    time.sleep(1.0)
    delays: list[float] = []
    what = ""
    for _ in range(samples):
        snaps = stats_by_daemon(session, timeout=2.0)
        before = {d: catchup_reading(snaps[d], http.get(d)) for d in others}
        what = next(iter(before.values()))[0]
        with loop.cond:
            n0 = len(loop.events)
        seq = loop.publish(robot)
        deadline = time.monotonic() + 10
        t_event = None
        while t_event is None and time.monotonic() < deadline:
            with loop.cond:
                loop.cond.wait(0.05)
                for e in loop.events[n0:]:
                    if e[0] == robot and e[1] == seq and e[3] is not None:
                        t_event = e[5]
        if t_event is None:
            continue  # not a keyframe / lost: no sample
        pending = set(others)
        seen_at: dict[str, float] = {}
        while pending and time.monotonic() < deadline:
            snaps = stats_by_daemon(session, timeout=1.0)
            now = time.time()
            for d in list(pending):
                if d in snaps and (catchup_reading(snaps[d], http.get(d))[1] or 0) > (before[d][1] or 0):
                    seen_at[d] = now
                    pending.discard(d)
            time.sleep(0.01)
        if not pending:
            delays.append(max(seen_at.values()) - t_event)
    return what, delays


def run(n: int, args) -> dict:
    ids = [f"semslam-postgres-{chr(97 + i)}" for i in range(n)]
    name = f"semslam_bench_scaleout_{os.getpid()}_{n}"
    url = create_database(name)
    port = free_port()
    router = open_router(port)
    work = Path(tempfile.mkdtemp(prefix="bench-scaleout-"))
    http = {d: f"http://127.0.0.1:{free_port()}" for d in ids}
    procs = [Serve(work, daemon_env(port, url, d, SEMSLAM_HTTP__ENABLED="true", SEMSLAM_HTTP__HOST="127.0.0.1",
                                    SEMSLAM_HTTP__PORT=http[d].rsplit(":", 1)[1]), d, nice=args.nice)
             for d in ids]
    client = open_client(port)
    loop = None
    try:
        for k, p in enumerate(procs):  # one after the other: the first creates the map
            p.start()
            wait_live(client, ids[:k + 1], timeout=180, procs=procs[:k + 1])
        robots = robots_per_daemon(ids, max(1, args.robots // len(ids)))
        loop = ClosedLoop(client, tour_jpegs(robots, args.frames, args.size), args.window).start()
        time.sleep(args.warmup)
        p0, t0 = processed_total(client, ids), time.monotonic()
        time.sleep(args.seconds)
        p1, t1 = processed_total(client, ids), time.monotonic()
        fps = (p1 - p0) / (t1 - t0)
        snaps = stats_by_daemon(client)
        per = {d: snaps[d]["processed"] for d in ids}
        dup = sum(s.get("rejected", {}).get("duplicate_frame", 0) for s in snaps.values())
        out = {"daemons": n, "robots": len(robots), "fps": fps, "per_daemon_processed": per, "duplicates": dup,
               "load": os.getloadavg()[0],
               # the daemons' own figure, under the throughput load: another daemon's commit -> this index add
               "lag_ms_under_load": {d: (snaps[d].get("catch_up") or {}).get("lag_ms") for d in ids}}
        if n >= 2 and args.catchup_samples:
            what, delays = measure_catchup(client, loop, ids[0], ids[1:], http, args.catchup_samples)
            out["catchup_what"] = what
            out["catchup_ms"] = [round(d * 1e3, 1) for d in delays]
        return out
    finally:
        if loop is not None:
            loop.stop()
        stop_all(procs)
        client.close()
        router.close()
        drop_database(name)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--daemons", default="1,2,3")
    ap.add_argument("--robots", type=int, default=6)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--warmup", type=float, default=8.0)
    ap.add_argument("--window", type=int, default=2, help="frames in flight per robot")
    ap.add_argument("--frames", type=int, default=60, help="frames of each robot's tour (then it loops)")
    ap.add_argument("--size", type=lambda s: tuple(int(v) for v in s.split("x")), default=(640, 480))
    ap.add_argument("--catchup-samples", type=int, default=40)
    ap.add_argument("--nice", type=int, default=0, help="nice level of the daemons (run the bench itself nice'd)")
    args = ap.parse_args()
    rows = []
    for n in (int(v) for v in args.daemons.split(",")):
        r = run(n, args)
        rows.append(r)
        print(json.dumps(r), flush=True)
    base = rows[0]["fps"] / rows[0]["daemons"] if rows[0]["daemons"] == 1 else None
    print(f"\n{args.robots} robots, {args.size[0]}x{args.size[1]} JPEG, {args.window} in flight each, "
          f"{args.seconds:.0f} s after {args.warmup:.0f} s warm-up, 2 cores shared by everything")
    print("| daemons | frames/s total | ratio to 1 daemon | processed per daemon | duplicate_frame | load avg |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        ratio = f"{r['fps'] / base:.2f}" if base else "-"
        print(f"| {r['daemons']} | {r['fps']:.1f} | {ratio} | {', '.join(map(str, r['per_daemon_processed'].values()))}"
              f" | {r['duplicates']} | {r['load']:.1f} |")
    for r in rows:
        lags = {d: v for d, v in r["lag_ms_under_load"].items() if v and v.get("count")}
        if lags:
            print(f"catch-up under the throughput load, {r['daemons']} daemons (stats catch_up.lag_ms, commit -> index "
                  f"add): " + "; ".join(f"{d[-1]}: n={v['count']} p50={v['p50']:.0f} p99={v['p99']:.0f} ms"
                                         for d, v in lags.items()))
        if r.get("catchup_ms"):
            v = np.asarray(r["catchup_ms"])
            print(f"catch-up, {r['daemons']} daemons ({r['catchup_what']}): n={len(v)} p50={np.percentile(v, 50):.0f}"
                  f" ms p99={np.percentile(v, 99):.0f} ms max={v.max():.0f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
