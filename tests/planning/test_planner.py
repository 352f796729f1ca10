import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from endonav.access.context import side_context
from endonav.access.entry import entry_axis
from endonav.endoscope.scope import Endoscope
from endonav.errors import EndoNavError
from endonav.planning.pass_plan import plan_pass
from endonav.planning.planner import plan_to_pose
from endonav.planning.safety import UnsafePlanError
from endonav.planning.targets import look_at_goal

from .checks import assert_trajectory_safe
from .conftest import D_MIN


@pytest.fixture(scope="module")
def goal(tube, scope0):
    return look_at_goal(tube, "left", [-6.0, -35.0, 12.0], [-14.0, -15.0, 2.0], scope0, D_MIN)


def test_plan_reaches_goal_safely(tube, scope0, goal):
    ent = entry_axis(side_context(tube, "left", scope0, D_MIN))
    plan = plan_to_pose(tube, "left", ent.inside, goal, scope0)
    poses = plan.poses
    assert np.allclose(poses[0].position_mm, ent.inside.position_mm)
    assert np.allclose(poses[-1].position_mm, goal.position_mm)
    assert np.allclose(poses[-1].shaft_axis, goal.shaft_axis) and np.allclose(poses[-1].roll_up, goal.roll_up)
    assert plan.safety.ok
    assert plan.smoothed_length_mm <= plan.raw_length_mm + 1e-9
    steps = np.linalg.norm(np.diff(plan.waypoints_mm, axis=0), axis=1)
    assert steps.max() <= 1.0 + 1e-9
    assert plan.safety.max_orientation_step_deg <= 15.0
    assert_trajectory_safe(tube, "left", poses, scope0.radius_mm, D_MIN)
    d = plan.to_json()
    assert set(d["timings_s"]) >= {"freespace", "astar", "smoothing", "proposals", "dp", "safety", "total"}


def test_angled_scope_plan(tube):
    sc = Endoscope(optics_deg=30.0)
    g = look_at_goal(tube, "left", [-6.0, -35.0, 12.0], [-14.0, -15.0, 2.0], sc, D_MIN)
    ent = entry_axis(side_context(tube, "left", sc, D_MIN))
    plan = plan_to_pose(tube, "left", ent.inside, g, sc)
    assert plan.safety.ok and max(plan.n_candidates[1:-1]) > 1
    assert np.allclose(plan.poses[-1].forward, g.forward)


def test_pass_plan_enters_and_exits_on_the_nostril_axis(tube, scope0, goal):
    g2 = look_at_goal(tube, "left", [-6.0, -20.0, 6.0], [-14.0, -20.0, 2.0], scope0, D_MIN)
    pp = plan_pass(tube, "left", [goal, g2], scope0, names=["a", "b"])
    t = pp.trajectory
    nos = tube.nostrils["left"]
    labels = [s[0] for s in t.segments()]
    assert labels == ["entry", "to:a", "to:b", "to:nostril", "exit"]
    for k in (0, -1):  # starts and ends outside the face, on the axis
        assert (t[k].position_mm - nos.center_mm) @ nos.normal > 0
        assert np.allclose(t[k].shaft_axis, -nos.normal)
    vi = pp.viewpoint_indices()
    assert np.allclose(t[vi[0]].position_mm, goal.position_mm) and np.allclose(t[vi[1]].position_mm, g2.position_mm)
    assert pp.safety.ok
    assert_trajectory_safe(tube, "left", t.poses, scope0.radius_mm, D_MIN)
    import json

    d = json.loads(json.dumps(pp.to_json()))  # every value a person can inspect
    assert d["objectives"] == ["a", "b"] and d["safety"]["ok"] and len(d["legs"]) == 3
    assert len(d["trajectory"]["poses"]) == len(t)


def test_unreachable_goal_is_a_clear_error(tube, scope0):
    ent = entry_axis(side_context(tube, "left", scope0, D_MIN))
    right = look_at_goal(tube, "right", [6.0, -20.0, 3.0], [14.0, -20.0, 2.0], scope0, D_MIN)
    with pytest.raises(EndoNavError, match="not reachable from the left nostril"):
        plan_to_pose(tube, "left", ent.inside, right, scope0)


