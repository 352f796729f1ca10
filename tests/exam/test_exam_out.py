"""The examination folder: an earlier run is never lost silently, exam.json is validated, user files stay.

Runs that need passes use a stand-in for planning and execution (the
bookkeeping under test is the same; the real passes are covered by
test_run.py), so these tests take seconds.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from endonav.errors import EndoNavError
from endonav.exam.protocol import load_protocol
from endonav.exam.run import ExamConfig, Examination, check_exam_out
from endonav.exam.state import exam_files, remove_exam_files
from tests.cli_checks import one_line_error, run_cli

FAST = ExamConfig(upper_bound=False, save_frames=0, view_search="light")
PASSES = [("first", ["inspect the choana"]), ("second", ["inspect the nasopharynx"])]


def write_protocol(path, passes=PASSES):
    path.write_text(yaml.safe_dump({"name": "test", "passes": [{"name": n, "commands": c} for n, c in passes]}))
    return path


@pytest.fixture
def fake_passes(monkeypatch):
    """Planning, execution and preparation replaced by a quick stand-in; returns the (side, pass) run."""
    ran = []

    def prepare(self, side):
        return 0.0

    def run_pass(self, side, k, exam_pass, coverage, q_start):
        ran.append((side, k))
        d = self.out / side / f"pass_{k}"
        d.mkdir(parents=True, exist_ok=True)
        (d / "plan.json").write_text("{}")
        coverage.observed[: 10 * k] = True  # something seen, so the coverage map has content
        return {"name": exam_pass.name, "planning_s": 0.1, "execution_s": 1.0 * k, "safety": {"ok": True}}, None

    monkeypatch.setattr(Examination, "prepare", prepare)
    monkeypatch.setattr(Examination, "run_pass", run_pass)
    return ran


def examination(demo_head, out, tmp_path, warnings=None, sides=("left",)):
    proto = load_protocol(write_protocol(tmp_path / "p.yaml"))
    # in line: the stand-in passes count in this process (a later side run ahead would count in a child)
    return Examination(demo_head, "demo", out, sides, proto, config=FAST,
                       warn=None if warnings is None else warnings.append, bound_in_background=False)


def finished_exam(out):
    """An examination folder as a finished run leaves it (the files endonav writes), plus the user's."""
    (out / "left" / "pass_1").mkdir(parents=True)
    state = {"head": "demo", "anatomy": "0123", "protocol": {"passes": [{"name": "first"}, {"name": "second"}]},
             "sides": {"left": {"passes": [{"name": "first", "execution_s": 3.0}], "coverage": {"choana": 61.0}}},
             "complete": True}
    (out / "exam.json").write_text(json.dumps(state))
    for f in ("left/coverage.npz", "left/upper_bound.npz", "left/pass_1/plan.json", "left/pass_1/execution.npz",
              "left/pass_1/execution.json", "left/pass_1/joint_trajectory.json", "left/pass_1/camera_poses.npy",
              "left/pass_1/frame_0.png", "left/pass_1/frames_strip.png", "report.md", "report.html",
              "coverage_heatmap.png", "trajectories_left.png"):
        (out / f).write_bytes(b"endonav")
    for f in ("notes.txt", "left/my_sketch.png", "left/pass_1/remarks.txt"):
        (out / f).write_text("the user's")
    (out / "left" / "pass_9_photos").mkdir()
    (out / "left" / "pass_9_photos" / "a.jpg").write_text("the user's")
    return state


USER_FILES = ("notes.txt", "left/my_sketch.png", "left/pass_1/remarks.txt", "left/pass_9_photos/a.jpg")


# ------------------------------------------------------------------ row 5: an earlier run is kept
def test_exam_without_resume_or_fresh_refuses_a_finished_examination(capsys, tmp_path, monkeypatch):
    import endonav.anatomy.commands as anatomy_commands

    out = tmp_path / "E"
    finished_exam(out)
    before = (out / "exam.json").read_bytes()
    monkeypatch.setattr(anatomy_commands, "load_head_for_cli", lambda *a, **k: pytest.fail("work began"))
    rc, _, err = run_cli(capsys, "exam", "--out", out)
    one_line_error(rc, err, "already holds an examination (finished", "--resume", "--fresh")
    assert (out / "exam.json").read_bytes() == before
    rc, _, err = run_cli(capsys, "exam", "--out", out, "--resume", "--fresh")
    one_line_error(rc, err, "--resume and --fresh")


