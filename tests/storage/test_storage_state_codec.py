"""The ART state codec: any JSON-like state with arrays comes back exactly, and re-saving only rewrites changes."""

from __future__ import annotations

import json

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from storage.state_codec import join_state, split_state

floats = st.floats(allow_nan=False, allow_infinity=False, width=64)
arrays = hnp.arrays(st.sampled_from([np.float64, np.int64, np.float32, np.bool_]),
                    hnp.array_shapes(min_dims=1, max_dims=3, min_side=0, max_side=40))
leaves = st.one_of(st.none(), st.booleans(), st.integers(-2**53, 2**53), floats, st.text(max_size=8),
                   st.lists(floats, min_size=0, max_size=60), st.lists(st.integers(-1000, 1000), max_size=60),
                   st.lists(st.lists(floats, min_size=12, max_size=12), max_size=30))
nested = st.dictionaries(st.text(min_size=1, max_size=4), leaves, max_size=3)
states = st.dictionaries(st.text(min_size=1, max_size=6), st.one_of(leaves, arrays, nested), max_size=6)


def _roundtrip(state):
    skeleton, arrs = split_state(state)
    skeleton = json.loads(json.dumps(skeleton))  # what the database keeps
    return join_state(skeleton, {name: a.blocks for name, a in arrs.items()})


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape and \
            a.tobytes() == b.tobytes()
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return isinstance(b, list) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float):
        return type(b) is float and (a == b) and np.signbit(a) == np.signbit(b)
    return type(a) is type(b) and a == b


@settings(max_examples=150, deadline=None)
@given(states)
def test_any_state_round_trips_exactly(state):
    assert _same(state, _roundtrip(state))


def test_only_changed_blocks_differ():
    w = np.random.default_rng(0).random((1000, 12))
    _, a = split_state({"weights": w})
    w2 = w.copy()
    w2[500, 3] = 0.5
    _, b = split_state({"weights": w2})
    blocks_a, blocks_b = a["/weights"].blocks, b["/weights"].blocks
    assert len(blocks_a) == len(blocks_b) > 10
    assert sum(x != y for x, y in zip(blocks_a, blocks_b, strict=True)) == 1
