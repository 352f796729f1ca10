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
