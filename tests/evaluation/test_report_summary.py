"""The report's one-sentence summary: passes done, commands left out, structures seen only in part."""

from endonav.evaluation.report import PARTIAL_VIEW, seen_in_part, undone_summary


def _state(status="done"):
    partial = {"objective": "inspect the left middle meatus", "visible_fraction": 0.023,
               "notes": [f"{PARTIAL_VIEW}: no feasible pose sees 5% of the middle meatus (left); this one sees 2.3%"]}
    full = {"objective": "inspect the left middle turbinate", "visible_fraction": 0.25,
            "notes": ["found by the dense view search"]}
    left_out = {"command": "inspect the inferior meatus", "stage": "viewpoint", "reason": "no pose sees 5% of it"}
    return {"sides": {"left": {"passes": [
        {"name": "middle", "status": status, "viewpoints": [full, partial], "skipped_commands": [left_out],
         **({} if status == "done" else {"stage": "planning", "reason": "no leg"})},
        {"name": "floor", "status": "done", "viewpoints": [full]}]}}}


def test_a_partial_view_is_counted_beside_the_commands_left_out():
    state = _state()
    assert [(s, k, v["objective"]) for s, k, v in seen_in_part(state)] == [("left", 1, "inspect the left middle meatus")]
    assert undone_summary(state) == "All 2 passes were done (1 command left out; 1 structure seen only in part)."


def test_a_pass_left_undone_counts_no_partial_view():
    state = _state("refused")
    assert seen_in_part(state) == []
    assert undone_summary(state).startswith("1 of 2 passes were left undone;")
