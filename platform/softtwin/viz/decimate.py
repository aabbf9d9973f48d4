"""Vertex-clustering decimation of the skinned mesh, computed once per topology on the rest pose.

The viz stage sends the mesh as a TRIANGLE_LIST (three points per triangle, no index buffer),
so its size is what a viewer pays per frame: a few thousand points instead of the 10-100 k
vertices the skin stage deforms. Clustering on a grid keeps any topology (a procedural bellows,
an imported glTF) and yields a subset of the skinned vertices, so a decimated frame is a gather
of the skin stage's own output, never a second skinning.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Decimation:
    """`vertex_indices[k]`: the full-mesh vertex that stands for cluster k; `triangles`: (T, 3)
    indices into `vertex_indices`, counter-clockwise as in the full mesh."""

    vertex_indices: np.ndarray
    triangles: np.ndarray
    cell_mm: float

    @property
    def n_points(self) -> int:
        return int(self.triangles.size)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_corners", self.vertex_indices[self.triangles].ravel())

    def gather(self, positions: np.ndarray) -> np.ndarray:
        """(3 T, 3) TRIANGLE_LIST points of one frame of full-mesh positions (N, 3)."""
        return positions[self._corners]


def _cluster(rest: np.ndarray, triangles: np.ndarray, cell_mm: float) -> tuple[np.ndarray, np.ndarray]:
    cells = np.floor((rest - rest.min(axis=0)) / cell_mm).astype(np.int64)
    dims = cells.max(axis=0) + 1
    _, cluster = np.unique((cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2], return_inverse=True)
    cluster = cluster.ravel()
    k = int(cluster.max()) + 1
    counts = np.bincount(cluster, minlength=k).astype(np.float64)
    centres = np.stack([np.bincount(cluster, weights=rest[:, d], minlength=k) for d in range(3)], axis=1)
    centres /= counts[:, None]
    # the representative of a cluster is its vertex nearest the cluster's mean
    dist = np.einsum("ij,ij->i", rest - centres[cluster], rest - centres[cluster])
    order = np.lexsort((dist, cluster))
    first = np.ones(order.size, dtype=bool)
    first[1:] = cluster[order][1:] != cluster[order][:-1]
    reps = order[first]
    tri = cluster[triangles]
    keep = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
    tri = tri[keep]
    # one triangle per set of three clusters (the first seen keeps its winding)
    s = np.sort(tri, axis=1)
    _, unique_rows = np.unique((s[:, 0] * k + s[:, 1]) * k + s[:, 2], return_index=True)
    tri = tri[np.sort(unique_rows)]
    used, tri = np.unique(tri, return_inverse=True)
    return reps[used], tri.reshape(-1, 3).astype(np.int64)


def decimate(rest_positions_mm: np.ndarray, triangles: np.ndarray, max_triangles: int) -> Decimation:
    """The finest grid clustering with at most `max_triangles` triangles (bisection on the cell size).

    A mesh that already has few enough triangles is kept whole.
    """
    rest = np.asarray(rest_positions_mm, dtype=np.float64).reshape(-1, 3)
    tri = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if max_triangles < 1:
        raise ValueError("max_triangles must be at least 1")
    if tri.size and (tri.min() < 0 or tri.max() >= rest.shape[0]):
        raise ValueError(f"triangle indices outside 0..{rest.shape[0] - 1}")
    if tri.shape[0] <= max_triangles:
        used, inverse = np.unique(tri, return_inverse=True)
        return Decimation(used, inverse.reshape(-1, 3), 0.0)
    # a clustered surface has about two triangles per cell it crosses: start near that cell size
    a, b, c = rest[tri[:, 0]], rest[tri[:, 1]], rest[tri[:, 2]]
    area = 0.5 * float(np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())
    extent = float(np.ptp(rest, axis=0).max())
    guess = min(max((2.0 * area / max_triangles) ** 0.5, extent / 1000.0), extent)
    if tri.shape[0] > 30 * max_triangles:
        # a dense mesh: one pass at a quarter of the cell size, then search on that proxy (cheap), its
        # representatives mapped back to the full mesh's vertices
        proxy_reps, proxy_tri = _cluster(rest, tri, guess / 4.0)
        if proxy_tri.shape[0] > max_triangles:
            found = _search(rest[proxy_reps], proxy_tri, max_triangles, guess, extent)
            return Decimation(proxy_reps[found.vertex_indices], found.triangles, found.cell_mm)
    return _search(rest, tri, max_triangles, guess, extent)


def _search(rest: np.ndarray, tri: np.ndarray, max_triangles: int, guess: float, extent: float) -> Decimation:
    lo, hi = guess / 2.0, guess * 2.0
    best = _cluster(rest, tri, hi)
    while best[1].shape[0] > max_triangles and hi < extent * 4:
        lo, hi = hi, hi * 2.0
        best = _cluster(rest, tri, hi)
    best_cell = hi
    for _ in range(12):
        mid = (lo * hi) ** 0.5
        reps, small = _cluster(rest, tri, mid)
        if small.shape[0] <= max_triangles:
            best, best_cell, hi = (reps, small), mid, mid
        else:
            lo = mid
        if hi / lo < 1.05:
            break
    return Decimation(best[0], best[1], best_cell)
