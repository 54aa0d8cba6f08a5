"""Crash safety: a writer SIGKILLed at random moments never leaves a damaged map or a half-written place."""

from __future__ import annotations

import multiprocessing
import os
import random
import signal
import sqlite3
import time
from pathlib import Path

import cv2  # noqa: F401  (imported before forking, so the writers start quickly)
import networkx as nx
import pytest

import semslam_core.semantic_descriptor  # noqa: F401
from storage import open_map_store
from storage.loadgen import MAX_CATEGORIES

KILLS = 20


def _writer_main(url: str, ready: str, seed: int) -> None:
    from storage import loadgen

    loadgen.run(url, "r1", 120.0, keep_last=2, ready_file=ready, seed=seed)


def _start_writer(url: str, ready: Path, seed: int):
    """A writer process forked from this one (imports already done, so 20 restarts stay quick)."""
    proc = multiprocessing.get_context("fork").Process(target=_writer_main, args=(url, str(ready), seed))
    proc.start()
    return proc


def _wait_ready(proc, ready: Path, timeout: float = 60.0) -> None:
    t_end = time.monotonic() + timeout
    while not ready.exists():
        if not proc.is_alive():
            raise AssertionError(f"writer exited early ({proc.exitcode})")
        if time.monotonic() > t_end:
            proc.kill()
            raise AssertionError("writer never committed its first frame")
        time.sleep(0.01)


def _check_map(path: Path, url: str) -> dict:
    with sqlite3.connect(path) as conn:
        assert conn.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
        assert conn.execute("PRAGMA foreign_key_check").fetchall() == []
        # every place has its reference frame, a frame of that place that started it, with its retrieval vector
        bad = conn.execute("""SELECT p.id FROM place p LEFT JOIN frame f ON f.id = p.reference_frame_id
                              LEFT JOIN frame_vector v ON v.frame_id = f.id AND v.channel = 'desc128'
                              WHERE f.id IS NULL OR f.place_id != p.id OR f.kind != 'place'
                                 OR v.frame_id IS NULL""").fetchall()
        assert bad == [], f"places without a complete reference frame: {bad[:10]}"
        frames = conn.execute("SELECT id, seq FROM frame ORDER BY id").fetchall()
    seqs = [s for _, s in frames]
    # frame order == sequence order and no number twice: each restarted writer continued the numbering
    assert seqs == sorted(set(seqs))
    store = open_map_store(url, create=False)
    try:
        places = store.list_places()
        assert places, "nothing committed"
        edges = store.list_edges(kind="traversal")
        chain = nx.Graph((e.src, e.dst) for e in edges)
        chain.add_nodes_from(p.id for p in places)
        # one unbroken trajectory: across every restart the writer continued from its last committed place
        assert chain.number_of_edges() == len(places) - 1 and nx.is_connected(chain)
        assert max(d for _, d in chain.degree) <= 2
        # the ART state committed with the places: one category per place (up to the cap)
        art = store.load_art_state("r1")
        assert len(art["weights"]) == len(art["counts"]) == min(len(places), MAX_CATEGORIES)
        robot = store.robot_state("r1")
        assert robot.last_seq == seqs[-1] and robot.last_place_id == places[-1].id
        last = store.frames_of_place(places[-1].id, vectors=True)
        assert last and all(f.descriptor["grid_shape"] == [5, 8] for f in last)
        return {"places": len(places), "frames": len(frames), "last_seq": robot.last_seq}
    finally:
        store.close()


@pytest.mark.slow
def test_sigkill_at_random_moments(tmp_path):
    path = tmp_path / "crash.db"
    url = f"sqlite:///{path}"
    rng = random.Random(20111)
    history = []
    for i in range(KILLS):
        ready = tmp_path / f"ready{i}"
        proc = _start_writer(url, ready, seed=i)
        _wait_ready(proc, ready)
        time.sleep(rng.uniform(0.0, 0.3))
        os.kill(proc.pid, signal.SIGKILL)
        proc.join(timeout=30)
        assert proc.exitcode == -signal.SIGKILL
        history.append(_check_map(path, url))
    # every restart made progress on top of what was there
    assert all(b["last_seq"] > a["last_seq"] for a, b in zip(history, history[1:], strict=False))
    assert len(open_map_store(url).list_sessions("r1")) == KILLS
