"""What runs is checked before it runs: a timed joint spline off the planned path is refused, nothing moves.

The pass is the demo head's left insertion (planned on the tissue view) with the joint path IK found for
it, executed as planning's joint path is (``run_pass(..., joint_path=...)``). The detour is injected into
that joint path: the base joint turned 0.002 rad and back over 30 dense poses, which swings the tip about
a millimetre sideways in the floor passage.
"""

from __future__ import annotations

import dataclasses
import json
import re

import numpy as np
import pytest
from tests.robot import robot_cases

from endonav.errors import PassInfeasible
from endonav.robot.model import forward_kinematics_mm
from endonav.robot.reach import JointPath
from endonav.robot.timing import time_parameterize
from endonav.sim.execute import execute
from endonav.sim.monitor import SafetyMonitor
from endonav.sim.run import densify, run_pass
from endonav.sim.spline_check import MAX_DEVIATION_MM, POLYLINE_STEP_MM, check_spline


@pytest.fixture(scope="module")
def insertion():
    """(planned poses, the joint path of their densified poses)."""
    poses = list(robot_cases.insertion("left").poses)
    dense, src = densify(poses)
    return poses, JointPath(tuple(dense), src, robot_cases.ik_solution("left"), 0.0, 0.0, "insertion")


@pytest.fixture(scope="module")
def detour(insertion):
    """The insertion's joint path with the base joint's detour injected (module docstring)."""
    _, path = insertion
    q = path.q.copy()
    k = len(q) // 2
    q[k - 15:k + 16, 0] += 0.002 * np.hanning(31)
    return JointPath(path.poses, path.source_index, dataclasses.replace(path.ik, q=q), 0.0, 0.0, "detour")


@pytest.fixture(scope="module")
def run(setup, insertion):
    poses, path = insertion
    return run_pass(setup, robot_cases.planning_head(0), poses, "left", name="insertion", joint_path=path)


def test_the_planned_spline_runs_and_its_margins_are_recorded(run, insertion):
    _, path = insertion
    assert run.completed, run.log.stop and run.log.stop.message()
    check = run.execution_check
    assert check.ok and not check.failures
    # the check sampled the control steps that then ran
    assert np.array_equal(check.times_s, run.log.times)
    exact = robot_cases.distance_to_polyline(run.log.p_tip_mm, np.array([p.position_mm for p in path.poses]))
    assert np.all(check.deviation_mm >= exact - 1e-9) and np.all(check.deviation_mm <= exact + POLYLINE_STEP_MM / 2)
    assert check.max_deviation_mm == pytest.approx(exact.max(), abs=POLYLINE_STEP_MM / 2)
    assert check.max_deviation_mm < MAX_DEVIATION_MM / 3  # a good joint path follows its poses closely
    # the tissue margins agree with what the monitor then measured at every control step
    assert check.min_hard_clearance_mm == pytest.approx(run.contact["min_hard_clearance_mm"], abs=0.02)
    assert check.max_indentation_mm == pytest.approx(run.contact["max_indentation_mm"], abs=0.02)
    js = json.loads(json.dumps(run.to_json()))["execution_check"]
    assert js["ok"] and js["deviation_limit_mm"] == MAX_DEVIATION_MM
    assert js["max_deviation_mm"] == check.max_deviation_mm
    assert js["min_hard_clearance_mm"] == check.min_hard_clearance_mm
    assert js["max_indentation_mm"] == check.max_indentation_mm


def test_every_control_step_is_judged_as_the_monitor_judges_it(setup, run):
    """The check judges the tip frame of every control step (nothing thinned, nothing interpolated): its
    least hard clearance is the monitor's, and the monitor measures it at the step the check names.
    (Thinned to 0.5 mm / 1° of shaft, it stepped over the closest step of a cohort pass: 0.539 mm judged,
    0.494 mm executed.)"""
    check = run.execution_check
    assert check.safety.n_poses == check.safety.n_samples == len(run.log.times)
    assert check.min_hard_clearance_mm == pytest.approx(run.contact["min_hard_clearance_mm"], abs=0.005)
    # The check names the step before a sample's (its segment), one control step early at most. (Not
    # compared with the monitor's step: this pass comes as near bone at two places 5 s apart, and which of
    # them is nearer by a micron depends on the rounding of the forward kinematics.)
    k = check.safety.worst["hard_clearance"]
    steps = np.arange(k, min(k + 2, len(run.log.times)))
    mon = SafetyMonitor(robot_cases.planning_head(0), "left", setup.endoscope, setup.q_lower, setup.q_upper,
                        setup.velocity_limit, setup.joint_names)
    assert mon.check_steps(steps, run.log.times[steps], run.log.q[steps], run.log.world_T_tip_mm[steps]) is None
    assert mon.contact_stats()["min_hard_clearance_mm"] == pytest.approx(check.min_hard_clearance_mm, abs=0.005)


