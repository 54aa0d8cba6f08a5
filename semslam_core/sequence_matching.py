"""Sequence-aware scoring of revisit candidates (SeqSLAM: Milford & Wyeth, ICRA 2012; beyond the thesis).

A single frame under changed conditions (summer -> winter, day -> night) matches many stored frames about as well
as the right one; a run of frames does not. A candidate keyframe ``j`` (rank ``r`` on its robot's route) is scored
by the best-aligned diagonal of similarities between the robot's recent frames and the stored frames leading up to
``j``:

    seq(j) = max_v  mean { z_{t-l}(r - round(v * l)) : l = 0 .. length-1, the pair exists }

with ``z_{t-l}(x)`` the (z-normalised) similarity of the robot's ``l``-th previous frame to the stored frame of
rank ``x`` on ``j``'s route and ``v`` one of a few velocities (stored frames per robot frame). A diagonal with
fewer than ``min_frames`` pairs gets no score (NaN).

Pure numpy: the caller gathers the similarities into windows (``window_ranks`` says which stored ranks a
candidate's window covers) and ``diagonal_scores`` reads the diagonals from them in one fancy-indexing step.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SequenceConfig:
    length: int = 0  # frames in a sequence (the current one and the robot's previous length - 1); 0: off
    velocities: tuple[float, ...] = (0.8, 1.0, 1.25)  # stored keyframes per robot frame along the diagonal
    min_frames: int = 5  # fewer pairs on a diagonal: no score


def diagonal_offsets(velocities: tuple[float, ...] | np.ndarray, length: int) -> np.ndarray:
    """(V, length) ranks back from the candidate: ``round(v * l)`` (half away from zero, not numpy's even)."""
    v = np.asarray(velocities, np.float64).reshape(-1, 1)
    return np.floor(v * np.arange(length)[None, :] + 0.5).astype(np.int64)


def diagonal_scores(windows: np.ndarray, offsets: np.ndarray, min_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Best diagonal per candidate.

    ``windows`` (K, L, W): ``windows[k, l, o]`` = similarity of the robot's ``l``-th previous frame (``l = 0``:
    the current one) to the stored frame ``o`` ranks before candidate ``k`` (``o = 0``: the candidate), NaN
    where either frame is missing. ``offsets`` (V, L') from ``diagonal_offsets`` (only its first L columns are
    read; an offset beyond the window counts as missing). Returns (score (K,), best velocity index (K,)): the
    mean of the valid entries of the best diagonal, NaN (and index -1) when no diagonal has ``min_frames``."""
    w = np.asarray(windows, np.float64)
    k, length, width = w.shape
    off = np.asarray(offsets, np.int64)[:, :length]
    if k == 0 or length == 0 or off.shape[0] == 0:
        return np.full(k, np.nan), np.full(k, -1, np.int64)
    inside = off < width
    vals = w[:, np.arange(off.shape[1])[None, :], np.minimum(off, width - 1)]  # (K, V, L)
    vals = np.where(inside[None, :, :], vals, np.nan)
    ok = np.isfinite(vals)
    count = ok.sum(axis=2)
    mean = np.where(ok, vals, 0.0).sum(axis=2) / np.maximum(count, 1)
    mean = np.where(count >= max(int(min_frames), 1), mean, -np.inf)
    best = np.argmax(mean, axis=1)
    score = mean[np.arange(k), best]
    found = np.isfinite(score)
    return np.where(found, score, np.nan), np.where(found, best, -1)


def window_ranks(ranks: np.ndarray, width: int) -> np.ndarray:
    """(K, width) stored ranks a candidate's window covers: ``rank - o`` for ``o = 0 .. width - 1`` (negative:
    before the route started, missing)."""
    return np.asarray(ranks, np.int64)[:, None] - np.arange(width)[None, :]


class SequenceHistory:
    """One robot's last ``length`` frames as the sequence score reads them: a vector per frame (None: the frame
    had none) and the mean / deviation its similarities are normalised with."""

    def __init__(self, length: int):
        self.frames: deque[tuple[np.ndarray | None, float, float]] = deque(maxlen=max(int(length), 1))

    def push(self, vector: np.ndarray | None, mean: float = 0.0, std: float = 1.0) -> None:
        self.frames.appendleft((vector, float(mean), float(std) if std > 0 else 1.0))

    def __len__(self) -> int:
        return len(self.frames)

    def clear(self) -> None:
        self.frames.clear()
