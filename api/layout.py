"""Server-side layout of the place graph for the viewer: PivotMDS (Brandes & Pich 2006, "Eigensolver methods for
progressive multidimensional scaling of large data").

Classical MDS approximated from ``k`` pivot places: hop distances from each pivot (breadth-first search,
``scipy.sparse.csgraph``), squared and double-centred, and the top two singular vectors of that n x k matrix give
the coordinates. It costs k BFS + one thin SVD: 100k places in about 7 s on the 2-core build machine, where
networkx ``spring_layout`` did not finish 10k in 30 s; a robot's route comes out as a curve and a revisit pulls the two
ends of a loop together. Each connected component is laid out on its own and the components are packed in rows,
largest first: each in its own units, where its median edge is 1 long, in a box with room for all its nodes at the
minimum spacing and a margin of half a spacing.

MDS puts places with the same hop distances to every pivot on one spot (a dead end's two sides, a star's
leaves), so a collision pass follows (``resolve_collisions``): pairs closer than ``min_distance`` (found with a
k-d tree) are pushed apart, each node kept in its component's cell, and the few still too close after that get
the nearest free spot on a spiral around where MDS put them. Output: ``{node: (x, y)}`` in [0, 1]^2, y growing
downwards (SVG), no two nodes closer than the spacing ``layout_with_spacing`` returns (the viewer sizes its
circles by it).
"""

from __future__ import annotations

import networkx as nx
import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, shortest_path
from scipy.spatial import cKDTree

MARGIN = 0.04
#: the minimum distance between two drawn nodes, in units of the mean node spacing of a component
SPACING = 0.6
#: golden-angle spiral of candidate offsets (in min_distance units) for a node that the push left colliding
_SPIRAL = [(0.0, 0.0)] + [(np.sqrt(i) * np.cos(i * 2.39996), np.sqrt(i) * np.sin(i * 2.39996)) for i in range(1, 400)]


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


def _push_apart(xy: np.ndarray, d: float, lo: np.ndarray, hi: np.ndarray, iterations: int) -> np.ndarray:
    """Vectorised pushes: every pair closer than ``d`` moves apart by its overlap (split between the two, damped
    by how many pairs a point is in), each point clipped to its box; stops when no pair is left."""
    n = len(xy)
    for it in range(iterations):
        pairs = cKDTree(xy).query_pairs(d * 0.999, output_type="ndarray")
        if len(pairs) == 0:
            break
        a, b = pairs[:, 0], pairs[:, 1]
        delta = xy[b] - xy[a]
        dist = np.hypot(delta[:, 0], delta[:, 1])
        same = dist < 1e-12  # exactly stacked: a deterministic direction per pair
        angle = (a * 0.618034 + b * 0.414214 + it * 0.1) * 2 * np.pi
        delta[same] = np.c_[np.cos(angle[same]), np.sin(angle[same])]
        dist[same] = 1.0
        push = (delta / dist[:, None]) * ((d - np.where(same, 0.0, dist)) * 0.5)[:, None]
        move = np.zeros_like(xy)
        np.add.at(move, a, -push)
        np.add.at(move, b, push)
        count = np.bincount(np.concatenate([a, b]), minlength=n).clip(1)[:, None]
        xy = np.clip(xy + move / np.sqrt(count), lo, hi)
    return xy


def _destack(xy: np.ndarray, d: float) -> np.ndarray:
    """Points on (nearly) one spot, e.g. a star's leaves that MDS cannot tell apart, spread on a small spiral around
    it (pushes cannot separate a stack: their directions cancel)."""
    keys = np.floor(xy / (d * 0.05)).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    if counts.max() < 2:
        return xy
    order = np.argsort(inverse, kind="stable")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    rank = np.empty(len(xy), np.int64)
    rank[order] = np.arange(len(xy)) - starts[inverse[order]]
    angle = rank * 2.39996
    radius = np.sqrt(rank) * d * 1.05
    return xy + np.c_[np.cos(angle), np.sin(angle)] * radius[:, None]


