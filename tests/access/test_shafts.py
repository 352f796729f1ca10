"""Nostril-pivot orientation proposals, checked with independent code (dense SDF, outline polygon, fresh rays)."""

import numpy as np
import pytest

from endonav.access.context import side_context
from endonav.access.freespace import free_space
from endonav.access.shafts import (
    node_shafts,
    orientation_proposals,
    probe_nodes,
    shaft_proposals,
    shaft_proposals_batch,
)
from endonav.camera.rays import RayCaster
from endonav.endoscope.frames import roll_for
from endonav.endoscope.scope import Endoscope, ScopePose
from endonav.planning.safety import check_trajectory
from tests.camera.head_points import floor_passage_point

SCOPE = Endoscope(diameter_mm=4.0)
D_MIN = 2.5


@pytest.fixture(scope="module")
def head(demo_planning):
    """The demo head as the planner sees it (its tissue view); the real head is ``head.tissue_of[0]``."""
    demo_planning.sdf, demo_planning.wall
    return demo_planning


@pytest.fixture(scope="module")
def tips(head):
    """Tip positions in each side's free space: 30 along the floor passage (nostril to choana), 10 anywhere.

    A straight shaft through the nostril reaches the deep nose along the floor passage only (the cavity's
    slits bend round the turbinates), so most tips elsewhere have no proposal; those that do are checked too.
    """
    out = {}
    for side in ("left", "right"):
        fs = free_space(head, side, D_MIN)
        nos = head.nostrils[side]
        nodes = fs.nodes_mm[(fs.nodes_mm - nos.center_mm) @ nos.normal < -3]
        a, b = floor_passage_point(head, side, 0.0), floor_passage_point(head, side, 1.0)
        u = (b - a) / np.linalg.norm(b - a)
        rel = nodes - a
        along = (rel @ u) / np.linalg.norm(b - a)
        on_axis = np.linalg.norm(rel - np.outer(rel @ u, u), axis=1) < 1.5
        rng = np.random.default_rng(1)
        passage = np.flatnonzero(on_axis & (along < 1.0))
        passage = passage[np.argsort(along[passage])]
        passage = rng.permutation(passage[np.linspace(0, len(passage) - 1, 30).round().astype(int)])
        anywhere = rng.choice(np.flatnonzero(~on_axis), 10, replace=False)
        out[side] = nodes[np.concatenate([passage, anywhere])]
    return out


def _outer_min_sdf(head, q, axis, length_mm=20.0, step_mm=0.1):
    """Dense SDF minimum along the first ``length_mm`` of shaft outside the nostril plane (inside the volume)."""
    pts = q[None] - np.arange(step_mm, length_mm + 1e-9, step_mm)[:, None] * axis[None]
    lo, hi = head.bounds_mm()
    inside = np.all((pts >= lo + 1e-6) & (pts <= hi - 1e-6), axis=1)
    return float(head.sdf_at(pts[inside]).min()) if inside.any() else np.inf


@pytest.mark.parametrize("side", ["left", "right"])
def test_every_proposal_passes_independent_checks(head, tips, side):
    nos = head.nostrils[side]
    caster = RayCaster({"wall": head.wall.mesh})
    n_props = 0
    for p, props in zip(tips[side], shaft_proposals_batch(side_context(head, side, SCOPE, D_MIN), tips[side])):
        for a, q in zip(props.shaft_axes, props.crossing_mm):
            n_props += 1
            assert abs(np.linalg.norm(a) - 1) < 1e-9
            assert a @ -nos.normal > 0  # distal axis points into the nose
            assert abs((q - nos.center_mm) @ nos.normal) < 1e-6  # crossing on the opening plane
            assert np.allclose(np.cross(p - q, a), 0, atol=1e-6)  # crossing on the shaft line
            assert nos.contains(q[None], SCOPE.radius_mm)[0]  # shaft inside the opening by its radius
            s = np.linspace(0, 1, int(np.linalg.norm(p - q) / 0.1) + 2)
            assert head.sdf_at(p + s[:, None] * (q - p)).min() >= D_MIN - 1e-3  # whole shaft inside keeps clearance
            assert _outer_min_sdf(head, q, a) >= D_MIN - 1e-3  # and the shaft outside misses the face
            # The independent safety check on the real head under the view's safety model: mucosa indented
            # within its limit, bone and cartilage kept clear, contact force, nostril rim and face.
            report = check_trajectory(head, side, [ScopePose.from_axis(p, a)], SCOPE, D_MIN, shaft_step_mm=0.1)
            assert report.tissue and report.ok, report.failures
        if len(props):
            hits = caster.cast(np.repeat(p[None], len(props), 0), -props.shaft_axes)
            assert (hits.distance_mm >= np.linalg.norm(props.crossing_mm - p, axis=1) - 0.05).all()
    assert n_props > 100  # the floor passage is reachable by a straight shaft from end to end


