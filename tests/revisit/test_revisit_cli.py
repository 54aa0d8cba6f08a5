"""run-sequence / evaluate end to end on generated frames, the metrics on a hand-worked example, and the
corridor figures on the real dataset (skips without ../shared)."""

from __future__ import annotations

import json
import re
import time

import cv2
import numpy as np
import pytest

from api.query import MapQueries
from service.cli import main
from service.evaluation import revisit_metrics
from storage import open_map_store

from .synth import two_traversals


def test_metrics_hand_worked_example():
    # frames 0..5; truth: 3 -> {0}, 4 -> {1}, 5 -> {2}
    truth = {3: {0}, 4: {1}, 5: {2}}
    frames = np.arange(6)
    best = np.array([-1, -1, 0, 0, 1, 0])  # frame 2 claims a revisit without truth; 5 is wrong
    score = np.array([-np.inf, -np.inf, 0.5, 0.9, 0.8, 0.7])
    m = revisit_metrics(frames, best, score, truth)
    assert m.recall_at_1 == pytest.approx(2 / 3)
    assert m.recall_at_100p == pytest.approx(2 / 3)  # 0.9, 0.8 correct, then 0.7 wrong
    # AP: recall steps at the two true positives with precision 1 each
    assert m.auc_pr == pytest.approx(2 / 3)
    tied = revisit_metrics(frames, best, np.array([-np.inf, -np.inf, 0.9, 0.9, 0.8, 0.7]), truth)
    assert tied.recall_at_100p == 0.0  # a false positive tied with the best true one


def test_run_sequence_and_evaluate(tmp_path, capsys):
    frames, truth = two_traversals(20)
    src = tmp_path / "frames"
    src.mkdir()
    for i, f in enumerate(frames):
        cv2.imwrite(str(src / f"{i:04d}.png"), f)
    (tmp_path / "revisits.csv").write_text("frame,match\n" + "".join(
        f"{f},{m}\n" for f, ms in sorted(truth.items()) for m in sorted(ms)))
    cfg = tmp_path / "c.toml"
    cfg.write_text("[storage]\nframe_sample_every = 1\n[core]\nplace_threshold = 6.5\n")
    out = tmp_path / "r.jsonl"
    t0 = time.perf_counter()
    assert main(["run-sequence", str(src), "--out", str(out), "--config", str(cfg),
                 "--db", str(tmp_path / "m.db"), "--no-progress"]) == 0
    wall_ms = (time.perf_counter() - t0) * 1e3
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    assert [x["frame"] for x in lines] == list(range(40))
    assert set(lines[0]) == {"frame", "source", "place_id", "new_place", "similarity", "revisit", "candidates", "pose",
                             "ms"}
    # each frame's time in the mapper: positive, and together no more than the whole run took
    assert all(isinstance(x["ms"], float) and x["ms"] > 0 for x in lines)
    assert sum(x["ms"] for x in lines) <= wall_ms
    summary = re.search(r"(\d+) ART categories \(\[core\] profile service\)", capsys.readouterr().err)
    assert summary, "run-sequence's summary line names the ART categories"
    store = open_map_store(f"sqlite:///{tmp_path / 'm.db'}", read_only=True)
    try:  # the same figure as map/info reports it
        info = MapQueries(store).info()
        assert (info.art_categories, info.core_profile) == (int(summary.group(1)), "service")
        assert info.art_categories > 0
    finally:
        store.close()
    assert lines[0]["new_place"] and lines[0]["source"] == "0000.png"
    hits = [x for x in lines[20:] if x["revisit"]]
    assert len(hits) >= 10 and all(x["revisit"]["frame"] in truth[x["frame"]] for x in hits)
    assert all(set(c) == {"frame", "place_id", "score"} for x in lines for c in x["candidates"])
    pr, sim = tmp_path / "pr.png", tmp_path / "sim.png"
    assert main(["evaluate", str(out), "--truth", str(tmp_path / "revisits.csv"), "--pr-plot", str(pr),
                 "--similarity-plot", str(sim)]) == 0
    assert pr.stat().st_size > 1000 and sim.stat().st_size > 1000
    assert main(["run-sequence", str(tmp_path / "missing"), "--out", str(out)]) == 2


@pytest.mark.dataset
def test_corridor_figures(datasets_dir, tmp_path, capsys):
    """The corridor through run-sequence + evaluate with the benchmark configuration (measured R@1 0.75, R@100%P
    0.31, AUC-PR 0.65; the bounds leave room for RANSAC run-to-run noise)."""
    from pathlib import Path

    cfg = Path(__file__).resolve().parents[2] / "benchmarks" / "revisit.toml"
    out = tmp_path / "corridor.jsonl"
    assert main(["run-sequence", str(datasets_dir / "corridor"), "--out", str(out), "--config", str(cfg),
                 "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(out), "--truth", str(datasets_dir / "corridor" / "revisits.csv"), "--json"]) == 0
    m = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert m["recall@1"] >= 0.70
    assert m["recall@100%P"] >= 0.20
    assert m["AUC-PR"] >= 0.55