def test_the_check_judges_the_limits_exactly_where_the_monitor_allows_its_slack(setup, run, insertion):
    """A hard-clearance limit just above what the spline keeps: the monitor's 0.01 mm slack would let the pass
    run, the check before it refuses it, naming the time and the clearance."""
    from endonav.anatomy.contact import SafetyModel, tissue_base

    _, path = insertion
    view = robot_cases.planning_head(0)
    least = run.contact["min_hard_clearance_mm"]
    model = dataclasses.replace(tissue_base(view)[1] or SafetyModel(), hard_clearance_mm=least + 0.008)
    check = check_spline(setup, view, "left", setup.endoscope, run.trajectory, list(path.poses), 100.0,
                         safety_model=model)
    assert not check.ok and check.min_hard_clearance_mm == pytest.approx(least, abs=0.005)
    # (the indentation allowed, mucosa less the hard clearance, is judged exactly too)
    assert any(re.match(r"at t = \d+\.\d\d s, \d\.\d\d mm from the planned path, the executed scope fails "
                        r"the safety check: hard clearance 0\.\d\d mm < 0\.\d\d mm", f) for f in check.failures), \
        check.failures
    mon = SafetyMonitor(view, "left", setup.endoscope, setup.q_lower, setup.q_upper, setup.velocity_limit,
                        setup.joint_names, safety_model=model)
    assert execute(setup, run.trajectory, mon).stop is None  # within the monitor's slack


def test_a_joint_space_detour_is_refused_before_anything_moves(setup, insertion, detour):
    poses, path = insertion
    view = robot_cases.planning_head(0)
    with pytest.raises(PassInfeasible) as info:
        run_pass(setup, view, poses, "left", name="detour", joint_path=detour)
    assert info.value.stage == "execution check" and str(info.value).startswith("detour: ")
    found = re.fullmatch(r"at t = (\d+\.\d\d) s the executed tip is (\d+\.\d\d) mm from the planned path "
                         r"\(limit 0\.50 mm\)", info.value.reason)
    assert found, info.value.reason
    # the same check on the same spline, computed here: the time and distance are the detour's
    trajectory = time_parameterize(setup, detour.q)
    check = check_spline(setup, view, "left", setup.endoscope, trajectory, list(path.poses), 100.0)
    assert not check.ok and check.reason == info.value.reason
    times = check.times_s
    tip_mm = forward_kinematics_mm(setup, trajectory.sample(times)[0])[:, :3, 3]
    exact = robot_cases.distance_to_polyline(tip_mm, np.array([p.position_mm for p in path.poses]))
    assert 0.5 < exact.max() < 1.5 and float(found.group(2)) == pytest.approx(exact.max(), abs=0.011)
    assert float(found.group(1)) == pytest.approx(times[np.argmax(exact)], abs=0.011)
    # the tissue limits break there too, and the monitor alone would have stopped the scope only after
    # it had travelled most of the way in, near bone
    assert any("hard clearance" in f for f in check.failures[1:])
    mon = SafetyMonitor(view, "left", setup.endoscope, setup.q_lower, setup.q_upper, setup.velocity_limit,
                        setup.joint_names)
    log = execute(setup, trajectory, mon)
    assert log.stop is not None and log.stop.check == "hard_clearance" and log.times[-1] > 20.0


def test_a_roll_about_the_shaft_is_judged_by_where_the_shaft_is(setup, insertion):
    """An angled scope turned about its shaft on the roll adapter, in place (as at a viewpoint), turns many
    degrees and moves no part of the shaft: the spline passes, its tip on the
    planned path throughout. (The plan's 15° orientation-step rule refused such passes before.)"""
    from endonav.robot.ik import solve_trajectory
    from endonav.robot.model import load_arm

    poses, path = insertion
    arm = load_arm("panda+roll", endoscope=setup.endoscope).with_base(setup.world_T_base_mm)
    ik = solve_trajectory(arm, list(path.poses), np.append(path.q[0], 0.0))
    roll = arm.joint_names.index("scope_roll")
    k = len(ik.q) // 2
    turn = np.repeat(ik.q[k][None], 41, axis=0)  # at one pose the scope turns by 69°, and stays turned
    turn[:, roll] += np.linspace(0.0, 1.2, 41)
    after = ik.q[k + 1:].copy()
    after[:, roll] += 1.2
    trajectory = time_parameterize(arm, np.concatenate([ik.q[:k], turn, after]))
    check = check_spline(arm, robot_cases.planning_head(0), "left", arm.endoscope, trajectory,
                         list(path.poses), 100.0)
    frames = forward_kinematics_mm(arm, trajectory.sample(check.times_s)[0])
    roll_deg = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", frames[:-1, :3, 0], frames[1:, :3, 0]), -1, 1)))
    assert roll_deg.sum() > 60.0  # far more than a plan may turn between two poses
    assert check.ok, check.failures
    assert check.max_deviation_mm < MAX_DEVIATION_MM / 3
