"""Patch memory (thesis 3.1.2, 5.1-5.2): per category its best-fit <patch signature, patch> pair (long-term memory).

What is kept, exactly:

* **Running means.** Every patch learned into a category (used or not) adds to the category's running mean
  signature (sums and member counts).
* **Candidates** (in process, ``candidates = k`` per category, every category): the ``k`` members closest
  (Euclidean, in signature space) to the category's *current* mean. Each time a frame has members of the
  category, the kept candidates are re-measured against the moved mean together with the frame's new members,
  and the ``k`` closest stay. A member dropped once never comes back, so with ``k = 1`` the best-fit is the
  closest member among those that were the closest at the time they arrived; a larger ``k`` reconsiders more of
  the past as the mean drifts. Thesis 5.1 shows "a maximum of 20 patches for each category, ranging from patches
  that have the least distance to their category's mean patch signature": the thesis profile keeps 20.
* **Records** (long-term memory, what the map stores): thesis 3.1.2 copies a pair into long-term memory only
  "whenever a semantic description uses that pairing". When a frame's description uses a category (pass ``used`` =
  the categories of its clusters of size >= 2), its record becomes its best candidate then (which may be a
  member of an earlier frame). A category never used has no record.
* ``reconstruct`` pastes the records by a category grid, i.e. the frame "as the model sees it" (thesis 5.2), from
  "only the unique patch signatures that have been stored within the database" (3.1.3): categories without a
  record (never part of a cluster of size >= 2), and -1, become a mid-grey patch.

``put`` restores a stored record (it also becomes the category's only candidate); the candidates and running means
of a restarted process start again from there.

A candidate still kept ``compress_after`` updates after it arrived is held PNG-encoded (``PatchRecord.keep_png``:
lossless, ~1.8x fewer bytes on 80x96 colour patches; issue 16, memory): most candidates are replaced within a few
frames and are never encoded, the ones of categories no description uses stay for good. The PNG is the one the
mapper stores when the candidate becomes a record (``PatchRecord.png``), so nothing is encoded twice.
"""

from __future__ import annotations

import base64
import weakref
from collections import deque

import cv2
import numpy as np

UNKNOWN_GREY = 128
STATE_VERSION = 2


class PatchRecord:
    """One <patch signature, patch> pair. ``distance``: to the category's running mean signature (at the last
    update of this category); ``source``: the caller's reference to where the patch came from (e.g. frame id /
    name). The pixels may be held PNG-encoded (``keep_png``: lossless, ~1.8x fewer bytes on 80x96 colour patches)
    or not at all (``drop_pixels``: read back through a loader when asked for, e.g. from the map); ``pixels``
    decodes / loads them then."""

    __slots__ = ("category", "signature", "_pixels", "_png", "_load", "distance", "source", "__weakref__")

    def __init__(self, category: int, signature: np.ndarray, pixels: np.ndarray, distance: float, source: object):
        self.category, self.signature, self.distance, self.source = category, signature, distance, source
        self._pixels: np.ndarray | None = pixels
        self._png: bytes | None = None
        self._load = None  # drop_pixels: category -> pixels

    def __repr__(self) -> str:
        return (f"PatchRecord(category={self.category}, distance={self.distance}, source={self.source!r}, "
                f"{'png' if self._pixels is None else 'pixels'} {self.nbytes} bytes)")

    @property
    def pixels(self) -> np.ndarray:
        if self._pixels is not None:
            return self._pixels
        if self._png is not None:
            return cv2.imdecode(np.frombuffer(self._png, np.uint8), cv2.IMREAD_UNCHANGED)
        return self._load(self.category)

    @pixels.setter
    def pixels(self, value: np.ndarray) -> None:
        self._pixels, self._png, self._load = value, None, None

    @property
    def nbytes(self) -> int:
        """Bytes of pixels held (raw or PNG; 0 when dropped)."""
        return self._pixels.nbytes if self._pixels is not None else len(self._png) if self._png is not None else 0

    def png(self) -> bytes | None:
        """The pixels PNG-encoded (the kept encoding, else encoded now; None: not encodable)."""
        if self._png is not None:
            return self._png
        ok, buf = cv2.imencode(".png", self.pixels)
        return buf.tobytes() if ok else None

    def drop_pixels(self, load) -> None:
        """Hold no pixels: ``load(category)`` gives them back when asked for (it must give this record's pixels:
        e.g. the map's stored patch of the category while this record is the category's record)."""
        self._pixels, self._png, self._load = None, None, load

    def keep_png(self, png: bytes | None = None) -> bool:
        """Hold the pixels as ``png`` (this record's pixels PNG-encoded; None: encode them now) instead of raw
        uint8 pixels; only when that encoding is lossless (uint8, (h, w) grey / BGR / BGRA) and smaller. Returns whether
        it does."""
        px = self._pixels
        if px is None:
            return self._png is not None
        if px.dtype != np.uint8 or not (px.ndim == 2 or (px.ndim == 3 and px.shape[2] in (3, 4))):
            return False
        png = png if png is not None else self.png()
        if png is None or len(png) >= px.nbytes:  # noise does not compress: raw then
            return False
        self._png, self._pixels = bytes(png), None
        return True


