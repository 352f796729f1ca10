"""A planned joint path follows its poses without changing configuration between neighbours.

Found in the 100-head cohort (docs/cohort.md): on phantom 91 the left nasal-cavity pass was planned with a
0.70 rad joint step between two dense poses 1 mm and 1° apart (the IK changing branch on the leg to the
septum). The timed joint spline executed that flip over 8 s with the tip up to 1.8 mm off the checked path,
until the monitor stopped it 0.486 mm from bone. Planning now refuses such a step (finer steps first).
"""

from __future__ import annotations

import tempfile

import numpy as np
from tests.conftest import phantom_head

from endonav.endoscope.catalogue import scope_from_spec
from endonav.errors import PassInfeasible
from endonav.exam.protocol import load_protocol
from endonav.exam.run import ExamConfig, Examination
from endonav.robot.reach import MAX_JOINT_STEP_RAD


def test_the_cohorts_branch_flip_is_never_planned():
    head = phantom_head(91)
    exam = Examination(head, "phantom:91", tempfile.mkdtemp(), ("left", "right"), load_protocol(),
                       scope=scope_from_spec("4.0/0"), config=ExamConfig(upper_bound=False, save_frames=0, view_search="light"),
                       warn=lambda m: None)
    exam.prepare("left")
    try:
        _, _, plan, _ = exam.plan_pass("left", load_protocol().passes[0])
    except PassInfeasible as exc:  # refused rather than executed off the checked path
        assert exc.stage == "reach" and "joint step" in exc.reason
        return
    steps = np.abs(np.diff(plan.joints.ik.q, axis=0)).max(axis=1)
    assert steps.max() <= MAX_JOINT_STEP_RAD, f"joint step {steps.max():.3f} rad at dense pose {steps.argmax()}"
