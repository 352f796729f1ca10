"""Rigid motion leaves every descriptor unchanged; mirroring swaps the sides and nothing else."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from endonav.scene.graph import build_scene_graph
from tests.scene.acceptance import assert_same_descriptors


def _rigid(q, t):
    q = np.asarray(q, float)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    R = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


quaternions = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.2)
translations = st.lists(st.floats(-200, 200), min_size=3, max_size=3)


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(q=quaternions, t=translations)
def test_rigid_motion_changes_no_descriptor_or_sentence(synth_head, synth_graph, q, t):
    T = _rigid(q, t)
    g = build_scene_graph(synth_head.transformed(T))
    assert_same_descriptors(synth_graph, g)
    for side, f in synth_graph.cavities.items():
        np.testing.assert_allclose(g.cavity(side).center_mm, T[:3, :3] @ f.center_mm + T[:3, 3], atol=1e-6)
        np.testing.assert_allclose(g.cavity(side).axes, f.axes @ T[:3, :3].T, atol=1e-6)


def test_mirroring_swaps_left_and_right_and_nothing_else(synth_head, synth_graph):
    g = build_scene_graph(synth_head.mirrored())
    assert_same_descriptors(synth_graph, g, mirrored=True)
    # the head is not symmetric, so the test can tell the sides apart
    l, r = synth_graph.structure("inferior_turbinate", "left"), synth_graph.structure("inferior_turbinate", "right")
    assert abs(l.span[0] - r.span[0]) > 1e-3