def _colliding(xy: np.ndarray, d: float) -> np.ndarray:
    """Indices of the points whose nearest neighbour is closer than ``d`` (k-d tree, O(n log n) however dense)."""
    dist, _ = cKDTree(xy).query(xy, k=2)
    return np.flatnonzero(dist[:, 1] < d * 0.999)


def _spiral_place(xy: np.ndarray, crowded: np.ndarray, d: float, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Greedily give each crowded point the nearest free spot of a golden-angle spiral around it (a hash grid of
    cell ``d`` holds the placed points)."""
    keep = np.ones(len(xy), bool)
    keep[crowded] = False
    cell: dict[tuple[int, int], list[int]] = {}
    for i in np.flatnonzero(keep):
        cell.setdefault((int(xy[i, 0] // d), int(xy[i, 1] // d)), []).append(i)

    def free(p: np.ndarray) -> bool:
        cx, cy = int(p[0] // d), int(p[1] // d)
        return not any(np.hypot(*(xy[j] - p)) < d * 0.999 for gx in (cx - 1, cx, cx + 1)
                       for gy in (cy - 1, cy, cy + 1) for j in cell.get((gx, gy), ()))

    for i in crowded:
        for ox, oy in _SPIRAL:
            p = np.clip(xy[i] + (ox * d, oy * d), lo[i], hi[i])
            if free(p):
                xy[i] = p
                break
        cell.setdefault((int(xy[i, 0] // d), int(xy[i, 1] // d)), []).append(i)
    return xy


def _rank_grid(xy: np.ndarray, d: float, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The points on a grid of cells at least ``d`` wide filling their box, keeping their order: columns by x,
    within a column rows by y (no two closer than ``d``, whatever the input)."""
    m = len(xy)
    (x0, y0), (x1, y1) = lo, hi
    w, h = max(x1 - x0, d), max(y1 - y0, d)
    cols = max(1, min(m, int(round(np.sqrt(m * w / h)))))
    rows = int(np.ceil(m / cols))
    cw, ch = max(w / cols, d), max(h / rows, d)
    out = np.empty_like(xy)
    by_x = np.argsort(xy[:, 0], kind="stable")
    for c in range(cols):
        col = by_x[c * rows:(c + 1) * rows]
        col = col[np.argsort(xy[col, 1], kind="stable")]
        out[col, 0] = x0 + (c + 0.5) * cw
        out[col, 1] = y0 + (np.arange(len(col)) + 0.5) * ch
    return out


def resolve_collisions(xy: np.ndarray, min_distance: float, lo: np.ndarray, hi: np.ndarray,
                       groups: np.ndarray | None = None, iterations: int = 200) -> np.ndarray:
    """Move points apart until no two are closer than ``min_distance``, point i staying in the box
    ``lo[i]..hi[i]`` (each ``(n, 2)``; points of one group share a box). Vectorised pushes first; a few points
    left colliding take the nearest free spot of a spiral; a group still crowded after that (MDS put many of its
    points on one spot) is laid on a grid in its box, in the order of its points."""
    xy = np.clip(np.asarray(xy, np.float64).copy(), lo, hi)
    n = len(xy)
    if n < 2 or min_distance <= 0:
        return xy
    d = float(min_distance)
    xy = np.clip(_destack(xy, d), lo, hi)
    crowded = _colliding(xy, d)
    for _ in range(0, iterations, 20):  # pushes while they make progress
        if len(crowded) == 0:
            break
        xy = _push_apart(xy, d, lo, hi, 20)
        before, crowded = len(crowded), _colliding(xy, d)
        if len(crowded) > 0.95 * before and len(crowded) > 300:  # a dense core: pushes diffuse too slowly
            break
    if 0 < len(crowded) <= 300:
        xy = _spiral_place(xy, crowded, d, lo, hi)
        crowded = _colliding(xy, d)
    if len(crowded):
        groups = np.zeros(n, np.int64) if groups is None else np.asarray(groups)
        for g in np.unique(groups[crowded]):
            members = np.flatnonzero(groups == g)
            xy[members] = _rank_grid(xy[members], d, lo[members[0]], hi[members[0]])
    return xy


def layout_with_spacing(graph: nx.Graph, pivots: int = 50, seed: int = 7
                        ) -> tuple[dict[int, tuple[float, float]], float]:
    """``layout(graph)`` and the minimum distance between two of its nodes (the viewer draws circles below half
    of it)."""
    return _layout(graph, pivots, seed)


def layout(graph: nx.Graph, pivots: int = 50, seed: int = 7) -> dict[int, tuple[float, float]]:
    """Positions in [MARGIN, 1 - MARGIN]^2 for every node of ``graph`` (multi-edges and kinds ignored), no two
    closer than the spacing ``layout_with_spacing`` returns."""
    return _layout(graph, pivots, seed)[0]


def _layout(graph: nx.Graph, pivots: int = 50, seed: int = 7) -> tuple[dict[int, tuple[float, float]], float]:
    nodes = list(graph.nodes)
    n = len(nodes)
    if n == 0:
        return {}, 0.0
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
    lo = np.zeros((n, 2))
    hi = np.zeros((n, 2))
    # each component in its own units, where its median edge is 1 long (so one node spacing is about 1), in a box
    # with room for every node at SPACING; boxes packed in rows (shelves), largest component first
    boxes = []
    for members in comps:
        sub = adj[members][:, members].tocoo()
        xy = _pivot_mds(sub.tocsr(), pivots, seed)
        lengths = np.hypot(*(xy[sub.row] - xy[sub.col]).T) if sub.nnz else np.zeros(0)
        lengths = lengths[lengths > 1e-9]
        xy = xy / (float(np.median(lengths)) if len(lengths) else 1.0)
        xy -= xy.min(axis=0)
        w, h = np.ptp(xy, axis=0) if len(members) > 1 else (0.0, 0.0)
        need = 1.6 * len(members) * SPACING ** 2  # area for the members at SPACING (hexagonal packing ~0.87 d^2)
        if w * h < need:
            if min(w, h) * max(w, h, 1e-9) < need and max(w, h) >= np.sqrt(need):
                grow = need / max(w, h)  # a long thin component: widen the short side only
                if w >= h:
                    xy[:, 1] += (grow - h) / 2
                    h = grow
                else:
                    xy[:, 0] += (grow - w) / 2
                    w = grow
            else:
                side = np.sqrt(need)
                xy += [(max(side, w) - w) / 2, (max(side, h) - h) / 2]
                w, h = max(side, w), max(side, h)
        boxes.append((members, xy, float(w) + 1.0, float(h) + 1.0))  # + half a spacing of margin all round
    total_w = max(max(b[2] for b in boxes), float(np.sqrt(sum(b[2] * b[3] for b in boxes))) * 1.2)
    x = y = row_h = 0.0
    for members, xy, bw, bh in boxes:
        if x > 0 and x + bw > total_w + 1e-9:
            x, y, row_h = 0.0, y + row_h, 0.0
        out[members] = xy + [x + 0.5, y + 0.5]
        lo[members] = [x + 0.5, y + 0.5]
        hi[members] = [x + bw - 0.5, y + bh - 0.5]
        x += bw
        row_h = max(row_h, bh)
    # to [MARGIN, 1 - MARGIN]^2 by one scale for both axes, so a spacing is the same length everywhere
    origin = lo.min(axis=0)
    span = float(np.ptp(np.vstack([lo, hi]), axis=0).max()) or 1.0
    scale = (1 - 2 * MARGIN) / span
    to_unit = lambda a: (a - origin) * scale + MARGIN  # noqa: E731
    spacing = SPACING * scale
    groups = np.empty(n, np.int64)
    for g, (members, *_rest) in enumerate(boxes):
        groups[members] = g
    # pushes keep the MDS picture but cost ~0.5 ms per node; beyond 20k places a crowded component goes straight
    # to the grid (100k places: the layout stays a few seconds)
    out = resolve_collisions(to_unit(out), spacing, to_unit(lo), to_unit(hi), groups,
                             iterations=200 if n <= 20000 else 0)
    pos = {v: (round(float(out[i, 0]), 6), round(float(out[i, 1]), 6)) for i, v in enumerate(nodes)}
    return pos, float(spacing * 0.995 - 2e-6)  # rounding to 6 decimals moves a pair by at most 1.5e-6
