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

Edge costs
----------
On a plain anatomy an edge costs its length. On a planner's tissue view
(:func:`~endonav.access.tissue.tissue_view`: the anatomy has ``tissue_of``)
the free space admits tips that press into mucosa, within the safety model's
limits, and the cost adds the indentation so that a contact-free corridor
wins where one exists: each node carries the depth by which a tip of the
scope's radius ``r`` there presses into the mucosa of the *real* anatomy,
``δ = max(0, r − φ_real)`` (the base anatomy's SDF voxel under the node),
and an edge of length ``ℓ`` between nodes ``u`` and ``v`` costs

    ℓ · (1 + w · (δ_u + δ_v) / 2 / 1 mm),    w = :data:`INDENTATION_COST_PER_MM`.

Costs are never below lengths, so the Euclidean heuristic of A* stays
admissible and consistent. :attr:`FreeSpace.graph` keeps the lengths;
:attr:`FreeSpace.cost_graph` holds the costs (the same matrix on a plain anatomy).

Refusals
--------
When the scope does not fit (no free space, not through the nostril, a point
without clearance or beyond a passage too narrow), the error names the
narrowest point on the way (:func:`~endonav.access.bottleneck.narrowest_passage`:
its position and the passage's free radius there) and the largest scope of
the catalogue that would fit, checked on this lattice with the same margin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph
from scipy.spatial import cKDTree

from endonav.access.tissue import PLANNER_MARGIN_MM
from endonav.anatomy.contact import tissue_base
from endonav.anatomy.ontology import Side
from endonav.endoscope.catalogue import DIAMETERS_MM
from endonav.errors import EndoNavError

#: Weight ``w`` of the indentation in the edge cost on a tissue view: an edge of length ℓ whose nodes press
#: δ (mean of its two ends) into mucosa costs ℓ · (1 + w · δ / 1 mm). With w = 4 a stretch pressed to the
#: safety model's 1 mm limit costs 5× its length, one at half the limit 3×, and a 0.25 mm graze (half a voxel
#: of the demo head, within the SDF's own quantisation) 2×: a contact-free corridor up to a few times longer
#: is preferred to pressing on the mucosa over the same stretch, while a barely grazing route is not traded
#: for an arbitrarily long detour (every extra millimetre of travel is time, and risk, in a nose). Where
#: contact cannot be avoided (a passage narrower than the scope) the weight pulls the path to the middle
#: of the passage, where it presses least. Larger weights also make A* expand more nodes (the Euclidean
#: heuristic ignores the contact term).
INDENTATION_COST_PER_MM = 4.0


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
    radius_mm : float or None
        The scope radius the free space was built for (``clearance_mm`` less the margin).
    grid_step_mm : float
        The lattice spacing asked for.
    node_indentation_mm : ndarray, shape (N,), or None
        On a tissue view: how far a tip of ``radius_mm`` at each node presses into the real
        anatomy's mucosa, ``max(0, radius − φ_real)``; None on a plain anatomy (no contact).
    edge_cost : scipy.sparse.csr_matrix, shape (N, N), or None
        On a tissue view: the edge costs (module docstring), same sparsity as ``graph``; None
        on a plain anatomy (costs are the lengths). Read :attr:`cost_graph`.
    """

    side: Side
    clearance_mm: float
    stride: np.ndarray
    nodes_ijk: np.ndarray
    nodes_mm: np.ndarray
    graph: sparse.csr_matrix
    entry_node: int
    build_s: float = 0.0
    radius_mm: float | None = None
    grid_step_mm: float = 1.0
    node_indentation_mm: np.ndarray | None = None
    edge_cost: sparse.csr_matrix | None = None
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
    def cost_graph(self) -> sparse.csr_matrix:
        """Symmetric edge costs: the lengths weighted by the nodes' indentation on a tissue view, else :attr:`graph`."""
        return self.graph if self.edge_cost is None else self.edge_cost

    @property
    def adjacency_lists(self) -> tuple[list, list, list]:
        """:attr:`cost_graph`'s CSR arrays as Python lists (``indptr``, ``indices``, ``weights``) for A*."""
        if "lists" not in self._cache:
            g = self.cost_graph
            self._cache["lists"] = (g.indptr.tolist(), g.indices.tolist(), g.data.tolist())
        return self._cache["lists"]

    @property
    def cost_graph_is_symmetric(self) -> bool:
        """Whether :attr:`cost_graph` holds each edge both ways at the same cost, bit for bit (checked once).

        A built free space's is (both directions of an edge get the same length and the same mean
        indentation); A* then searches it as a directed graph, which is the undirected search without
        the transpose (:func:`endonav.planning.astar.astar_nodes`).
        """
        if "symmetric" not in self._cache:
            g = self.cost_graph.tocsr()
            t = g.T.tocsr()
            t.sort_indices()
            s = g.copy()
            s.sort_indices()
            self._cache["symmetric"] = bool(np.array_equal(s.indptr, t.indptr) and np.array_equal(s.indices, t.indices)
                                            and np.array_equal(s.data, t.data))
        return self._cache["symmetric"]

    def to_json(self) -> dict:
        out = {
            "side": self.side,
            "clearance_mm": self.clearance_mm,
            "stride": [int(s) for s in self.stride],
            "n_nodes": self.n_nodes,
            "n_edges": self.n_edges,
            "entry_node_mm": [float(v) for v in self.nodes_mm[self.entry_node]],
            "build_s": self.build_s,
        }
        if self.node_indentation_mm is not None:
            d = self.node_indentation_mm
            out["contact_cost"] = {
                "radius_mm": float(self.radius_mm), "weight_per_mm": INDENTATION_COST_PER_MM,
                "max_indentation_mm": float(d.max()) if len(d) else 0.0,
                "mean_indentation_mm": float(d.mean()) if len(d) else 0.0,
                "nodes_in_contact": int(np.count_nonzero(d > 0)),
            }
        return out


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
    if len(a) == 0:
        return np.zeros(0)
    pts, start, _ = segment_samples(a, b_mm, float(step_mm or 0.25 * anatomy.spacing_mm.min()))
    return np.minimum.reduceat(anatomy.sdf_at(pts), start)  # segments are contiguous runs of samples


def segment_samples(a_mm: np.ndarray, b_mm: np.ndarray, step_mm: float,
                    midpoints: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points along straight segments, each split into ``n = ceil(length / step)`` equal pieces.

    Parameters
    ----------
    a_mm, b_mm : ndarray, shape (M, 3)
    step_mm : float
    midpoints : bool
        False: the ``n + 1`` piece ends (segment ends included); True: the ``n`` piece midpoints.

    Returns
    -------
    points : ndarray, shape (S, 3)
        Each segment's samples as one contiguous run.
    start : ndarray of int, shape (M,)
        Where each segment's run begins (for ``np.ufunc.reduceat``).
    n : ndarray of int, shape (M,)
        Pieces per segment.
    """
    a = np.atleast_2d(np.asarray(a_mm, dtype=float))
    b = np.atleast_2d(np.asarray(b_mm, dtype=float))
    n = np.maximum(1, np.ceil(np.linalg.norm(b - a, axis=1) / step_mm).astype(int))
    per = n if midpoints else n + 1
    start = np.concatenate([[0], np.cumsum(per)[:-1]])
    t = (np.arange(int(per.sum())) - np.repeat(start, per) + (0.5 if midpoints else 0.0)) / np.repeat(n, per)
    # np.repeat of the rows (not a gather by a segment index): the same values, twice as fast
    return np.repeat(a, per, axis=0) + t[:, None] * np.repeat(b - a, per, axis=0), start, n


# The 13 "positive" 26-neighbour offsets: each undirected edge is built once.
_OFFSETS = np.array([o for o in np.ndindex(3, 3, 3) if o > (1, 1, 1)]) - 1


def _shift_pair(shape, off):
    """Slices so that ``A[src]`` and ``A[dst]`` are neighbours at offset ``off``."""
    src, dst = [], []
    for n, o in zip(shape, off):
        src.append(slice(0, n - o) if o >= 0 else slice(-o, n))
        dst.append(slice(o, n) if o >= 0 else slice(0, n + o))
    return tuple(src), tuple(dst)


def build_free_space(anatomy, side: Side, clearance_mm: float, grid_step_mm: float = 1.0,
                     radius_mm: float | None = None, explain: bool = True) -> FreeSpace:
    """Build the navigation graph of ``side`` for tip clearance ``clearance_mm``.

    Parameters
    ----------
    anatomy : Anatomy
    side : {"left", "right"}
    clearance_mm : float
        ``d_min`` (scope radius + margin).
    grid_step_mm : float
        Lattice spacing target; the stride per axis is ``round(grid_step / voxel)`` (≥ 1).
    radius_mm : float, optional
        The scope's radius, for the indentation cost on a tissue view and the refusal messages;
        default ``clearance_mm`` less the planner's standard margin
        (:data:`~endonav.access.tissue.PLANNER_MARGIN_MM`), at least 0.
    explain : bool
        Name the narrowest point and a catalogue scope that fits when refusing (a few tenths of a
        second to a second or two on a head, on the refusal only).

    Raises
    ------
    EndoNavError
        When the side is unknown or the scope does not fit through the nostril.
    """
    import time

    t0 = time.perf_counter()
    if side not in anatomy.nostrils:
        raise EndoNavError(f"this anatomy has no {side} nostril; it has: {', '.join(anatomy.nostrils) or 'none'}")
    radius = _radius(clearance_mm, radius_mm)

    def why() -> str:
        return narrowest_note(anatomy, side, clearance_mm, radius, grid_step_mm) if explain else ""

    spacing = anatomy.spacing_mm
    stride = np.maximum(1, np.rint(grid_step_mm / spacing)).astype(int)
    sl = tuple(slice(0, None, int(s)) for s in stride)
    phi = anatomy.sdf[sl]
    free = (phi >= clearance_mm) & anatomy.air_mask(side)[sl]
    ijk_lat = np.argwhere(free)
    if len(ijk_lat) == 0:
        raise EndoNavError(f"no free space with clearance {clearance_mm:.2f} mm on the {side} side; "
                           f"expected a thinner scope or a smaller margin{why()}")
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
            f"(nearest free point is {d:.1f} mm from its centre); expected a thinner scope or a smaller margin"
            f"{why()}")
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
            f"expected a thinner scope or a smaller margin{why()}")
    remap = np.full(n_all, -1, dtype=np.int64)
    remap[keep] = np.arange(len(keep))
    g = g[keep][:, keep].tocsr()
    nodes_ijk, nodes_mm = nodes_ijk[keep], nodes_mm[keep]
    indentation, cost = None, None
    base = tissue_base(anatomy)[0]
    if base is not anatomy:  # a tissue view: weigh the edges by the real indentation of their ends
        indentation = np.maximum(0.0, radius - base.sdf[tuple(nodes_ijk.T)].astype(float))
        u = np.repeat(np.arange(len(keep)), np.diff(g.indptr))
        cost = sparse.csr_matrix(
            (g.data * (1.0 + INDENTATION_COST_PER_MM * 0.5 * (indentation[u] + indentation[g.indices])),
             g.indices.copy(), g.indptr.copy()), shape=g.shape)
    return FreeSpace(side, float(clearance_mm), stride, nodes_ijk, nodes_mm, g, int(remap[entry]),
                     time.perf_counter() - t0, radius, float(grid_step_mm), indentation, cost)


def _radius(clearance_mm: float, radius_mm: float | None) -> float:
    """The scope radius: given, or the clearance less the planner's standard margin (≥ 0)."""
    if radius_mm is None:
        return max(0.0, float(clearance_mm) - PLANNER_MARGIN_MM)
    return float(radius_mm)


def free_space(anatomy, side: Side, clearance_mm: float, grid_step_mm: float = 1.0,
               radius_mm: float | None = None) -> FreeSpace:
    """:func:`build_free_space`, built once per anatomy, side, clearance and lattice step (held by the anatomy).

    On a tissue view the scope's radius (``radius_mm``, default the clearance less the standard margin)
    is part of the key too: it sets the indentation cost.
    """
    key = ("free_space", side, round(float(clearance_mm), 6), round(float(grid_step_mm), 6))
    if getattr(anatomy, "tissue_of", None) is not None:
        radius_mm = _radius(clearance_mm, radius_mm)
        key += (round(radius_mm, 6),)
    return anatomy.derived(key, lambda: build_free_space(anatomy, side, clearance_mm, grid_step_mm, radius_mm))


def narrowest_note(anatomy, side: Side, clearance_mm: float, radius_mm: float, grid_step_mm: float = 1.0,
                   goal_mm=None) -> str:
    """The tail of a refusal: ``": <narrowest point>; <the catalogue scope that would fit>"``, or "".

    The narrowest point is :func:`~endonav.access.bottleneck.narrowest_passage` from the nostril to
    ``goal_mm`` (through the nose when None); the scope named is the largest catalogue diameter
    thinner than ``radius_mm`` that passes it with the same margin (``clearance_mm − radius_mm``) and
    for which this module's own lattice (free space of ``grid_step_mm``, projection of the goal, or of
    the way's end) accepts the scope too. Empty when the way cannot be measured (no such airway:
    the point lies across a wall, for instance).
    """
    from endonav.access.bottleneck import narrowest_passage

    try:
        b = narrowest_passage(anatomy, side, goal_mm)
    except EndoNavError:
        return ""
    margin = float(clearance_mm) - float(radius_mm)
    end = b.target_mm if goal_mm is None else np.asarray(goal_mm, dtype=float).reshape(3)
    fitting = None
    for dia in b.fitting_diameters_mm(margin):
        if 0.5 * dia >= radius_mm - 1e-9:
            continue  # this scope, or a thicker one, is what is refused
        try:
            fs = build_free_space(anatomy, side, 0.5 * dia + margin, grid_step_mm, 0.5 * dia, explain=False)
            project_to_graph(anatomy, fs, end, "the way's end", explain=False)
        except EndoNavError:
            continue
        fitting = dia
        break
    if fitting is not None:
        scope = f"the catalogue's {fitting:.1f} mm scope would fit"
    else:
        scope = f"none of the catalogue's scopes ({', '.join(f'{d:.1f}' for d in DIAMETERS_MM)} mm) would fit"
    if b.fits(radius_mm, margin):
        scope += " (at the voxels this scope passes the narrowest point: the passage's width is not what refuses it)"
    return f": {b.describe(margin)}; {scope}"


def project_to_graph(anatomy, fs: FreeSpace, p_mm: np.ndarray, what: str = "point", k: int = 32,
                     blocked: np.ndarray | None = None, explain: bool = True) -> int:
    """Node the point ``p_mm`` connects to by a straight segment with clearance.

    The nearest of the ``k`` closest nodes (not ``blocked``) whose connecting
    segment keeps ``φ ≥ d_min``; a point across a wall from every node is not projected.

    Parameters
    ----------
    explain : bool
        When refusing a point of the side's airway, name the narrowest point on the way to it and the
        catalogue scope that would fit (:func:`narrowest_note`).

    Raises
    ------
    EndoNavError
        When the point itself lacks clearance, or no node is reachable from it.
    """
    p = np.asarray(p_mm, dtype=float).reshape(3)

    def why() -> str:
        if not explain:
            return ""
        return narrowest_note(anatomy, fs.side, fs.clearance_mm, _radius(fs.clearance_mm, fs.radius_mm),
                              fs.grid_step_mm, p)

    phi = float(anatomy.sdf_at(p[None])[0])
    if phi < fs.clearance_mm - 1e-6:
        raise EndoNavError(
            f"{what} ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm has clearance {phi:.2f} mm; "
            f"the scope needs at least {fs.clearance_mm:.2f} mm there{why()}")
    k = min(k, fs.n_nodes)
    dist, idx = fs.kdtree.query(p, k=k)
    dist, idx = np.atleast_1d(dist), np.atleast_1d(idx)
    near = (dist < 4.0 * float(np.linalg.norm(fs.stride * anatomy.spacing_mm))) & (idx < fs.n_nodes)
    unblocked = near.copy()
    if blocked is not None:
        near &= ~blocked[np.minimum(idx, fs.n_nodes - 1)]
    dist, idx_near = dist[near], idx[near]
    if len(idx_near):
        ok = segment_clearance(anatomy, np.repeat(p[None], len(idx_near), 0), fs.nodes_mm[idx_near]) >= fs.clearance_mm
        if ok.any():
            return int(idx_near[np.flatnonzero(ok)[0]])
    # Only when the free space itself, not the blocked nodes, keeps the point away is the passage to blame.
    narrow = blocked is None or not np.any(unblocked & ~near)
    raise EndoNavError(
        f"{what} ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm is not reachable from the {fs.side} nostril "
        f"with clearance {fs.clearance_mm:.2f} mm; expected a point in the {fs.side} airway"
        f"{why() if narrow else ''}")


__all__ = ["INDENTATION_COST_PER_MM", "FreeSpace", "build_free_space", "free_space", "narrowest_note",
           "project_to_graph", "segment_clearance"]