class PatchMemory:
    def __init__(self, candidates: int = 1, compress_after: int = 32) -> None:
        if int(candidates) < 1:
            raise ValueError(f"candidates must be >= 1, got {candidates}")
        self.candidates = int(candidates)
        self.compress_after = int(compress_after)  # updates a kept candidate waits to be held as PNG (0: never)
        self._updates = 0
        self._fresh: deque[tuple[int, weakref.ref]] = deque()  # (update it arrived at, candidate), oldest first
        self._records: dict[int, PatchRecord] = {}
        self._pool: dict[int, list[PatchRecord]] = {}  # closest to the current mean first
        self._sums = np.zeros((0, 0), dtype=np.float64)
        self._counts = np.zeros(0, dtype=np.int64)

    def __len__(self) -> int:
        return len(self._records)

    def categories(self) -> list[int]:
        return sorted(self._records)

    def records(self) -> list[PatchRecord]:
        return [self._records[c] for c in sorted(self._records)]

    def best(self, category: int) -> PatchRecord | None:
        """The long-term record of ``category`` (None if no description used it yet)."""
        return self._records.get(int(category))

    def candidates_of(self, category: int) -> list[PatchRecord]:
        """The kept candidates of ``category``, closest to the current mean first."""
        return list(self._pool.get(int(category), ()))

    def candidate_bytes(self) -> int:
        """Pixel bytes held by the candidates (records share their candidate's pixels)."""
        return sum(r.nbytes for pool in self._pool.values() for r in pool)

    def mean_signature(self, category: int) -> np.ndarray | None:
        c = int(category)
        if c < 0 or c >= len(self._counts) or self._counts[c] == 0:
            return None
        return self._sums[c] / self._counts[c]

    def _ensure(self, n_categories: int, dim: int) -> None:
        if self._sums.shape[1] not in (0, dim):
            raise ValueError(f"signature dim {dim} differs from this memory's {self._sums.shape[1]}")
        if n_categories > len(self._counts) or self._sums.shape[1] == 0:
            n = max(n_categories, len(self._counts))
            sums = np.zeros((n, dim), dtype=np.float64)
            counts = np.zeros(n, dtype=np.int64)
            sums[: len(self._counts)] = self._sums[:, :dim] if self._sums.size else 0.0
            counts[: len(self._counts)] = self._counts
            self._sums, self._counts = sums, counts

    def update(self, categories, signatures, patches, source, used: set[int] | None = None) -> list[int]:
        """Add one frame's patches; returns the categories whose record was created or replaced.

        ``categories``: (P,) or (rows, cols) ids (-1 ignored); ``signatures``: (P, dim);
        ``patches``: (rows, cols, ph, pw[, C]) from ``patch_view`` or (P, ph, pw[, C]); ``used``: the categories
        whose record may change (None: all).
        """
        self._settle()
        cats = np.asarray(categories, dtype=np.int64).reshape(-1)
        sig = np.asarray(signatures, dtype=np.float64)
        pix = np.asarray(patches)
        if sig.ndim != 2 or len(sig) != len(cats):
            raise ValueError(f"signatures {sig.shape} do not match {len(cats)} categories")
        grid_shaped = pix.ndim >= 4 and pix.shape[0] * pix.shape[1] == len(cats)
        if grid_shaped and (pix.shape[0] != len(cats) or pix.shape[1] == 1):
            pix = pix.reshape((len(cats),) + pix.shape[2:])
        if len(pix) != len(cats):
            raise ValueError(f"patches {pix.shape} do not match {len(cats)} categories")
        valid = cats >= 0
        if not valid.any():
            return []
        cv, sv, idx = cats[valid], sig[valid], np.flatnonzero(valid)
        self._ensure(int(cv.max()) + 1, sig.shape[1])
        np.add.at(self._sums, cv, sv)
        np.add.at(self._counts, cv, 1)
        means = self._sums[cv] / self._counts[cv][:, None]
        dist = np.sqrt(((sv - means) ** 2).sum(axis=1))  # each member against its own category's mean
        order = np.lexsort((dist, cv))  # by category, then distance
        cs = cv[order]
        starts = np.flatnonzero(np.r_[True, cs[1:] != cs[:-1]])
        ends = np.r_[starts[1:], len(order)]
        k = self.candidates
        changed: list[int] = []
        for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
            members = order[a : min(b, a + k)].tolist()  # this frame's k closest members of the category
            c = int(cv[members[0]])
            mean = means[members[0]]
            pool = self._pool.get(c, [])
            for r in pool:  # re-measure the kept candidates against the moved mean
                r.distance = float(np.sqrt(((r.signature - mean) ** 2).sum()))
            pool.sort(key=lambda r: r.distance)
            dists = [r.distance for r in pool] + [float(dist[m]) for m in members]
            keep = sorted(range(len(dists)), key=lambda i: (dists[i], i))[:k]  # ties: the earlier one stays
            pool = [pool[i] if i < len(pool) else self._record(c, members[i - len(pool)], sig, pix, idx, dist, source)
                    for i in keep]
            self._pool[c] = pool
            if used is not None and c not in used:
                continue
            if self._records.get(c) is not pool[0]:
                self._records[c] = pool[0]
                changed.append(c)
        return changed

    def _record(self, c, m, sig, pix, idx, dist, source) -> PatchRecord:
        rec = PatchRecord(c, sig[idx[m]].copy(), np.array(pix[idx[m]], copy=True), float(dist[m]), source)
        if self.compress_after > 0:
            self._fresh.append((self._updates, weakref.ref(rec)))  # weak: a replaced candidate is freed now
        return rec

    def _settle(self) -> None:
        """The candidates that arrived ``compress_after`` updates ago and are still kept with raw pixels: held as
        PNG from now on (one encoding each; the replaced ones are let go)."""
        self._updates += 1
        due = self._updates - self.compress_after
        while self._fresh and self._fresh[0][0] <= due:
            r = self._fresh.popleft()[1]()
            if r is not None and r._pixels is not None and any(x is r for x in self._pool.get(int(r.category), ())):
                r.keep_png()

    def reconstruct(self, category_grid, patch_shape) -> np.ndarray:
        """Frame of best-fit patches laid out by ``category_grid`` (rows, cols); ``patch_shape`` = (ph, pw[, C]).

        Records of another size are resized; without C the channels follow the stored patches."""
        g = np.asarray(category_grid, dtype=np.int64)
        if g.ndim != 2:
            raise ValueError(f"category grid must be 2-D, got shape {g.shape}")
        shape = tuple(int(s) for s in patch_shape)
        ph, pw = shape[:2]
        chans = shape[2:] or next((r.pixels.shape[2:] for r in self._records.values()), ())
        rows, cols = g.shape
        out = np.full((rows, cols, ph, pw) + tuple(chans), UNKNOWN_GREY, dtype=np.uint8)
        for r in range(rows):
            for c in range(cols):
                rec = self._records.get(int(g[r, c]))
                if rec is not None:
                    out[r, c] = _fit(rec.pixels, ph, pw, tuple(chans))
        out = out.swapaxes(1, 2).reshape((rows * ph, cols * pw) + tuple(chans))
        return out

    def grey_patches(self, category_grid) -> int:
        """How many patches of ``category_grid`` ``reconstruct`` leaves grey (no record, or -1)."""
        g = np.asarray(category_grid, dtype=np.int64).reshape(-1)
        return int(sum(1 for c in g.tolist() if c not in self._records))

    # ---- state -----------------------------------------------------------------------------------
    def to_state(self) -> dict:
        """JSON-serialisable state (pixels as base64 raw bytes); exact round trip via ``from_state``."""
        return {
            "version": STATE_VERSION,
            "candidates": self.candidates,
            "sums": self._sums.tolist(),
            "counts": self._counts.tolist(),
            "records": [{**record_to_dict(r), "candidate": self._candidate_index(r)} for r in self.records()],
            "pool": {str(c): [record_to_dict(r) for r in pool] for c, pool in sorted(self._pool.items())},
        }

    def _candidate_index(self, record: PatchRecord) -> int | None:
        pool = self._pool.get(int(record.category), [])
        return next((i for i, r in enumerate(pool) if r is record), None)

    @classmethod
    def from_state(cls, state: dict) -> PatchMemory:
        version = int(state.get("version", -1))
        if version not in (1, STATE_VERSION):
            raise ValueError(f"unsupported PatchMemory state version {state.get('version')!r}")
        mem = cls(int(state.get("candidates", 1)))
        mem.load_means_state(state)
        for d in state["records"]:
            mem.put(record_from_dict(d))
        for c, pool in state.get("pool", {}).items():
            mem._pool[int(c)] = [record_from_dict(d) for d in pool]
        for d in state["records"]:  # a record that is one of the candidates is the same object again
            if d.get("candidate") is not None:
                mem._records[int(d["category"])] = mem._pool[int(d["category"])][int(d["candidate"])]
        return mem

    def means_state(self) -> dict:
        """JSON-serialisable running-mean statistics (per category signature sums and member counts)."""
        return {"version": STATE_VERSION, "sums": self._sums.tolist(), "counts": self._counts.tolist()}

    def load_means_state(self, state: dict) -> None:
        """Restore ``means_state()`` (e.g. after ``put``-ting the stored records back on a restart)."""
        counts = np.asarray(state["counts"], dtype=np.int64).reshape(-1)
        sums = np.asarray(state["sums"], dtype=np.float64)
        self._counts = counts
        self._sums = sums.reshape(len(counts), -1) if len(counts) else np.zeros((0, 0))

    def relabel_sources(self, fn) -> None:
        """Replace every kept source by ``fn(source)`` (e.g. a frame that no longer exists)."""
        seen: dict[int, PatchRecord] = {id(r): r for pool in self._pool.values() for r in pool}
        seen.update({id(r): r for r in self._records.values()})
        for r in seen.values():
            r.source = fn(r.source)

    def put(self, record: PatchRecord) -> None:
        """Restore one record (e.g. loaded from the long-term memory store); it becomes the only candidate."""
        c = int(record.category)
        self._records[c] = record
        self._pool[c] = [record]


