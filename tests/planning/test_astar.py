import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from endonav.errors import EndoNavError
from endonav.planning.astar import astar_nodes, graph_distance, plan_tip_path
from endonav.access.freespace import free_space

from .conftest import D_MIN


@pytest.fixture(scope="module")
def fs_left(tube):
    return free_space(tube, "left", D_MIN, 1.0)


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10**9), st.integers(0, 10**9))
def test_astar_cost_is_the_dijkstra_shortest_distance(tube, fs_left, a, b):
    s, t = a % fs_left.n_nodes, b % fs_left.n_nodes
    nodes, cost, _ = astar_nodes(fs_left, s, t)
    assert nodes[0] == s and nodes[-1] == t
    assert cost == pytest.approx(graph_distance(fs_left, s, t), abs=1e-9)
    # Consecutive nodes are graph neighbours and the cost is the sum of their edge lengths.
    g = fs_left.graph
    steps = [g[u, v] for u, v in zip(nodes[:-1], nodes[1:])]
    assert all(w > 0 for w in steps)
    assert sum(steps) == pytest.approx(cost)


def test_path_runs_from_exact_start_to_exact_goal(tube, fs_left):
    p0 = tube.nostrils["left"].center_mm - [0, 2, 0]
    p1 = np.array([-6.0, -35.0, 12.0])
    path = plan_tip_path(tube, fs_left, p0, p1)
    assert np.allclose(path.points_mm[0], p0) and np.allclose(path.points_mm[-1], p1)
    assert path.length_mm >= np.linalg.norm(p1 - p0)


def test_unreachable_goal_gives_a_clear_error(tube, fs_left):
    p0 = tube.nostrils["left"].center_mm - [0, 2, 0]
    with pytest.raises(EndoNavError, match=r"goal tip position .* not reachable from the left nostril"):
        plan_tip_path(tube, fs_left, p0, np.array([8.0, -20.0, 5.0]))  # right cavity
