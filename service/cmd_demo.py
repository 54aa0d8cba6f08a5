"""`semslam demo`: the one-command tour of semslam on one machine.

Generates a simulated robot tour, starts `semslam serve` as a child process (SQLite file in the work directory,
Zenoh peer on loopback), replays the tour over Zenoh as a robot, waits until the daemon has processed it (polling
the ``semslam/v1/stats`` query), prints a map summary, then stops the daemon (or keeps serving the web viewer
and the Zenoh API with ``--keep-serving``, and prints the viewer's URL). Child processes are terminated on every
exit path, Ctrl-C included.

The Zenoh stats helpers here (``health_endpoints``, ``query_stats``) are also what the Docker health check uses.
"""

from __future__ import annotations

import argparse
import contextlib
import json
from typing import Any

HELP = "one-command demo: simulated robot -> Zenoh -> semslam serve; prints the map summary"

STATS_KEY = "semslam/v1/stats"


def health_endpoints(settings: Any) -> list[str]:
    """Where to reach the daemon described by ``settings`` (a ``service.config.Settings``): its router when it
    runs as a Zenoh client, else its own listen endpoints (wildcard addresses mapped to loopback)."""
    z = settings.zenoh
    if z.mode == "client":
        return list(z.connect)
    eps = []
    for ep in z.listen:
        proto, _, addr = ep.partition("/")
        host, _, port = addr.rpartition(":")
        if host in ("0.0.0.0", "[::]", "::", ""):
            host = "127.0.0.1"
        eps.append(f"{proto}/{host}:{port}")
    return eps or list(z.connect)


def zenoh_client_config(endpoints: list[str]) -> str:
    """JSON5 of a Zenoh client session connecting to ``endpoints`` only (no scouting, no listening)."""
    return json.dumps({
        "mode": "client",
        "connect": {"endpoints": list(endpoints)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    })


def query_stats(session: Any, timeout: float = 3.0, daemon_id: str | None = None) -> list[dict]:
    """The JSON replies to ``semslam/v1/stats`` (one per daemon answering); replies that are errors or not JSON
    objects are skipped. With ``daemon_id``, only replies whose ``daemon_id`` field (if any) matches."""
    import zenoh

    out = []  # every daemon's reply (replicas on one router): all queryables, no consolidation of the one key
    for reply in session.get(STATS_KEY, timeout=timeout, target=zenoh.QueryTarget.ALL,
                             consolidation=zenoh.ConsolidationMode.NONE):
        if reply.ok is None:
            continue
        try:
            data = json.loads(reply.ok.payload.to_bytes())
        except (ValueError, UnicodeDecodeError):
            continue
        if not isinstance(data, dict):
            continue
        if daemon_id and data.get("daemon_id") not in (None, daemon_id):
            continue
        out.append(data)
    return out


def check_health(settings: Any, timeout: float = 5.0) -> tuple[bool, str]:
    """Open a short Zenoh client session to the daemon of ``settings`` and ask for its statistics."""
    import zenoh

    endpoints = health_endpoints(settings)
    if not endpoints:
        return False, "no Zenoh endpoint to reach the daemon (zenoh.listen and zenoh.connect are empty)"
    try:
        session = zenoh.open(zenoh.Config.from_json5(zenoh_client_config(endpoints)))
    except Exception as exc:  # zenoh.ZError: nothing listening there
        return False, f"cannot reach {endpoints}: {exc}"
    try:
        replies = query_stats(session, timeout=timeout, daemon_id=settings.daemon.daemon_id)
    finally:
        session.close()
    if not replies:
        return False, f"no reply to {STATS_KEY} via {endpoints}"
    return True, json.dumps(replies[0])[:200]


DEMO_ROBOT = "sim1"


def _free_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """Linux: the child gets SIGTERM if the demo dies without cleaning up (SIGKILL, crash)."""
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except Exception:
        pass


class Children:
    """The demo's child processes: own process groups (Ctrl-C reaches only the demo, which stops them in
    order), killed with the demo on Linux, terminated (then killed) on every exit path by ``stop_all``."""

    def __init__(self) -> None:
        self.procs: list[tuple[str, Any]] = []

    def start(self, name: str, argv: list[str], log_path: Any) -> Any:
        import subprocess
        import sys

        log = open(log_path, "wb")  # noqa: SIM115 - handed to the child, closed in stop_all
        preexec = _die_with_parent if sys.platform.startswith("linux") else None
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True, preexec_fn=preexec)
        proc._semslam_log = log  # type: ignore[attr-defined]
        self.procs.append((name, proc))
        return proc

    def stop(self, proc: Any, timeout: float = 20.0) -> int | None:
        import subprocess

        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        proc._semslam_log.close()
        return proc.returncode

    def stop_all(self) -> None:
        for _name, proc in reversed(self.procs):
            self.stop(proc)
        self.procs.clear()