def test_tip_without_clearance_or_on_the_other_side_has_no_proposals(head):
    left = head.nostrils["left"].center_mm
    in_septum = [0.0, left[1] - 30, left[2]]
    assert len(shaft_proposals(side_context(head, "left", SCOPE, D_MIN), in_septum)) == 0
    right_tip = free_space(head, "right", D_MIN).nodes_mm
    right_tip = right_tip[np.argmax((right_tip - head.nostrils["right"].center_mm) @ -head.nostrils["right"].normal
                                    * (np.abs(right_tip[:, 0] - 8) < 6))]
    assert len(shaft_proposals(side_context(head, "left", SCOPE, D_MIN), right_tip)) == 0


def test_tip_outside_the_nostril_lies_on_the_axis(head):
    nos = head.nostrils["left"]
    props = shaft_proposals(side_context(head, "left", SCOPE, D_MIN), nos.center_mm + 3 * nos.normal)
    assert props.source == "outside" and len(props) == 1
    assert np.allclose(props.shaft_axes[0], -nos.normal)


@pytest.mark.parametrize("side", ["left", "right"])
def test_tips_outside_the_nostril_keep_clearance_to_the_opening(head, side):
    """An exterior-slab tip's proposal is certified on the segment from the tip to its crossing."""
    nos = head.nostrils[side]
    nodes = free_space(head, side, D_MIN).nodes_mm
    out = nodes[(nodes - nos.center_mm) @ nos.normal >= 0]
    out = out[np.random.default_rng(2).choice(len(out), min(400, len(out)), replace=False)]
    props = shaft_proposals_batch(side_context(head, side, SCOPE, D_MIN), out)
    kept = 0
    for p, pr in zip(out, props):
        assert pr.source in ("outside", "none")
        for q, c in zip(pr.crossing_mm, pr.clearance_mm):
            kept += 1
            s = np.linspace(0, 1, int(np.linalg.norm(p - q) / 0.05) + 2)
            dense = head.sdf_at(p + s[:, None] * (q - p)).min()
            assert dense >= D_MIN - 1e-3
            assert c <= head.sdf_at(p[None])[0] + 1e-6  # the minimum over the segment, not the tip alone
    assert kept > 0


def test_batch_equals_single(head, tips):
    p = tips["left"][:5]
    batch = shaft_proposals_batch(side_context(head, "left", SCOPE, D_MIN), p)
    for q, b in zip(p, batch):
        s = shaft_proposals(side_context(head, "left", SCOPE, D_MIN), q)
        assert np.allclose(s.shaft_axes, b.shaft_axes)


