"""Incremental visual vocabulary of binary (ORB) words, RTAB-Map style (beyond the thesis; cf. its 3.1.4 "tracking
unique patches").

Each 256-bit ORB descriptor is quantised to its nearest word (exact Hamming search over every word:
``hamming.nearest``, the same answer as faiss' binary flat index, ~2x cheaper; issue 16). When the
nearest word is farther than ``new_word_distance`` bits and the vocabulary holds fewer than ``max_words`` words,
the descriptor becomes a new word. Words never move, so the word id of a stored keyframe stays valid for ever and
the vocabulary's state is append-only (cheap to save every frame). ``max_words`` bounds the quantisation cost:
once the vocabulary is full, descriptors only quantise.

Shared by several processes (one map, several daemons: docs/revisits.md, "One vocabulary for the whole map"),
each row also has a map-wide id (``ids``; -1 until the caller stored it): the words a process creates are handed
out by ``take_new`` to be stored, given their ids by ``assign``; words other processes stored are appended with
theirs by ``add_known``. Quantising returns row positions; ``global_ids`` turns them into map-wide ids.
"""

from __future__ import annotations

import threading

import faiss
import numpy as np

from . import hamming

DESCRIPTOR_BYTES = 32  # ORB: 256 bits

# Per frame the batch's range search sees a few hundred queries: OpenMP threads cost more than they give (measured
# 8x slower per frame with faiss' default threads on the shared 2-core machine). One thread for the process' faiss.
faiss.omp_set_num_threads(1)


