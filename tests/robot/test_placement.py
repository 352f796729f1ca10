"""Automatic base placement for a bilateral examination of the demo head."""

import json

import numpy as np
from tests.robot import robot_cases

from endonav.robot.ik import solve_trajectory
from endonav.robot.placement import candidate_bases, place_base, representative_poses


def test_chosen_base_reaches_every_test_pose_with_margin(placed):
    setup, placement = placed
    assert placement.ok
    assert placement.reached == placement.total == 36
    assert placement.min_margin >= 0.05
    assert placement.candidates == len(candidate_bases(robot_cases.phantom_head(0)))
    assert "m from the nose" in placement.description
    json.dumps(placement.to_json())
    # base z is the room's up (patient anterior, supine)
    assert np.allclose(setup.world_T_base_mm[:3, 2], [0, 1, 0])


def test_both_sides_examined_from_one_base(setup):
    head = robot_cases.phantom_head(0)
    for side in ("left", "right"):
        ik = solve_trajectory(setup, representative_poses(head, side))
        margin = np.minimum(ik.q - setup.q_lower, setup.q_upper - ik.q) / (setup.q_upper - setup.q_lower)
        assert margin.min() > 0.02


def test_user_base_far_away_is_reported_not_ok(robot):
    head = robot_cases.phantom_head(0)
    T = np.eye(4)
    T[:3, 3] = [3000.0, 0.0, 0.0]
    setup, placement = place_base(robot, head, world_T_base_mm=T)
    assert not placement.ok and placement.reached == 0
    assert placement.description == "given by the user"
    assert np.allclose(setup.world_T_base_mm, T)


def test_the_same_question_on_the_same_head_is_answered_once(robot, monkeypatch):
    # A repeated or resumed examination in one process asks for the base again: the deterministic search
    # runs once per head and question; another question (other stops, one side) is searched anew.
    from collections import OrderedDict

    import endonav.anatomy.head as head_mod
    import endonav.robot.placement as placement_mod

    # A head object of its own, read from the disk cache: the session's shared one may have been asked
    # these questions already by the tests that ran before this one in the same process.
    monkeypatch.setattr(head_mod, "_loaded", OrderedDict())
    head = head_mod.phantom_head(0)
    assert head is not robot_cases.phantom_head(0)
    first, placement = place_base(robot, head)
    searches = []
    search = placement_mod._place_base
    monkeypatch.setattr(placement_mod, "_place_base", lambda *a: searches.append(a[2]) or search(*a))
    again, same = place_base(robot, head)
    assert searches == [] and same == placement
    assert np.array_equal(again.world_T_base_mm, first.world_T_base_mm) and again is not first
    _, one_side = place_base(robot, head, sides=("left",))
    assert searches == [("left",)] and one_side.total == placement.total // 2
    stops = [representative_poses(head, "left")[:3]]
    _, with_stops = place_base(robot, head, sides=("left",), plan_poses=stops)
    assert searches == [("left",), ("left",)] and with_stops.plan_poses == 3
