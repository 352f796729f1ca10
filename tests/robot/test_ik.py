"""Sequential DLS IK along real pose trajectories on the demo head."""

import numpy as np
import pinocchio as pin
import pytest
from tests.robot import robot_cases
from hypothesis import given, settings
from hypothesis import strategies as st

from endonav.endoscope.scope import ScopePose
from endonav.errors import EndoNavError
from endonav.robot.ik import solve_ik, solve_trajectory
from endonav.robot.model import forward_kinematics_mm, tip_placement_m


def _pose_errors(setup, q, poses):
    T = forward_kinematics_mm(setup, q)
    d_mm = np.array([np.linalg.norm(T[i][:3, 3] - p.position_mm) for i, p in enumerate(poses)])
    d_deg = np.array([np.rad2deg(np.linalg.norm(pin.log3(T[i][:3, :3].T @ p.world_T_tip[:3, :3])))
                      for i, p in enumerate(poses)])
    return d_mm, d_deg


@pytest.mark.parametrize("side", ["left", "right"])
def test_fk_of_every_solution_reproduces_its_pose(setup, side):
    poses = robot_cases.dense_insertion(side)
    ik = robot_cases.ik_solution(side)
    assert len(ik.q) == len(poses) > 200
    d_mm, d_deg = _pose_errors(setup, ik.q, poses)
    assert d_mm.max() < 0.1 and d_deg.max() < 0.1
    # the full 6-D pose: roll included (the trajectory rolls ±30° at depth)
    assert np.ptp([np.arctan2(p.roll_up[0], p.roll_up[2]) for p in poses]) > np.deg2rad(50)


@pytest.mark.parametrize("side", ["left", "right"])
def test_joint_limits_respected_and_no_jumps(setup, side):
    q = robot_cases.ik_solution(side).q
    assert np.all(q >= setup.q_lower) and np.all(q <= setup.q_upper)
    # poses are ≤ 1 mm / 1° apart: joints move at most a few hundredths of a radian between them
    assert np.abs(np.diff(q, axis=0)).max() < 0.05


def test_warm_started_solves_take_few_iterations(side="left"):
    ik = robot_cases.ik_solution(side)
    assert ik.iterations[1:].mean() < 3


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_random_reachable_targets_are_solved_from_a_nearby_seed(seed):
    setup = robot_cases.robot()
    rng = np.random.default_rng(seed)
    lo, hi = setup.q_lower + 0.1, setup.q_upper - 0.1
    q_true = lo + rng.random(7) * (hi - lo)
    data = setup.model.createData()
    target = tip_placement_m(setup, data, q_true).copy()
    r = solve_ik(setup, target, np.clip(q_true + rng.normal(0, 0.05, 7), lo, hi), data=data)
    assert r.converged
    assert np.all(r.q >= setup.q_lower) and np.all(r.q <= setup.q_upper)
    achieved = tip_placement_m(setup, data, r.q)
    err = pin.log6(achieved.actInv(target)).vector
    assert np.linalg.norm(err[:3]) * 1000 < 0.01 + 1e-9 and np.rad2deg(np.linalg.norm(err[3:])) < 0.01 + 1e-9


def test_unreachable_pose_names_its_index_and_residual(setup):
    poses = robot_cases.dense_insertion("left")[:5]
    far = ScopePose.from_axis(poses[-1].position_mm + [0.0, 0.0, 3000.0], poses[-1].shaft_axis)
    with pytest.raises(EndoNavError, match=r"pose 5 is unreachable: residual \d+\.\d+ mm"):
        solve_trajectory(setup, list(poses) + [far])
    with pytest.raises(EndoNavError, match="pose 0"):
        solve_trajectory(setup, [far])
    with pytest.raises(EndoNavError, match="empty"):
        solve_trajectory(setup, [])