def test_run_refuses_to_overwrite_and_fresh_removes_only_endonav_files(tmp_path, demo_head, fake_passes):
    out = tmp_path / "E"
    exam = examination(demo_head, out, tmp_path)
    first = exam.run()
    assert first["complete"] and fake_passes == [("left", 1), ("left", 2)]
    (out / "notes.txt").write_text("the user's")
    (out / "left" / "pass_2" / "remarks.txt").write_text("the user's")
    (out / "left" / "pass_7").mkdir()  # a pass of a longer, earlier protocol
    (out / "left" / "pass_7" / "plan.json").write_text("{}")
    saved = (out / "exam.json").read_bytes()
    with pytest.raises(EndoNavError, match="already holds an examination.*--resume.*--fresh"):
        exam.run()
    assert (out / "exam.json").read_bytes() == saved and len(fake_passes) == 2
    again = exam.run(fresh=True)
    assert again["complete"] and len(fake_passes) == 4
    assert (out / "notes.txt").read_text() == "the user's"
    assert (out / "left" / "pass_2" / "remarks.txt").read_text() == "the user's"
    assert not (out / "left" / "pass_7").exists()  # endonav's stale pass is gone


def test_fresh_removes_exactly_the_files_endonav_writes(tmp_path):
    out = tmp_path / "E"
    finished_exam(out)
    listed = {str(p.relative_to(out)) for p in exam_files(out)}
    assert "exam.json" in listed and "left/pass_1/frame_0.png" in listed
    assert not listed & set(USER_FILES)
    assert remove_exam_files(out) == len(listed)
    left = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert left == sorted(USER_FILES)


def test_a_folder_of_other_files_is_not_an_examination_folder(capsys, tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "report.md").write_text("my report")
    (tmp_path / "docs" / "thesis.tex").write_text("mine")
    rc, _, err = run_cli(capsys, "exam", "--out", tmp_path / "docs")
    one_line_error(rc, err, "is not empty (thesis.tex)", "choose a new or empty --out")
    assert (tmp_path / "docs" / "report.md").read_text() == "my report"


# ------------------------------------------------------------------ row 8: exam.json validated
BAD_STATES = [
    ("[]", "the top level: expected a JSON object"),
    ("null", "the top level: expected a JSON object"),
    ('"str"', "the top level: expected a JSON object"),
    ('{"head": "demo", "sides": []}', "sides: expected a JSON object"),
    ('{"head": "demo", "sides": {"left": {}}}', "sides.left.passes: missing"),
    ('{"head": "demo", "sides": {"left": {"passes": null}}}', "sides.left.passes: expected a valid list"),
    ('{"head": "demo", "sides": {"left": {"passes": "abc"}}}', "sides.left.passes: expected a valid list"),
    ('{"head": "demo", "sides": {"left": {"passes": [{"execution_s": 1}]}}}', "sides.left.passes[0].name: missing"),
    ('{"head": "demo", "sides": {"middle": {"passes": []}}}', "sides: key 'middle': expected left or right"),
    ('{"head": "demo", "complete": "yes", "sides": {}}', "complete:"),
    ('{"head": "demo", "sides": {"left": {"passes": [{"name": "x"}]}}}', "protocol: missing"),
    ('{"head": "demo", "protocol": {"passes": [{"name": "first"}, {"name": "second"}]},'
     ' "sides": {"left": {"passes": [{"name": "second"}]}}}', "passes[0] is 'second' but pass 1"),
    ('{"head": "demo", "protocol": {"passes": [{"name": "first"}, {"name": "second"}]},'
     ' "sides": {"left": {"passes": [{"name": "first"}, {"name": "second"}, {"name": "third"}]}}}',
     "has 3 passes but the protocol has 2"),
    ("{broken", "is not valid JSON"),
]


@pytest.mark.parametrize("text, fragment", BAD_STATES, ids=[f for _, f in BAD_STATES])
def test_resume_on_a_damaged_exam_json_is_one_line_before_the_work(capsys, tmp_path, monkeypatch, text, fragment):
    import endonav.anatomy.commands as anatomy_commands

    out = tmp_path / "E"
    out.mkdir()
    (out / "exam.json").write_text(text)
    monkeypatch.setattr(anatomy_commands, "load_head_for_cli", lambda *a, **k: pytest.fail("work began"))
    rc, _, err = run_cli(capsys, "exam", "--out", out, "--resume", "--protocol", write_protocol(tmp_path / "p.yaml"))
    one_line_error(rc, err, str(out / "exam.json"), fragment, "--fresh")
    assert (out / "exam.json").read_text() == text


def test_run_resume_never_marks_a_damaged_examination_complete(tmp_path, demo_head, fake_passes):
    out = tmp_path / "E"
    exam = examination(demo_head, out, tmp_path)  # one examination for every case (building it takes a while)
    for text, fragment in BAD_STATES:
        (out / "exam.json").write_text(text)
        with pytest.raises(EndoNavError) as info:
            exam.run(resume=True)
        assert str(out / "exam.json") in str(info.value) and fragment in str(info.value)
        assert (out / "exam.json").read_text() == text and not fake_passes


