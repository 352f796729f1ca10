"""A pass whose joined trajectory fails the independent check on an extra view's leg is planned without it.

Found on the realistic phantom with the 2.7 mm 30° scope: phantom:2's right nasal-cavity pass was refused
("hard clearance 0.36 mm < 0.50 mm ... outer shaft 1.61 mm from the face") although only one next-best
view's leg came near the nostril rim. The pass is now planned again without that view.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from endonav.endoscope.catalogue import scope_from_spec
from endonav.exam.protocol import load_protocol
from endonav.exam.run import ExamConfig, Examination
from endonav.planning.safety import check_trajectory
from tests.robot.robot_cases import phantom_head


def test_an_extra_view_whose_leg_fails_the_joined_check_is_left_out_and_the_pass_is_planned():
    head = phantom_head(2)
    scope = scope_from_spec("2.7/30")
    exam = Examination(head, "phantom:2", Path(tempfile.mkdtemp()), ("right",), scope=scope,
                       config=ExamConfig(upper_bound=False, arm_in_planning=False, dense_views=False))
    exam.prepare("right")
    objectives, _, plan, _ = exam.plan_pass("right", load_protocol().passes[0])
    dropped = [(name, why) for name, why in plan.skipped if "independent check" in why]
    assert dropped, plan.skipped
    assert all("(view " in name for name, _ in dropped)  # only extra views are left out, never an objective
    assert sum("(view " not in n for n in plan.names) == len(objectives)  # every objective kept
    # the plan returned passes the project's independent check, re-run here on the joined trajectory
    report = check_trajectory(exam.plan_anatomy, "right", plan.trajectory, scope, 1.85)
    assert report.ok and plan.safety.ok
