"""Legs along the shafts' own lines: a deep view in a slit the free-space graph does not resolve.

On the demo head's left side the 4 mm scope sees more than half of the nasopharynx from tips deep in
the floor passage whose shafts clear the wall by tenths of a millimetre; no path of the voxel graph
gets there (A* says "not connected"), yet sliding the scope in along the view's own shaft does. The
pass is planned that way and judged by the independent check like any other.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from endonav.camera.rays import caster_for
from endonav.endoscope.calibration import CameraIntrinsics
from endonav.endoscope.catalogue import scope_from_spec
from endonav.endoscope.scope import ScopePose
from endonav.errors import EndoNavError
from endonav.evaluation.visibility import observe_samples
from endonav.planning.pass_plan import plan_pass
from endonav.planning.planner import SHAFT_LINE_DEPTH_MM, plan_to_pose, shaft_line_pose
from endonav.planning.safety import check_trajectory
from endonav.viewpoint.select import ViewpointConfig, home_pose
from tests.planning.deep_views import dense_poses

SCOPE = scope_from_spec("4.0/0")
SIDE = "left"


@pytest.fixture(scope="module")
def deep_view(demo_head):
    """The demo head's tissue view and the dense search's pose that sees most of the nasopharynx."""
    view, target, poses = dense_poses(demo_head, "nasopharynx", SIDE, SCOPE)
    K = CameraIntrinsics.default()
    caster = caster_for(view)
    seen = [observe_samples(caster, target.points_mm, target.normals, p.world_T_camera, K).observed.mean()
            for p in poses]
    return view, poses[int(np.argmax(seen))], max(seen)


def test_the_deep_view_is_off_the_graph_but_reached_along_its_shaft(deep_view):
    view, goal, seen = deep_view
    assert seen > 0.4  # the view is worth having: the viewpoint stage's lattice found none above 5 %
    home = home_pose(view, SIDE, SCOPE, ViewpointConfig())
    with pytest.raises(EndoNavError, match="not connected"):
        plan_to_pose(view, SIDE, home, goal, SCOPE, check=False)
    plan = plan_pass(view, SIDE, [goal], SCOPE, names=["nasopharynx"])
    assert plan.safety.ok and plan.names == ("nasopharynx",)
    ahead, back = plan.legs  # in along the goal's line, out along the same line
    assert ahead.extra["shaft_lines"]["in_mm"] > 30 and ahead.extra["shaft_lines"]["out_mm"] == 0
    assert back.extra["shaft_lines"]["out_mm"] == pytest.approx(ahead.extra["shaft_lines"]["in_mm"])
    # The stretch in: the goal's own shaft all along, the tip on its line.
    poses = ahead.trajectory.poses
    k = next(i for i, p in enumerate(poses) if np.allclose(p.shaft_axis, goal.shaft_axis, atol=1e-9))
    line = [p for p in poses[k:]]
    assert len(line) > 30 and all(np.allclose(p.shaft_axis, goal.shaft_axis, atol=1e-9) for p in line)
    off_line = [np.linalg.norm(np.cross(p.position_mm - goal.position_mm, goal.shaft_axis)) for p in line]
    assert max(off_line) < 1e-6
    assert np.allclose(poses[-1].position_mm, goal.position_mm)
    # Judged again by the project's independent check with its own limits, and by the tissue model.
    report = check_trajectory(view, SIDE, plan.trajectory, SCOPE, SCOPE.radius_mm + 0.5, max_orientation_step_deg=15.0)
    assert report.ok, report.failures


def test_the_line_pose_is_on_the_shaft_just_inside_the_nostril(deep_view, demo_head):
    view, goal, _ = deep_view
    q = shaft_line_pose(view, SIDE, goal)
    nostril = demo_head.nostrils[SIDE]
    assert (q.position_mm - nostril.center_mm) @ nostril.normal == pytest.approx(-SHAFT_LINE_DEPTH_MM)
    assert np.allclose(q.shaft_axis, goal.shaft_axis) and np.allclose(q.roll_up, goal.roll_up)
    assert np.linalg.norm(np.cross(q.position_mm - goal.position_mm, goal.shaft_axis)) < 1e-9
    assert (goal.position_mm - q.position_mm) @ goal.shaft_axis > 0  # the goal lies ahead, deeper in
    home = home_pose(view, SIDE, SCOPE, ViewpointConfig())
    assert shaft_line_pose(view, SIDE, home) is None  # already at the opening: no line to pull back along


@settings(max_examples=60, deadline=None)
@given(depth=st.floats(0.5, 80.0), tilt=st.floats(0.0, 1.2), spin=st.floats(0.0, 6.28))
def test_line_pose_property(demo_head, depth, tilt, spin):
    """For any inward shaft through any tip deeper than the line depth, the line pose is on that shaft at that depth."""
    n = demo_head.nostrils[SIDE]
    e1 = np.cross(n.normal, [0.0, 0.0, 1.0] if abs(n.normal[2]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n.normal, e1)
    axis = -np.cos(tilt) * n.normal + np.sin(tilt) * (np.cos(spin) * e1 + np.sin(spin) * e2)
    tip = n.center_mm - depth * n.normal
    roll = np.cross(axis, e1)
    pose = ScopePose(tip, axis, roll / np.linalg.norm(roll), 0.0)
    q = shaft_line_pose(demo_head, SIDE, pose)
    if depth <= SHAFT_LINE_DEPTH_MM + 1e-6:
        assert q is None
        return
    assert (q.position_mm - n.center_mm) @ n.normal == pytest.approx(-SHAFT_LINE_DEPTH_MM, abs=1e-9)
    assert np.linalg.norm(np.cross(q.position_mm - tip, axis)) < 1e-9
    assert (tip - q.position_mm) @ axis > 0
