"""Execution's own IK refuses a change of arm configuration between neighbouring poses, as planning does.

The poses are real: the stretch of phantom 91's left nasal-cavity pass (scope 4.0/0, the examination's robot
base) where the sequential IK changed branch (tests/data/branch_flip_phantom91.json; the cohort case of
tests/planning/test_pass_joint_steps.py, planned before planning refused such steps).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from endonav.robot.ik import MAX_JOINT_STEP_RAD, UnreachablePose, solve_trajectory
from endonav.robot.model import forward_kinematics_mm
from endonav.robot.reach import MAX_JOINT_STEP_RAD as REACH_MAX_JOINT_STEP_RAD
from tests.robot import robot_cases

FLIP = Path(__file__).resolve().parents[1] / "data" / "branch_flip_phantom91.json"


@pytest.fixture(scope="module")
def flip():
    """(robot set-up, the poses with the flip between the last two, the planned configuration at the first)."""
    return robot_cases.pose_case(FLIP)


def test_the_guard_is_one_limit_for_planning_and_execution():
    assert REACH_MAX_JOINT_STEP_RAD == MAX_JOINT_STEP_RAD == 0.2


def test_the_poses_before_the_flip_are_followed_on_one_branch(flip):
    setup, poses, q_start = flip
    ik = solve_trajectory(setup, poses[:-1], q_start=q_start)
    assert ik.max_joint_step() <= MAX_JOINT_STEP_RAD
    T = forward_kinematics_mm(setup, ik.q)
    assert np.linalg.norm(T[:, :3, 3] - [p.position_mm for p in poses[:-1]], axis=1).max() < 0.01


def test_a_branch_flip_between_neighbouring_poses_is_refused_naming_the_joint(flip):
    setup, poses, q_start = flip
    a, b = poses[-2], poses[-1]
    assert np.linalg.norm(b.position_mm - a.position_mm) <= 1.0  # neighbours as densified (≤ 1 mm / 1°)
    with pytest.raises(UnreachablePose) as info:
        solve_trajectory(setup, poses, q_start=q_start)
    assert info.value.index == len(poses) - 1
    found = re.fullmatch(r"needs a (\d+\.\d+) rad step of joint panda_joint3 between neighbouring poses "
                         r"\(limit 0\.2 rad\): the arm would change configuration", info.value.reason)
    assert found, info.value.reason
    assert float(found.group(1)) > 3 * MAX_JOINT_STEP_RAD  # a flip (0.70 rad), not a fast but continuous motion