def record_to_dict(r: PatchRecord) -> dict:
    px = np.ascontiguousarray(r.pixels)
    return {
        "category": int(r.category),
        "signature": np.asarray(r.signature, dtype=np.float64).tolist(),
        "pixels": base64.b64encode(px.tobytes()).decode("ascii"),
        "shape": list(px.shape),
        "dtype": str(px.dtype),
        "distance": float(r.distance),
        "source": r.source,
    }


def record_from_dict(d: dict) -> PatchRecord:
    px = np.frombuffer(base64.b64decode(d["pixels"]), dtype=np.dtype(d["dtype"])).reshape(d["shape"]).copy()
    return PatchRecord(int(d["category"]), np.asarray(d["signature"], dtype=np.float64), px, float(d["distance"]),
                       d.get("source"))


def _fit(pixels: np.ndarray, ph: int, pw: int, chans: tuple[int, ...]) -> np.ndarray:
    p = pixels
    if p.dtype != np.uint8:
        p = np.clip(p, 0, 255).astype(np.uint8)
    if p.shape[:2] != (ph, pw):
        p = cv2.resize(np.ascontiguousarray(p), (pw, ph), interpolation=cv2.INTER_AREA)
    if chans and p.ndim == 2:
        p = np.repeat(p[:, :, None], chans[0], axis=2)
    elif not chans and p.ndim == 3:
        p = cv2.cvtColor(np.ascontiguousarray(p), cv2.COLOR_BGR2GRAY)
    return p