class VisualVocabulary:
    def __init__(self, new_word_distance: int = 40, max_words: int = 100_000):
        if not 0 < new_word_distance <= 8 * DESCRIPTOR_BYTES:
            raise ValueError(f"new_word_distance must be in 1..256 bits, got {new_word_distance}")
        if max_words < 1:
            raise ValueError(f"max_words must be >= 1, got {max_words}")
        self.new_word_distance = int(new_word_distance)
        self.max_words = int(max_words)
        self._words = np.zeros((0, DESCRIPTOR_BYTES), np.uint8)
        self._lanes = np.zeros((hamming.LANES, 0), np.uint64)  # the words column-wise, as hamming.nearest reads them
        self._n = 0
        self._ids = np.zeros(0, np.int64)  # map-wide id per row, -1: not stored yet
        self._row_of: dict[int, int] = {}  # map-wide id -> row
        self._claimed = 0  # rows before this were handed out by take_new (or are known)
        self._retry: list[np.ndarray] = []  # rows handed out whose store failed
        self._ids_lock = threading.Lock()  # assign() runs outside the caller's lock

    def __len__(self) -> int:
        return self._n

    @property
    def words(self) -> np.ndarray:
        return self._words[: self._n]

    def _check(self, descriptors: np.ndarray) -> np.ndarray:
        d = np.ascontiguousarray(descriptors, dtype=np.uint8)
        if d.ndim != 2 or d.shape[1] != DESCRIPTOR_BYTES:
            raise ValueError(f"descriptors must be (n, {DESCRIPTOR_BYTES}) uint8, got {descriptors.shape}")
        return d

    def nearest(self, descriptors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(word ids, Hamming distances) of the nearest words; ids -1 / distance 257 when the vocabulary is empty."""
        ids, dist, _ = self.snapshot_nearest(descriptors)
        return ids, dist

    def snapshot_nearest(self, descriptors: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """``nearest`` among the words that exist now, ``(ids, distances, n_words)``: safe while another thread
        quantises (words are append-only and never move: the first n rows of the word arrays stay valid, and a
        grown array is filled before it is swapped in), with no copy of the words. Pass the result to
        ``quantize(prior=...)``, which then only searches the words added since."""
        d = self._check(descriptors)
        n = self._n  # read before _lanes: a growing _lanes holds the first n rows before it is swapped in
        ids, dist = hamming.nearest(d, self._lanes, 0, n)
        return ids, dist, n

    def quantize(self, descriptors: np.ndarray, learn: bool = True,
                 prior: tuple[np.ndarray, np.ndarray, int] | None = None) -> np.ndarray:
        """Word id per descriptor. ``learn``: far descriptors become new words (each new word also absorbs the
        later descriptors of the same batch within ``new_word_distance``). Without learning, unmatched -> -1.
        ``prior``: ``snapshot_nearest`` of the same descriptors (same result, less work here)."""
        d = self._check(descriptors)
        if prior is None:
            ids, dist = self.nearest(d)
        else:
            ids, dist, n = (np.array(prior[0], np.int64), np.array(prior[1], np.int64), int(prior[2]))
            if len(ids) != len(d) or n > self._n:
                raise ValueError("prior does not belong to these descriptors / this vocabulary")
            if self._n > n and len(d):  # words added since the snapshot; ties keep the older (lower) id
                ti, td = hamming.nearest(d, self._lanes, n, self._n)
                better = td < dist
                ids[better] = ti[better] + n
                dist[better] = td[better]
        far = dist > self.new_word_distance
        if not learn:
            ids[far] = -1
            return ids
        cand = np.flatnonzero(far)
        room = self.max_words - self._n
        if len(cand) and room > 0:
            # greedy within the batch: a far descriptor joins an earlier new word of this batch when close enough
            sub = d[cand]
            batch = faiss.IndexBinaryFlat(8 * DESCRIPTOR_BYTES)
            batch.add(sub)
            lims, bd, bi = batch.range_search(sub, self.new_word_distance + 1)
            assigned = np.full(len(cand), -1, np.int64)
            new_rows: list[int] = []
            for q in range(len(cand)):  # loop over this frame's new descriptors only (<= nfeatures)
                if assigned[q] >= 0:
                    continue
                if len(new_rows) >= room:
                    break
                wid = self._n + len(new_rows)
                new_rows.append(q)
                nb = bi[lims[q] : lims[q + 1]]
                nb = nb[nb > q]
                free = nb[assigned[nb] < 0]
                assigned[free] = wid
                assigned[q] = wid
            if new_rows:
                self._append(sub[new_rows])
            ids[cand] = assigned
        # vocabulary full: far descriptors keep their nearest word (if any)
        return ids

    def _append(self, rows: np.ndarray, ids: np.ndarray | None = None) -> None:
        need = self._n + len(rows)
        if need > len(self._words):
            cap = max(need, 2 * len(self._words), 1024)
            grown = np.zeros((cap, DESCRIPTOR_BYTES), np.uint8)
            grown[: self._n] = self._words[: self._n]
            lanes = np.zeros((hamming.LANES, cap), np.uint64)
            lanes[:, : self._n] = self._lanes[:, : self._n]
            self._words = grown
            self._lanes = lanes
            with self._ids_lock:
                gids = np.full(cap, -1, np.int64)
                gids[: self._n] = self._ids[: self._n]
                self._ids = gids
        self._words[self._n : need] = rows
        self._lanes[:, self._n : need] = hamming.as_lanes(rows).T
        if ids is not None:
            with self._ids_lock:
                self._ids[self._n : need] = ids
                self._row_of.update(zip(ids.tolist(), range(self._n, need), strict=True))
        self._n = need  # last: a search reading the new n finds the rows written

    # ---- map-wide ids (several processes sharing one vocabulary)
    @property
    def ids(self) -> np.ndarray:
        return self._ids[: self._n]

    def add_known(self, ids: np.ndarray, descriptors: np.ndarray) -> int:
        """Words stored by others (or loaded): appended with their map-wide ids, those already here skipped
        (whatever ``max_words``: they are in the map). Returns how many were added."""
        ids = np.asarray(ids, np.int64)
        d = self._check(descriptors)
        new = np.array([i not in self._row_of for i in ids.tolist()], bool)
        if new.any():
            start = self._n
            self._append(d[new], ids[new])
            if self._claimed == start:  # nothing of ours in between: known rows need no storing
                self._claimed = self._n
        return int(new.sum())

    def take_new(self) -> tuple[np.ndarray, np.ndarray]:
        """(rows, descriptors) of the words created here since the last call and not stored yet (plus those whose
        store failed: ``release``): the caller stores them and ``assign``s their ids."""
        rows = np.arange(self._claimed, self._n, dtype=np.int64)
        self._claimed = self._n
        if self._retry:
            rows = np.concatenate([*self._retry, rows])
            self._retry = []
        with self._ids_lock:
            rows = rows[self._ids[rows] < 0]
        return rows, self._words[rows].copy()

    def release(self, rows: np.ndarray) -> None:
        """Rows from ``take_new`` that were not stored: handed out again by the next ``take_new``."""
        if len(rows):
            self._retry.append(np.asarray(rows, np.int64))

    def assign(self, rows: np.ndarray, ids: np.ndarray) -> None:
        """The map-wide ids the rows were stored under (thread-safe against quantising)."""
        rows, ids = np.asarray(rows, np.int64), np.asarray(ids, np.int64)
        with self._ids_lock:
            self._ids[rows] = ids
            self._row_of.update(zip(ids.tolist(), rows.tolist(), strict=True))

    def unassign(self, rows: np.ndarray) -> None:
        """Undo ``assign`` (the store that gave the ids rolled back): the rows are not stored again."""
        rows = np.asarray(rows, np.int64)
        with self._ids_lock:
            for i in self._ids[rows].tolist():
                self._row_of.pop(i, None)
            self._ids[rows] = -1

    def global_ids(self, rows: np.ndarray) -> np.ndarray:
        """Map-wide ids of quantised rows (-1 stays -1; so does a row not stored yet)."""
        rows = np.asarray(rows, np.int64)
        out = np.full(len(rows), -1, np.int64)
        ok = rows >= 0
        with self._ids_lock:
            out[ok] = self._ids[rows[ok]]
        return out

    def to_state(self) -> dict:
        return {"kind": "orb-vocabulary", "new_word_distance": self.new_word_distance, "max_words": self.max_words,
                "words": self.words.copy()}

    @classmethod
    def from_state(cls, state: dict) -> VisualVocabulary:
        if state.get("kind") != "orb-vocabulary":
            raise ValueError("not a visual vocabulary state")
        voc = cls(int(state["new_word_distance"]), int(state["max_words"]))
        words = np.asarray(state["words"], dtype=np.uint8).reshape(-1, DESCRIPTOR_BYTES)
        if len(words):
            voc._append(words)
        return voc
