"""`semslam serve` in a subprocess on 127.0.0.1 for the end-to-end tests."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from tests.conftest import REPO, free_port

STATS_KEY = "semslam/v1/stats"


class DaemonProcess:
    """Starts ``python -m service.cli serve`` with a generated TOML file; ``stop()`` sends SIGTERM."""

    def __init__(self, workdir: Path, db_url: str, *, port: int | None = None, toml: str = "",
                 daemon_id: str = "e2e", storage: str = "") -> None:
        self.workdir = Path(workdir)
        self.port = port or free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.config = self.workdir / f"semslam-{self.port}.toml"
        self.config.write_text(
            f'[storage]\ndatabase_url = "{db_url}"\n{storage}\n'
            f'[zenoh]\nlisten = ["{self.endpoint}"]\n\n'
            f'[http]\nenabled = false\n\n'
            f'[daemon]\ndaemon_id = "{daemon_id}"\nstats_log_interval_s = 2.0\n\n' + toml
        )
        self.log_path = self.workdir / f"daemon-{self.port}.log"
        self.proc: subprocess.Popen | None = None

    def start(self) -> DaemonProcess:
        env = {k: v for k, v in os.environ.items() if not k.startswith("SEMSLAM_")}
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))
        self._log = open(self.log_path, "ab")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen([sys.executable, "-m", "service.cli", "-v", "serve", "-c", str(self.config)],
                                     cwd=self.workdir, env=env, stdout=self._log, stderr=subprocess.STDOUT)
        return self

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def wait_ready(self, session, timeout: float = 60.0) -> dict:
        """Poll the stats queryable until the daemon answers (start-up includes importing OpenCV, faiss...)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"daemon exited with {self.proc.returncode}:\n{self.log()[-3000:]}")
            snap = self.stats(session, timeout=1.0)
            if snap is not None:
                return snap
            time.sleep(0.1)
        raise AssertionError(f"daemon not ready after {timeout} s:\n{self.log()[-3000:]}")

    def stats(self, session, timeout: float = 2.0) -> dict | None:
        for r in session.get(STATS_KEY, timeout=timeout):
            if r.ok:
                return json.loads(r.ok.payload.to_bytes())
        return None

    def wait_processed(self, session, n: int, timeout: float = 60.0, settle: bool = True) -> dict:
        """Until ``n`` frames are received and none is queued (received = processed + rejected + dropped)."""
        deadline = time.monotonic() + timeout
        snap = None
        while time.monotonic() < deadline:
            snap = self.stats(session)
            if snap and snap["received"] >= n and snap["queued"] == 0:
                assert snap["processed"] + snap["rejected_total"] + snap["dropped_total"] == snap["received"], snap
                return snap
            time.sleep(0.1)
        raise AssertionError(f"not all {n} frames handled in {timeout} s: {snap}\n{self.log()[-3000:]}")

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 15.0) -> tuple[int, float]:
        """Send ``sig``, wait; returns (exit code, seconds to exit)."""
        t0 = time.monotonic()
        self.proc.send_signal(sig)
        try:
            code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
            raise AssertionError(f"daemon did not exit {timeout} s after signal {sig}:\n{self.log()[-3000:]}") from None
        finally:
            self._log.close()
        return code, time.monotonic() - t0

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
