"""A* on a tissue view with the cost-to-goal computed out to a bound: the same search as with the whole field
(with blocked nodes, scipy's Dijkstra round them: the same least cost).

Also the reachability test that cuts short a search for a goal the blocked nodes cut off, and the
blockwise Laplacian roll smoothing against the loop it replaces. Real constructors (the two-corridor
tissue view of ``tests.access.test_contact_cost``, the tube nose), no mocks.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.sparse import csgraph

from endonav.access.freespace import free_space
from endonav.errors import EndoNavError
from endonav.planning import astar
from endonav.planning.planner import _laplacian_smoothed
from tests.access.test_contact_cost import D_MIN, R, two_corridor_nose


@pytest.fixture(scope="module")
def fs():
    from endonav.access.tissue import tissue_view
    from endonav.anatomy.contact import DEFAULT_SAFETY

    return free_space(tissue_view(two_corridor_nose(True), DEFAULT_SAFETY), "left", D_MIN, radius_mm=R)


def _whole_field_astar(fs, s, t, blocked):
    """The search with the exact cost-to-goal of the whole graph (what the bounded field must reproduce)."""
    h = csgraph.dijkstra(fs.cost_graph, directed=False, indices=t).tolist()
    return astar._astar(fs, s, t, blocked, h, -1.0)


def test_the_cost_graph_is_symmetric(fs):
    assert fs.edge_cost is not None and fs.cost_graph_is_symmetric


@pytest.mark.parametrize("check_after, budget", [(astar._REACH_CHECK_AFTER, astar._BLOCKED_BUDGET), (8, 10**9),
                                                  (astar._REACH_CHECK_AFTER, 4)])
def test_bounded_search_is_the_whole_field_search(fs, monkeypatch, check_after, budget):
    # check_after 8: the reachability test cuts short every long search (this graph is small);
    # budget 4: every search with blocked nodes goes round them by Dijkstra (astar._around_blocked)
    monkeypatch.setattr(astar, "_REACH_CHECK_AFTER", check_after)
    monkeypatch.setattr(astar, "_BLOCKED_BUDGET", budget)
    calls = []
    around = astar._around_blocked
    monkeypatch.setattr(astar, "_around_blocked", lambda *a: calls.append(a) or around(*a))
    rng = np.random.default_rng(3)
    n_paths = n_cut = 0
    for trial in range(60):
        s, t = (int(x) for x in rng.integers(0, fs.n_nodes, 2))
        if trial % 3 == 0:  # a near goal, as between an objective's views
            near = fs.kdtree.query_ball_point(fs.nodes_mm[s], 4.0)
            t = int(near[rng.integers(len(near))])
        blocked = None
        if trial % 2:
            blocked = rng.random(fs.n_nodes) < rng.choice([0.05, 0.4, 0.7])
            blocked[[s, t]] = False
        fs._cache.pop("cost_to_goal", None)  # each search starts from its first bound
        try:
            ref = _whole_field_astar(fs, s, t, blocked)
        except EndoNavError as exc:
            with pytest.raises(EndoNavError, match="not connected"):
                astar.astar_nodes(fs, s, t, blocked)
            assert "not connected" in str(exc)
            n_cut += 1
            continue
        got = astar.astar_nodes(fs, s, t, blocked)
        if blocked is None:
            assert got == ref  # nodes, cost and expansions
        else:  # Dijkstra round the blocked nodes: the least cost, on a path of unblocked edges that costs it
            nodes, cost, _ = got
            assert cost == pytest.approx(ref[1], rel=1e-12, abs=1e-9)
            assert nodes[0] == s and nodes[-1] == t and not blocked[nodes].any()
            c = fs.cost_graph
            assert sum(c[u, v] for u, v in zip(nodes[:-1], nodes[1:])) == pytest.approx(cost, rel=1e-12)
        n_paths += 1
    assert n_paths > 20 and n_cut > 0
    assert (len(calls) > 10) == (budget == 4)  # the fallback ran where it was meant to


def test_a_kept_field_is_reused_and_grown_only_when_needed(fs):
    fs._cache.pop("cost_to_goal", None)
    s, t = 0, fs.n_nodes - 1
    nodes, cost, _ = astar.astar_nodes(fs, s, t)
    bound = fs._cache["cost_to_goal"][t][0]
    assert bound >= cost
    assert astar.astar_nodes(fs, s, t) == (nodes, cost, _)
    assert fs._cache["cost_to_goal"][t][0] == bound
    assert cost == pytest.approx(astar.graph_distance(fs, s, t), abs=1e-9)


def test_reachability_matches_connected_components(fs):
    rng = np.random.default_rng(5)
    for trial in range(40):
        blocked = rng.random(fs.n_nodes) < rng.choice([0.0, 0.3, 0.6])
        s, t = (int(x) for x in rng.integers(0, fs.n_nodes, 2))
        blocked[s] = False
        keep = np.flatnonzero(~blocked)
        _, comp = csgraph.connected_components(fs.cost_graph[keep][:, keep], directed=False)
        where = {int(n): i for i, n in enumerate(keep)}
        expected = t in where and comp[where[s]] == comp[where[t]]
        assert astar._reachable(fs, s, t, blocked) == expected


def _smoothed_by_the_loop(ang, lim, sweeps):
    ang = ang.copy()
    for done in range(sweeps):
        if np.abs(np.diff(ang)).max() <= lim:
            return ang, done
        ang[1:-1] = 0.5 * ang[1:-1] + 0.25 * (ang[:-2] + ang[2:])
    return ang, sweeps


@pytest.mark.parametrize("sweeps", [1, 5, 33, 2000])
def test_closed_form_roll_smoothing_is_the_loop(sweeps):
    """The transform gives the sweeps' state, and after as many sweeps: one more or fewer than the loop
    would be off by far more than the tolerance (each sweep moves the rolls by up to a quarter of a step)."""
    rng = np.random.default_rng(sweeps)
    for _ in range(40):
        n = int(rng.integers(3, 80))
        ang = np.unwrap(rng.uniform(-3, 3, n) * rng.choice([0.01, 1.0, 5.0]))
        lim = math.radians(0.5 * rng.choice([15.0, 1.0]))
        expected, done = _smoothed_by_the_loop(ang, lim, sweeps)
        got = _laplacian_smoothed(ang, lim, sweeps)
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9)
        if 0 < done < sweeps:  # one sweep fewer would not do
            assert np.abs(np.diff(_laplacian_smoothed(ang, lim, done - 1))).max() > lim
