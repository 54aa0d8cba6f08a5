"""`semslam serve`'s stop watchdog: a process still alive a bounded time after the first stop signal logs every
thread's stack and exits with code 1 (a supervisor never waits on a hung stop)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_a_hung_stop_exits_with_code_1_and_thread_stacks():
    code = textwrap.dedent("""
        import logging, threading, time
        from service.cmd_serve import _exit_if_not_stopped_within
        logging.basicConfig(level=logging.INFO)
        threading.Thread(target=time.sleep, args=(60,), name="stuck-worker").start()  # a non-daemon thread: hangs exit
        _exit_if_not_stopped_within(0.5, logging.getLogger("semslam.daemon"))
    """)
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1, proc.stderr
    assert "still not stopped 0.5 s after the stop signal" in proc.stderr
    assert "Thread 0x" in proc.stderr  # faulthandler's all-thread dump


def test_a_prompt_stop_is_not_cut_short():
    code = textwrap.dedent("""
        import logging
        from service.cmd_serve import _exit_if_not_stopped_within
        _exit_if_not_stopped_within(30.0, logging.getLogger("semslam.daemon"))
        print("finished")
    """)
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip() == "finished", proc.stderr
