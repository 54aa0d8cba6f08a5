"""Patch memory (thesis 3.1.2, 5.2): per category its best-fit <patch signature, patch> pair (long-term memory).

Each category is represented by one real patch: the member closest (Euclidean, in signature space) to the
category's running mean signature over every patch learned into it so far. ``update`` is called once per frame with
that frame's categories, signatures and patch pixels; it updates the running means of all categories present, and
for each one re-measures the kept patch against the moved mean and replaces it when a member of this frame is
closer. Thesis 3.1.2 copies a pair into long-term memory only "whenever a semantic description uses that pairing":
pass ``used`` = the categories of the frame's clusters (size >= 2) to keep records only for those (the running means
still include every member). ``reconstruct`` pastes the best-fit patches by a category grid, i.e. the frame "as the
model sees it" (thesis Ch. 5); categories without a record (or -1) become a mid-grey patch.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass

import cv2
import numpy as np

UNKNOWN_GREY = 128
STATE_VERSION = 1


@dataclass
class PatchRecord:
    category: int
    signature: np.ndarray
    pixels: np.ndarray
    distance: float  # to the category's running mean signature (at the last update of this category)
    source: object  # caller's reference to where the patch came from (e.g. frame id / name)


class PatchMemory:
    def __init__(self) -> None:
        self._records: dict[int, PatchRecord] = {}
        self._sums = np.zeros((0, 0), dtype=np.float64)
        self._counts = np.zeros(0, dtype=np.int64)

    def __len__(self) -> int:
        return len(self._records)

    def categories(self) -> list[int]:
        return sorted(self._records)

    def records(self) -> list[PatchRecord]:
        return [self._records[c] for c in sorted(self._records)]

    def best(self, category: int) -> PatchRecord | None:
        return self._records.get(int(category))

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
        """Add one frame's patches; returns the categories whose best-fit record was created or replaced.

        ``categories``: (P,) or (rows, cols) ids (-1 ignored); ``signatures``: (P, dim);
        ``patches``: (rows, cols, ph, pw[, C]) from ``patch_view`` or (P, ph, pw[, C]).
        """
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
        heads = order[np.r_[True, cs[1:] != cs[:-1]]]  # the closest member of each category present
        changed: list[int] = []
        for h in heads.tolist():
            c = int(cv[h])
            if used is not None and c not in used:
                continue
            rec = self._records.get(c)
            if rec is not None:
                rec.distance = float(np.sqrt(((rec.signature - means[h]) ** 2).sum()))
            if rec is None or dist[h] < rec.distance:
                m = idx[h]
                self._records[c] = PatchRecord(c, sig[m].copy(), np.array(pix[m], copy=True), float(dist[h]), source)
                changed.append(c)
        return changed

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

    # ---- state -----------------------------------------------------------------------------------
    def to_state(self) -> dict:
        """JSON-serialisable state (pixels as base64 raw bytes); exact round trip via ``from_state``."""
        return {
            "version": STATE_VERSION,
            "sums": self._sums.tolist(),
            "counts": self._counts.tolist(),
            "records": [record_to_dict(r) for r in self.records()],
        }

    @classmethod
    def from_state(cls, state: dict) -> PatchMemory:
        if int(state.get("version", -1)) != STATE_VERSION:
            raise ValueError(f"unsupported PatchMemory state version {state.get('version')!r}")
        mem = cls()
        mem.load_means_state(state)
        for d in state["records"]:
            mem.put(record_from_dict(d))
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

    def put(self, record: PatchRecord) -> None:
        """Restore one record (e.g. loaded from the long-term memory store)."""
        self._records[int(record.category)] = record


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
