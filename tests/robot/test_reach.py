"""Reachability for the planner: poses and pass paths through the same IK execution uses, with a margin."""

from __future__ import annotations

import numpy as np
import pytest

from endonav.endoscope.scope import ScopePose
from endonav.robot.ik import UnreachablePose, flange_reach_m, tip_T_flange_m
from endonav.robot.model import forward_kinematics_mm, world_pose_to_base_m
from endonav.robot.reach import (
    ReachOptions,
    arm_reach,
    densify,
    extend_path,
    follow_poses,
    reach_pose,
)
from tests.robot.robot_cases import insertion, placed


def _tip_errors_mm(setup, path):
    T = forward_kinematics_mm(setup, path.q)
    want = np.stack([p.world_T_tip for p in path.poses])
    return np.linalg.norm(T[:, :3, 3] - want[:, :3, 3], axis=1), np.degrees(
        np.arccos(np.clip((np.einsum("nij,nij->n", T[:, :3, :3], want[:, :3, :3]) - 1) / 2, -1, 1)))


def test_a_pass_path_reaches_every_dense_pose_inside_the_planning_margin():
    setup, _ = placed()
    poses = list(insertion("left").poses)
    path = follow_poses(arm_reach(setup), poses)
    dense, src = densify(poses)
    assert len(path.poses) == len(dense) and np.array_equal(path.source_index, src)
    err_mm, err_deg = _tip_errors_mm(setup, path)
    assert err_mm.max() < 0.02 and err_deg.max() < 0.02  # IK's own tolerance is 0.01 mm / 0.01°
    margin_rad = ReachOptions().limit_margin_rad
    assert np.all(path.q >= setup.q_lower + margin_rad - 1e-9) and np.all(path.q <= setup.q_upper - margin_rad + 1e-9)
    rng = setup.q_upper - setup.q_lower
    assert path.min_margin == pytest.approx(np.min(np.minimum(path.q - setup.q_lower, setup.q_upper - path.q) / rng))
    assert path.min_manipulability > 0
    assert path.ik.max_joint_step() < 0.1  # 1 mm / 1° steps: no branch switch along a straight insertion


def test_a_path_extended_leg_by_leg_equals_the_path_of_the_joined_poses():
    setup, _ = placed()
    poses = list(insertion("left").poses)
    cut = len(poses) // 2
    reach = arm_reach(setup)
    whole = follow_poses(reach, poses)
    first, _ = extend_path(reach, None, poses[: cut + 1])
    joined, tail_margin = extend_path(reach, first, poses[cut:])  # the leg starts where the first ended
    assert len(joined.poses) == len(whole.poses)
    assert np.array_equal(joined.source_index, whole.source_index)
    assert np.abs(joined.q - whole.q).max() < 1e-9  # same seeds, same solves
    assert joined.min_margin == pytest.approx(min(first.min_margin, tail_margin))


def test_a_pose_beyond_the_arms_reach_is_refused_by_index_and_asked_once():
    setup, _ = placed()
    reach = arm_reach(setup)
    poses = list(insertion("left").poses)
    # Move the last pose 600 mm farther from the arm's shoulder: its flange leaves the reach sphere.
    last = poses[-1]
    shoulder_m, reach_m = flange_reach_m(setup)
    W = setup.world_T_base_mm
    away = last.position_mm - (W[:3, :3] @ (1000.0 * shoulder_m) + W[:3, 3])
    far = ScopePose(last.position_mm + 600.0 * away / np.linalg.norm(away), last.shaft_axis, last.roll_up,
                    last.optics_deg)
    flange = (world_pose_to_base_m(setup, far) * tip_T_flange_m(setup)).translation
    assert np.linalg.norm(flange - shoulder_m) > reach_m  # truly out of reach
    assert not reach_pose(reach, far).converged
    assert not reach.reachable(far) and reach.asked == 1 and reach.refused == 1  # the second ask is cached
    with pytest.raises(UnreachablePose) as err:
        follow_poses(reach, poses[:-1] + [far])
    assert err.value.index == len(poses) - 1  # the planned pose, not a dense one
    assert reach_pose(reach, poses[0]).converged and reach.asked == 2


def test_probe_answers_are_shared_by_one_placement_and_only_by_it():
    setup, _ = placed()
    pose = insertion("left").poses[-1]
    first = arm_reach(setup)
    r = reach_pose(first, pose)
    assert r.converged
    again = arm_reach(setup.with_base(setup.world_T_base_mm))  # the same placement, another side's reach
    assert reach_pose(again, pose) is r and again.asked == 1  # answered without a solve, still counted
    moved = setup.world_T_base_mm.copy()
    moved[:3, 3] += [0.0, 0.0, 2000.0]  # the base 2 m higher: the same pose is out of reach
    away = arm_reach(setup.with_base(moved))
    assert not reach_pose(away, pose).converged and away.refused == 1
    assert reach_pose(first, pose) is r  # the first placement's answer is kept
