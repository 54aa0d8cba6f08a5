"""Revisit decision over place hypotheses with temporal consistency (beyond the thesis; RTAB-Map-style filter).

Per robot, hypotheses are stored keyframes (index rows) with an accumulated score

    H_t(j) = e_t(j) + gamma * max { w[|d|] H_{t-1}(p) : p of j's robot, d = (seq(j) - seq(p)) - (q_t - q_{t-1}),
                                                      |d| <= max_step }

where ``e_t(j)`` is the verified evidence of keyframe j for the current frame, ``seq`` the stored keyframes'
frame numbers and ``q_t`` the current frame's number: the hypothesis is expected to advance along the mapped
route as far as the robot advanced since its previous frame (``d = 0``), give or take ``max_step`` frames.
A robot moving along a route it has mapped before sees its hypothesis advance and accumulate; one odd frame adds
one ``e`` and then decays by ``gamma`` per frame. Evidence:

    e = max(z_fused - z_floor, 0) / z_scale + max(inliers - inlier_floor, 0) / inlier_scale

(z-score of the fused retrieval similarity, RANSAC inliers of the geometric check). A revisit is declared when
the best hypothesis reaches ``threshold``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class FilterConfig:
    gamma: float = 0.9
    max_step: int = 2
    step_weights: tuple[float, ...] = (1.0, 0.5, 0.5)  # support factor for |d| = 0, 1, 2, ... (last one repeats)
    z_floor: float = 1.0
    z_scale: float = 3.0
    inlier_floor: float = 10.0
    inlier_scale: float = 50.0
    threshold: float = 14.0
    keep: int = 64  # hypotheses carried to the next frame


def evidence(z: np.ndarray, inliers: np.ndarray, config: FilterConfig) -> np.ndarray:
    c = config
    return (np.maximum(np.asarray(z, np.float64) - c.z_floor, 0.0) / c.z_scale
            + np.maximum(np.asarray(inliers, np.float64) - c.inlier_floor, 0.0) / c.inlier_scale)


@dataclass
class Hypotheses:
    rows: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    robot: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    rank: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    seq: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    score: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float64))


class TemporalFilter:
    """One robot's hypotheses; ``update`` is vectorised over candidates x previous hypotheses."""

    def __init__(self, config: FilterConfig | None = None):
        self.config = config or FilterConfig()
        self.prev = Hypotheses()
        self.query_seq: int | None = None

    def reset(self) -> None:
        self.prev = Hypotheses()
        self.query_seq = None

    def predicted(self) -> list[tuple[int, int]]:
        """(robot code, rank) keyframes the strongest previous hypotheses move to (to be scored as candidates)."""
        p = self.prev
        if len(p.rows) == 0:
            return []
        top = np.argsort(-p.score)[:8]
        return [(int(p.robot[i]), int(p.rank[i]) + d) for i in top for d in range(-1, self.config.max_step + 1)]

    def support(self, robot: np.ndarray, seq: np.ndarray, query_seq: int) -> np.ndarray:
        p = self.prev
        if len(p.rows) == 0 or len(robot) == 0 or self.query_seq is None:
            return np.zeros(len(robot))
        d = np.abs((seq[:, None] - p.seq[None, :]) - (query_seq - self.query_seq))
        ok = (robot[:, None] == p.robot[None, :]) & (d <= self.config.max_step)
        w = np.asarray(self.config.step_weights, np.float64)
        factor = w[np.minimum(d, len(w) - 1)]
        return np.where(ok, p.score[None, :] * factor, 0.0).max(axis=1)

    def update(self, rows: np.ndarray, robot: np.ndarray, rank: np.ndarray, seq: np.ndarray, e: np.ndarray,
               query_seq: int) -> np.ndarray:
        """Accumulated scores H for the candidate rows; they become the hypotheses of the next frame."""
        seq = np.asarray(seq, np.int64)
        h = np.asarray(e, np.float64) + self.config.gamma * self.support(np.asarray(robot), seq, int(query_seq))
        keep = np.argsort(-h)[: self.config.keep]
        self.prev = Hypotheses(np.asarray(rows)[keep], np.asarray(robot)[keep], np.asarray(rank)[keep], seq[keep],
                               h[keep])
        self.query_seq = int(query_seq)
        return h