def test_report_and_compare_validate_exam_json(capsys, tmp_path):
    (tmp_path / "E").mkdir()
    (tmp_path / "E" / "exam.json").write_text('{"head": "demo", "sides": {"left": {"passes": "abc"}}}')
    rc, _, err = run_cli(capsys, "report", tmp_path / "E")
    one_line_error(rc, err, "exam.json is not a valid examination file: sides.left.passes")
    rc, _, err = run_cli(capsys, "compare", tmp_path / "E", tmp_path / "E")
    one_line_error(rc, err, "sides.left.passes")


def test_resume_says_when_a_side_is_run_again(tmp_path, demo_head, fake_passes):
    out = tmp_path / "E"
    warnings: list[str] = []
    exam = examination(demo_head, out, tmp_path, warnings, sides=("left", "right"))
    first = exam.run()
    assert len(fake_passes) == 4 and not warnings
    (out / "left" / "coverage.npz").unlink()
    (out / "right" / "coverage.npz").write_bytes(b"PK\x03\x04 damaged")
    again = exam.run(resume=True)
    assert warnings == [
        "left: coverage.npz is missing; re-running the left side (2 finished passes done again)",
        warnings[1],
    ]
    assert warnings[1].startswith("right: coverage.npz cannot be read") and "re-running the right side" in warnings[1]
    assert fake_passes[4:] == [("left", 1), ("left", 2), ("right", 1), ("right", 2)]
    assert again["sides"]["left"]["passes"] == first["sides"]["left"]["passes"]
    # with its coverage there, a finished examination is not run again, and nothing is said
    warnings.clear()
    exam.run(resume=True)
    assert len(fake_passes) == 8 and not warnings


def test_cli_prints_the_rerun_warning(capsys, tmp_path, demo_head, fake_passes, monkeypatch):
    import endonav.anatomy.commands as anatomy_commands
    import endonav.exam.reporting as reporting

    monkeypatch.setattr(anatomy_commands, "load_head_for_cli", lambda *a, **k: demo_head)
    monkeypatch.setattr(reporting, "make_report", lambda out, anatomy, **kw: (out / "report.md", out / "report.html"))
    out = tmp_path / "E"
    proto = write_protocol(tmp_path / "p.yaml")
    argv = ["exam", "--out", out, "--sides", "left", "--protocol", proto, "--no-upper-bound", "--view-search", "light",
            "--json"]
    assert run_cli(capsys, *argv)[0] == 0
    (out / "left" / "coverage.npz").unlink()
    rc, stdout, err = run_cli(capsys, *argv, "--resume")
    assert rc == 0, err
    assert "warning: left: coverage.npz is missing; re-running the left side" in err
    assert json.loads(stdout)["complete"]


