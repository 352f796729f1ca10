"""The indentation path cost on a tissue view: a contact-free corridor wins where one exists.

The anatomy: one left nostril (a vestibule like ``tests.anatomy.tissue_tube``) opening into an entry
chamber; from it two corridors run back to a goal chamber: a short straight one narrower than a 4 mm
scope (air radius 1.5 mm, so the tip presses about 0.6 mm into its 2 mm mucosa) and a longer one that
detours 8 mm to the side and is wide enough (3 mm) to pass without contact. Real constructors
(``Anatomy`` with stored layers, the planner's ``tissue_view``), no mocks.
"""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest
from scipy import ndimage
from scipy.sparse import csgraph

from endonav.access.freespace import INDENTATION_COST_PER_MM, free_space
from endonav.access.tissue import tissue_view
from endonav.anatomy.contact import DEFAULT_SAFETY
from endonav.anatomy.layers import LAYER_AIR, LAYER_HARD, LAYER_MUCOSA, LAYER_OTHER
from endonav.anatomy.model import Anatomy, LabelEntry, Nostril
from endonav.planning.astar import astar_nodes, graph_distance, plan_tip_path
from tests.anatomy.tissue_tube import voxel_grid

VOXEL_MM = 0.25
NOSTRIL_Y = 0.125  # a voxel face
VESTIBULE_MM, VESTIBULE_END_Y = 3.0, -4.0
CHAMBER_HALF_MM = 3.5  # chambers: |z| and the x margin around the corridors
NARROW_MM, WIDE_MM, WIDE_X = 1.5, 3.0, 8.0
CORRIDOR_Y = (-31.0, -11.0)  # the corridors run between the chambers
GOAL_CHAMBER_Y = (-38.0, -31.0)
MUCOSA_MM = 2.0
R = 2.0  # a 4 mm scope
D_MIN = R + 0.5  # the planner's standard margin
START = np.array([0.0, -7.0, 0.0])  # in the entry chamber, in front of the narrow corridor
GOAL = np.array([0.0, -34.5, 0.0])  # in the goal chamber, behind it
IDS = {("nasal_cavity", "left"): 1, ("nostril", "left"): 2, ("exterior", "left"): 3}
KINDS = {"nasal_cavity": "air", "nostril": "air", "exterior": "air"}


@functools.lru_cache(maxsize=2)
def two_corridor_nose(with_wide: bool = True) -> Anatomy:
    """The two-corridor nose (``with_wide=False``: the narrow corridor only)."""
    lo, hi = np.array([-6.0, -42.0, -6.0]), np.array([15.0, 6.0, 6.0])
    shape, affine, x, y, z = voxel_grid(lo, hi, VOXEL_MM)
    x_hi = (WIDE_X if with_wide else 0.0) + CHAMBER_HALF_MM
    in_x, in_z = (x >= -CHAMBER_HALF_MM) & (x <= x_hi), np.abs(z) <= CHAMBER_HALF_MM
    entry = in_x & in_z & (y >= CORRIDOR_Y[1]) & (y <= VESTIBULE_END_Y)
    goal = in_x & in_z & (y >= GOAL_CHAMBER_Y[0]) & (y <= GOAL_CHAMBER_Y[1])
    along = (y > CORRIDOR_Y[0]) & (y < CORRIDOR_Y[1])
    cavity = entry | goal | (along & (np.hypot(x, z) <= NARROW_MM))
    if with_wide:
        cavity |= along & (np.hypot(x - WIDE_X, z) <= WIDE_MM)
    vestibule = (y > VESTIBULE_END_Y) & (y < NOSTRIL_Y) & (np.hypot(x, z) <= VESTIBULE_MM)
    exterior = y > NOSTRIL_Y
    labels = np.zeros(shape, np.int16)
    labels[cavity] = IDS[("nasal_cavity", "left")]
    labels[vestibule] = IDS[("nostril", "left")]
    labels[exterior] = IDS[("exterior", "left")]
    # Layers: the cavity is lined by MUCOSA_MM of mucosa over bone; the vestibule and the face are hard.
    layers = np.full(shape, LAYER_HARD, np.uint8)
    layers[(y > VESTIBULE_END_Y) & (np.hypot(x, z) > VESTIBULE_MM + 1.0)] = LAYER_OTHER
    to_cavity = ndimage.distance_transform_edt(~cavity, sampling=VOXEL_MM)
    layers[(to_cavity <= MUCOSA_MM) & (y <= VESTIBULE_END_Y)] = LAYER_MUCOSA
    layers[cavity | vestibule | exterior] = LAYER_AIR
    table = tuple(LabelEntry(i, s, side, KINDS[s]) for (s, side), i in IDS.items())
    t = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    outline = np.stack([VESTIBULE_MM * np.cos(t), np.full_like(t, NOSTRIL_Y), VESTIBULE_MM * np.sin(t)], axis=1)
    nostrils = {"left": Nostril("left", np.array([0.0, NOSTRIL_Y, 0.0]), np.array([0.0, 1.0, 0.0]), outline)}
    return Anatomy(labels, affine, table, nostrils, {}, {"synthetic": "two_corridor_nose", "wide": with_wide},
                   stored_layers=layers)


