import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from endonav.planning.astar import astar_nodes
from endonav.access.freespace import free_space
from endonav.planning.smoothing import polyline_length, refine_corners, resample, shortcut

from .conftest import D_MIN


@pytest.fixture(scope="module")
def fs_left(tube):
    return free_space(tube, "left", D_MIN, 1.0)


def _dense_min_sdf(anatomy, pts, step=0.05):
    out = np.inf
    for a, b in zip(pts[:-1], pts[1:]):
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / step)))
        t = np.linspace(0, 1, n + 1)
        out = min(out, float(anatomy.sdf_at(a + t[:, None] * (b - a)).min()))
    return out


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 10**9), st.integers(0, 10**9))
def test_smoothing_never_lengthens_and_keeps_clearance(tube, fs_left, a, b):
    s, t = a % fs_left.n_nodes, b % fs_left.n_nodes
    nodes, _, _ = astar_nodes(fs_left, s, t)
    raw = fs_left.nodes_mm[nodes]
    smooth = refine_corners(tube, shortcut(tube, raw, D_MIN), D_MIN)
    assert polyline_length(smooth) <= polyline_length(raw) + 1e-9
    assert np.allclose(smooth[0], raw[0]) and np.allclose(smooth[-1], raw[-1])
    # Independent, much finer sampling than the smoother's ¼ voxel.
    assert _dense_min_sdf(tube, smooth) >= D_MIN - 0.02


def test_smoothing_straightens_a_zigzag_in_open_space(tube):
    zig = np.array([[-8, 5, 5], [-6, 0, 6], [-8, -5, 5], [-6, -10, 6], [-8, -15, 5]], dtype=float)
    out = shortcut(tube, zig, D_MIN)
    assert len(out) == 2


def test_resample_spacing_and_ends():
    pts = np.array([[0, 0, 0], [10, 0, 0], [10, 3.5, 0]], dtype=float)
    w = resample(pts, 1.0)
    steps = np.linalg.norm(np.diff(w, axis=0), axis=1)
    assert steps.max() <= 1.0 + 1e-9
    assert np.allclose(w[0], pts[0]) and np.allclose(w[-1], pts[-1])
    assert polyline_length(w) == pytest.approx(polyline_length(pts))
