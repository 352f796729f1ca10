import numpy as np
import pytest

from endonav.access.freespace import build_free_space, free_space, project_to_graph
from endonav.errors import EndoNavError
from tests.planning.conftest import D_MIN


@pytest.fixture(scope="module")
def fs_left(tube):
    return free_space(tube, "left", D_MIN, 1.0)


def test_nodes_keep_clearance_and_stay_on_the_side(tube, fs_left):
    # Independent: read the SDF voxels and labels under every node directly.
    phi = tube.sdf[tuple(fs_left.nodes_ijk.T)]
    assert phi.min() >= D_MIN
    assert tube.air_mask("left")[tuple(fs_left.nodes_ijk.T)].all()
    # The synthetic left cavity is at x < 0; only the shared nasopharynx (y < -40) crosses the midline.
    x, y = fs_left.nodes_mm[:, 0], fs_left.nodes_mm[:, 1]
    assert ((x <= 0) | (y < -40)).all()
    assert (y < -40).any()


def test_edges_keep_clearance_between_nodes(tube, fs_left):
    g = fs_left.graph.tocoo()
    rng = np.random.default_rng(0)
    pick = rng.choice(len(g.row), size=min(4000, len(g.row)), replace=False)
    a, b = fs_left.nodes_mm[g.row[pick]], fs_left.nodes_mm[g.col[pick]]
    t = np.linspace(0, 1, 33)
    pts = (a[:, None] + t[None, :, None] * (b - a)[:, None]).reshape(-1, 3)
    assert tube.sdf_at(pts).min() >= D_MIN - 1e-4
    assert np.allclose(g.data[pick], np.linalg.norm(b - a, axis=1))
    assert np.linalg.norm(b - a, axis=1).max() <= np.sqrt(3) * 1.0 + 1e-9  # 26-neighbours of a 1 mm lattice


def test_graph_is_one_component_grown_from_the_nostril(tube, fs_left):
    from scipy.sparse import csgraph

    n, _ = csgraph.connected_components(fs_left.graph, directed=False)
    assert n == 1
    nos = tube.nostrils["left"].center_mm
    assert np.linalg.norm(fs_left.nodes_mm[fs_left.entry_node] - nos) < 1.0


def test_a_scope_too_thick_for_the_nostril_is_refused(tube):
    with pytest.raises(EndoNavError, match="nostril"):
        build_free_space(tube, "left", 4.5, 1.0)


def test_projection_refuses_points_across_the_septum(tube, fs_left):
    with pytest.raises(EndoNavError, match="not reachable"):
        project_to_graph(tube, fs_left, np.array([6.0, -20.0, 15.0]), "goal")
    with pytest.raises(EndoNavError, match="clearance"):
        project_to_graph(tube, fs_left, np.array([0.0, -20.0, 15.0]), "goal")  # inside the septum
