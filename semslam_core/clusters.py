"""Clusters of categories (thesis 4.1.5, eq. 4.19-4.20, Fig. 4.7).

Patches of the same category that are 4-connected (vertical / horizontal neighbours, not diagonal; Fig. 4.5) form a
cluster. The connected components come from ``scipy.sparse.csgraph.connected_components`` over the graph of
equal-category 4-neighbours (the library replaces the thesis' breadcrumb walk). Clusters smaller than ``min_size``
(default 2: single patches are trivial, 4.1.6) are dropped; patches with category ``-1`` (unknown, from a
non-learning lookup) never join a cluster.

Coordinates: patch ``(row r, column c)`` has centre ``(x, y) = (c, r)`` (0-based patch units); a cluster's centroid
is the mean of its members' coordinates (eq. 4.19-4.20). The grid is divided into 3 x 3 quadrants (Fig. 4.7): the
centroid's quadrant is ``q = floor((coordinate + 0.5) * 3 / extent) + 1`` along each axis (clamped to 1..3), so an
8-column grid splits its columns 3 / 2 / 3 and a 5-row grid its rows 2 / 1 / 2; ``quadrant = (qx, qy)`` with
``(1, 1)`` top left and ``(3, 3)`` bottom right. Clusters are listed in order of their first (row-major) patch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components


@dataclass(frozen=True)
class Cluster:
    category: int
    size: int
    centroid: tuple[float, float]  # (x = column, y = row) in patch coordinates, eq. 4.19-4.20
    quadrant: tuple[int, int]  # (qx, qy) in 1..3, Fig. 4.7
    patches: tuple[int, ...]  # flat row-major patch indices

    def to_dict(self) -> dict:
        return {
            "category": self.category,
            "size": self.size,
            "centroid": list(self.centroid),
            "quadrant": list(self.quadrant),
            "patches": list(self.patches),
        }

    @classmethod
    def from_dict(cls, d: dict) -> Cluster:
        return cls(
            category=int(d["category"]),
            size=int(d["size"]),
            centroid=(float(d["centroid"][0]), float(d["centroid"][1])),
            quadrant=(int(d["quadrant"][0]), int(d["quadrant"][1])),
            patches=tuple(int(p) for p in d["patches"]),
        )


def quadrant_of(x: float, y: float, rows: int, cols: int) -> tuple[int, int]:
    """Quadrant ``(qx, qy)`` in 1..3 of a point in patch coordinates (Fig. 4.7)."""
    qx = min(2, max(0, int(np.floor((x + 0.5) * 3.0 / cols)))) + 1
    qy = min(2, max(0, int(np.floor((y + 0.5) * 3.0 / rows)))) + 1
    return qx, qy


def label_components(category_grid: np.ndarray) -> np.ndarray:
    """(rows, cols) component label per patch: 4-connected equal categories share a label (-1 for category -1)."""
    g = np.asarray(category_grid)
    if g.ndim != 2 or g.size == 0:
        raise ValueError(f"category grid must be a non-empty 2-D array, got shape {g.shape}")
    rows, cols = g.shape
    idx = np.arange(rows * cols).reshape(rows, cols)
    valid = g >= 0
    h = (g[:, :-1] == g[:, 1:]) & valid[:, :-1]
    v = (g[:-1, :] == g[1:, :]) & valid[:-1, :]
    src = np.concatenate([idx[:, :-1][h], idx[:-1, :][v]])
    dst = np.concatenate([idx[:, 1:][h], idx[1:, :][v]])
    n = rows * cols
    adj = coo_matrix((np.ones(len(src), dtype=np.int8), (src, dst)), shape=(n, n)).tocsr()
    _, labels = connected_components(adj, directed=False)
    labels = labels.reshape(rows, cols)
    labels[~valid] = -1
    return labels


def find_clusters(category_grid: np.ndarray, min_size: int = 2) -> list[Cluster]:
    """4-connected same-category clusters of at least ``min_size`` patches (thesis 4.1.5, eq. 4.19-4.20)."""
    g = np.asarray(category_grid)
    labels = label_components(g)
    rows, cols = g.shape
    flat = labels.ravel()
    valid = flat >= 0
    if not valid.any():
        return []
    lab = flat[valid]
    pidx = np.flatnonzero(valid)
    order = np.argsort(lab, kind="stable")  # patches grouped by label, row-major inside each group
    lab_sorted = lab[order]
    p_sorted = pidx[order]
    starts = np.flatnonzero(np.r_[True, lab_sorted[1:] != lab_sorted[:-1]])
    ends = np.r_[starts[1:], len(lab_sorted)]
    out: list[tuple[int, Cluster]] = []
    gflat = g.ravel()
    for s, e in zip(starts, ends, strict=True):
        size = int(e - s)
        if size < min_size:
            continue
        members = p_sorted[s:e]
        ys, xs = np.divmod(members, cols)
        cx, cy = float(xs.mean()), float(ys.mean())
        out.append(
            (
                int(members[0]),
                Cluster(
                    category=int(gflat[members[0]]),
                    size=size,
                    centroid=(cx, cy),
                    quadrant=quadrant_of(cx, cy, rows, cols),
                    patches=tuple(int(m) for m in members),
                ),
            )
        )
    out.sort(key=lambda t: t[0])
    return [c for _, c in out]
