"""Concurrency: a writer process beside reader threads; two writer processes on one PostgreSQL database."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from storage import PlaceGraph, open_map_store

from .conftest import _fresh_schema_url

REPO = Path(__file__).resolve().parents[2]
SECONDS = float(os.environ.get("SEMSLAM_STORAGE_CONCURRENCY_S", "10"))


def _writer(url: str, robot: str, seconds: float, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "storage.loadgen", url, "--robot", robot, "--seconds",
                             str(seconds), *extra], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _result(proc: subprocess.Popen) -> dict:
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err.decode()[-3000:]
    return json.loads(out)


@pytest.mark.slow
def test_one_writer_process_two_reader_threads(db_url, tmp_path):
    store = open_map_store(db_url)  # creates the map before the writer starts
    ready = tmp_path / "ready"
    proc = _writer(db_url, "r1", SECONDS, "--ready-file", str(ready), "--keep-last", "3")
    errors: list[BaseException] = []
    reads = [0, 0]

    def reader(k: int) -> None:
        graph = PlaceGraph(store)
        while proc.poll() is None:
            try:
                graph.refresh()
                places = store.list_places(newest_first=True, limit=10)
                for p in places[:3]:
                    store.get_place(p.id)
                    for f in store.frames_of_place(p.id, limit=2, vectors=True):
                        store.get_thumbnail(f.id)
                if k == 1:
                    store.stats()
                    store.load_art_state("r1")
                    sum(1 for _ in store.iter_retrieval_vectors("desc128", batch=500))
                reads[k] += 1
            except BaseException as exc:  # anything reaching the caller is a failure
                errors.append(exc)
                return

    t_end = time.monotonic() + 60
    while not ready.exists() and proc.poll() is None and time.monotonic() < t_end:
        time.sleep(0.01)
    threads = [threading.Thread(target=reader, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    result = _result(proc)
    for t in threads:
        t.join(timeout=30)
    assert not errors, f"reader errors: {errors[:3]!r}"
    assert min(reads) > 5, reads
    # the readers' view caught up with everything the writer committed
    graph = PlaceGraph(store)
    assert sorted(graph.to_networkx().nodes) == result["places"]
    assert {e.id for e in store.list_edges()} == set(result["edges"])
    store.close()


@pytest.mark.slow
@pytest.mark.postgres
def test_two_writer_processes_on_postgresql(pg_server):
    url = _fresh_schema_url(pg_server)  # both processes race to create the map in it
    procs = [_writer(url, robot, SECONDS, "--cross-robot", "--seed", str(i)) for i, robot in enumerate(["r1", "r2"])]
    results = [_result(p) for p in procs]
    store = open_map_store(url, create=False)
    try:
        ids = [set(r["places"]) for r in results]
        assert all(len(r["places"]) == len(ids[k]) > 10 for k, r in enumerate(results))
        assert not ids[0] & ids[1], "two writers got the same place id"
        places = store.list_places()
        assert {p.id for p in places} == ids[0] | ids[1]
        for k, robot in enumerate(["r1", "r2"]):
            assert {p.id for p in store.list_places(robot=robot)} >= ids[k]
        edge_ids = [e for r in results for e in r["edges"]]
        assert len(edge_ids) == len(set(edge_ids))
        assert {e.id for e in store.list_edges()} == set(edge_ids)
        # each writer saw the other's places after a refresh and linked one of them
        assert all(r["seen_other"] > 0 for r in results)
        cross = [e for e in store.list_edges(kind="revisit")
                 if (e.src in ids[0]) != (e.dst in ids[0])]
        assert {e.robot_id for e in cross} == {"r1", "r2"}
        g = PlaceGraph(store)
        assert len(g) == len(places) and g.number_of_edges == len(edge_ids)
        assert g.shortest_path(results[0]["places"][0], results[1]["places"][0]) is not None
    finally:
        store.close()
