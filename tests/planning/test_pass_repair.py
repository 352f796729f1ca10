"""A pass whose joined trajectory fails the independent check on an extra view's leg is planned without it.

Found on the realistic phantom with the 2.7 mm 30° scope: phantom:2's right nasal-cavity pass was refused
("hard clearance 0.36 mm < 0.50 mm ... outer shaft 1.61 mm from the face") although only one next-best
view's leg came near the nostril rim. The pass is now planned again without that view. (The cause of that
leg's failure, an orientation slerp swinging the shaft off the circle the planner had certified, is fixed in
``planner._densify``: the pass now passes the check as planned, ``test_densified_poses_keep_the_shaft_on_the
_certified_circle`` below; the repair is exercised here with one extra view's leg failed by injection.)
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
from pathlib import Path

import numpy as np

from endonav.endoscope.catalogue import scope_from_spec
from endonav.endoscope.scope import ScopePose
from endonav.exam.protocol import load_protocol
from endonav.exam.run import ExamConfig, Examination
from endonav.planning import pass_plan
from endonav.planning.planner import _densify
from endonav.planning.safety import check_trajectory
from tests.robot.robot_cases import phantom_head

VICTIM = "to:inspect the inferior turbinate (view 3)"


def _exam():
    exam = Examination(phantom_head(2), "phantom:2", Path(tempfile.mkdtemp()), ("right",),
                       scope=scope_from_spec("2.7/30"),
                       config=ExamConfig(upper_bound=False, arm_in_planning=False, dense_views=False))
    exam.prepare("right")
    return exam


def test_an_extra_view_whose_leg_fails_the_joined_check_is_left_out_and_the_pass_is_planned(monkeypatch):
    exam = _exam()
    real = pass_plan.check_trajectory
    calls = []

    def failing_on_the_victim(anatomy, side, traj, scope, d_min, **kw):
        report = real(anatomy, side, traj, scope, d_min, **kw)
        at = [i for i, label in enumerate(getattr(traj, "labels", ())) if label == VICTIM]
        calls.append(bool(at))
        if not at:
            return report
        return dataclasses.replace(report, ok=False, failures=(f"injected: hard clearance near pose {at[0]}",))

    monkeypatch.setattr(pass_plan, "check_trajectory", failing_on_the_victim)
    objectives, _, plan, _ = exam.plan_pass("right", load_protocol().passes[0])
    assert calls[0] and not calls[-1]  # failed once on the victim's leg, then passed without it
    dropped = [(name, why) for name, why in plan.skipped if "independent check" in why]
    assert [name for name, _ in dropped] == [VICTIM[3:]], plan.skipped
    assert VICTIM[3:] not in plan.names
    assert sum("(view " not in n for n in plan.names) == len(objectives)  # every objective kept
    # the plan returned passes the project's independent check, re-run here on the joined trajectory
    report = real(exam.plan_anatomy, "right", plan.trajectory, exam.scope, 1.85)
    assert report.ok and plan.safety.ok


def test_the_pass_that_failed_on_a_swung_shaft_now_passes_as_planned_with_the_hard_layer_kept():
    exam = _exam()
    _, _, plan, _ = exam.plan_pass("right", load_protocol().passes[0])
    assert not [why for _, why in plan.skipped if "independent check" in why]
    report = check_trajectory(exam.plan_anatomy, "right", plan.trajectory, exam.scope, 1.85, tolerance_mm=0.0)
    assert report.ok and report.min_hard_clearance_mm >= 0.5, report.failures


def test_densified_poses_keep_the_shaft_on_the_certified_circle():
    # a 2° tilt with a 90° roll, as between two views of an angled scope
    a_axis = np.array([0.0, -1.0, 0.0])
    b_axis = np.array([math.sin(math.radians(2.0)), -math.cos(math.radians(2.0)), 0.0])
    a = ScopePose(np.zeros(3), a_axis, np.array([0.0, 0.0, 1.0]), 30.0)
    b = ScopePose(np.array([0.5, -0.2, 0.0]), b_axis, np.array([math.cos(math.radians(2.0)), math.sin(math.radians(2.0)), 0.0]), 30.0)
    poses = _densify([a, b], 12.0)
    assert len(poses) - 1 >= 8  # 90° of roll and 2° of tilt, at most 12° a step
    normal = np.cross(a_axis, b_axis) / np.linalg.norm(np.cross(a_axis, b_axis))
    for p in poses:
        assert abs(p.shaft_axis @ normal) < 1e-9  # on the great circle: no swing off it
        assert abs(p.roll_up @ p.shaft_axis) < 1e-9
    steps = [math.degrees(math.acos(np.clip((np.trace(p.world_T_tip[:3, :3].T @ q.world_T_tip[:3, :3]) - 1) / 2,
                                            -1, 1))) for p, q in zip(poses[:-1], poses[1:])]
    assert max(steps) <= 12.0 + 1e-6
    assert np.allclose(poses[-1].roll_up, b.roll_up) and np.allclose(poses[0].roll_up, a.roll_up)
