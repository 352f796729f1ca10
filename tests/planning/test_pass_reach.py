"""Planning with the arm: a base placed badly on purpose, and a leg rolled the other way round.

The arm is the real Panda model; reachability is judged by the project's IK and checked here by
forward kinematics and the reach sphere, not by the planner's own bookkeeping.
"""

from __future__ import annotations

import functools
import itertools

import numpy as np
import pytest

from endonav.access.context import side_context
from endonav.access.entry import entry_axis
from endonav.command.interpret import interpret
from endonav.endoscope.catalogue import scope_from_spec
from endonav.planning.pass_plan import ArmCannotFollow, plan_pass
from endonav.planning.planner import PlannerConfig, plan_to_pose, rerolled
from endonav.robot.ik import flange_reach_m, tip_T_flange_m
from endonav.robot.model import forward_kinematics_mm, load_robot, world_pose_to_base_m
from endonav.robot.placement import place_base
from endonav.robot.reach import arm_reach, reach_pose
from endonav.scene.graph import build_scene_graph
from endonav.viewpoint.select import ViewpointConfig, home_pose, target_viewpoint
from tests.robot.robot_cases import phantom_head, planning_head

SIDE = "left"
SCOPE = scope_from_spec("2.7/0")
VCFG = ViewpointConfig(min_visible_fraction=0.05)  # the examination's floor: the best view there is


@functools.lru_cache(maxsize=1)
def _case():
    """The demo head's tissue view, its scene, the unconstrained inferior-turbinate viewpoint, a well placed arm."""
    view = planning_head(0)
    scene = build_scene_graph(view)
    (obj,) = interpret("inspect the inferior turbinate", scene, side=SIDE)
    free = target_viewpoint(view, scene, obj, SCOPE, config=VCFG)
    setup, _ = place_base(load_robot(endoscope=SCOPE), phantom_head(0), sides=(SIDE,))
    return view, scene, obj, free, setup


def _world_point(setup, p_m):
    W = setup.world_T_base_mm
    return W[:3, :3] @ (1000.0 * np.asarray(p_m)) + W[:3, 3]


def _flange_w(setup, pose):
    return _world_point(setup, (world_pose_to_base_m(setup, pose) * tip_T_flange_m(setup)).translation)


def _base_just_short_of(setup, pose, short_mm: float = 3.0, toward=None):
    """The same base orientation, moved so the flange at ``pose`` lies ``short_mm`` beyond the arm's reach,
    the shoulder on the side of ``toward``'s flange (default: where it is now)."""
    shoulder_m, reach_m = flange_reach_m(setup)
    flange_w = _flange_w(setup, pose)
    shoulder_w = _world_point(setup, shoulder_m)
    aim = shoulder_w if toward is None else _flange_w(setup, toward)
    u = (aim - flange_w) / np.linalg.norm(aim - flange_w)
    T = setup.world_T_base_mm.copy()
    T[:3, 3] += flange_w + (1000.0 * reach_m + short_mm) * u - shoulder_w
    return setup.with_base(T)


def _flange_distance_mm(setup, pose) -> float:
    shoulder_m, _ = flange_reach_m(setup)
    return 1000.0 * float(np.linalg.norm((world_pose_to_base_m(setup, pose) * tip_T_flange_m(setup)).translation
                                         - shoulder_m))


def _bad_setup():
    """The well placed arm moved so its shoulder is on the line from the free view's flange through the entry's,
    the free view's flange 0.5 mm beyond its reach: the entry is held, the best view and the way to it are not."""
    view, _, _, free, setup = _case()
    entry = entry_axis(side_context(view, SIDE, SCOPE, PlannerConfig().clearance_mm(SCOPE)))
    # Half a millimetre short: further out, every view of the turbinate that the viewpoint stage finds lies
    # beyond the reach too (the turbinate's views lie along the entry's line), and the view is refused.
    return _base_just_short_of(setup, free.pose, short_mm=0.5, toward=entry.inside), entry


