"""`semslam demo` end to end on a small simulated tour: it generates the tour, starts `semslam serve`, replays the
tour over Zenoh, waits for the daemon, prints the summary and leaves no process behind (normal exit, Ctrl-C in
--keep-serving, and the demo killed outright)."""

from __future__ import annotations

import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("service.mapper", reason="the daemon's mapper is not built yet")

REPO = Path(__file__).resolve().parents[2]


def processes_mentioning(text: str) -> list[int]:
    """Pids of live processes whose command line contains ``text`` (the test's unique work directory)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = next((ln for ln in (d / "status").read_text().splitlines() if ln.startswith("State:")), "")
        except OSError:
            continue
        if text in cmd and "zombie" not in state:
            out.append(int(d.name))
    return out


def wait_gone(text: str, timeout: float = 30.0) -> list[int]:
    deadline = time.monotonic() + timeout
    while (left := processes_mentioning(text)) and time.monotonic() < deadline:
        time.sleep(0.2)
    return left


def demo_argv(work: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "service.cli", "demo", "--work-dir", str(work), "--frames", "24",
            "--size", "160x120", "--fps", "0", *extra]


class Lines:
    """Reads a child's stdout on a thread so the test can wait for a line with a timeout."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.q: queue.Queue = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._pump, args=(proc.stdout,), daemon=True).start()

    def _pump(self, stream) -> None:
        for line in stream:
            self.q.put(line)
        self.q.put(None)

    def wait_for(self, needle: str, timeout: float) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.q.get(timeout=0.5)
            except queue.Empty:
                continue
            if line is None:
                break
            self.seen.append(line)
            if needle in line:
                return line
        raise AssertionError(f"{needle!r} not printed; output so far:\n{''.join(self.seen)}")


@pytest.mark.slow
def test_demo_runs_end_to_end_and_leaves_nothing(tmp_path):
    work = tmp_path / "demo-run"
    out = subprocess.run(demo_argv(work), capture_output=True, text=True, timeout=600, cwd=REPO)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "map summary" in out.stdout
    assert "24 processed of 24 sent" in out.stdout
    assert "web viewer    down: the daemon stops with the demo" in out.stdout  # no URL to a stopped daemon
    assert "http://127.0.0.1:" not in out.stdout
    assert "ground truth  7 areas" in out.stdout
    assert (work / "tour" / "revisits.csv").is_file() and (work / "semslam.db").is_file()
    assert "stopped" in (work / "serve.log").read_text()  # the daemon shut down cleanly
    assert wait_gone(str(work), 10.0) == []
    # a second run reuses the tour and starts a new map
    again = subprocess.run(demo_argv(work), capture_output=True, text=True, timeout=600, cwd=REPO)
    assert again.returncode == 0 and "reusing the simulated tour" in again.stdout
    m = re.search(r"places\s+(\d+) new \((\d+) in the map\)", again.stdout)
    assert m and m.group(1) == m.group(2) and int(m.group(1)) >= 1  # a new map: every place is new
    assert wait_gone(str(work), 10.0) == []


@pytest.mark.slow
def test_keep_serving_serves_the_viewer_until_ctrl_c(tmp_path):
    import httpx

    work = tmp_path / "demo-run"
    proc = subprocess.Popen(demo_argv(work, "--keep-serving"), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, cwd=REPO)
    try:
        lines = Lines(proc)
        url = lines.wait_for("web viewer", 600).split()[2]
        lines.wait_for("[demo] serving", 30)
        assert httpx.get(url, timeout=10).status_code == 200
        assert processes_mentioning(str(work))  # the daemon is up
        proc.send_signal(signal.SIGINT)
        assert proc.wait(60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert wait_gone(str(work), 10.0) == []


@pytest.mark.slow
def test_children_die_with_a_killed_demo(tmp_path):
    work = tmp_path / "demo-run"
    proc = subprocess.Popen(demo_argv(work, "--keep-serving"), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, cwd=REPO)
    try:
        Lines(proc).wait_for("[demo] serving", 600)
        proc.kill()  # no cleanup code runs in the demo
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    t0 = time.monotonic()
    left = wait_gone(str(work), 60.0)
    print(f"children gone {time.monotonic() - t0:.1f} s after the demo was killed")
    assert left == [], _survivors(left, work)


def _survivors(pids: list[int], work: Path) -> str:
    """What is still running (command lines) and the end of the demo's child logs: why it did not stop."""
    out = []
    for pid in pids:
        try:
            out.append(f"{pid}: " + Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode())
        except OSError:
            out.append(f"{pid}: (gone)")
    for name in ("serve.log", "replay.log"):
        log = work / name
        if log.exists():
            out.append(f"--- {name}:\n" + "\n".join(log.read_text(errors="replace").splitlines()[-30:]))
    return "\n".join(out)


@pytest.mark.slow
def test_ctrl_c_while_the_tour_replays_stops_everything(tmp_path):
    work = tmp_path / "demo-run"
    proc = subprocess.Popen(demo_argv(work, "--fps", "2"), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, cwd=REPO)  # the later --fps wins: a slow replay, so Ctrl-C lands mid-way
    try:
        lines = Lines(proc)
        lines.wait_for("replaying the tour", 600)
        time.sleep(1.0)
        assert len(processes_mentioning(str(work))) >= 2  # serve and replay
        proc.send_signal(signal.SIGINT)
        assert proc.wait(60) == 130
        lines.wait_for("interrupted", 5)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert wait_gone(str(work), 10.0) == []


@pytest.mark.slow
def test_demo_retries_when_its_port_was_taken(tmp_path, monkeypatch, capsys):
    """Free ports are picked before the daemon binds them; if another process takes one in between, the daemon
    fails to start and the demo retries with new ports."""
    import argparse
    import socket

    from service import cmd_demo

    busy = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    taken = busy.getsockname()[1]
    first = iter([taken, taken])  # the first attempt gets the busy port for Zenoh and HTTP
    real = cmd_demo._free_port
    monkeypatch.setattr(cmd_demo, "_free_port", lambda: next(first, None) or real())
    parser = argparse.ArgumentParser()
    cmd_demo.add_arguments(parser)
    work = tmp_path / "demo-run"
    try:
        rc = cmd_demo.run(parser.parse_args(["--work-dir", str(work), "--frames", "24", "--size", "160x120",
                                             "--fps", "0"]))
    finally:
        busy.close()
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "retrying with other ports" in out and "24 processed of 24 sent" in out
    assert wait_gone(str(work), 10.0) == []