def _path_contact(fs, nodes) -> tuple[float, float]:
    """Along a node path: its length (mm) and its integrated indentation (mm · mm, the trapezoid rule)."""
    p = fs.nodes_mm[nodes]
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    d = fs.node_indentation_mm[nodes]
    return float(seg.sum()), float((seg * 0.5 * (d[:-1] + d[1:])).sum())


def _in_corridor(fs, nodes, x_lo, x_hi) -> bool:
    """Whether every node of the path between the chambers lies at lateral x in [x_lo, x_hi]."""
    p = fs.nodes_mm[nodes]
    mid = (p[:, 1] < CORRIDOR_Y[1] - 1.0) & (p[:, 1] > CORRIDOR_Y[0] + 1.0)
    return bool(mid.any()) and bool(((p[mid, 0] >= x_lo) & (p[mid, 0] <= x_hi)).all())


@pytest.fixture(scope="module")
def views():
    return {wide: tissue_view(two_corridor_nose(wide), DEFAULT_SAFETY) for wide in (True, False)}


def test_the_geometry_is_what_the_test_says(views):
    """Independent of the planner: the narrow corridor forces contact, the wide one has a contact-free core."""
    head = views[True].tissue_of[0]
    phi = head.sdf_at(np.array([[0.0, -20.0, 0.0], [WIDE_X, -20.0, 0.0]]))
    assert phi[0] < R - 0.3  # a 4 mm scope's tip on the narrow corridor's axis presses ≥ 0.3 mm
    assert phi[1] > R + 0.5  # and on the wide one's axis it is clear by 0.5 mm
    assert views[True].sdf_at(np.array([[0.0, -20.0, 0.0]]))[0] >= D_MIN  # navigable under the model


def test_astar_takes_the_contact_free_corridor(views):
    view = views[True]
    fs = free_space(view, "left", D_MIN, 1.0, radius_mm=R)
    assert fs.node_indentation_mm is not None and fs.node_indentation_mm.shape == (fs.n_nodes,)
    path = plan_tip_path(view, fs, START, GOAL)
    assert _in_corridor(fs, path.nodes, WIDE_X - 1.5, WIDE_X + 1.5)
    length, contact = _path_contact(fs, path.nodes)
    assert fs.node_indentation_mm[path.nodes].max() <= 0.25  # at most a graze at a corner
    # A*'s cost is the least graph cost (Dijkstra on the same costs) and is the weighted length.
    assert path.cost_mm == pytest.approx(graph_distance(fs, path.nodes[0], path.nodes[-1]), abs=1e-9)
    assert path.cost_mm == pytest.approx(length + INDENTATION_COST_PER_MM * contact, rel=1e-9)

    # Without the cost (edge lengths only) the shortest path is the narrow corridor, pressing all along it.
    _, pred = csgraph.dijkstra(fs.graph, directed=False, indices=path.nodes[0], return_predecessors=True)
    short = [int(path.nodes[-1])]
    while short[-1] != path.nodes[0]:
        short.append(int(pred[short[-1]]))
    short = short[::-1]
    assert _in_corridor(fs, short, -0.5, 0.5)
    s_length, s_contact = _path_contact(fs, short)
    assert s_length < length - 5.0 and s_contact > 5.0
    print(f"\ncontact-free corridor: length {length:.1f} mm, integrated indentation {contact:.2f} mm², "
          f"cost {path.cost_mm:.1f}; narrow corridor: length {s_length:.1f} mm, integrated indentation "
          f"{s_contact:.2f} mm², max {fs.node_indentation_mm[short].max():.2f} mm, "
          f"cost {s_length + INDENTATION_COST_PER_MM * s_contact:.1f}")


