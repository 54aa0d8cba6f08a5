"""Fuzzy ART (Carpenter, Grossberg & Rosen 1991; thesis 4.1.4): patch signatures -> categories (short-term memory).

* Complement coding: ``I = [x, 1 - x]`` for ``x`` in [0, 1]^d, so ``|I| = d`` (thesis ``ART_Complement_Code``).
* Choice: ``T_j = |I ^ w_j| / (alpha + |w_j|)`` (``^`` = element-wise min, ``|.|`` = L1 norm).
* Vigilance (match) test: ``|I ^ w_j| / |I| >= rho``; the category with the highest ``T_j`` among those that pass
  resonates (equivalent to search-with-reset in order of ``T_j``; ties take the lowest category id).
* Learning: ``w_j <- beta (I ^ w_j) + (1 - beta) w_j``; when no category passes, a new one is created with
  ``w = I`` (fast commitment).

Defaults rho = 0.885 (thesis 4.1.4), alpha = 1e-6, beta = 1.0 (fast learning).

**Online.** The thesis retrained a fresh network on every signature seen so far, every frame (a cost that grows
without bound, and categories that may be renumbered). Here each patch is categorised and learned exactly once, in
order, when its frame arrives; within a frame the patches are learned sequentially in row-major order (a later patch
can join a category created by an earlier one of the same frame). The work is vectorised over categories, not over
patches. Category ids are dense ``0..n-1`` and never change once given. ``categorize`` applies the same choice and
vigilance test without learning (``-1`` where no category passes).

State (weights, member counts, parameters) round-trips exactly through a plain JSON-serialisable dict.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.distance import cdist

STATE_VERSION = 1


class FuzzyART:
    """Online Fuzzy ART over ``dim``-dimensional signatures in [0, 1] (complement coded to ``2 * dim``)."""

    def __init__(self, dim: int, vigilance: float = 0.885, alpha: float = 1e-6, beta: float = 1.0):
        if int(dim) < 1:
            raise ValueError(f"dim must be >= 1, got {dim}")
        if not 0.0 <= vigilance <= 1.0:
            raise ValueError(f"vigilance must be in [0, 1], got {vigilance}")
        if not alpha > 0.0:
            raise ValueError(f"alpha must be > 0, got {alpha}")
        if not 0.0 < beta <= 1.0:
            raise ValueError(f"beta must be in (0, 1], got {beta}")
        self.dim = int(dim)
        self.vigilance = float(vigilance)
        self.alpha = float(alpha)
        self.beta = float(beta)
        self._n = 0
        self._w = np.empty((16, 2 * self.dim), dtype=np.float64)
        self._wsum = np.empty(16, dtype=np.float64)
        self._counts = np.zeros(16, dtype=np.int64)

    # ---- read-only views -------------------------------------------------------------------------
    @property
    def n_categories(self) -> int:
        return self._n

    @property
    def weights(self) -> np.ndarray:
        """(n_categories, 2 * dim) category weights (a read-only view)."""
        v = self._w[: self._n]
        v.flags.writeable = False
        return v

    @property
    def counts(self) -> np.ndarray:
        """(n_categories,) number of patches learned into each category (a read-only view)."""
        v = self._counts[: self._n]
        v.flags.writeable = False
        return v

    # ---- helpers ---------------------------------------------------------------------------------
    def _check(self, signatures: np.ndarray) -> np.ndarray:
        x = np.asarray(signatures, dtype=np.float64)
        if x.ndim == 1:
            x = x[None, :]
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ValueError(f"signatures must have shape (n, {self.dim}), got {np.shape(signatures)}")
        if not np.isfinite(x).all():
            raise ValueError("signatures contain NaN or infinite values")
        if x.size and (x.min() < 0.0 or x.max() > 1.0):
            raise ValueError("signatures must lie in [0, 1] (complement coding)")
        return x

    @staticmethod
    def complement_code(x: np.ndarray) -> np.ndarray:
        """``I = [x, 1 - x]`` (thesis ``ART_Complement_Code``)."""
        x = np.asarray(x, dtype=np.float64)
        return np.concatenate([x, 1.0 - x], axis=-1)

    def _grow(self) -> None:
        cap = self._w.shape[0] * 2
        w = np.empty((cap, 2 * self.dim), dtype=np.float64)
        w[: self._n] = self._w[: self._n]
        ws = np.empty(cap, dtype=np.float64)
        ws[: self._n] = self._wsum[: self._n]
        c = np.zeros(cap, dtype=np.int64)
        c[: self._n] = self._counts[: self._n]
        self._w, self._wsum, self._counts = w, ws, c

    def _new_category(self, i_vec: np.ndarray) -> int:
        if self._n == self._w.shape[0]:
            self._grow()
        j = self._n
        self._w[j] = i_vec
        self._wsum[j] = i_vec.sum()
        self._counts[j] = 1
        self._n += 1
        return j

    # ---- the algorithm ---------------------------------------------------------------------------
    def learn(self, signatures: np.ndarray) -> np.ndarray:
        """Categorise and learn each signature once, in order; returns the category id of each (may create ids).

        ``|I ^ w_j|`` of every signature against every existing category is computed at once; after each step
        only the column of the category that was created or changed is recomputed for the signatures still to
        come, so the sequential semantics are kept exactly."""
        x = self._check(signatures)
        coded = self.complement_code(x)
        p = len(coded)
        out = np.empty(p, dtype=np.int64)
        if p == 0:
            return out
        # |I| = dim under complement coding; summed per input so that rounding in x + (1 - x) cannot make an
        # input fail the vigilance test against its own copy (matters at rho = 1)
        norm = coded.sum(axis=1)
        need = self.vigilance * norm
        n0 = self._n
        while self._w.shape[0] < n0 + p:
            self._grow()
        # score[i, j] = T_j for signature i, or -1 where category j fails the vigilance test
        score = np.full((p, n0 + p), -1.0, dtype=np.float64)
        if n0:
            m = self._match(coded, norm)
            score[:, :n0] = np.where(m >= need[:, None], m / (self.alpha + self._wsum[:n0]), -1.0)
        beta = self.beta
        weights, wsum, counts = self._w, self._wsum, self._counts  # capacity reserved above: no regrowth below
        for i in range(p):
            n = self._n
            j = int(score[i, :n].argmax()) if n else -1
            if j >= 0 and score[i, j] >= 0.0:
                w = weights[j]
                new_w = np.minimum(w, coded[i])
                if beta != 1.0:
                    new_w = beta * new_w + (1.0 - beta) * w
                counts[j] += 1
                changed = not np.array_equal(new_w, w)
                if changed:
                    weights[j] = new_w
                    wsum[j] = new_w.sum()
            else:
                j = self._new_category(coded[i])
                changed = True
            out[i] = j
            if changed and i + 1 < p:
                rest = coded[i + 1 :]
                m = np.minimum(rest, self._w[j]).sum(axis=1)
                score[i + 1 :, j] = np.where(m >= need[i + 1 :], m / (self.alpha + self._wsum[j]), -1.0)
        return out

    def categorize(self, signatures: np.ndarray) -> np.ndarray:
        """Category id of each signature without learning; ``-1`` where no category passes the vigilance test."""
        x = self._check(signatures)
        n = self._n
        if n == 0 or len(x) == 0:
            return np.full(len(x), -1, dtype=np.int64)
        coded = self.complement_code(x)
        norm = coded.sum(axis=1)
        match = self._match(coded, norm)  # (p, n)
        choice = match / (self.alpha + self._wsum[:n])[None, :]
        choice[match < (self.vigilance * norm)[:, None]] = -1.0
        best = np.argmax(choice, axis=1)
        ok = choice[np.arange(len(x)), best] >= 0.0
        return np.where(ok, best, -1).astype(np.int64)

    def _match(self, coded: np.ndarray, norm: np.ndarray) -> np.ndarray:
        """(p, n) ``|I ^ w_j|`` of complement-coded inputs against every category.

        ``sum_k min(a_k, b_k) = (|a| + |b| - sum_k |a_k - b_k|) / 2``, with the L1 distances from
        ``scipy.spatial.distance.cdist`` (no (p, n, 2d) temporary); clipped to ``[0, min(|I|, |w|)]``."""
        n = self._n
        l1 = cdist(coded, self._w[:n], "cityblock")
        m = (norm[:, None] + self._wsum[None, :n] - l1) * 0.5
        return np.minimum(np.maximum(m, 0.0), np.minimum(norm[:, None], self._wsum[None, :n]))

    # ---- state -----------------------------------------------------------------------------------
    def to_state(self) -> dict:
        """JSON-serialisable state; ``from_state(to_state())`` reproduces this network exactly."""
        return {
            "version": STATE_VERSION,
            "dim": self.dim,
            "vigilance": self.vigilance,
            "alpha": self.alpha,
            "beta": self.beta,
            "weights": self._w[: self._n].tolist(),
            "counts": self._counts[: self._n].tolist(),
        }

    @classmethod
    def from_state(cls, state: dict) -> FuzzyART:
        if int(state.get("version", -1)) != STATE_VERSION:
            raise ValueError(f"unsupported FuzzyART state version {state.get('version')!r}")
        art = cls(int(state["dim"]), float(state["vigilance"]), float(state["alpha"]), float(state["beta"]))
        w = np.asarray(state["weights"], dtype=np.float64)
        if w.size % (2 * art.dim) or (w.ndim == 2 and w.shape[1] != 2 * art.dim) or w.ndim > 2:
            raise ValueError(f"FuzzyART state: weights of shape {list(w.shape)} are not (n, {2 * art.dim}) "
                             f"for dim {art.dim}")
        w = w.reshape(-1, 2 * art.dim)
        counts = np.asarray(state["counts"], dtype=np.int64).reshape(-1)
        if len(counts) != len(w):
            raise ValueError(f"FuzzyART state has {len(w)} weight rows but {len(counts)} counts")
        cap = max(16, len(w))
        art._w = np.empty((cap, 2 * art.dim), dtype=np.float64)
        art._w[: len(w)] = w
        art._wsum = np.empty(cap, dtype=np.float64)
        art._wsum[: len(w)] = w.sum(axis=1)
        art._counts = np.zeros(cap, dtype=np.int64)
        art._counts[: len(w)] = counts
        art._n = len(w)
        return art

    def __repr__(self) -> str:
        return f"FuzzyART(dim={self.dim}, vigilance={self.vigilance}, categories={self._n})"
