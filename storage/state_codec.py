"""Split a JSON-like state dict (``FuzzyART.to_state()``) into a small JSON skeleton and row blocks of its arrays.

The Fuzzy ART network (short-term memory, thesis 4.1.4) grows to thousands of categories; a frame changes only a
few of them. Storing each array in blocks of rows lets a per-frame save rewrite only the blocks that changed,
and storing the raw float64 bytes makes the round trip exact (bit for bit).

What counts as an array: a ``numpy.ndarray`` of bool / int / uint / float with at least one dimension (restored
as an ndarray of the same dtype and shape), or a non-empty rectangular list of at least ``MIN_LIST_ARRAY``
numbers that numpy turns into int64 / float64 / bool (restored with ``tolist()``: lists of floats come back as
lists of the same floats, lists of ints as ints; a list mixing ints and floats comes back as floats, one mixing
bools and ints as ints).
Everything else stays in the JSON skeleton.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

MARK = "__semslam_array__"
MIN_LIST_ARRAY = 8
BLOCK_BYTES = 2048


@dataclass
class ArrayBlocks:
    dtype: str
    shape: tuple[int, ...]
    block_rows: int
    as_list: bool
    blocks: list[bytes]

    def ref(self, name: str) -> dict[str, Any]:
        return {MARK: name, "dtype": self.dtype, "shape": list(self.shape), "block_rows": self.block_rows,
                "as": "list" if self.as_list else "ndarray"}


def _as_array(value: Any) -> tuple[np.ndarray, bool] | None:
    if isinstance(value, np.ndarray):
        if value.ndim >= 1 and value.dtype.kind in "biuf":
            return value, False
        return None
    if isinstance(value, list) and len(value) >= MIN_LIST_ARRAY:
        try:
            arr = np.asarray(value)
        except (ValueError, TypeError):
            return None
        if arr.dtype in (np.float64, np.int64, np.bool_) and arr.ndim >= 1:
            return arr, True
    return None


def to_blocks(arr: np.ndarray, as_list: bool) -> ArrayBlocks:
    arr = np.ascontiguousarray(arr)
    row_bytes = max(1, arr.itemsize * (int(np.prod(arr.shape[1:])) if arr.ndim > 1 else 1))
    block_rows = max(1, BLOCK_BYTES // row_bytes)
    n = arr.shape[0]
    blocks = [arr[i : i + block_rows].tobytes() for i in range(0, n, block_rows)]
    return ArrayBlocks(arr.dtype.str, tuple(arr.shape), block_rows, as_list, blocks)


def split_state(state: dict[str, Any]) -> tuple[dict[str, Any], dict[str, ArrayBlocks]]:
    """Return (skeleton, arrays by path name). The skeleton is JSON-serialisable with array references."""
    arrays: dict[str, ArrayBlocks] = {}

    def walk(obj: Any, path: str) -> Any:
        found = _as_array(obj)
        if found is not None:
            arr, as_list = found
            arrays[path] = to_blocks(arr, as_list)
            return arrays[path].ref(path)
        if isinstance(obj, dict):
            out = {}
            for k, v in obj.items():
                if not isinstance(k, str):
                    raise TypeError(f"state keys must be strings, got {k!r} at {path or '/'}")
                out[k] = walk(v, f"{path}/{k}")
            return out
        if isinstance(obj, (list, tuple)):
            return [walk(v, f"{path}/{i}") for i, v in enumerate(obj)]
        if isinstance(obj, np.generic):
            return obj.item()
        if obj is None or isinstance(obj, (str, int, float, bool)):
            return obj
        raise TypeError(f"state value at {path or '/'} is not JSON-serialisable: {type(obj).__name__}")

    if not isinstance(state, dict):
        raise TypeError(f"state must be a dict, got {type(state).__name__}")
    return walk(state, ""), arrays


class StateFormatError(ValueError):
    """A stored state does not match its own description (skeleton): an array's blocks are missing, extra or of
    the wrong size, or the reference itself is malformed. The message names the array and what was expected."""


def _join_array(ref: dict[str, Any], blocks: list[bytes]) -> np.ndarray:
    name = ref.get(MARK)
    try:
        dtype = np.dtype(ref["dtype"])
        shape = tuple(int(n) for n in ref["shape"])
        block_rows = int(ref.get("block_rows") or 0)
    except (KeyError, TypeError, ValueError) as exc:
        raise StateFormatError(f"array {name!r}: malformed reference {ref!r} ({exc})") from None
    if any(n < 0 for n in shape) or not shape:
        raise StateFormatError(f"array {name!r}: bad shape {list(shape)}")
    row_bytes = dtype.itemsize * (int(np.prod(shape[1:])) if len(shape) > 1 else 1)
    want = row_bytes * shape[0]
    data = b"".join(blocks)
    if len(data) != want:
        raise StateFormatError(
            f"array {name!r}: the skeleton says {dtype.str} {list(shape)} ({want} bytes), the stored row blocks "
            f"hold {len(data)} bytes in {len(blocks)} block(s): the rows and the skeleton were written by "
            "different saves")
    if block_rows > 0 and shape[0] and len(blocks) != -(-shape[0] // block_rows):
        raise StateFormatError(f"array {name!r}: {len(blocks)} stored block(s), {list(shape)} in blocks of "
                               f"{block_rows} rows needs {-(-shape[0] // block_rows)}")
    return np.frombuffer(data, dtype=dtype).reshape(shape).copy()


def join_state(skeleton: dict[str, Any], blocks: dict[str, list[bytes]]) -> dict[str, Any]:
    """Inverse of ``split_state``: ``blocks[name]`` are the stored blocks in row order. ``StateFormatError``
    (naming the array) when an array's blocks do not add up to the shape its reference records."""

    def walk(obj: Any) -> Any:
        if isinstance(obj, dict):
            if MARK in obj:
                arr = _join_array(obj, blocks.get(obj[MARK], []))
                return arr.tolist() if obj.get("as") == "list" else arr
            return {k: walk(v) for k, v in obj.items()}
        if isinstance(obj, list):
            return [walk(v) for v in obj]
        return obj

    return walk(skeleton)
