"""The examination with the arm in planning: angled optics complete with nothing unreachable handed to execution.

Before the arm was part of planning, every 30° examination tried stopped at the first pass that met a pose
the arm could not hold (issue 20). Here the joint trajectory each done pass executed is checked with the
arm's own forward kinematics against the planned poses, and its distance to the joint limits.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from endonav.endoscope.catalogue import scope_from_spec
from endonav.exam.run import ExamConfig, Examination
from endonav.exam.state import pass_status
from endonav.planning.trajectory import PoseTrajectory
from endonav.robot.model import forward_kinematics_mm
from endonav.robot.reach import ReachOptions, densify


@pytest.mark.parametrize("spec, arm", [("2.7/30", "auto"), ("2.7/30", "panda")])
def test_a_demo_examination_hands_no_unreachable_pose_to_execution(tmp_path, demo_head, spec, arm):
    cfg = ExamConfig(upper_bound=False, save_frames=0, extra_views=2, view_search="light")
    exam = Examination(demo_head, "demo", tmp_path, ("left",), scope=scope_from_spec(spec), config=cfg, arm=arm)
    state = exam.run()
    passes = state["sides"]["left"]["passes"]
    assert state["arm"] == ("panda+roll" if spec.endswith("/30") and arm == "auto" else "panda")
    assert all(p.get("stage") != "ik" for p in passes)  # nothing unreachable reached execution
    done = [(k, p) for k, p in enumerate(passes, start=1) if pass_status(p) == "done"]
    assert done, [p.get("reason") for p in passes]
    setup = exam.robot()
    margin = ReachOptions().limit_margin_rad
    for k, p in done:
        d = tmp_path / "left" / f"pass_{k}"
        planned = PoseTrajectory.from_json(json.loads((d / "plan.json").read_text())["plan"]["trajectory"])
        q = np.asarray(json.loads((d / "joint_trajectory.json").read_text())["q"])
        # the executed joint trajectory starts and ends where the planned poses do, by the arm's kinematics
        T = forward_kinematics_mm(setup, q[[0, -1]])
        for Ti, pose in zip(T, (planned.poses[0], planned.poses[-1])):
            assert np.linalg.norm(Ti[:3, 3] - pose.position_mm) < 0.05
            assert np.degrees(np.arccos(np.clip((np.trace(Ti[:3, :3].T @ pose.world_T_tip[:3, :3]) - 1) / 2,
                                                -1, 1))) < 0.05
        # The planned joint path keeps the planning margin from every limit; between its knots the timed
        # spline may curve a little into it (0.6 mrad of 50 on joint 7 in pass 3 here with the bare arm),
        # never through it.
        assert np.all(q >= setup.q_lower + margin / 2) and np.all(q <= setup.q_upper - margin / 2)
        assert p["joints"]["n_dense"] == len(densify(list(planned.poses))[0])
        assert p["joints"]["min_joint_margin"] > 0