def test_roll_image_up_and_continuity(head, tips):
    ctx = side_context(head, "left", SCOPE, D_MIN)
    # the first of the floor passage's tips a shaft reaches (the deepest ones may have none)
    p, poses = next((t, q) for t in tips["left"][:30] if len(q := orientation_proposals(ctx, t)))
    up = np.array([0.0, 0.0, 1.0])
    for pose in poses:
        z = pose.shaft_axis
        assert abs(pose.roll_up @ z) < 1e-9
        proj = up - (up @ z) * z
        assert pose.roll_up @ up == pytest.approx(np.linalg.norm(proj))  # as close to the roof as possible
    prev = np.array([1.0, 0.0, 0.0])
    cont = orientation_proposals(side_context(head, "left", SCOPE, D_MIN), p, prev_roll_up=prev)
    for pose in cont:
        assert np.allclose(pose.roll_up, roll_for(pose.shaft_axis, prev))
        assert pose.roll_up @ prev > 0


def test_angled_scope_enumerates_rolls(head, tips):
    sc30 = Endoscope(optics_deg=30.0)
    # The first spread tip that has a shaft through the nostril (some deep ones have none).
    ctx30 = side_context(head, "left", sc30, D_MIN)
    p, shafts = next((t, s) for t in tips["left"] if len(s := shaft_proposals(ctx30, t)))
    poses = orientation_proposals(side_context(head, "left", sc30, D_MIN), p)
    assert len(poses) == 6 * len(shafts)
    f = np.array([q.forward for q in poses[:6]])
    assert np.allclose(np.degrees(np.arccos(np.clip(f @ shafts.shaft_axes[0], -1, 1))), 30.0)
    assert len({tuple(np.round(v, 6)) for v in f}) == 6


def test_backward_camera_route_agrees_with_the_geometric_one(head, tips):
    from endonav.access.shafts import camera_shaft_proposals

    nos = head.nostrils["left"]
    agree = 0
    for p in tips["left"]:
        cam = camera_shaft_proposals(side_context(head, "left", SCOPE, D_MIN), p)
        geo = shaft_proposals(side_context(head, "left", SCOPE, D_MIN), p)
        for a, q in zip(cam.shaft_axes, cam.crossing_mm):
            assert nos.contains(q[None], SCOPE.radius_mm - 1e-6)[0]
            s = np.linspace(0, 1, int(np.linalg.norm(p - q) / 0.1) + 2)
            assert head.sdf_at(p + s[:, None] * (q - p)).min() >= D_MIN - 1e-3
        agree += (len(cam) > 0) == (len(geo) > 0)
    # both routes find (or miss) a shaft at nearly every tip (36 of 40 on the demo head)
    assert agree >= 0.85 * len(tips["left"]), agree


@pytest.mark.parametrize("side", ["left", "right"])
def test_shafts_whose_outer_part_lies_on_the_face_are_not_proposed(head, side):
    """Just inside the nostril a steep shaft can pass the opening yet lie on the lip or nose tip outside."""
    from endonav.access.shafts import opening_samples

    nos = head.nostrils[side]
    nodes = free_space(head, side, D_MIN).nodes_mm
    depth = (nodes - nos.center_mm) @ -nos.normal
    near = nodes[(depth > 1.0) & (depth < 6.0)]
    near = near[np.random.default_rng(3).choice(len(near), min(60, len(near)), replace=False)]
    q_all = opening_samples(head, side, SCOPE.radius_mm)
    on_face = 0
    for p, props in zip(near, shaft_proposals_batch(side_context(head, side, SCOPE, D_MIN), near)):
        proposed = {tuple(np.round(q, 6)) for q in props.crossing_mm}
        for q in q_all:
            a = (p - q) / np.linalg.norm(p - q)
            if a @ -nos.normal < np.cos(np.radians(80.0)):
                continue
            s = np.linspace(0, 1, int(np.linalg.norm(p - q) / 0.1) + 2)
            inner_clear = head.sdf_at(p + s[:, None] * (q - p)).min() >= D_MIN + 0.05
            if inner_clear and _outer_min_sdf(head, q, a) < D_MIN - 0.05:
                on_face += 1
                assert tuple(np.round(q, 6)) not in proposed
    assert on_face > 0  # such shafts exist on this head: the check is doing work


