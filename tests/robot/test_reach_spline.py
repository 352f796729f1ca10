"""The joint path planning hands to execution keeps the robot's joint spline on the planned path.

The poses are real: planned poses 101-105 of phantom 80's left nasal-cavity pass (scope 4.0/0, the
examination's robot base; tests/data/near_singular_phantom80.json), where the scope pivots from its
third septum view toward the roof, the tip nearly still, and the arm passes close to a singular
configuration. Every dense pose was reached on one branch (joint steps under 0.14 rad), yet the spline
through the IK solutions took the tip 0.73 mm off the planned path, and the execution check refused the
pass (limit 0.5 mm). Planning now adds solutions where the spline strays.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from endonav.endoscope.scope import ScopePose
from endonav.robot.ik import MAX_JOINT_STEP_RAD, IKOptions, solve_trajectory
from endonav.robot.model import forward_kinematics_mm
from endonav.robot.reach import (
    MAX_SPLINE_DEVIATION_MM,
    SPLINE_CONTEXT,
    ReachOptions,
    arm_reach,
    densify,
    extend_path,
    follow_poses,
    manipulability,
    refine_joint_path,
    spline_deviation_mm,
)
from endonav.robot.timing import time_parameterize
from endonav.sim.spline_check import MAX_DEVIATION_MM
from tests.robot import robot_cases

NEAR_SINGULAR = Path(__file__).resolve().parents[1] / "data" / "near_singular_phantom80.json"


def _executed_deviation_mm(setup, q: np.ndarray, poses: list[ScopePose]) -> float:
    """Largest distance of the tip of the timed joint path, at 100 Hz, from the polyline of ``poses``."""
    trajectory = time_parameterize(setup, q)
    tip_mm = forward_kinematics_mm(setup, trajectory.sample(np.arange(0.0, trajectory.duration, 0.01))[0])[:, :3, 3]
    return float(robot_cases.distance_to_polyline(tip_mm, np.array([p.position_mm for p in poses])).max())


@pytest.fixture(scope="module")
def near_singular():
    """(robot set-up, the planned poses, the planned configuration at the first)."""
    return robot_cases.pose_case(NEAR_SINGULAR)


def test_the_spline_is_kept_within_half_the_execution_checks_limit():
    assert MAX_SPLINE_DEVIATION_MM <= MAX_DEVIATION_MM / 2


def test_near_a_singular_configuration_the_dense_ik_solutions_alone_leave_the_path(near_singular):
    setup, poses, q_start = near_singular
    dense, _ = densify(poses)
    ik = solve_trajectory(setup, dense, q_start, ReachOptions().ik_options())
    assert ik.max_joint_step() < MAX_JOINT_STEP_RAD  # one branch throughout: not a change of configuration
    deviation = spline_deviation_mm(setup, ik.q, np.array([p.position_mm for p in dense]))
    worst = int(np.argmax(deviation))
    assert deviation[worst] > MAX_DEVIATION_MM
    # where the arm is least dexterous: a tenth of the manipulability a few dense poses away
    manip = np.array([manipulability(setup, q) for q in ik.q])
    assert int(np.argmin(manip)) in (worst, worst + 1) and manip.min() < 0.1 * manip[worst - 6]
    # the measure is the spline the robot runs: its timed 100 Hz samples go as far off the path
    assert _executed_deviation_mm(setup, ik.q, dense) == pytest.approx(deviation[worst], abs=0.02)


def test_a_planned_path_past_a_singular_configuration_runs_on_its_path(near_singular):
    setup, poses, q_start = near_singular
    dense, src = densify(poses)
    path = follow_poses(arm_reach(setup), poses, q_start)
    assert path.start == "previous pass" and path.min_manipulability < 0.005  # the singular stretch, as planned
    assert _executed_deviation_mm(setup, path.q, dense) < MAX_SPLINE_DEVIATION_MM
    # solutions were added between the dense poses, on the path: each planned pose ends where it did
    assert len(dense) < len(path.poses) <= len(dense) + 12
    assert int(path.source_index.max()) + 1 == len(poses) and np.all(np.diff(path.source_index) >= 0)
    assert robot_cases.distance_to_polyline(np.array([p.position_mm for p in path.poses]),
                                 np.array([p.position_mm for p in dense])).max() < 1e-9
    T = forward_kinematics_mm(setup, path.q)
    assert np.linalg.norm(T[:, :3, 3] - [p.position_mm for p in path.poses], axis=1).max() < 0.02
    assert path.ik.max_joint_step() < MAX_JOINT_STEP_RAD


def test_a_path_extended_at_the_singular_pose_runs_on_its_path(near_singular):
    """The pass was planned leg by leg and a leg began at the least dexterous pose (planned pose 3 here):
    the spline's segments before the join change shape when the path goes on, and are judged again."""
    setup, poses, q_start = near_singular
    reach = arm_reach(setup)
    first, _ = extend_path(reach, None, poses[:3], q_start)
    joined, margin = extend_path(reach, first, poses[2:])
    assert int(joined.source_index.max()) + 1 == len(poses)
    assert _executed_deviation_mm(setup, joined.q, densify(poses)[0]) < MAX_SPLINE_DEVIATION_MM
    assert joined.min_margin == pytest.approx(min(first.min_margin, margin))


def test_a_path_that_keeps_to_its_poses_is_left_as_it_is():
    setup, _ = robot_cases.placed()
    dense, src = densify(list(robot_cases.insertion("left").poses))
    ik = robot_cases.ik_solution("left")
    refined, refined_src, refined_ik, kept = refine_joint_path(setup, dense, src, ik, IKOptions())
    assert len(refined) == len(dense) and all(a is b for a, b in zip(refined, dense))
    assert np.array_equal(refined_src, src) and np.array_equal(kept, np.arange(len(dense)))
    assert np.array_equal(refined_ik.q, ik.q)


def test_judging_from_a_segment_on_fits_the_spline_near_it_and_finds_what_the_whole_spline_does(near_singular):
    """An extended path is judged from a few segments before the join (``first``) with the spline fitted
    from SPLINE_CONTEXT knots before it, not through the whole pass: the same deviations, to microns, as
    the spline through every configuration (measured here with the robot's own timed spline)."""
    setup, poses, q_start = near_singular
    dense, _ = densify(poses)
    ik = solve_trajectory(setup, dense, q_start, ReachOptions().ik_options())
    p_mm = np.array([p.position_mm for p in dense])
    whole = spline_deviation_mm(setup, ik.q, p_mm)
    first = SPLINE_CONTEXT + 5
    assert first + 3 < len(whole)
    windowed = spline_deviation_mm(setup, ik.q, p_mm, first)
    assert np.all(windowed[:first] == 0)
    np.testing.assert_allclose(windowed[first:], whole[first:], rtol=0, atol=1e-3)
    assert whole[first:].max() > MAX_DEVIATION_MM  # the singular stretch lies in what was judged
