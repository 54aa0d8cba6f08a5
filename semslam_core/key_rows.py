"""Row <-> key of the revisit detector's index rows (the keys are the caller's stored frame ids), in C arrays
instead of a Python list of ints and a dict (~130 bytes per keyframe as objects; issue 16, memory): 8 bytes per
row for row -> key, and key -> row by bisection over the keys that arrived in ascending order (16 bytes per row:
the map's frame ids grow, so that is nearly every row); a key that arrives below an earlier one (another daemon's
keyframe caught up late, a restore after it) gets a dict entry instead."""

from __future__ import annotations

import bisect
from array import array
from collections.abc import Iterator


class KeyRows:
    def __init__(self) -> None:
        self._keys = array("q")  # row -> key
        self._asc_keys = array("q")  # the keys that arrived above every earlier one, ascending ...
        self._asc_rows = array("q")  # ... and their rows
        self._other: dict[int, int] = {}  # key -> row of the others (the last row given a repeated key)

    def __len__(self) -> int:
        return len(self._keys)

    def __getitem__(self, row: int) -> int:
        return self._keys[row]

    def __iter__(self) -> Iterator[int]:
        return iter(self._keys)

    def __contains__(self, key: int) -> bool:
        return self.row_of(key) is not None

    def append(self, key: int) -> int:
        """The next row for ``key``; returns it."""
        key, row = int(key), len(self._keys)
        self._keys.append(key)
        if not self._asc_keys or key > self._asc_keys[-1]:
            self._asc_keys.append(key)
            self._asc_rows.append(row)
        else:
            self._other[key] = row
        return row

    def row_of(self, key: int) -> int | None:
        key = int(key)
        row = self._other.get(key)
        if row is not None:
            return row
        i = bisect.bisect_left(self._asc_keys, key)
        return self._asc_rows[i] if i < len(self._asc_keys) and self._asc_keys[i] == key else None