def test_outer_shaft_leaving_the_volume_is_judged_inside_it_only(head):
    """An outer shaft that leaves the scan through its floor is judged on the part inside (on the boundary
    itself the SDF reads "outside", which must not count as the face)."""
    from endonav.access.clearance import face_clear

    lo, hi = head.bounds_mm()
    rng = np.random.default_rng(4)
    p = np.column_stack([rng.uniform(lo[0], hi[0], 40000), rng.uniform(lo[1], hi[1], 40000),
                         rng.uniform(lo[2] + 4.0, lo[2] + 15.0, 40000)])
    p = p[head.sdf_at(p) > D_MIN + 3.0][:1500]  # clear air above the floor of the volume
    tilt = rng.normal(scale=0.3, size=(len(p), 2))
    down = np.column_stack([tilt, -np.ones(len(p))])
    down /= np.linalg.norm(down, axis=1, keepdims=True)
    axes = -down  # distal axes: the outer shaft runs along −axis, down through the floor
    clear = np.array([_outer_min_sdf(head, q, a, length_mm=20.0, step_mm=0.05) >= D_MIN + 0.1
                      for q, a in zip(p, axes)])
    assert clear.sum() > 50
    assert face_clear(side_context(head, "left", SCOPE, D_MIN), p[clear], axes[clear]).all()


def test_what_a_denser_shaft_search_found_does_not_open_nodes_to_a_sparser_one(head, tips):
    """Reachability is kept per count of opening points: the planner's lazy A* (few points) must not use
    nodes that only the upper bound's denser search (many points) reached, or a second examination on the
    same anatomy would plan otherwise than a fresh one."""
    ctx = side_context(head, "left", SCOPE, D_MIN)
    fs = ctx.free_space
    nodes = np.unique(fs.kdtree.query(tips["left"])[1])
    dense = node_shafts(ctx, nodes, 48)
    probe_nodes(ctx, nodes, 3)
    sparse = shaft_proposals_batch(ctx, fs.nodes_mm[nodes], 3)
    reached_dense = np.array([len(a) > 0 for a in dense])
    reached_sparse = np.array([len(p) > 0 for p in sparse])
    assert (reached_dense & ~reached_sparse).any()  # the two searches differ at some node
    np.testing.assert_array_equal(ctx.shaft_status(3)[nodes], np.where(reached_sparse, 1, -1))
    np.testing.assert_array_equal(ctx.shaft_status(48)[nodes], np.where(reached_dense, 1, 0))


def test_shaft_knowledge_is_put_back_and_what_was_found_learned_again(head, tips):
    """What a pass's legs plan from (:func:`endonav.planning.pass_plan.plan_pass`): the knowledge before a leg,
    put back after it, with what the leg found returned and added again once the pass keeps the leg."""
    ctx = side_context(head, "right", SCOPE, D_MIN)
    nodes = np.unique(ctx.free_space.kdtree.query(tips["right"])[1])
    probe_nodes(ctx, nodes[:5], 3)
    before = ctx.shaft_status(3).copy()
    known = ctx.shaft_knowledge()
    probe_nodes(ctx, nodes, 3)
    node_shafts(ctx, nodes[:3], 7)  # a count of opening points not known before
    found = ctx.restore_shaft_knowledge(known)
    np.testing.assert_array_equal(ctx.shaft_status(3), before)
    assert not ctx.shaft_status(7).any()
    idx, status = found[3]
    assert set(idx.tolist()) == set(nodes[5:].tolist()) - set(np.flatnonzero(before).tolist())
    expect = np.where([len(p) > 0 for p in shaft_proposals_batch(ctx, ctx.free_space.nodes_mm[idx], 3)], 1, -1)
    np.testing.assert_array_equal(status, expect)
    ctx.learn_shafts(found)
    np.testing.assert_array_equal(ctx.shaft_status(3)[nodes], np.where(
        [len(p) > 0 for p in shaft_proposals_batch(ctx, ctx.free_space.nodes_mm[nodes], 3)], 1, -1))