def test_a_badly_placed_base_makes_the_viewpoint_one_the_arm_holds_and_say_so():
    view, scene, obj, free, _ = _case()
    bad, entry = _bad_setup()
    _, reach_m = flange_reach_m(bad)
    assert _flange_distance_mm(bad, free.pose) > 1000.0 * reach_m  # the best view is out of reach, by geometry
    assert max(_flange_distance_mm(bad, entry.outside), _flange_distance_mm(bad, entry.inside)) \
        < 1000.0 * reach_m - 10.0
    arm = arm_reach(bad)
    assert not arm.reachable(free.pose)
    vp = target_viewpoint(view, scene, obj, SCOPE, config=VCFG, reachable=arm.reachable)
    assert np.linalg.norm(vp.pose.position_mm - free.pose.position_mm) > 1.0 or \
        np.degrees(np.arccos(np.clip(vp.pose.shaft_axis @ free.pose.shaft_axis, -1, 1))) > 1.0
    assert _flange_distance_mm(bad, vp.pose) <= 1000.0 * reach_m
    assert reach_pose(arm, vp.pose).converged
    T = forward_kinematics_mm(bad, reach_pose(arm, vp.pose).q)  # the arm's own kinematics hold it there
    assert np.linalg.norm(T[:3, 3] - vp.pose.position_mm) < 0.02
    assert vp.visible_fraction >= VCFG.min_visible_fraction
    assert any("out of the arm's reach" in n for n in vp.notes)

    # The graph's way there crosses poses the arm cannot hold at this base; straight in along the view's
    # own shaft it holds every pose: the pass goes that way, and the arm's joint path realises it.
    plan = plan_pass(view, SIDE, [vp.pose], SCOPE, names=["inferior turbinate"], arm=arm)
    assert plan.safety.ok and plan.legs[0].extra["shaft_lines"]["in_mm"] > 0
    assert plan.joints is not None and int(plan.joints.source_index.max()) + 1 == len(plan.trajectory)
    for k in range(0, len(plan.trajectory), 7):  # the arm's own kinematics hold the planned poses
        T = forward_kinematics_mm(bad, plan.joints.q[int(np.flatnonzero(plan.joints.source_index == k)[-1])])
        assert np.linalg.norm(T[:3, 3] - plan.trajectory.poses[k].position_mm) < 0.05


def test_an_examination_with_a_bad_base_does_what_the_arm_can_and_refuses_the_rest_before_ik(tmp_path):
    from endonav.exam.protocol import ExamPass, Protocol
    from endonav.exam.run import ExamConfig, Examination

    protocol = Protocol("bad base", (ExamPass("inferior turbinate", ("inspect the inferior turbinate",)),
                                     ExamPass("entry", ("advance slightly",))))
    config = ExamConfig(upper_bound=False, save_frames=0, extra_views=0, view_search="light")
    # The best view out of reach: the view the arm holds is taken instead, and the pass says so.
    bad, _ = _bad_setup()
    state = Examination(phantom_head(0), "demo", tmp_path / "view", (SIDE,), protocol, SCOPE, config, robot=bad).run()
    first, second = state["sides"][SIDE]["passes"]
    assert first["status"] == "done" and first["safety"]["ok"]
    (vp,) = first["viewpoints"]
    assert vp["visible_fraction"] >= VCFG.min_visible_fraction
    assert any("out of the arm's reach passed over" in n for n in vp["notes"])
    # what the arm can do is done, executed on the joint path planning found
    assert second["status"] == "done"
    assert all(p["joints"]["min_joint_margin"] > 0 for p in (first, second))
    assert state["robot_base"]["description"] == "given by the user"
    # Not even the pose just inside the nostril within reach: every pass refused, by planning, naming the arm.
    view, _, _, _, setup = _case()
    far = _base_just_short_of(setup, home_pose(view, SIDE, SCOPE, VCFG), short_mm=40.0)
    state = Examination(phantom_head(0), "demo", tmp_path / "far", (SIDE,), protocol, SCOPE, config, robot=far).run()
    first, second = state["sides"][SIDE]["passes"]
    assert (first["status"], first["stage"]) == ("refused", "reach")
    assert "the arm cannot hold the entry pose" in first["reason"]
    assert second["status"] == "refused" and "the arm can hold" in second["reason"]
    assert not any(p.get("stage") == "ik" for p in (first, second))


