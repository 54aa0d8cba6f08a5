"""Semantic descriptor of a frame (thesis 4.1.6): its clusters (size, centroid, quadrant) and their relations.

Every cluster's relation to every other cluster is one of 8 compass tags (4.1.6.2, Fig. 4.9-4.11), read from the
centroids: ``relations[i, j]`` is where cluster ``i`` lies *relative to* cluster ``j`` ("i is left of j"). With
``dx = x_i - x_j`` and ``dy = y_i - y_j`` (image rows grow downwards), the angle ``atan2(-dy, dx)`` is quantised to
the nearest multiple of 45 degrees (sectors of 45 degrees centred on the 8 directions): 0 right, 45 top&right,
90 top, 135 top&left, 180 left, 225 bottom&left, 270 bottom, 315 bottom&right. Coincident centroids (possible when
one cluster surrounds another) count as RIGHT (angle 0). The diagonal of ``relations`` is -1.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from .clusters import Cluster, find_clusters


class CompassTag(IntEnum):
    LEFT = 0
    TOP_LEFT = 1
    TOP = 2
    TOP_RIGHT = 3
    RIGHT = 4
    BOTTOM_RIGHT = 5
    BOTTOM = 6
    BOTTOM_LEFT = 7

    @property
    def angle(self) -> float:
        """Fig. 4.13: the tag as an angle in degrees (right = 0, counter-clockwise)."""
        return float(tag_angles(np.array([int(self)]))[0])


def tag_angles(tags: np.ndarray) -> np.ndarray:
    """Angles in degrees of CompassTag values (Fig. 4.13): ``(180 - 45 * tag) mod 360``."""
    return np.mod(180.0 - 45.0 * np.asarray(tags, dtype=np.float64), 360.0)


def relation_tags(centroids: np.ndarray) -> np.ndarray:
    """(k, k) int8 compass tag of cluster i relative to cluster j from (k, 2) centroids (x, y); -1 on the diagonal."""
    c = np.asarray(centroids, dtype=np.float64).reshape(-1, 2)
    k = len(c)
    dx = c[:, None, 0] - c[None, :, 0]
    dy = c[:, None, 1] - c[None, :, 1]
    ang = np.degrees(np.arctan2(-dy, dx))  # (-180, 180], 0 = right, 90 = top
    sector = np.mod(np.rint(ang / 45.0).astype(np.int64), 8)  # 0 right, 1 top-right, ... (counter-clockwise)
    tags = np.mod(4 - sector, 8).astype(np.int8)
    tags[np.arange(k), np.arange(k)] = -1
    return tags


@dataclass(frozen=True)
class SemanticDescriptor:
    grid_shape: tuple[int, int]  # (rows, cols)
    clusters: tuple[Cluster, ...]
    relations: np.ndarray = field(compare=False)  # (k, k) int8 CompassTag of cluster i relative to j; -1 diagonal

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SemanticDescriptor):
            return NotImplemented
        return (
            self.grid_shape == other.grid_shape
            and self.clusters == other.clusters
            and np.array_equal(self.relations, other.relations)
        )

    __hash__ = None  # type: ignore[assignment]

    @property
    def n_clusters(self) -> int:
        return len(self.clusters)

    @property
    def clustered_patches(self) -> int:
        """Total number of patches in clusters: the frame's "size" in the comparison (eq. 4.21)."""
        return sum(c.size for c in self.clusters)

    def quadrants(self) -> np.ndarray:
        """(k, 2) float quadrant coordinates (qx, qy) of the clusters."""
        return np.array([c.quadrant for c in self.clusters], dtype=np.float64).reshape(-1, 2)

    def centroids(self) -> np.ndarray:
        return np.array([c.centroid for c in self.clusters], dtype=np.float64).reshape(-1, 2)

    def to_dict(self) -> dict:
        return {
            "grid_shape": list(self.grid_shape),
            "clusters": [c.to_dict() for c in self.clusters],
            "relations": np.asarray(self.relations, dtype=np.int64).tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> SemanticDescriptor:
        clusters = tuple(Cluster.from_dict(c) for c in d["clusters"])
        k = len(clusters)
        rel = np.asarray(d.get("relations", []), dtype=np.int8).reshape(k, k)
        return cls(grid_shape=(int(d["grid_shape"][0]), int(d["grid_shape"][1])), clusters=clusters, relations=rel)


def describe_clusters(clusters: list[Cluster] | tuple[Cluster, ...], grid_shape: tuple[int, int]) -> SemanticDescriptor:
    clusters = tuple(clusters)
    cent = np.array([c.centroid for c in clusters], dtype=np.float64).reshape(-1, 2)
    return SemanticDescriptor(grid_shape=tuple(grid_shape), clusters=clusters, relations=relation_tags(cent))


def describe(category_grid: np.ndarray, min_size: int = 2) -> SemanticDescriptor:
    """Semantic descriptor of a (rows, cols) category grid (thesis 4.1.5-4.1.6)."""
    g = np.asarray(category_grid)
    return describe_clusters(find_clusters(g, min_size=min_size), (int(g.shape[0]), int(g.shape[1])))