def test_astar_takes_the_contact_corridor_when_it_is_the_only_one(views):
    view = views[False]
    fs = free_space(view, "left", D_MIN, 1.0, radius_mm=R)
    path = plan_tip_path(view, fs, START, GOAL)
    assert _in_corridor(fs, path.nodes, -0.5, 0.5)
    d = fs.node_indentation_mm[path.nodes]
    assert 0.3 < d.max() <= DEFAULT_SAFETY.max_indentation_mm
    _, cost, _ = astar_nodes(fs, path.nodes[0], path.nodes[-1])
    assert cost == pytest.approx(graph_distance(fs, path.nodes[0], path.nodes[-1]), abs=1e-9)


def test_the_contact_cost_is_summarised_and_plain_anatomies_are_unchanged(views):
    fs = free_space(views[True], "left", D_MIN, 1.0, radius_mm=R)
    js = json.loads(json.dumps(fs.to_json()))
    cc = js["contact_cost"]
    assert cc["radius_mm"] == R and cc["weight_per_mm"] == INDENTATION_COST_PER_MM
    assert cc["max_indentation_mm"] == pytest.approx(float(fs.node_indentation_mm.max()))
    assert 0 < cc["mean_indentation_mm"] < cc["max_indentation_mm"] <= DEFAULT_SAFETY.max_indentation_mm
    assert cc["nodes_in_contact"] == int((fs.node_indentation_mm > 0).sum())
    # every edge costs its length times (1 + w · mean indentation of its ends), never less than its length
    g, c = fs.graph.tocoo(), fs.cost_graph.tocsr()
    d = fs.node_indentation_mm
    want = g.data * (1 + INDENTATION_COST_PER_MM * 0.5 * (d[g.row] + d[g.col]))
    assert np.allclose(np.asarray(c[g.row, g.col]).ravel(), want) and (want >= g.data).all()

    # A plain anatomy: no indentation, costs are the lengths themselves, the summary has no contact keys.
    plain = free_space(two_corridor_nose(True), "left", D_MIN, 1.0)
    assert plain.node_indentation_mm is None and plain.cost_graph is plain.graph
    assert "contact_cost" not in plain.to_json()


def test_astar_is_exact_on_a_tissue_view_with_blocked_nodes(views):
    """A* on the costs (its heuristic: the unblocked cost to the goal) matches Dijkstra on the graph left unblocked."""
    fs = free_space(views[True], "left", D_MIN, 1.0, radius_mm=R)
    rng = np.random.default_rng(1)
    c = fs.cost_graph.tocsr()
    for _ in range(12):
        s, t = (int(v) for v in rng.choice(fs.n_nodes, 2, replace=False))
        blocked = rng.random(fs.n_nodes) < 0.15
        blocked[[s, t]] = False
        keep = np.flatnonzero(~blocked)
        sub = c[keep][:, keep]
        ref = csgraph.dijkstra(sub, directed=False, indices=int(np.searchsorted(keep, s)))[np.searchsorted(keep, t)]
        if not np.isfinite(ref):
            continue
        nodes, cost, _ = astar_nodes(fs, s, t, blocked)
        assert cost == pytest.approx(ref, rel=1e-12, abs=1e-9)
        assert not blocked[nodes].any() and nodes[0] == s and nodes[-1] == t
        assert sum(c[u, v] for u, v in zip(nodes[:-1], nodes[1:])) == pytest.approx(cost, rel=1e-12)