def test_an_unreachable_optional_view_is_left_out_and_a_required_one_is_an_error(tube, scope0, goal):
    right = look_at_goal(tube, "right", [6.0, -20.0, 3.0], [14.0, -20.0, 2.0], scope0, D_MIN)  # other cavity
    pp = plan_pass(tube, "left", [goal, right], scope0, names=["a", "extra"], optional=[1])
    assert pp.names == ("a",) and [n for n, _ in pp.skipped] == ["extra"]
    assert "not reachable from the left nostril" in pp.skipped[0][1]
    assert [s[0] for s in pp.trajectory.segments()] == ["entry", "to:a", "to:nostril", "exit"]
    assert pp.safety.ok and pp.to_json()["skipped"][0]["name"] == "extra"
    with pytest.raises(EndoNavError, match="cannot reach extra"):
        plan_pass(tube, "left", [goal, right], scope0, names=["a", "extra"])


def test_an_optional_view_the_next_objective_cannot_be_reached_from_is_left_out(tube, scope0, goal, monkeypatch):
    """Fault injection: the leg from the extra view on to objective b fails; b is planned from a instead."""
    import endonav.planning.pass_plan as pass_plan

    extra = look_at_goal(tube, "left", [-6.0, -20.0, 6.0], [-14.0, -20.0, 2.0], scope0, D_MIN)
    b = look_at_goal(tube, "left", [-8.0, -10.0, 8.0], [-14.0, -25.0, 2.0], scope0, D_MIN)
    def flaky(real):
        def plan(anatomy, side, start, target, *args, **kw):
            if np.allclose(start.position_mm, extra.position_mm) and target is b:
                raise EndoNavError("no smooth orientation sequence (injected)")
            return real(anatomy, side, start, target, *args, **kw)
        return plan

    # no leg of either kind (on the graph, or along the shafts' lines) from the extra view to b
    monkeypatch.setattr(pass_plan, "plan_to_pose", flaky(pass_plan.plan_to_pose))
    monkeypatch.setattr(pass_plan, "plan_along_shaft_lines", flaky(pass_plan.plan_along_shaft_lines))
    pp = plan_pass(tube, "left", [goal, extra, b], scope0, names=["a", "extra", "b"], optional=[1])
    assert pp.names == ("a", "b")
    assert pp.skipped == (("extra", "no leg from it reaches b: no smooth orientation sequence (injected)"),)
    assert [s[0] for s in pp.trajectory.segments()] == ["entry", "to:a", "to:b", "to:nostril", "exit"]
    vi = pp.viewpoint_indices()
    assert np.allclose(pp.trajectory[vi[1]].position_mm, b.position_mm) and pp.safety.ok
    assert_trajectory_safe(tube, "left", pp.trajectory.poses, scope0.radius_mm, D_MIN)
    with pytest.raises(EndoNavError, match="cannot reach b: no smooth"):  # no extra view to leave out
        plan_pass(tube, "left", [extra, b], scope0, names=["a", "b"])


def test_a_plan_failing_the_safety_check_is_never_returned(tube, scope0, goal, monkeypatch):
    # Fault injection: a proposer bug that tilts every shaft by 25° (and a planner that does not notice)
    # must be caught by the independent check.
    import dataclasses

    import endonav.planning.planner as planner
    from endonav.endoscope.frames import rotate_about

    real = planner.shaft_proposals_batch

    def buggy(*args, **kwargs):
        out = []
        for p in real(*args, **kwargs):
            axes = np.array([rotate_about(a, np.array([1.0, 0.0, 0.0]), np.radians(25)) for a in p.shaft_axes])
            out.append(dataclasses.replace(p, shaft_axes=axes.reshape(-1, 3)))
        return out

    monkeypatch.setattr(planner, "shaft_proposals_batch", buggy)
    monkeypatch.setattr(planner, "_bad_transitions", lambda *a, **k: [])  # and its own motion check misses it
    ent = entry_axis(side_context(tube, "left", scope0, D_MIN))
    with pytest.raises(UnsafePlanError) as err:
        plan_to_pose(tube, "left", ent.inside, goal, scope0)
    assert not err.value.report.ok and "safety check" in str(err.value)


