"""A command the head, scope or arm cannot serve is left out; the pass goes on with the others.

Phantom 2's left side with the 4 mm 0° scope: the inferior meatus's viewpoint lies in a pocket
of the tissue-view free space no path of the free-space graph reaches from the nostril (the scope
gets there only by sliding in along the view's own shaft), and no pose the 4 mm shaft can take
sees 5 % of the choana or of the nasopharynx. Before, the first such command refused its whole
pass; now each is recorded with its stage and reason, the rest of the pass is planned, checked and
executed, and the CLI exits 1 naming every command left out. The planning-stage cases take the
legs along shaft lines away (fault injection): with them, the pocket is reached; the viewpoint-stage
cases use the lattice alone (``dense_views`` off): the dense view search finds the deep views.
"""

from __future__ import annotations

import json

import pytest
import yaml

from endonav.cli.main import main
from endonav.endoscope.catalogue import scope_from_spec
from endonav.evaluation.report import passes_rows, undone_summary
from endonav.exam.protocol import ExamPass, Protocol
from endonav.exam.run import ExamConfig, Examination
from endonav.exam.state import commands_left_out

FAST = ExamConfig(upper_bound=False, save_frames=0, extra_views=0, view_search="light")
SCOPE = scope_from_spec("4.0/0")


@pytest.fixture(scope="module")
def phantom2():
    from tests.conftest import phantom_head

    return phantom_head(2)


LATTICE_ONLY = ExamConfig(upper_bound=False, save_frames=0, extra_views=0, dense_views=False)


def _run(head, tmp_path, *passes, config=FAST):
    warnings = []
    exam = Examination(head, "phantom:2", tmp_path, ("left",), Protocol("partial", tuple(passes)), scope=SCOPE,
                       config=config, warn=warnings.append)
    return exam.run(), warnings


@pytest.fixture
def graph_legs_only(monkeypatch):
    """No leg along shaft lines: a viewpoint off the free-space graph is unreachable again."""
    import endonav.planning.pass_plan as pass_plan
    from endonav.errors import EndoNavError

    def refuse(*args, **kw):
        raise EndoNavError("no leg along shaft lines (injected)")

    monkeypatch.setattr(pass_plan, "plan_along_shaft_lines", refuse)


def test_the_pocket_is_reached_along_the_views_own_shaft(phantom2, tmp_path):
    state, _ = _run(phantom2, tmp_path, ExamPass("floor", ("inspect the inferior meatus",
                                                           "inspect the inferior turbinate")))
    (record,) = state["sides"]["left"]["passes"]
    assert record["status"] == "done" and not record.get("skipped_commands"), record
    assert record["safety"]["ok"]
    plan = json.loads((tmp_path / "left" / "pass_1" / "plan.json").read_text())["plan"]
    assert any(leg.get("shaft_lines", {}).get("in_mm", 0) > 0 for leg in plan["legs"])
    assert state["sides"]["left"]["coverage"]["inferior_meatus"] > 0


def test_an_unreachable_viewpoint_is_left_out_and_the_other_commands_run(phantom2, tmp_path, graph_legs_only):
    # (The septum's view is reached through the graph; the inferior turbinate's best view, from the dense
    # search, lies in a pocket too.)
    state, warnings = _run(phantom2, tmp_path, ExamPass("floor", ("inspect the inferior meatus",
                                                                  "inspect the septum")))
    (record,) = state["sides"]["left"]["passes"]
    assert record["status"] == "done", record
    (left_out,) = record["skipped_commands"]
    assert left_out["command"] == "inspect the inferior meatus" and left_out["stage"] == "planning"
    assert "not connected" in left_out["reason"]
    assert record["objectives"] and all("meatus" not in o for o in record["objectives"])
    assert record["execution_s"] > 0 and record["safety"]["ok"]
    assert any("left out 'inspect the inferior meatus'" in w for w in warnings)
    # What ran is the plan of the remaining command alone.
    saved = json.loads((tmp_path / "left" / "pass_1" / "plan.json").read_text())
    assert [o["structure"] for o in saved["objectives"]] == ["septum"]
    assert state["sides"]["left"]["coverage"]["septum"] > 0
    assert commands_left_out(state) == [("left", 1, record, left_out)]
    assert "1 command left out" in undone_summary(state)
    (row,) = passes_rows(state)[1]
    assert "left out 'inspect the inferior meatus' (planning)" in row[4]


POSTERIOR = ExamPass("posterior", ("go to the choana", "inspect the nasopharynx", "inspect the Eustachian tube"))


def test_a_pass_goes_on_past_an_objective_no_pose_shows(phantom2, tmp_path):
    """The viewpoint stage's lattice alone: no pose it finds sees 5 % of the choana or the nasopharynx."""
    state, _ = _run(phantom2, tmp_path, POSTERIOR, config=LATTICE_ONLY)
    (record,) = state["sides"]["left"]["passes"]
    assert record["status"] == "done", record
    stages = {d["command"]: d["stage"] for d in record["skipped_commands"]}
    assert stages == {"go to the choana": "viewpoint", "inspect the nasopharynx": "viewpoint"}
    assert state["sides"]["left"]["coverage"]["eustachian_tube"] > 0
    # The dense view search finds poses that do: nothing is left out, and the pass sees more.
    dense, _ = _run(phantom2, tmp_path / "dense", POSTERIOR)
    (served,) = dense["sides"]["left"]["passes"]
    assert served["status"] == "done" and not served.get("skipped_commands"), served
    assert served["safety"]["ok"]
    assert dense["sides"]["left"]["coverage"]["nasopharynx"] > state["sides"]["left"]["coverage"]["nasopharynx"]


def test_a_pass_none_of_whose_commands_can_be_served_is_refused_with_every_reason(phantom2, tmp_path):
    state, _ = _run(phantom2, tmp_path, ExamPass("choana", ("go to the choana", "inspect the nasopharynx")),
                    config=LATTICE_ONLY)
    (record,) = state["sides"]["left"]["passes"]
    assert record["status"] == "refused" and record["stage"] == "viewpoint"
    assert "'go to the choana'" in record["reason"] and "'inspect the nasopharynx'" in record["reason"]


def test_the_cli_exits_1_naming_each_command_left_out(tmp_path, capsys, graph_legs_only, monkeypatch):
    # A fresh head object, as a command line gets it (read from the disk cache, which round-trips the
    # generator exactly): the one this module's other tests examined holds what their examinations cached
    # (with it the pocket is reached through the graph).
    import collections

    import endonav.anatomy.head as head_module

    monkeypatch.setattr(head_module, "_loaded", collections.OrderedDict())
    proto = tmp_path / "p.yaml"
    proto.write_text(yaml.safe_dump({"name": "floor", "passes": [{"name": "floor", "commands": [
        "inspect the inferior meatus", "inspect the septum"]}]}))
    code = main(["exam", "--head", "phantom:2", "--out", str(tmp_path / "x"), "--sides", "left", "--scope", "4.0/0",
                 "--protocol", str(proto), "--no-upper-bound", "--view-search", "light"])
    err = capsys.readouterr().err
    assert code == 1
    assert "error: left pass 1 (floor) done without 'inspect the inferior meatus' (planning):" in err
