"""The compare and import-tracked commands check where they write before any work, and never overwrite a robot examination."""

from __future__ import annotations

import json

import pytest

from endonav.errors import EndoNavError
from endonav.exam.tracked_exam import check_tracked_out
from tests.cli_checks import one_line_error, run_cli


@pytest.fixture
def no_work(monkeypatch):
    """Fail the test if a command loads its head (its checks should have stopped it)."""
    import endonav.anatomy.commands as anatomy_commands
    import endonav.exam.compare as exam_compare

    monkeypatch.setattr(anatomy_commands, "load_head_for_cli", lambda *a, **k: pytest.fail("the head was loaded"))
    monkeypatch.setattr(exam_compare, "compare_exams", lambda *a, **k: pytest.fail("compared first"))


def robot_exam(d):
    d.mkdir()
    text = json.dumps({"head": "demo", "protocol": {"passes": [{"name": "one"}]},
                       "sides": {"left": {"passes": [{"name": "one"}]}}, "complete": True})
    (d / "exam.json").write_text(text)
    return text


def import_argv(tmp_path, out, *extra):
    return ["import-tracked", "--poses", tmp_path / "p.csv", "--hand-eye", tmp_path / "h.json",
            "--fiducials", tmp_path / "f.json", "--side", "left", "--out", out, *extra]


def test_import_tracked_never_overwrites_a_robot_examination(capsys, tmp_path, no_work):
    text = robot_exam(tmp_path / "E")
    rc, _, err = run_cli(capsys, *import_argv(tmp_path, tmp_path / "E"))
    one_line_error(rc, err, "not a tracked import", "choose a new or empty --out")
    assert (tmp_path / "E" / "exam.json").read_text() == text


@pytest.mark.parametrize("out, extra, fragment", [
    ("{t}/afile/sub", [], "afile is a file, not a folder"),
    ("{t}/afile", [], "is a file; expected a folder"),
    ("/proc/endonav-tracked", [], "cannot write in /proc"),
    ("{t}/docs", [], "is not empty (thesis.tex)"),
    ("{t}/new", ["--fps", "0"], "--fps must be > 0"),
])
def test_import_tracked_out_checked_before_the_work(capsys, tmp_path, no_work, out, extra, fragment):
    (tmp_path / "afile").write_text("a file")
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "thesis.tex").write_text("mine")
    rc, _, err = run_cli(capsys, *import_argv(tmp_path, out.format(t=tmp_path), *extra))
    one_line_error(rc, err, fragment)
    assert (tmp_path / "docs" / "thesis.tex").read_text() == "mine"


def test_a_tracked_import_may_be_replaced(tmp_path):
    d = tmp_path / "surgeon"
    d.mkdir()
    (d / "exam.json").write_text(json.dumps({"head": "demo", "kind": "tracked", "sides": {}, "complete": True}))
    assert check_tracked_out(d) == d
    assert check_tracked_out(tmp_path / "new") == tmp_path / "new"
    robot_exam(tmp_path / "E")
    with pytest.raises(EndoNavError, match="not a tracked import"):
        check_tracked_out(tmp_path / "E")


def test_compare_report_into_an_unwritable_folder(capsys, tmp_path, monkeypatch, no_work):
    import endonav.outputs as outputs

    robot_exam(tmp_path / "A")
    robot_exam(tmp_path / "B")

    def refuse(*a, **k):  # a read-only folder (chmod does not stop root, which the tests may run as)
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(outputs.tempfile, "mkstemp", refuse)
    rc, _, err = run_cli(capsys, "compare", tmp_path / "A", tmp_path / "B", "--report")
    one_line_error(rc, err, f"DIR_B {tmp_path / 'B'}: cannot write in", "Permission denied")