# ------------------------------------------------------------------ row 9: symlinks are followed
def test_exam_out_through_a_symlink(capsys, tmp_path, demo_head, fake_passes):
    real = tmp_path / "real"
    finished_exam(real)
    (tmp_path / "L").symlink_to(real)
    rc, _, err = run_cli(capsys, "exam", "--out", tmp_path / "L")
    one_line_error(rc, err, "already holds an examination")  # the link is followed to the examination
    (tmp_path / "L2").symlink_to(tmp_path / "not_yet")
    exam = examination(demo_head, tmp_path / "L2", tmp_path)
    exam.run()
    assert (tmp_path / "L2").is_symlink() and (tmp_path / "not_yet" / "exam.json").is_file()
    exam.run(fresh=True)
    assert (tmp_path / "L2").is_symlink() and json.loads((tmp_path / "not_yet" / "exam.json").read_text())["complete"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["L", "L2", "not_yet", "p.yaml", "real"]


# ------------------------------------------------------------------ row 10 / 12: checked before the work
@pytest.mark.parametrize("argv, fragment", [
    (["exam", "--out", "{t}/afile"], "--out {t}/afile is a file; expected a folder"),
    (["exam", "--out", "{t}/afile/sub"], "afile is a file, not a folder"),
    (["exam", "--out", "/proc/endonav-exam"], "cannot write in /proc"),
    (["demo", "--out", "{t}/afile/sub"], "afile is a file, not a folder"),
    (["exam", "--out", "{t}/x", "--scope", "45"], "--scope must be DIAMETER/ANGLE from 4.0, 2.7, 1.9 mm and "
                                                  "0, 30, 45, 70°, or 0|30; got '45'"),
    (["exam", "--out", "{t}/x", "--scope", "-30"], "or 0|30; got '-30'"),
    (["exam", "--out", "{t}/afile", "--scope", "30.0"], "afile is a file"),  # 30.0 is 30: past the optics check
])
def test_bad_out_and_scope_are_reported_before_the_work(capsys, tmp_path, monkeypatch, argv, fragment):
    import endonav.anatomy.commands as anatomy_commands

    (tmp_path / "afile").write_text("a file")
    monkeypatch.setattr(anatomy_commands, "load_head_for_cli", lambda *a, **k: pytest.fail("work began"))
    rc, _, err = run_cli(capsys, *[a.format(t=tmp_path) for a in argv])
    one_line_error(rc, err, fragment.format(t=tmp_path))


def test_report_into_an_unwritable_folder(capsys, tmp_path, monkeypatch):
    import endonav.anatomy.commands as anatomy_commands
    import endonav.outputs as outputs

    out = tmp_path / "E"
    out.mkdir()
    (out / "exam.json").write_text(json.dumps({"head": "demo", "sides": {}, "complete": True}))

    def refuse(*a, **k):  # a read-only folder (chmod does not stop root, which the tests may run as)
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(outputs.tempfile, "mkstemp", refuse)
    monkeypatch.setattr(anatomy_commands, "load_head_for_cli", lambda *a, **k: pytest.fail("work began"))
    rc, _, err = run_cli(capsys, "report", out)
    one_line_error(rc, err, f"EXAM_DIR {out}: cannot write in {out} (Permission denied)")


def test_check_exam_out_accepts_new_empty_and_examination_folders(tmp_path):
    assert check_exam_out(tmp_path / "new") == tmp_path / "new"
    (tmp_path / "empty").mkdir()
    check_exam_out(tmp_path / "empty")
    finished_exam(tmp_path / "E")
    check_exam_out(tmp_path / "E", fresh=True)
    with pytest.raises(EndoNavError, match="already holds"):
        check_exam_out(tmp_path / "E")
    assert not np.any([p.name.startswith(".endonav-write-check") for p in tmp_path.rglob("*")])


def test_resume_refuses_passes_planned_with_other_settings(tmp_path, demo_head, fake_passes):
    """Passes planned with other views, another scope or another safety model are not this examination's:
    resuming them says which settings differ; a setting the saved file predates does not count."""
    import dataclasses

    from endonav.anatomy.contact import DEFAULT_SAFETY
    from endonav.endoscope.catalogue import scope_from_spec

    out = tmp_path / "E"
    proto = load_protocol(write_protocol(tmp_path / "p.yaml"))
    first = Examination(demo_head, "demo", out, ("left",), proto, config=FAST, bound_in_background=False)
    first.run()
    saved = (out / "exam.json").read_text()
    other = {"config": dict(config=dataclasses.replace(FAST, extra_views=8)),
             "scope": dict(scope=scope_from_spec("4.0/30"), config=FAST),
             "safety": dict(config=FAST, safety=dataclasses.replace(DEFAULT_SAFETY, hard_clearance_mm=0.8))}
    said = {"config": "config.extra_views 14, now 8", "scope": "scope.optics_deg 0.0, now 30.0; arm 'panda', now 'panda+roll'",
            "safety": "safety.hard_clearance_mm 0.5, now 0.8"}
    for name, kw in other.items():
        exam = Examination(demo_head, "demo", out, ("left",), proto, bound_in_background=False, **kw)
        with pytest.raises(EndoNavError, match="was run with other settings") as refused:
            exam.run(resume=True)
        assert said[name] in str(refused.value) and "--fresh" in str(refused.value), str(refused.value)
        assert "\n" not in str(refused.value) and (out / "exam.json").read_text() == saved
    # written before a setting existed: resumed as it is
    state = json.loads(saved)
    del state["config"]["partial_visible_fraction"]
    (out / "exam.json").write_text(json.dumps(state))
    n = len(fake_passes)
    again = Examination(demo_head, "demo", out, ("left",), proto, config=FAST, bound_in_background=False)
    assert again.run(resume=True)["complete"] and len(fake_passes) == n


def test_the_demo_starts_over_a_run_made_with_other_settings(tmp_path):
    from endonav.exam.commands import cli_config, demo_settings_changed
    from endonav.exam.run import exam_settings
    from endonav.anatomy.contact import DEFAULT_SAFETY
    from endonav.endoscope.catalogue import scope_from_spec

    path = tmp_path / "exam.json"
    same = exam_settings(scope_from_spec("2.7/0"), cli_config(), DEFAULT_SAFETY, "panda")
    path.write_text(json.dumps(same))
    assert demo_settings_changed(path, "2.7/0") == ""
    assert demo_settings_changed(path, "4.0/0") == "scope.diameter_mm 2.7, now 4.0"
    older = json.loads(json.dumps(same))
    older["config"].update(extra_views=8, extra_view_min_gain=0.01, extra_view_enough=1.0)
    path.write_text(json.dumps(older))
    assert demo_settings_changed(path, "2.7/0") == ("config.extra_views 8, now 14; config.extra_view_enough 1.0, "
                                                     "now 0.96 and 1 more")
    path.write_text("[1, 2]")
    assert demo_settings_changed(path, "2.7/0") == "cannot be read"
