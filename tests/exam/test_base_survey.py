"""The robot base is placed on the examination's own plans: the stops of every pass of both sides.

Before any pass is planned, the examination chooses each pass's viewpoints and extra views (the
survey, without the arm) and places the base on those stops as well as on representative poses.
Planning then reuses a surveyed choice wherever the arm holds it: with the arm, the viewpoint
choice is the best pose the arm holds, so where the arm holds the surveyed best it is the same.
"""

from __future__ import annotations

import numpy as np
import pytest

from endonav.endoscope.catalogue import scope_from_spec
from endonav.exam.run import ExamConfig, Examination, examination_viewpoint
from endonav.planning.command_pass import choose_stops
from endonav.robot.placement import COMFORTABLE_MARGIN, evaluate_base, place_base

CONFIG = ExamConfig(upper_bound=False, save_frames=0, view_search="light")


@pytest.fixture(scope="module")
def exam(demo_head, tmp_path_factory):
    e = Examination(demo_head, "demo", tmp_path_factory.mktemp("survey"), ("left", "right"),
                    scope=scope_from_spec("2.7/0"), config=CONFIG, warn=lambda m: None)
    e.robot()
    return e


def test_the_base_is_scored_on_every_stop_of_both_sides(exam):
    surveys = {side: exam.survey(side) for side in ("left", "right")}
    n_stops = sum(len(seq) for seqs in surveys.values() for seq in seqs)
    assert all(len(seqs) == len(exam.protocol.passes) for seqs in surveys.values())
    assert exam.placement.plan_poses == n_stops > 20
    assert exam.placement.reached == exam.placement.total  # every representative pose and every stop held
    assert exam.placement.ok and exam.placement_s > 0
    # The stops are the surveyed viewpoints: every one the arm at this base holds.
    arm = exam.arm("left")
    assert all(arm.reachable(p) for seq in surveys["left"] for p in seq[1:-1])


def test_the_base_serves_the_plans_at_least_as_well_as_the_representative_choice(exam, demo_head):
    stops = [seq for side in ("left", "right") for seq in exam.survey(side)]

    def key(setup):  # the placement's own order: all reached, worst margin (capped), worst manipulability
        scores = [evaluate_base(setup, seq) for seq in stops]
        return (sum(r for r, _, _ in scores), min(min(m for _, m, _ in scores), COMFORTABLE_MARGIN),
                min(mp for _, _, mp in scores))

    bare = exam.robot().with_base(np.eye(4))
    representative, _ = place_base(bare, demo_head, sides=("left", "right"))
    chosen = exam.robot()
    assert key(chosen)[0] == sum(len(seq) for seq in stops)
    assert key(chosen)[:2] >= key(representative)[:2]


def test_planning_with_the_arm_chooses_what_the_survey_chose_where_the_arm_holds_it(exam, demo_head):
    side = "left"
    arm = exam.arm(side)
    for exam_pass, surveyed in zip(exam.protocol.passes, exam.survey(side)):
        commands = list(exam_pass.commands)
        if exam_pass.name.startswith("middle"):  # its meatus is seen by no pose: the survey left it out
            commands.remove("inspect the middle meatus")
        fresh = choose_stops(exam.plan_anatomy, exam.scene, commands, exam.scope, side,
                             choose_viewpoint=lambda obj, cur: examination_viewpoint(
                                 exam.plan_anatomy, exam.scene, obj, exam.scope, cur, exam.config, exam.intrinsics,
                                 arm.reachable),
                             extra_views=lambda obj, pose: exam.extra_views(side, obj, pose, arm.reachable))
        assert len(fresh) == len(surveyed) - 2
        for a, b in zip(fresh, surveyed[1:-1]):
            np.testing.assert_allclose(a.position_mm, b.position_mm, atol=1e-9)
            np.testing.assert_allclose(a.shaft_axis, b.shaft_axis, atol=1e-9)


def test_a_pass_planned_again_counts_each_surveyed_answer_once(exam, monkeypatch):
    # The middle pass leaves out its meatus (no pose sees it) and is planned again with the turbinate:
    # the retry reuses the turbinate's surveyed viewpoint from memory, so its seconds count once.
    side = "left"
    exam.survey(side)
    middle = next(p for p in exam.protocol.passes if p.name.startswith("middle"))
    calls = []
    original = Examination._ahead

    def spy(self, key, reachable, compute, fits):
        calls.append((key, key in self._chosen))
        return original(self, key, reachable, compute, fits)

    monkeypatch.setattr(Examination, "_ahead", spy)
    skipped = []
    objectives, _, _, planning_s = exam.plan_pass(side, middle, None, skipped)
    assert [d["command"] for d in skipped] == ["inspect the middle meatus"]
    reused = [key for key, hit in calls if hit]
    assert len(reused) > len(set(reused))  # the retry asked again for what the first attempt used
    assert exam._ahead_s == pytest.approx(sum(exam._chosen[k][1] for k in set(reused)))
    assert planning_s >= exam._ahead_s