def _tail(path: Any, n: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""


def _tour_is_current(work: Any, seed: int, frames: int, size: tuple[int, int]) -> bool:
    try:
        meta = json.loads((work / "tour" / "world.json").read_text())
    except (OSError, ValueError):
        return False
    return (meta.get("seed"), meta.get("frames"), tuple(meta.get("size", ()))) == (seed, frames, size) and (
        work / "tour" / "sequence.txt"
    ).is_file()


def _write_config(path: Any, db: Any, zenoh_port: int, http_port: int, frames: int, daemon_id: str) -> None:
    path.write_text(
        "# written by `semslam demo`; reuse it: semslam serve -c " + str(path) + "\n"
        "[storage]\n"
        f"database_url = {json.dumps('sqlite:///' + str(db))}\n\n"
        "[zenoh]\n"
        'mode = "peer"\n'
        f'listen = ["tcp/127.0.0.1:{zenoh_port}"]\n\n'
        "[http]\n"
        'host = "127.0.0.1"\n'
        f"port = {http_port}\n\n"
        "[ingest]\n"
        "# room for the whole tour: the demo waits for every frame instead of dropping the oldest\n"
        f"queue_size = {max(4, min(frames, 100_000))}\n\n"
        "[daemon]\n"
        f'daemon_id = "{daemon_id}"\n'
    )


def _map_info(session: Any, timeout: float = 3.0) -> dict | None:
    for reply in session.get("semslam/v1/map/info", timeout=timeout):
        if reply.ok is not None:
            try:
                data = json.loads(reply.ok.payload.to_bytes())
            except ValueError:
                return None
            return data if isinstance(data, dict) else None
    return None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--work-dir", default="demo-run", help="where the tour, map and logs go (default demo-run/)")
    parser.add_argument("--seed", type=int, default=0, help="simulated world and route (default 0)")
    parser.add_argument("--frames", type=int, default=400, help="frames in the tour (default 400)")
    parser.add_argument("--size", default="320x240", help="frame size WIDTHxHEIGHT (default 320x240)")
    parser.add_argument("--fps", type=float, default=10.0, help="replay rate, frames/s (default 10; 0: unpaced)")
    parser.add_argument("--keep-serving", action="store_true",
                        help="after the summary keep the daemon (HTTP viewer, Zenoh API) running until Ctrl-C")
    parser.add_argument("--keep-map", action="store_true", help="add to the map of an earlier run instead of a new one")
    parser.add_argument("--timeout", type=float, default=1800.0,
                        help="give up when the daemon has not processed the tour after this many seconds")


def run(args: argparse.Namespace) -> int:
    import os
    import signal
    import sys
    import time
    from pathlib import Path

    from service.zenoh_session import client_settings, open_session
    from simulator import generate_tour, parse_size
    from simulator.tour import check_frames

    try:
        size = parse_size(args.size)
        check_frames(args.frames)
    except ValueError as exc:
        print(f"semslam demo: {exc}", file=sys.stderr)
        return 2
    work = Path(args.work_dir).resolve()
    work.mkdir(parents=True, exist_ok=True)
    say = print

    # 1. the simulated robot's tour
    if _tour_is_current(work, args.seed, args.frames, size):
        say(f"[demo] reusing the simulated tour in {work / 'tour'}")
    else:
        t0 = time.perf_counter()
        generate_tour(work / "tour", seed=args.seed, frames=args.frames, size=size, fmt="png")
        say(f"[demo] simulated a {args.frames}-frame robot tour ({size[0]}x{size[1]}) in "
            f"{time.perf_counter() - t0:.1f} s -> {work / 'tour'}")
    truth = json.loads((work / "tour" / "world.json").read_text())

    # 2. the daemon
    db = work / "semslam.db"
    if not args.keep_map:
        for p in (db, Path(f"{db}-wal"), Path(f"{db}-shm")):
            p.unlink(missing_ok=True)
    daemon_id = f"demo-{os.getpid()}"
    config = work / "semslam.toml"
    cli = [sys.executable, "-m", "service.cli"]
    children = Children()
    session = None
    serving = False

    def on_term(_signum, _frame):  # SIGTERM: leave through the same cleanup as Ctrl-C
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        stats: dict | None = None
        for attempt in range(3):  # free ports are picked before the daemon binds them: retry on a lost race
            zport, hport = _free_port(), _free_port()
            endpoint = f"tcp/127.0.0.1:{zport}"
            _write_config(config, db, zport, hport, args.frames, daemon_id)
            serve = children.start("serve", [*cli, "-v", "serve", "-c", str(config)], work / "serve.log")
            say(f"[demo] started `semslam serve` (pid {serve.pid}): map {db}, Zenoh {endpoint}, "
                f"log {work / 'serve.log'}")
            session = open_session(client_settings(endpoint))
            deadline = time.monotonic() + 120.0
            while stats is None and serve.poll() is None:
                if time.monotonic() > deadline:
                    say(f"[demo] the daemon did not answer {STATS_KEY} within 120 s:\n{_tail(work / 'serve.log')}")
                    return 1
                got = query_stats(session, timeout=1.0, daemon_id=daemon_id)
                stats = got[0] if got else None
                if stats is None:
                    time.sleep(0.2)
            if stats is not None:
                break
            say(f"[demo] the daemon exited with code {serve.returncode}:\n{_tail(work / 'serve.log')}")
            session.close()
            session = None
            children.stop(serve)
            if attempt == 2:
                return 1
            say("[demo] retrying with other ports")
        places_before = int(stats.get("places", 0))

        # 3. the robot
        t_start = time.monotonic()
        replay = children.start("replay", [*cli, "replay", str(work / "tour" / "sequence.txt"), "--robot",
                                           DEMO_ROBOT, "--fps", str(args.fps), "--connect", endpoint,
                                           "--no-progress", "--format", "jpeg"], work / "replay.log")
        say(f"[demo] replaying the tour over Zenoh as robot '{DEMO_ROBOT}' at "
            f"{'full speed' if args.fps <= 0 else f'{args.fps:g} frames/s'} (pid {replay.pid})")

        # 4. wait until the daemon has processed what the robot sent
        sent = None
        last_note = 0.0
        deadline = time.monotonic() + args.timeout
        while True:
            if serve.poll() is not None:
                say(f"[demo] the daemon exited with code {serve.returncode}:\n{_tail(work / 'serve.log')}")
                return 1
            if sent is None and replay.poll() is not None:
                if replay.returncode != 0:
                    say(f"[demo] replay failed (code {replay.returncode}):\n{_tail(work / 'replay.log')}")
                    return 1
                text = (work / "replay.log").read_text(errors="replace")
                found = [int(w) for line in text.splitlines() if line.startswith("published ")
                         for w in line.split()[1:2] if w.isdigit()]
                sent = found[-1] if found else args.frames
            got = query_stats(session, timeout=2.0, daemon_id=daemon_id)
            if got:
                stats = got[0]
            robot = (stats or {}).get("robots", {}).get(DEMO_ROBOT, {})
            done = int(robot.get("processed", 0)) + int(robot.get("dropped", 0)) + int(robot.get("rejected", 0))
            now = time.monotonic()
            if sent is not None and done >= sent and not (stats or {}).get("queued"):
                break
            if now - last_note > 10.0:
                last_note = now
                say(f"[demo] processed {robot.get('processed', 0)}/{sent or args.frames} frames, "
                    f"{stats.get('places', 0)} places, {stats.get('revisits', 0)} revisits")
            if now > deadline:
                say(f"[demo] timed out after {args.timeout:.0f} s with {done}/{sent or args.frames} frames done")
                return 1
            time.sleep(0.5)
        elapsed = time.monotonic() - t_start

        # 5. the summary
        processed = int(robot.get("processed", 0))
        lat = stats.get("latency_ms", {}).get("processing", {})
        info = _map_info(session)
        say("")
        say("semslam demo: map summary")
        say(f"  frames        {processed} processed of {sent} sent ({robot.get('dropped', 0)} dropped, "
            f"{robot.get('rejected', 0)} rejected) in {elapsed:.1f} s: {processed / max(elapsed, 1e-9):.1f} frames/s"
            + (f" end to end, processing p50 {lat['p50']:.0f} ms/frame" if lat.get("p50") is not None else ""))
        say(f"  places        {int(stats.get('places', 0)) - places_before} new "
            f"({stats.get('places', 0)} in the map)")
        say(f"  revisits      {stats.get('revisits', 0)} frames recognised as revisits")
        if info:
            counts = {k: info[k] for k in ("places", "frames", "edges", "robots") if k in info}
            if counts:
                say("  map info      " + ", ".join(f"{k} {v}" for k, v in counts.items()))
        say(f"  ground truth  {len(truth['areas'])} areas, {len(truth['area_changes'])} area changes, "
            f"{truth['frames_with_revisit']} frames with a true revisit (see {work / 'tour'})")
        if args.keep_serving:
            say(f"  web viewer    http://127.0.0.1:{hport}/   (HTTP API http://127.0.0.1:{hport}/docs)")
        else:  # the daemon stops with the demo: a URL here would lead nowhere
            say(f"  web viewer    down: the daemon stops with the demo (--keep-serving keeps it up; or "
                f"semslam serve -c {work / 'semslam.toml'})")
        say(f"  map database  {db}")
        if args.keep_serving:
            say(f"[demo] serving: open the viewer; Zenoh on {endpoint}; Ctrl-C to stop")
            sys.stdout.flush()
            session.close()
            session = None
            serving = True
            while serve.poll() is None:
                time.sleep(0.5)
            say(f"[demo] the daemon exited with code {serve.returncode}")
            return 0 if serve.returncode == 0 else 1
        return 0
    except KeyboardInterrupt:
        say("\n[demo] stopping the daemon" if serving else "\n[demo] interrupted: stopping")
        return 0 if serving else 130
    finally:
        if session is not None:
            with contextlib.suppress(Exception):
                session.close()
        children.stop_all()
        signal.signal(signal.SIGTERM, previous)
