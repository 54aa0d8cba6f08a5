"""`semslam serve` freezes what its start made (gc.freeze): the collector's full passes no longer walk the imported
modules and the restored map, so they stop pausing frames and lookups for ~0.1 s (docs/daemon.md)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_the_start_heap_is_frozen_and_a_full_collection_no_longer_walks_it():
    code = textwrap.dedent("""
        import gc, logging
        import service.mapper, storage  # what a daemon imports
        kept = [[i] for i in range(50_000)]  # long-lived containers made at start (e.g. a restored index)
        before = len(gc.get_objects())
        from service.cmd_serve import freeze_startup_heap
        freeze_startup_heap(logging.getLogger("semslam.daemon"))
        after = len(gc.get_objects())
        print(before, gc.get_freeze_count(), after, len(kept))
    """)
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    before, frozen, after, _ = (int(x) for x in proc.stdout.split())
    assert before > 100_000 and frozen >= before - 1000  # the modules' objects and the 50k lists
    assert after < 1000  # what the collector still walks
