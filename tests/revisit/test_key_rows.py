import numpy as np

from semslam_core.key_rows import KeyRows


def test_key_rows_match_a_list_and_a_dict():
    """Against the list + dict they replace (the oracle): ascending keys, keys below earlier ones, repeats."""
    rng = np.random.default_rng(0)
    keys = np.concatenate([np.arange(5, 300, 3), rng.integers(0, 400, 60), np.arange(400, 500), [7, 400, 499]])
    kr, want_keys, want_row = KeyRows(), [], {}
    for k in keys.tolist():
        assert kr.append(k) == len(want_keys)
        want_row[k] = len(want_keys)
        want_keys.append(k)
    assert len(kr) == len(want_keys) and list(kr) == want_keys
    assert [kr[r] for r in range(len(kr))] == want_keys
    for k in range(-3, 520):
        assert kr.row_of(k) == want_row.get(k), k
        assert (k in kr) == (k in want_row)
    assert len(kr._other) < 70  # only the keys that came below an earlier one (and repeats)