def test_a_pass_the_arm_cannot_begin_is_refused_with_a_reason_not_handed_to_ik():
    view, _, _, free, setup = _case()
    start = home_pose(view, SIDE, SCOPE, VCFG)
    bad = _base_just_short_of(setup, start, short_mm=40.0)  # even the pose just inside the nostril is beyond
    with pytest.raises(ArmCannotFollow, match="the arm cannot hold the entry pose"):
        plan_pass(view, SIDE, [free.pose], SCOPE, arm=arm_reach(bad))


def test_a_leg_rolled_a_full_turn_ends_in_the_same_pose_and_rolls_a_turn_more():
    view, scene, obj, _, _ = _case()
    angled = scope_from_spec("2.7/30")
    start = home_pose(view, SIDE, angled, VCFG)
    goal = target_viewpoint(view, scene, obj, angled, config=VCFG).pose
    leg = plan_to_pose(view, SIDE, start, goal, angled, check=False)
    turned = rerolled(leg, 1)
    a, b = leg.trajectory.poses, turned.trajectory.poses
    assert np.allclose(b[-1].world_T_tip, a[-1].world_T_tip) and np.allclose(b[0].world_T_tip, a[0].world_T_tip)
    # the tip path and shafts at the waypoints are the leg's; the roll turns 360° more on the way

    def total_roll_deg(poses):
        total = 0.0
        for p, q in itertools.pairwise(poses):
            r = q.roll_up - (q.roll_up @ p.shaft_axis) * p.shaft_axis
            total += np.degrees(np.arctan2(np.cross(p.roll_up, r) @ p.shaft_axis, p.roll_up @ r))
        return total

    assert abs(abs(total_roll_deg(b) - total_roll_deg(a)) - 360.0) < 15.0
    steps = [np.degrees(np.arccos(np.clip((np.trace(p.world_T_tip[:3, :3].T @ q.world_T_tip[:3, :3]) - 1) / 2,
                                          -1, 1))) for p, q in itertools.pairwise(b)]
    assert max(steps) <= 15.0 + 1e-6  # still within the planner's orientation step


def test_a_way_back_the_arm_cannot_follow_is_the_way_in_retraced(monkeypatch):
    """The leg back to the nostril refused by the arm (fault injection: the 30° scope's deep views of phantoms 2
    and 3 did this on a placed base): the pass goes back the way it came, every pose one the arm held."""
    import endonav.planning.pass_plan as pass_plan

    view, _, _, free, setup = _case()
    arm = arm_reach(setup)
    plain = plan_pass(view, SIDE, [free.pose], SCOPE, names=["inferior turbinate"], arm=arm)
    real_leg = pass_plan._arm_leg

    def no_way_back(arm_, joints, leg, name, *rest):
        if name == "nostril":
            raise ArmCannotFollow("the arm cannot follow the leg to nostril (injected)", name)
        return real_leg(arm_, joints, leg, name, *rest)

    monkeypatch.setattr(pass_plan, "_arm_leg", no_way_back)
    plan = plan_pass(view, SIDE, [free.pose], SCOPE, names=["inferior turbinate"], arm=arm)
    assert plan.safety.ok and plan.names == plain.names == ("inferior turbinate",)
    back = plan.legs[-1]
    assert back.extra["retraced"]["legs"] == 1
    # the way back is the way in reversed, from the viewpoint to the end of the entry stretch
    way_in = [p.position_mm for p in plain.legs[0].trajectory.poses]
    assert np.allclose([p.position_mm for p in back.trajectory.poses], way_in[::-1])
    assert np.allclose(back.trajectory.poses[-1].position_mm, plan.entry.inside.position_mm)
    assert plan.viewpoint_indices() == plain.viewpoint_indices()
    # the arm's own kinematics hold every pose of it on the joint path planning found
    for k in range(0, len(plan.trajectory), 5):
        T = forward_kinematics_mm(setup, plan.joints.q[int(np.flatnonzero(plan.joints.source_index == k)[-1])])
        assert np.linalg.norm(T[:3, 3] - plan.trajectory.poses[k].position_mm) < 0.05
