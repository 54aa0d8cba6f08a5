"""Server-side layout of the place graph for the viewer: PivotMDS (Brandes & Pich 2006, "Eigensolver methods for
progressive multidimensional scaling of large data").

Classical MDS approximated from ``k`` pivot places: hop distances from each pivot (breadth-first search,
``scipy.sparse.csgraph``), squared and double-centred, and the top two singular vectors of that n x k matrix give
the coordinates. It costs k BFS + one thin SVD: 100k places in about 7 s on the 2-core build machine, where
networkx ``spring_layout`` did not finish 10k in 30 s; a robot's route comes out as a curve and a revisit pulls the two
ends of a loop together. Each connected component is laid out on its own and the components are packed in rows,
largest first. Output: ``{node: (x, y)}`` in [0, 1]^2, y growing downwards (SVG).
"""

from __future__ import annotations

import networkx as nx
import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, shortest_path

MARGIN = 0.04


def _pivot_mds(adj: sp.csr_matrix, k: int, seed: int) -> np.ndarray:
    """(n, 2) coordinates of one connected component from ``k`` pivots (max-min farthest-point pivots)."""
    n = adj.shape[0]
    if n == 1:
        return np.zeros((1, 2))
    if n == 2:
        return np.array([[0.0, 0.0], [1.0, 0.0]])
    k = min(k, n)
    rng = np.random.default_rng(seed)
    pivots = [int(rng.integers(n))]
    dist = np.empty((k, n))
    nearest = np.full(n, np.inf)
    for i in range(k):
        dist[i] = shortest_path(adj, method="D", unweighted=True, directed=False, indices=pivots[-1])
        nearest = np.minimum(nearest, dist[i])
        if i + 1 < k:
            pivots.append(int(np.argmax(nearest)))  # farthest from the pivots so far
    c = (dist.T ** 2)  # (n, k)
    c = c - c.mean(axis=0, keepdims=True) - c.mean(axis=1, keepdims=True) + c.mean()
    c *= -0.5
    u, s, _ = np.linalg.svd(c, full_matrices=False)
    xy = u[:, :2] * s[:2]
    if xy.shape[1] < 2:
        xy = np.hstack([xy, np.zeros((n, 1))])
    # a deterministic orientation: the first pivot's side is negative on both axes
    for j in range(2):
        if xy[pivots[0], j] > 0:
            xy[:, j] *= -1
    return xy


def _unit(xy: np.ndarray) -> np.ndarray:
    lo = xy.min(axis=0)
    span = float(np.ptp(xy, axis=0).max())
    return (xy - lo) / (span if span > 0 else 1.0)


def layout(graph: nx.Graph, pivots: int = 50, seed: int = 7) -> dict[int, tuple[float, float]]:
    """Positions in [MARGIN, 1 - MARGIN]^2 for every node of ``graph`` (multi-edges and kinds ignored)."""
    nodes = list(graph.nodes)
    n = len(nodes)
    if n == 0:
        return {}
    index = {v: i for i, v in enumerate(nodes)}
    rows, cols = [], []
    for u, v in graph.edges():
        if u != v:
            rows.append(index[u])
            cols.append(index[v])
    adj = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n)).tocsr()
    adj = ((adj + adj.T) > 0).astype(np.float64)
    n_comp, labels = connected_components(adj, directed=False)
    order = np.argsort(labels, kind="stable")
    bounds = np.searchsorted(labels[order], np.arange(n_comp + 1))
    comps = [order[bounds[i]:bounds[i + 1]] for i in range(n_comp)]
    comps.sort(key=lambda m: (-len(m), int(m[0])))
    out = np.zeros((n, 2))
    # pack: each component in a square cell whose side grows with sqrt(size); rows of cells
    sides = np.array([np.sqrt(len(m)) for m in comps])
    total_w = max(float(sides[0]), float(np.sqrt((sides ** 2).sum()) * 1.2))
    x = y = row_h = 0.0
    for members, side in zip(comps, sides, strict=True):
        if x > 0 and x + side > total_w + 1e-9:
            x, y, row_h = 0.0, y + row_h, 0.0
        sub = adj[members][:, members]
        xy = _unit(_pivot_mds(sub, pivots, seed)) * side * 0.85
        out[members] = xy + [x + side * 0.075, y + side * 0.075]
        x += side
        row_h = max(row_h, side)
    out = _unit(out) * (1 - 2 * MARGIN) + MARGIN
    return {v: (round(float(out[i, 0]), 5), round(float(out[i, 1]), 5)) for i, v in enumerate(nodes)}
