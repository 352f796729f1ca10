"""Direct legs: two nearby views the free-space graph does not join, reached straight from one to the other.

The dense view search's poses of the demo head's left Eustachian tube (4 mm 30° scope) lie deep behind
the choana, some on lines the voxel graph does not resolve (2 of its first 40 pairs joined straight); the
posterior pass left extra views there out ("not reachable from the nostril") until a leg could go straight
between two of them. A direct leg is accepted only where the project's own
safety check passes it, judged here again with independent numbers.
"""

from __future__ import annotations

import numpy as np
import pytest

from endonav.access.tissue import DEFAULT_SLACK_MM, tissue_view
from endonav.anatomy.contact import DEFAULT_SAFETY
from endonav.endoscope.catalogue import scope_from_spec
from endonav.endoscope.scope import ScopePose
from endonav.errors import EndoNavError
from endonav.planning.planner import DIRECT_LEG_MAX_MM, plan_direct, plan_to_pose
from endonav.planning.safety import check_trajectory
from tests.planning.deep_views import dense_poses

SCOPE = scope_from_spec("4.0/30")
SIDE = "left"


@pytest.fixture(scope="module")
def deep_poses(demo_head):
    view, _, poses = dense_poses(demo_head, "eustachian_tube", SIDE, SCOPE)
    return view, poses


def _pairs(poses, lo_mm, hi_mm):
    P = np.array([p.position_mm for p in poses])
    d = np.linalg.norm(P[:, None] - P[None], axis=2)
    i, j = np.nonzero((d > lo_mm) & (d < hi_mm))
    return [(poses[a], poses[b]) for a, b in zip(i, j) if a < b]


def test_a_direct_leg_joins_two_deep_views_the_graph_does_not(deep_poses):
    view, poses = deep_poses
    joined = []
    for a, b in _pairs(poses, 1.0, DIRECT_LEG_MAX_MM)[:40]:
        try:
            joined.append((a, b, plan_direct(view, SIDE, a, b, SCOPE, label="to:b")))
        except EndoNavError as exc:
            assert str(exc).startswith("no direct leg to b: ")
    assert joined, "no pair of the dense search's poses is joined straight"
    off_graph = 0
    for a, b, leg in joined:
        traj = leg.trajectory
        assert traj.poses[0] is a and traj.poses[-1] is b
        # the tip on the segment a -> b, the shaft turning on the great circle between the two axes
        P, seg = traj.positions_mm, b.position_mm - a.position_mm
        along = (P - a.position_mm) @ seg / (seg @ seg)
        assert np.allclose(a.position_mm + along[:, None] * seg, P, atol=1e-9)
        assert np.all(np.diff(along) >= -1e-12) and along[0] == 0 and along[-1] == pytest.approx(1)
        n = np.cross(a.shaft_axis, b.shaft_axis)
        if np.linalg.norm(n) > 1e-6:
            assert np.abs(traj.shaft_axes @ (n / np.linalg.norm(n))).max() < 1e-9
        # judged again: the limits of the safety model with no tolerance, the orientation steps
        report = check_trajectory(view, SIDE, traj, SCOPE, SCOPE.radius_mm + 0.5, tolerance_mm=0.0)
        assert report.ok, report.failures
        # with the slack the planner keeps everywhere (the timed spline strays from the poses a little)
        assert report.min_hard_clearance_mm >= DEFAULT_SAFETY.hard_clearance_mm + DEFAULT_SLACK_MM
        assert report.max_indentation_mm <= DEFAULT_SAFETY.max_indentation_mm - DEFAULT_SLACK_MM
        try:
            plan_to_pose(view, SIDE, a, b, SCOPE, check=False)
        except EndoNavError:
            off_graph += 1
    assert off_graph, "every joined pair was on the graph too: the direct leg added nothing"


def test_views_too_far_apart_are_not_joined(deep_poses):
    view, poses = deep_poses
    a = poses[0]
    b = ScopePose(a.position_mm + np.array([0.0, 0.0, DIRECT_LEG_MAX_MM + 1.0]), a.shaft_axis, a.roll_up, 30.0)
    with pytest.raises(EndoNavError, match=r"mm apart \(at most 30 mm\)"):
        plan_direct(view, SIDE, a, b, SCOPE)


def test_a_straight_leg_through_the_wall_is_refused_with_the_checks_reason(deep_poses):
    view, poses = deep_poses
    a = poses[0]
    # 20 mm lateral from a deep view behind the choana: through the side wall of the nasopharynx
    b = ScopePose(a.position_mm + np.array([20.0, 0.0, 0.0]), a.shaft_axis, a.roll_up, 30.0)
    with pytest.raises(EndoNavError, match="no direct leg to goal: .*(indent|hard clearance|airway)"):
        plan_direct(view, SIDE, a, b, SCOPE)


def test_a_robust_margin_is_kept_by_the_direct_legs_too(deep_poses, demo_head):
    """A robust study widens the view's slack (ExamConfig.planning_margin_mm): a direct leg must keep it as the
    graph legs do, not the default 0.1 mm."""
    view, poses = deep_poses
    robust = tissue_view(demo_head, DEFAULT_SAFETY, slack_mm=DEFAULT_SLACK_MM + 0.5)
    assert robust.slack_mm == pytest.approx(0.6) and view.slack_mm == pytest.approx(DEFAULT_SLACK_MM)
    near_bone = []
    for a, b in _pairs(poses, 1.0, DIRECT_LEG_MAX_MM)[:40]:
        try:
            leg = plan_direct(view, SIDE, a, b, SCOPE, label="to:b")
        except EndoNavError:
            continue
        report = check_trajectory(view, SIDE, leg.trajectory, SCOPE, SCOPE.radius_mm + 0.5, tolerance_mm=0.0)
        if report.min_hard_clearance_mm < DEFAULT_SAFETY.hard_clearance_mm + 0.6:
            near_bone.append((a, b))
    assert near_bone, "no leg joined at the default slack comes within the robust margin: the test shows nothing"
    for a, b in near_bone:
        with pytest.raises(EndoNavError, match="no direct leg to b: "):
            plan_direct(robust, SIDE, a, b, SCOPE, label="to:b")
