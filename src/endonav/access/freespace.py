"""Free space of one nasal side as a 26-connected navigation graph.

The tip may be where the airway's signed distance ``φ`` (``Anatomy.sdf``,
edt at the true voxel spacing, positive in air) is at least ``d_min`` = scope
radius + margin, inside the approach side's airway (its cavity, nostril,
exterior slab and the shared nasopharynx), and connected to that nostril.

Planning runs on a lattice that subsamples the voxel grid by an integer
stride per axis (about ``grid_step_mm``; 1 mm by default), so a pass plans on
some 10⁴–10⁵ nodes instead of millions of voxels. Clearance is never
judged on the lattice alone: a node is free when the SDF voxel under it
(exact, no interpolation) is ≥ ``d_min``, and an edge is kept only when the
trilinear SDF sampled along it at ≤ ¼ voxel stays ≥ ``d_min``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph
from scipy.spatial import cKDTree

from endonav.anatomy.ontology import Side
from endonav.errors import EndoNavError


@dataclass(frozen=True)
class FreeSpace:
    """Navigation graph of the free space reachable from one nostril.

    Attributes
    ----------
    side : {"left", "right"}
    clearance_mm : float
        ``d_min``: required SDF value at the tip.
    stride : ndarray of int, shape (3,)
        Lattice stride in voxels along i, j, k.
    nodes_ijk : ndarray of int, shape (N, 3)
        Voxel index of each node.
    nodes_mm : ndarray, shape (N, 3)
        World position of each node.
    graph : scipy.sparse.csr_matrix, shape (N, N)
        Symmetric edge lengths in mm (26-connectivity on the lattice).
    entry_node : int
        Node nearest the nostril centre (the component was grown from it).
    build_s : float
        Time it took to build, seconds.
    """

    side: Side
    clearance_mm: float
    stride: np.ndarray
    nodes_ijk: np.ndarray
    nodes_mm: np.ndarray
    graph: sparse.csr_matrix
    entry_node: int
    build_s: float = 0.0
    _cache: dict = field(default_factory=dict, repr=False, compare=False)  # its own lookups (k-d tree, lists)

    @property
    def n_nodes(self) -> int:
        return len(self.nodes_mm)

    @property
    def n_edges(self) -> int:
        return int(self.graph.nnz // 2)

    @property
    def kdtree(self) -> cKDTree:
        if "kdtree" not in self._cache:
            self._cache["kdtree"] = cKDTree(self.nodes_mm)
        return self._cache["kdtree"]

    @property
    def adjacency_lists(self) -> tuple[list, list, list]:
        """CSR arrays as Python lists (``indptr``, ``indices``, ``weights``) for the A* inner loop."""
        if "lists" not in self._cache:
            g = self.graph
            self._cache["lists"] = (g.indptr.tolist(), g.indices.tolist(), g.data.tolist())
        return self._cache["lists"]

    def to_json(self) -> dict:
        return {
            "side": self.side,
            "clearance_mm": self.clearance_mm,
            "stride": [int(s) for s in self.stride],
            "n_nodes": self.n_nodes,
            "n_edges": self.n_edges,
            "entry_node_mm": [float(v) for v in self.nodes_mm[self.entry_node]],
            "build_s": self.build_s,
        }


def segment_clearance(anatomy, a_mm: np.ndarray, b_mm: np.ndarray, step_mm: float | None = None) -> np.ndarray:
    """Minimum trilinear SDF along straight segments, sampled at ≤ ``step_mm`` (default ¼ voxel).

    Parameters
    ----------
    a_mm, b_mm : ndarray, shape (M, 3)
        Segment end points (world mm).

    Returns
    -------
    ndarray, shape (M,)
        Minimum SDF over the samples of each segment (ends included).
    """
    a = np.atleast_2d(np.asarray(a_mm, dtype=float))
    b = np.atleast_2d(np.asarray(b_mm, dtype=float))
    if len(a) == 0:
        return np.zeros(0)
    h = float(step_mm or 0.25 * anatomy.spacing_mm.min())
    length = np.linalg.norm(b - a, axis=1)
    n = np.maximum(1, np.ceil(length / h).astype(int))
    seg = np.repeat(np.arange(len(a)), n + 1)
    start = np.concatenate([[0], np.cumsum(n + 1)[:-1]])
    t = (np.arange(len(seg)) - np.repeat(start, n + 1)) / np.repeat(n, n + 1)
    pts = a[seg] + t[:, None] * (b - a)[seg]
    phi = anatomy.sdf_at(pts)
    return np.minimum.reduceat(phi, start)  # segments are contiguous runs of samples


# The 13 "positive" 26-neighbour offsets: each undirected edge is built once.
_OFFSETS = np.array([o for o in np.ndindex(3, 3, 3) if o > (1, 1, 1)]) - 1


def _shift_pair(shape, off):
    """Slices so that ``A[src]`` and ``A[dst]`` are neighbours at offset ``off``."""
    src, dst = [], []
    for n, o in zip(shape, off):
        src.append(slice(0, n - o) if o >= 0 else slice(-o, n))
        dst.append(slice(o, n) if o >= 0 else slice(0, n + o))
    return tuple(src), tuple(dst)


def build_free_space(anatomy, side: Side, clearance_mm: float, grid_step_mm: float = 1.0) -> FreeSpace:
    """Build the navigation graph of ``side`` for tip clearance ``clearance_mm``.

    Parameters
    ----------
    anatomy : Anatomy
    side : {"left", "right"}
    clearance_mm : float
        ``d_min`` (scope radius + margin).
    grid_step_mm : float
        Lattice spacing target; the stride per axis is ``round(grid_step / voxel)`` (≥ 1).

    Raises
    ------
    EndoNavError
        When the side is unknown or the scope does not fit through the nostril.
    """
    import time

    t0 = time.perf_counter()
    if side not in anatomy.nostrils:
        raise EndoNavError(f"this anatomy has no {side} nostril; it has: {', '.join(anatomy.nostrils) or 'none'}")
    spacing = anatomy.spacing_mm
    stride = np.maximum(1, np.rint(grid_step_mm / spacing)).astype(int)
    sl = tuple(slice(0, None, int(s)) for s in stride)
    phi = anatomy.sdf[sl]
    free = (phi >= clearance_mm) & anatomy.air_mask(side)[sl]
    ijk_lat = np.argwhere(free)
    if len(ijk_lat) == 0:
        raise EndoNavError(f"no free space with clearance {clearance_mm:.2f} mm on the {side} side; "
                           "expected a thinner scope or a smaller margin")
    index = np.full(free.shape, -1, dtype=np.int64)
    index[tuple(ijk_lat.T)] = np.arange(len(ijk_lat))
    nodes_ijk = ijk_lat * stride
    nodes_mm = anatomy.voxel_to_world(nodes_ijk)

    rows, cols, wts = [], [], []
    step_mm = 0.25 * float(spacing.min())
    for off in _OFFSETS:
        src, dst = _shift_pair(free.shape, off)
        both = free[src] & free[dst]
        u = index[src][both]
        v = index[dst][both]
        if len(u) == 0:
            continue
        d_mm = anatomy.affine[:3, :3] @ (off * stride)
        length = float(np.linalg.norm(d_mm))
        # The trilinear SDF changes by at most √3 per mm along any line, so edges whose end
        # values bound it above d_min are free; only the others are sampled at ≤ ¼ voxel.
        ok = 0.5 * (phi[src][both] + phi[dst][both] - math.sqrt(3.0) * length) >= clearance_mm
        unsure = np.flatnonzero(~ok)
        if len(unsure):
            n = max(2, math.ceil(length / step_mm))
            t = np.arange(1, n) / n
            pts = nodes_mm[u[unsure]][:, None, :] + t[None, :, None] * d_mm[None, None, :]
            ok[unsure] = anatomy.sdf_at(pts.reshape(-1, 3)).reshape(len(unsure), -1).min(axis=1) >= clearance_mm
        rows.append(u[ok])
        cols.append(v[ok])
        wts.append(np.full(int(ok.sum()), length))
    r = np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64)
    c = np.concatenate(cols) if cols else np.zeros(0, dtype=np.int64)
    w = np.concatenate(wts) if wts else np.zeros(0)
    n_all = len(nodes_mm)
    g = sparse.coo_matrix((np.concatenate([w, w]), (np.concatenate([r, c]), np.concatenate([c, r]))),
                          shape=(n_all, n_all)).tocsr()

    # Keep the component the nostril opens into.
    nostril = anatomy.nostrils[side]
    d, entry = cKDTree(nodes_mm).query(nostril.center_mm)
    if d > 2.0 * float(np.linalg.norm(stride * spacing)):
        raise EndoNavError(
            f"the scope does not fit through the {side} nostril with clearance {clearance_mm:.2f} mm "
            f"(nearest free point is {d:.1f} mm from its centre); expected a thinner scope or a smaller margin")
    _, comp = csgraph.connected_components(g, directed=False)
    keep = np.flatnonzero(comp == comp[entry])
    # The component must pass the opening: free nodes in the nostril plane inside the outline,
    # and free nodes beyond it inside the nose (else the scope only fits in the exterior slab).
    h = (nodes_mm[keep] - nostril.center_mm) @ nostril.normal
    lattice = float(np.max(stride * spacing))
    in_plane = keep[np.abs(h) <= lattice]
    passes = len(in_plane) and nostril.contains(nodes_mm[in_plane]).any() and (h < -2.0 * lattice).any()
    if not passes:
        raise EndoNavError(
            f"the scope does not fit through the {side} nostril with clearance {clearance_mm:.2f} mm; "
            "expected a thinner scope or a smaller margin")
    remap = np.full(n_all, -1, dtype=np.int64)
    remap[keep] = np.arange(len(keep))
    g = g[keep][:, keep].tocsr()
    return FreeSpace(side, float(clearance_mm), stride, nodes_ijk[keep], nodes_mm[keep], g,
                     int(remap[entry]), time.perf_counter() - t0)


def free_space(anatomy, side: Side, clearance_mm: float, grid_step_mm: float = 1.0) -> FreeSpace:
    """:func:`build_free_space`, built once per anatomy, side, clearance and lattice step (held by the anatomy)."""
    key = ("free_space", side, round(float(clearance_mm), 6), round(float(grid_step_mm), 6))
    return anatomy.derived(key, lambda: build_free_space(anatomy, side, clearance_mm, grid_step_mm))


def project_to_graph(anatomy, fs: FreeSpace, p_mm: np.ndarray, what: str = "point", k: int = 32,
                     blocked: np.ndarray | None = None) -> int:
    """Node the point ``p_mm`` connects to by a straight segment with clearance.

    The nearest of the ``k`` closest nodes (not ``blocked``) whose connecting
    segment keeps ``φ ≥ d_min``; a point across a wall from every node is not projected.

    Raises
    ------
    EndoNavError
        When the point itself lacks clearance, or no node is reachable from it.
    """
    p = np.asarray(p_mm, dtype=float).reshape(3)
    phi = float(anatomy.sdf_at(p[None])[0])
    if phi < fs.clearance_mm - 1e-6:
        raise EndoNavError(
            f"{what} ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm has clearance {phi:.2f} mm; "
            f"the scope needs at least {fs.clearance_mm:.2f} mm there")
    k = min(k, fs.n_nodes)
    dist, idx = fs.kdtree.query(p, k=k)
    dist, idx = np.atleast_1d(dist), np.atleast_1d(idx)
    near = (dist < 4.0 * float(np.linalg.norm(fs.stride * anatomy.spacing_mm))) & (idx < fs.n_nodes)
    if blocked is not None:
        near &= ~blocked[np.minimum(idx, fs.n_nodes - 1)]
    dist, idx = dist[near], idx[near]
    if len(idx):
        ok = segment_clearance(anatomy, np.repeat(p[None], len(idx), 0), fs.nodes_mm[idx]) >= fs.clearance_mm
        if ok.any():
            return int(idx[np.flatnonzero(ok)[0]])
    raise EndoNavError(
        f"{what} ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm is not reachable from the {fs.side} nostril "
        f"with clearance {fs.clearance_mm:.2f} mm; expected a point in the {fs.side} airway")


__all__ = ["FreeSpace", "build_free_space", "free_space", "project_to_graph", "segment_clearance"]
