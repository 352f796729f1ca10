"""A* over the free-space graph: Euclidean heuristic, or the exact cost-to-goal on a tissue view.

The edges cost :attr:`FreeSpace.cost_graph`: their Euclidean lengths on a
plain anatomy, and on a planner's tissue view the lengths weighted by the
indentation of their end nodes, ``ℓ · (1 + w·δ̄)`` with ``w``
:data:`~endonav.access.freespace.INDENTATION_COST_PER_MM` (see
:mod:`endonav.access.freespace`), so a contact-free corridor wins where one
exists. No edge costs less than its length, which is at least the Euclidean
distance between its ends, so the Euclidean heuristic stays admissible and
consistent; on a plain anatomy it is the heuristic. On a tissue view it
ignores the contact term, and A* with it expanded some 20× more nodes than
without that term (19 k against 0.9 k, demo head, 4 mm scope, 20 deep goals),
so there the heuristic is the exact least cost to the goal on the
graph without blocked nodes (one scipy Dijkstra per goal, kept on the free
space for the replans of :mod:`~endonav.planning.planner`, and computed only
out to a bound a little beyond the start's distance, grown when the path
costs more: the search is then exactly the one with the whole field, see
:func:`astar_nodes`): blocking only
raises costs, so it is admissible, and as a shortest-path distance it is
consistent. Either way the first time the goal is popped its cost is the
least graph cost; :func:`graph_distance` (scipy's Dijkstra on the same costs)
is the reference the tests compare against. Blocked nodes (ones no straight
shaft reaches, :mod:`~endonav.planning.planner`) loosen that heuristic: a
search on a tissue view that expands a thousand nodes goes round them by one
scipy Dijkstra instead (:func:`_around_blocked`), the same least cost.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csgraph, csr_matrix

from endonav.access.freespace import FreeSpace, project_to_graph
from endonav.errors import EndoNavError


@dataclass(frozen=True)
class GraphPath:
    """A tip path found on the graph.

    Attributes
    ----------
    nodes : ndarray of int, shape (M,)
        Graph nodes from start to goal.
    points_mm : ndarray, shape (M + 2, 3)
        The exact start, the node positions, the exact goal.
    cost_mm : float
        Graph cost between the projected start and goal nodes: the length in mm, plus the
        indentation term on a tissue view (:attr:`FreeSpace.cost_graph`).
    expanded : int
        Nodes popped by A*.
    """

    nodes: np.ndarray
    points_mm: np.ndarray
    cost_mm: float
    expanded: int

    @property
    def length_mm(self) -> float:
        return float(np.linalg.norm(np.diff(self.points_mm, axis=0), axis=1).sum())

    def to_json(self) -> dict:
        return {"n_nodes": int(len(self.nodes)), "cost_mm": self.cost_mm, "length_mm": self.length_mm,
                "expanded": self.expanded, "points_mm": self.points_mm.round(3).tolist()}


def astar_nodes(fs: FreeSpace, start: int, goal: int, blocked: np.ndarray | None = None
                ) -> tuple[list[int], float, int]:
    """Least-cost node sequence from ``start`` to ``goal`` by A* on ``fs.cost_graph``, avoiding ``blocked`` (bool (N,)).

    On a tissue view the heuristic is the exact cost-to-goal, computed only out to a bound
    ``L`` from the goal (:func:`_cost_to_goal`; a few percent of the graph for most legs) and
    ``inf`` beyond it. Every node A* pops before the goal has ``f = g + h`` at most the goal's
    cost ``C``, so when ``C ≤ L`` no node it pops or orders among them lies beyond the bound and
    the search is exactly the one with the whole field; otherwise ``L`` is doubled and the search
    run again (at the last with the whole field).

    Returns
    -------
    nodes : list of int
    cost_mm : float
    expanded : int

    Raises
    ------
    EndoNavError
        When the goal is not connected to the start.
    """
    if fs.edge_cost is None:  # a plain anatomy: costs are lengths, the Euclidean distance is the heuristic
        h = np.linalg.norm(fs.nodes_mm - fs.nodes_mm[goal], axis=1).tolist()
        return _astar(fs, start, goal, blocked, h, 1.0)  # equal priorities: the node nearer the start first
    # A tissue view: the exact least cost to the goal on the unblocked graph (module docstring). No path
    # costs less than its length, so the cost is at least the Euclidean distance: the first bound is a
    # little more than that, enough for all but detours.
    limit = _FIRST_BOUND_FACTOR * float(np.linalg.norm(fs.nodes_mm[start] - fs.nodes_mm[goal])) + _FIRST_BOUND_MM
    # Blocked nodes loosen the heuristic: a search that expands a thousand nodes (a leg takes a few dozen)
    # is flooding the region behind them, and goes round them by Dijkstra instead.
    budget = _BLOCKED_BUDGET if blocked is not None and np.any(blocked) else None
    while True:
        h, limit = _cost_to_goal(fs, goal, limit)
        if h[start] <= limit:  # else the cost is beyond the bound already (h[start] is a lower bound of it)
            # equal priorities: the node nearer the goal first (dives along one least-cost path)
            found = _astar(fs, start, goal, blocked, h, -1.0, budget)
            if found is None:
                return _around_blocked(fs, start, goal, blocked)
            nodes, cost, expanded = found
            if cost <= limit:
                return nodes, cost, expanded
        limit = 2.0 * limit if limit < _WHOLE_FIELD_MM else float("inf")


def _around_blocked(fs: FreeSpace, start: int, goal: int, blocked: np.ndarray) -> tuple[list[int], float, int]:
    """The least-cost path of :func:`astar_nodes` where blocked nodes stop A*: scipy's Dijkstra from ``start``.

    Blocked nodes make the unblocked cost-to-goal a loose heuristic: behind a blocked wall A*
    expanded up to 30 k nodes in Python (0.3 s; phantom 1, 2.7 mm scope, a leg detouring round
    nodes no straight shaft reaches), where it usually expands a few dozen. Here the edges into
    blocked nodes cost ``inf`` and one search runs in C over the whole graph: about 15 ms on a
    36 k-node graph (3 ms of it making the graph). Such a leg's cost was 5–10 times the first
    bound of :func:`astar_nodes`, so a search out to a bound doubled until the goal is within it
    ran 4–5 times (26 ms).

    Returns
    -------
    nodes : list of int
    cost_mm : float
    expanded : int
        Nodes the search reached.
    """
    closed = np.array(blocked, dtype=bool)
    closed[start] = False
    if not closed[goal]:
        g = fs.cost_graph
        weights = g.data.copy()
        weights[closed[g.indices]] = np.inf
        cut = csr_matrix((weights, g.indices, g.indptr), shape=g.shape)
        dist, pred = csgraph.dijkstra(cut, directed=True, indices=start, return_predecessors=True)
        if np.isfinite(dist[goal]):
            path = [goal]
            while path[-1] != start:
                path.append(int(pred[path[-1]]))
            return path[::-1], float(dist[goal]), int(np.isfinite(dist).sum())
    raise EndoNavError("the goal is not connected to the start in the free space; "
                       "expected both in the same airway")


def _astar(fs: FreeSpace, start: int, goal: int, blocked: np.ndarray | None, h: list, sign: float,
           budget: int | None = None) -> tuple[list[int], float, int] | None:
    """The A* loop of :func:`astar_nodes` with heuristic ``h`` (list, (N,)); ``sign`` orders equal priorities.

    None when it would expand ``budget`` nodes (given) or more.
    """
    indptr, indices, weights = fs.adjacency_lists
    inf = float("inf")
    n = fs.n_nodes
    g = [inf] * n
    g[start] = 0.0
    parent = [-1] * n
    closed = bytearray(n) if blocked is None else bytearray(np.asarray(blocked, dtype=np.uint8).tobytes())
    closed[start] = 0
    heap = [(h[start], 0.0, start)]
    expanded = 0
    while heap:
        _, _, u = heapq.heappop(heap)
        if closed[u]:
            continue
        gu = g[u]
        closed[u] = 1
        expanded += 1
        if budget is not None and expanded >= budget:
            return None
        if expanded == _REACH_CHECK_AFTER and not _reachable(fs, start, goal, blocked):
            break  # the goal is cut off: A* would expand everything it can reach to find that out
        if u == goal:
            path = [u]
            while parent[path[-1]] >= 0:
                path.append(parent[path[-1]])
            return path[::-1], gu, expanded
        for e in range(indptr[u], indptr[u + 1]):
            v = indices[e]
            if closed[v]:
                continue
            gv = gu + weights[e]
            if gv < g[v]:
                g[v] = gv
                parent[v] = u
                heapq.heappush(heap, (gv + h[v], sign * gv, v))
    raise EndoNavError("the goal is not connected to the start in the free space; "
                       "expected both in the same airway")


_REACH_CHECK_AFTER = 1024  # expansions after which A* asks whether the goal can be reached at all (legs: < 100)
# Expansions after which a search on a tissue view with blocked nodes goes round them by Dijkstra (about as long
# as that Dijkstra takes; where A* would ask whether the goal can be reached, which the Dijkstra answers too).
_BLOCKED_BUDGET = _REACH_CHECK_AFTER


def _reachable(fs: FreeSpace, start: int, goal: int, blocked: np.ndarray | None) -> bool:
    """Whether ``goal`` can be reached from ``start`` on the graph without the ``blocked`` nodes (breadth first).

    What A* finds out by expanding every node it can reach when the answer is no (a goal cut off
    by the planner's blocked nodes): a few milliseconds here, with one numpy step per hop.
    """
    g = fs.cost_graph
    indptr, indices = g.indptr, g.indices
    seen = np.zeros(fs.n_nodes, dtype=bool) if blocked is None else np.array(blocked, dtype=bool)
    if seen[goal] and goal != start:
        return False
    seen[start] = True
    frontier = np.array([start], dtype=np.int64)
    while len(frontier):
        lo, hi = indptr[frontier], indptr[frontier + 1]
        counts = hi - lo
        nbrs = indices[np.repeat(lo - np.cumsum(counts) + counts, counts) + np.arange(int(counts.sum()))]
        nbrs = np.unique(nbrs[~seen[nbrs]])
        if seen[goal] or (len(nbrs) and np.any(nbrs == goal)):
            return True
        seen[nbrs] = True
        frontier = nbrs
    return bool(seen[goal])


_COST_TO_GOAL_KEPT = 16  # goals whose cost-to-goal field a free space keeps (a pass replans to a few goals)
_FIRST_BOUND_FACTOR, _FIRST_BOUND_MM = 1.5, 5.0  # first bound of the cost-to-goal field: 1.5 × distance + 5 mm
_WHOLE_FIELD_MM = 512.0  # bounds beyond this are the whole field (no head is that many cost-mm across)


def _cost_to_goal(fs: FreeSpace, goal: int, limit: float = float("inf")) -> tuple[list, float]:
    """Least cost from each node to ``goal`` on ``fs.cost_graph``, none blocked (scipy's Dijkstra); kept on ``fs``.

    Only costs up to ``limit`` are computed (``inf`` beyond: scipy stops there; the costs within are
    exactly those of the whole field). A field kept with at least that bound is reused.

    Returns
    -------
    h : list of float, (N,)
    limit : float
        The bound of the field returned (at least the one asked for).
    """
    held = fs._cache.setdefault("cost_to_goal", {})
    have = held.get(goal)
    if have is None or have[0] < limit:
        if have is None and len(held) >= _COST_TO_GOAL_KEPT:
            held.pop(next(iter(held)))
        graph, directed = _dijkstra_graph(fs)
        held[goal] = have = (limit, _as_list(csgraph.dijkstra(graph, directed=directed, indices=goal, limit=limit)))
    return have[1], have[0]


def _as_list(field: np.ndarray) -> list:
    """``field.tolist()``; a field mostly ``inf`` (bounded) is filled in from its finite entries (faster)."""
    idx = np.flatnonzero(np.isfinite(field))
    if 4 * len(idx) > len(field):
        return field.tolist()
    out = [float("inf")] * len(field)
    for i, v in zip(idx.tolist(), field[idx].tolist()):
        out[i] = v
    return out


def _dijkstra_graph(fs: FreeSpace):
    """``(graph, directed)`` for scipy's Dijkstra on ``fs.cost_graph`` as an undirected graph.

    A free space's costs are symmetric (both directions stored with the same cost), so the
    directed search on it is the undirected one without scipy building the transpose and
    scanning both per call; a graph that is not symmetric is searched undirected as given.
    """
    return fs.cost_graph, fs.cost_graph_is_symmetric


def graph_distance(fs: FreeSpace, start: int, goal: int) -> float:
    """Least graph cost (``fs.cost_graph``; the length on a plain anatomy) by scipy's Dijkstra (reference for A*)."""
    return float(csgraph.dijkstra(fs.cost_graph, directed=False, indices=start)[goal])


def plan_tip_path(anatomy, fs: FreeSpace, p_start_mm: np.ndarray, p_goal_mm: np.ndarray,
                  blocked: np.ndarray | None = None, explain: bool = True) -> GraphPath:
    """Collision-free tip path from ``p_start_mm`` to ``p_goal_mm``.

    Both ends are projected onto the graph (nearest node reachable by a
    straight segment with clearance), then A* connects the projections by the
    least-cost path (the shortest on a plain anatomy; on a tissue view the
    indentation adds to the cost), never entering ``blocked`` nodes (bool (N,), optional).
    ``explain``: a refused end names the narrowest point on the way and the scope that would
    fit (:func:`~endonav.access.freespace.narrowest_note`, a few tenths of a second).

    Raises
    ------
    EndoNavError
        When either end lacks clearance or cannot be reached from the nostril.
    """
    p0 = np.asarray(p_start_mm, dtype=float).reshape(3)
    p1 = np.asarray(p_goal_mm, dtype=float).reshape(3)
    s = project_to_graph(anatomy, fs, p0, "start tip position", blocked=blocked, explain=explain)
    t = project_to_graph(anatomy, fs, p1, "goal tip position", blocked=blocked, explain=explain)
    nodes, cost, expanded = astar_nodes(fs, s, t, blocked)
    pts = np.concatenate([p0[None], fs.nodes_mm[nodes], p1[None]])
    # Drop duplicates where an end sits exactly on its node.
    keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9])
    return GraphPath(np.asarray(nodes), pts[keep], float(cost), expanded)
