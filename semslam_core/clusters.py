"""Clusters of categories (thesis 4.1.5, eq. 4.19-4.20, Fig. 4.7).

Patches of the same category that are 4-connected (vertical / horizontal neighbours, not diagonal; Fig. 4.5) form a
cluster. The connected components come from OpenCV (one ``cv2.connectedComponents`` call, connectivity 4, see
``label_components``), replacing the thesis' breadcrumb walk. Clusters smaller than ``min_size``
(default 2: single patches are trivial, 4.1.6) are dropped; patches with category ``-1`` (unknown, from a
non-learning lookup) never join a cluster.

Coordinates: patch ``(row r, column c)`` has centre ``(x, y) = (c, r)`` (0-based patch units); a cluster's centroid
is the mean of its members' coordinates (eq. 4.19-4.20). The grid is divided into 3 x 3 quadrants (Fig. 4.7): the
centroid's quadrant is ``q = floor((coordinate + 0.5) * 3 / extent) + 1`` along each axis (clamped to 1..3), so an
8-column grid splits its columns 3 / 2 / 3 and a 5-row grid its rows 2 / 1 / 2; ``quadrant = (qx, qy)`` with
``(1, 1)`` top left and ``(3, 3)`` bottom right. Clusters are listed in order of their first (row-major) patch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np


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
    qx = min(2, max(0, math.floor((x + 0.5) * 3.0 / cols))) + 1
    qy = min(2, max(0, math.floor((y + 0.5) * 3.0 / rows))) + 1
    return qx, qy


def label_components(category_grid: np.ndarray) -> np.ndarray:
    """(rows, cols) int32 component label per patch: 4-connected equal categories share a label, labels are
    numbered from 0 in order of first (row-major) patch; -1 where the category is -1 (unknown).

    One ``cv2.connectedComponents(connectivity=4)`` call on a (2 rows - 1) x (2 cols - 1) image: patch ``(r, c)``
    is pixel ``(2r, 2c)``, and the pixel between two 4-neighbouring patches is set only when their categories are
    equal, so image components are exactly the equal-category patch components."""
    g = np.asarray(category_grid)
    if g.ndim != 2 or g.size == 0:
        raise ValueError(f"category grid must be a non-empty 2-D array, got shape {g.shape}")
    rows, cols = g.shape
    valid = g >= 0
    img = np.zeros((2 * rows - 1, 2 * cols - 1), dtype=np.uint8)
    img[::2, ::2] = valid
    img[::2, 1::2] = (g[:, :-1] == g[:, 1:]) & valid[:, :-1]
    img[1::2, ::2] = (g[:-1, :] == g[1:, :]) & valid[:-1, :]
    _, lab = cv2.connectedComponents(img, connectivity=4, ltype=cv2.CV_32S)
    labels = lab[::2, ::2] - 1  # background (unknown patches) -> -1
    # renumber by first patch so the order is defined here, not by the labelling algorithm
    flat = labels.ravel()
    ok = flat >= 0
    if ok.any():
        _, first, inverse = np.unique(flat[ok], return_index=True, return_inverse=True)
        rank = np.empty(len(first), dtype=np.int32)
        rank[np.argsort(first, kind="stable")] = np.arange(len(first), dtype=np.int32)
        flat[ok] = rank[inverse]
    return np.ascontiguousarray(labels, dtype=np.int32)


def find_clusters(category_grid: np.ndarray, min_size: int = 2) -> list[Cluster]:
    """4-connected same-category clusters of at least ``min_size`` patches (thesis 4.1.5, eq. 4.19-4.20)."""
    g = np.asarray(category_grid)
    labels = label_components(g).ravel()
    rows, cols = g.shape
    valid = labels >= 0
    if not valid.any():
        return []
    lab = labels[valid]
    pidx = np.flatnonzero(valid)
    n = int(lab.max()) + 1
    sizes = np.bincount(lab, minlength=n)
    ys, xs = np.divmod(pidx, cols)
    cx = np.bincount(lab, weights=xs, minlength=n) / np.maximum(sizes, 1)
    cy = np.bincount(lab, weights=ys, minlength=n) / np.maximum(sizes, 1)
    order = np.argsort(lab, kind="stable")  # patches grouped by label, row-major within a label
    bounds = np.concatenate([[0], np.cumsum(sizes)])
    gflat = g.ravel()
    out = []
    for c in np.flatnonzero(sizes >= min_size).tolist():  # labels are numbered by first patch
        members = pidx[order[bounds[c] : bounds[c + 1]]]
        x, y = float(cx[c]), float(cy[c])
        out.append(
            Cluster(
                category=int(gflat[members[0]]),
                size=int(sizes[c]),
                centroid=(x, y),
                quadrant=quadrant_of(x, y, rows, cols),
                patches=tuple(members.tolist()),
            )
        )
    return out
