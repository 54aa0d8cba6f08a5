"""`semslam serve`: the long-running mapping daemon (see service/daemon.py and docs/daemon.md)."""

from __future__ import annotations

import argparse

HELP = "run the mapping daemon: robots' frames in over Zenoh, the map out over Zenoh and HTTP"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-c", "--config", help="TOML settings file (SEMSLAM_* environment variables override it)")
    parser.add_argument("--database", help="database URL (storage.database_url), e.g. sqlite:///map.db")
    parser.add_argument("--listen", action="append", metavar="ENDPOINT",
                        help="Zenoh endpoint to listen on, repeatable (zenoh.listen; default tcp/127.0.0.1:7447)")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT", help="Zenoh endpoint to connect to")
    parser.add_argument("--mode", choices=("peer", "client", "router"), help="Zenoh mode (zenoh.mode)")
    parser.add_argument("--http-port", type=int, help="HTTP API / viewer port (http.port; 0 picks a free one)")
    parser.add_argument("--no-http", action="store_true", help="no HTTP API")
    parser.add_argument("--daemon-id", help="liveliness token id (daemon.daemon_id)")


def _overrides(args: argparse.Namespace) -> dict:
    o: dict = {}
    if args.database:
        o.setdefault("storage", {})["database_url"] = args.database
    for field in ("listen", "connect", "mode"):
        if getattr(args, field):
            o.setdefault("zenoh", {})[field] = getattr(args, field)
    if args.http_port is not None:
        o.setdefault("http", {})["port"] = args.http_port
    if args.no_http:
        o.setdefault("http", {})["enabled"] = False
    if args.daemon_id:
        o.setdefault("daemon", {})["daemon_id"] = args.daemon_id
    return o


STOP_GRACE_S = 30.0  # beyond daemon.shutdown_timeout_s: a stop that takes longer than this is hung


def _exit_if_not_stopped_within(seconds: float, log) -> None:
    """A watchdog for the stop: if the process is still alive ``seconds`` after the first stop signal (a hung
    shutdown or interpreter exit), log every thread's stack and exit with code 1, so a supervisor (systemd,
    Docker, the demo) never waits on a daemon that will not stop. Stored data is safe: every write is a
    committed transaction."""
    import faulthandler
    import os
    import sys
    import threading

    def fire() -> None:
        log.error("still not stopped %.1f s after the stop signal: thread stacks follow, exiting with code 1",
                  seconds)
        faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        os._exit(1)

    timer = threading.Timer(seconds, fire)
    timer.daemon = True
    timer.start()


def freeze_startup_heap(log) -> None:
    """Move what the start made (imported modules, numba / SQLAlchemy / pydantic objects, the restored map's index)
    out of the cyclic garbage collector's view (``gc.freeze``): ~230k objects that live as long as the process.
    Unfrozen, every full collection walks them all, and that pause (105 ms at 600 keyframes on the simulated tour,
    134 ms for a full collection; docs/daemon.md "Performance") lands on whichever frame or lookup is running.
    Frozen objects are still freed by reference counting; only reference cycles among them would stay."""
    import gc

    gc.collect()
    gc.freeze()
    log.debug("gc: %d objects frozen at start", gc.get_freeze_count())


def run(args: argparse.Namespace) -> int:
    import logging
    import signal
    import sys

    from service.config import load_settings
    from service.daemon import Daemon

    log = logging.getLogger("semslam.daemon")
    logging.getLogger("faiss.loader").setLevel(logging.WARNING)  # its CPU-feature probing is not news at info
    try:
        settings = load_settings(args.config, **_overrides(args))
    except ValueError as exc:
        print(f"semslam serve: {exc}", file=sys.stderr)
        return 2
    daemon = Daemon(settings)
    stop_deadline_s = settings.daemon.shutdown_timeout_s + STOP_GRACE_S

    def on_signal(signum, _frame) -> None:
        if daemon.stopping:
            log.warning("signal %d again while stopping: still finishing the frame in hand", signum)
        else:
            _exit_if_not_stopped_within(stop_deadline_s, log)
        daemon.request_stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        daemon.start()
    except Exception as exc:
        log.error("cannot start: %s", exc, exc_info=log.isEnabledFor(logging.DEBUG))
        try:
            daemon.shutdown()
        except Exception as exc2:  # partial start: best effort
            log.debug("shutdown after failed start: %r", exc2)
        return 1
    freeze_startup_heap(log)
    return daemon.run()