def test_sides_are_treated_alike_on_a_mirrored_head(tube, scope0, goal):
    mirror = tube.mirrored()
    ent = entry_axis(side_context(tube, "left", scope0, D_MIN))
    flip = np.array([-1.0, 1.0, 1.0])
    from endonav.endoscope.scope import ScopePose

    m_start = ScopePose(ent.inside.position_mm * flip, ent.inside.shaft_axis * flip, ent.inside.roll_up * flip)
    m_goal = ScopePose(goal.position_mm * flip, goal.shaft_axis * flip, goal.roll_up * flip)
    a = plan_to_pose(tube, "left", ent.inside, goal, scope0)
    b = plan_to_pose(mirror, "right", m_start, m_goal, scope0)
    assert a.safety.ok and b.safety.ok
    assert b.extra["astar"]["cost_mm"] == pytest.approx(a.extra["astar"]["cost_mm"], abs=1e-9)
    assert b.smoothed_length_mm == pytest.approx(a.smoothed_length_mm, rel=0.02)


@settings(max_examples=60, deadline=None)
@given(axis=st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: np.linalg.norm(v) > 0.1),
       start=st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: np.linalg.norm(v) > 0.1),
       angle=st.floats(-3.1, 3.1))
def test_the_signed_roll_angle_is_the_rotation_that_carries_one_roll_to_the_other(axis, start, angle):
    from endonav.endoscope.frames import rotate_about
    from endonav.planning.planner import _signed_angle

    z = np.array(axis) / np.linalg.norm(axis)
    a = np.array(start) - (np.array(start) @ z) * z
    assume(np.linalg.norm(a) > 0.1)
    a /= np.linalg.norm(a)
    b = rotate_about(a, z, angle)
    assert float(_signed_angle(a, b, z)) == pytest.approx(angle, abs=1e-9)
    # row by row, as the planner turns a whole pass's rolls at once
    rows = _signed_angle(np.stack([a, b]), np.stack([b, a]), np.stack([z, z]))
    assert rows == pytest.approx([angle, -angle], abs=1e-9)


def test_the_rolls_of_a_shaft_are_found_among_candidates_the_arm_thinned():
    """The lazy DP's transition test reads the shafts only, so a bad transition is forbidden for each roll of the
    same two shafts: ``_same_shaft`` finds those rolls among candidates enumerated per roll, also after some were
    left out (the arm)."""
    from endonav.endoscope.frames import roll_candidates
    from endonav.planning.planner import _same_shaft

    rng = np.random.default_rng(3)
    shafts = rng.normal(size=(5, 3))
    shafts /= np.linalg.norm(shafts, axis=1, keepdims=True)
    z, _ = roll_candidates(shafts, 6)
    held = np.ones(len(z), dtype=bool)
    held[[1, 8, 9, 29]] = False  # rolls the arm cannot hold
    z = z[held]
    owner = np.repeat(np.arange(5), 6)[held]
    for k in range(len(z)):
        same = _same_shaft(z, k)
        assert np.array_equal(same, np.flatnonzero(owner == owner[k]))


def test_a_leg_with_no_smooth_orientation_sequence_gives_up_within_the_round_budget(tube, scope0, goal, monkeypatch):
    """Fault injection: every sequence the DP chooses has a bad transition, so none is ever accepted. The lazy DP
    stops after LAZY_DP_ROUNDS rounds per refinement (it used to run 200, about 2 s for a leg that fails anyway)."""
    import endonav.planning.planner as planner

    ent = entry_axis(side_context(tube, "left", scope0, D_MIN))
    solves = []
    real = planner.select_orientations

    def counted(*args, **kw):
        solves.append(1)
        return real(*args, **kw)

    monkeypatch.setattr(planner, "select_orientations", counted)
    monkeypatch.setattr(planner, "_bad_transitions", lambda ctx, wps, axes, indices: [1])
    with pytest.raises(EndoNavError, match="no smooth orientation sequence"):
        plan_to_pose(tube, "left", ent.inside, goal, scope0)
    assert 0 < len(solves) <= 6 * planner.LAZY_DP_ROUNDS
    assert planner.LAZY_DP_ROUNDS <= 20
