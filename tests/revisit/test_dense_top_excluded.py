"""A dense channel's top rows with excluded rows (the robot's recent window, removed keyframes): the exact scan
and the HNSW graph's filtered search return k allowed rows however many are excluded."""

from __future__ import annotations

import numpy as np

from semslam_core.dense_channel import DenseChannel


def test_top_skips_excluded_rows_exactly_and_in_the_graph():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(1500, 16)).astype(np.float32)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    exact, graph = DenseChannel(16, exact_limit=10_000), DenseChannel(16, exact_limit=100)
    for ch in (exact, graph):
        ch.bulk_add(list(x))
    assert exact.exact and not graph.exact
    for _ in range(10):
        q = x[int(rng.integers(0, 1500))] + 0.05 * rng.normal(size=16).astype(np.float32)
        order = np.argsort(-(x @ q))
        # the 20 best rows and 900 more excluded: more than the old "room for excluded rows" (512)
        ex = np.union1d(order[:20], rng.choice(1500, 900, replace=False))
        allowed = np.setdiff1d(np.arange(1500), ex)
        want = allowed[np.argsort(-(x[allowed] @ q))][:10]
        top, _ = exact.top(q, 10, ex)
        assert top.tolist() == want.tolist()
        top_g, _ = graph.top(q, 10, ex)
        assert len(top_g) == 10 and not np.isin(top_g, ex).any()
        assert len(set(top_g.tolist()) & set(want.tolist())) >= 8


def test_the_graph_holds_only_rows_with_a_vector():
    """Rows without a vector (a flat frame, a keyframe restored without hog) take no graph node: a map of them
    does not fill the graph with zero vectors, and the rows returned are the channel's rows."""
    rng = np.random.default_rng(6)
    x = rng.normal(size=(400, 8)).astype(np.float32)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    ch = DenseChannel(8, exact_limit=50)
    ch.bulk_add([v if i % 3 == 0 else None for i, v in enumerate(x[:200])])
    for i in range(200, 400):
        ch.add(x[i] if i % 3 == 0 else None)
    assert ch._hnsw.ntotal == len(range(0, 400, 3))
    q = x[99]
    top, _ = ch.top(q, 10)
    assert top[0] == 99 and (top % 3 == 0).all()
    top_ex, _ = ch.top(q, 10, np.array([1, 2, 99, 102]))  # invalid rows among the excluded ones
    assert 99 not in top_ex.tolist() and len(top_ex) == 10 and (top_ex % 3 == 0).all()


def test_a_float16_graph_finds_the_rows_a_float32_graph_finds():
    rng = np.random.default_rng(8)
    centres = rng.normal(size=(30, 32)).astype(np.float32)
    x = centres[rng.integers(0, 30, 3000)] + 0.3 * rng.normal(size=(3000, 32)).astype(np.float32)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    graphs = {g: DenseChannel(32, exact_limit=100, graph_storage=g) for g in ("float32", "fp16")}
    for ch in graphs.values():
        ch.bulk_add(list(x))
    same = 0
    for i in rng.integers(0, 3000, 20).tolist():
        q = x[i] + 0.05 * rng.normal(size=32).astype(np.float32)
        want = set(np.argsort(-(x @ q))[:10].tolist())
        got = {g: set(ch.top(q, 10)[0].tolist()) for g, ch in graphs.items()}
        assert len(got["fp16"] & want) >= 8 and len(got["float32"] & want) >= 8
        same += len(got["fp16"] & got["float32"])
    assert same >= 0.9 * 200


def test_unknown_graph_storage_is_refused():
    import pytest

    with pytest.raises(ValueError, match="graph storage"):
        DenseChannel(8, graph_storage="int4")
