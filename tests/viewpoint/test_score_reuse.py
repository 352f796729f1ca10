"""The occlusion-free scores a structure search keeps per free-space node are the scores of the candidates.

A later search over the same nodes reuses them only while the node's candidate poses are the same;
either way the numbers are :func:`~endonav.viewpoint.scoring.score_candidates`'s.
"""

from __future__ import annotations

import numpy as np
import pytest

from endonav.access.context import side_context
from endonav.access.freespace import free_space
from endonav.endoscope.calibration import CameraIntrinsics
from endonav.endoscope.scope import Endoscope
from endonav.scene.graph import build_scene_graph
from endonav.viewpoint.scoring import score_candidates, target_surface
from endonav.viewpoint.select import RANK_SAMPLES, _occlusion_free_scores, _score_store, candidates_at
from tests.conftest import planning_head

K = CameraIntrinsics.default()


@pytest.fixture(scope="module")
def setup():
    anatomy = planning_head(0)
    scene = build_scene_graph(anatomy)
    fs = free_space(anatomy, "left", 2.5)
    g = scene.structure("inferior_turbinate", "left").facing_vector
    target = target_surface(anatomy, "inferior_turbinate_left", g, side="left")
    near = np.asarray(fs.kdtree.query_ball_point(anatomy.nostrils["left"].center_mm - 12.0 *
                                                 anatomy.nostrils["left"].normal, 4.0), dtype=int)
    return anatomy, scene, near, target


def _direct(cands, target):
    sc = score_candidates(cands.positions_mm, cands.world_R_cameras, target.thinned(RANK_SAMPLES), K)
    return sc.s_align, sc.s_framing, sc.in_view


@pytest.mark.parametrize("optics", [0.0, 30.0])
def test_scores_kept_per_node_are_the_candidates_scores(setup, optics):
    anatomy, scene, near, target = setup
    ctx = side_context(anatomy, "left", Endoscope(optics_deg=optics), 2.5)
    up = scene.cavity("left").direction("roof")
    store = _score_store(ctx, target.thinned(RANK_SAMPLES), K)
    store.clear()
    first = candidates_at(ctx, near[: len(near) // 2], 8, up)
    assert len(first) > 0
    got = _occlusion_free_scores(ctx, first, first.world_R_cameras, target, K)
    for a, b in zip(got, _direct(first, target)):
        assert np.allclose(a, b, rtol=0, atol=1e-12)
    kept = dict(store)
    assert {k[0] for k in kept} == set(np.unique(first.node).tolist())  # one entry per node scored
    # All the nodes, some of them kept: the kept ones reused, the others scored, the same numbers.
    both = candidates_at(ctx, near, 8, up)
    again = _occlusion_free_scores(ctx, both, both.world_R_cameras, target, K)
    for a, b in zip(again, _direct(both, target)):
        assert np.allclose(a, b, rtol=0, atol=1e-12)
    assert all(store[k] is kept[k] for k in kept)  # reused, not recomputed
    n_kept = len(store)
    # Other candidates at the same nodes (a denser fan of shafts): kept apart from those of the sparser fan.
    dense = candidates_at(ctx, near, 16, up)
    for a, b in zip(_occlusion_free_scores(ctx, dense, dense.world_R_cameras, target, K), _direct(dense, target)):
        assert np.allclose(a, b, rtol=0, atol=1e-12)
    assert len(store) > n_kept and all(store[k] is kept[k] for k in kept)


def test_visible_fractions_kept_per_pose_are_the_poses_fractions(setup):
    from endonav.camera.rays import caster_for
    from endonav.viewpoint.scoring import visible_fractions
    from endonav.viewpoint.select import _target_store, _visible_fractions

    anatomy, scene, near, target = setup
    ctx = side_context(anatomy, "left", Endoscope(optics_deg=30.0), 2.5)
    caster = caster_for(anatomy)
    c = candidates_at(ctx, near, 8, scene.cavity("left").direction("roof"))
    R = c.world_R_cameras
    _target_store(ctx, "viewpoint_visibility", target, K, id(caster)).clear()
    some = np.arange(0, len(c), 3)
    first = _visible_fractions(ctx, caster, c.positions_mm[some], R[some], target, K)
    every = _visible_fractions(ctx, caster, c.positions_mm, R, target, K)  # a third of them kept
    direct = visible_fractions(caster, c.positions_mm, R, target, K)
    for a, b in zip(every, direct):
        assert np.array_equal(a, b)
    for a, b in zip(first, direct):
        assert np.array_equal(a, b[some])
