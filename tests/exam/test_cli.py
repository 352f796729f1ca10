"""The examination CLI: user mistakes are one-line errors with exit code 2, a short exam writes its report,
passes the head, scope or robot cannot serve are recorded and reported with exit code 1."""

import json

import pytest
import yaml

from endonav.cli.main import main


@pytest.mark.parametrize("args, match", [
    (["exam", "--out", "{tmp}/x", "--sides", "up"], "--sides 'up'"),
    (["exam", "--out", "{tmp}/x", "--scope", "5/10"], "--scope must be DIAMETER/ANGLE"),
    (["exam", "--out", "{tmp}/x", "--view-search", "fast"], "--view-search 'fast': expected bound or light"),
    (["exam", "--out", "{tmp}/x", "--protocol", "{tmp}/none.yaml"], "does not exist"),
    (["exam", "--out", "{tmp}/x", "--head", "phantom:abc"], "phantom seed"),
    (["report", "{tmp}"], "no exam.json"),
    (["compare", "{tmp}", "{tmp}"], "no exam.json"),
    (["import-tracked", "--poses", "{tmp}/p.csv", "--hand-eye", "{tmp}/h.json", "--fiducials", "{tmp}/f.json",
      "--side", "left", "--out", "{tmp}/y"], "tracker pose file"),
])
def test_user_mistakes(tmp_path, capsys, args, match):
    assert main([a.format(tmp=tmp_path) for a in args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and match in err and err.count("\n") == 1


def test_short_exam_writes_results_and_report(tmp_path, capsys, demo_head):
    proto = tmp_path / "p.yaml"
    proto.write_text(yaml.safe_dump({"name": "short", "passes": [{"name": "tube",
                                                                   "commands": ["look at the eustachian tube"]}]}))
    out = tmp_path / "exam"
    assert main(["exam", "--head", "demo", "--out", str(out), "--sides", "right", "--protocol", str(proto),
                 "--no-upper-bound", "--view-search", "light", "--json"]) == 0
    printed = capsys.readouterr()
    assert "error:" not in printed.err  # every pass done: exit 0 and nothing left undone to name
    state = json.loads(printed.out)
    p = state["sides"]["right"]["passes"][0]
    # Planned on the tissue view, checked on the real head under the safety model: the 4 mm shaft may touch
    # the narrow passage's mucosa (by at most 1 mm) and keeps 0.5 mm from bone and cartilage.
    s, model = p["safety"], state["safety"]  # the exam's safety model, stored once
    assert s["ok"] and s["max_indentation_mm"] <= model["max_indentation_mm"] + 0.01
    assert s["min_hard_clearance_mm"] >= model["hard_clearance_mm"] - 0.01
    assert s["min_shaft_clearance_mm"] >= 2.0 - model["max_indentation_mm"] - 0.01  # air clearance: radius − 1 mm
    assert p["contact"]["max_indentation_mm"] <= model["max_indentation_mm"] + 0.01  # and as executed
    # The demo head labels the air in front of the face, so the outer shaft is judged against the face.
    assert p["safety"]["required_clearance_mm"] - 0.01 <= p["safety"]["min_face_clearance_mm"] < 1e9
    assert p["viewpoints"][0]["visible_fraction"] >= 0.3  # the viewpoint stage's own threshold, where it can be met
    # the executed pass sees at least what its viewpoint shows
    cov = state["sides"]["right"]["coverage"]["eustachian_tube"]
    assert cov > 30 and cov >= 100 * p["viewpoints"][0]["visible_fraction"]
    html = (out / "report.html").read_text()
    assert "Coverage by structure" in html and "data:image/png;base64," in html
    md = (out / "report.md").read_text()
    assert "| middle turbinate |" in md  # the coverage table lists the paper's structures
    assert "| right | tube | " in md  # the pass's timing row
    assert "| right | tube | done | – | – |" in md and "The pass was done." in md  # the list of passes
    prep = state["sides"]["right"]["preparation_s"]
    assert prep > 0 and f"| right | (preparation) | {prep:.2f} |" in md  # once-per-side work, reported apart


def test_a_30_degree_exam_goes_on_past_the_passes_it_cannot_do_and_exits_1(tmp_path, capsys, demo_head):
    """Passes the 30° scope cannot do on the demo head are recorded with their reason, the others are run.

    (On the phantom of issue #20 the nasal-cavity pass planned a pose IK cannot reach, which
    stopped the whole examination with exit code 2.) A resumed run redoes none of them.
    """
    from endonav.exam.protocol import load_protocol
    from tests.cli_checks import run_cli

    out = tmp_path / "exam"
    argv = ["exam", "--head", "demo", "--sides", "left", "--scope", "30", "--out", out, "--no-upper-bound",
            "--view-search", "light"]
    rc, stdout, err = run_cli(capsys, *argv)
    state = json.loads((out / "exam.json").read_text())
    passes = state["sides"]["left"]["passes"]
    assert state["complete"] and [p["name"] for p in passes] == [p.name for p in load_protocol().passes]
    undone = [(k, p) for k, p in enumerate(passes, start=1) if p["status"] != "done"]
    assert undone and rc == 1 and "Traceback" not in err, err
    for _, p in undone:
        assert p["status"] in ("refused", "failed") and p["stage"] and p["reason"] and "\n" not in p["reason"]
    # One line per pass left undone, naming it and why; the tables and the report say it too.
    errors = [line for line in err.splitlines() if line.startswith("error:")]
    assert [e for e in errors if " done without " not in e] == [
        f"error: left pass {k} ({p['name']}) {p['status']} at {p['stage']}: {p['reason']}" for k, p in undone]
    # and one per command a done pass left out, naming its stage
    left_out = [(k, p, d) for k, p in enumerate(passes, start=1) for d in p.get("skipped_commands", [])]
    assert len([e for e in errors if " done without " in e]) == len(left_out)
    for k, p, d in left_out:
        assert any(e.startswith(f"error: left pass {k} ({p['name']}) done without '{d['command']}' ({d['stage']})")
                   for e in errors)
    assert f"{len(undone)} of 3 passes were left undone" in " ".join(stdout.split())
    md = (out / "report.md").read_text()
    for p in passes:
        if p["status"] == "done" and p.get("skipped_commands"):  # done, naming what it left out
            row = next(line for line in md.splitlines() if line.startswith(f"| left | {p['name']} | done |"))
            assert all(f"left out '{d['command']}' ({d['stage']})" in row for d in p["skipped_commands"])
            continue
        why = "| – | – |" if p["status"] == "done" else f"| {p['stage']} | {p['reason']} |"
        assert f"| left | {p['name']} | {p['status']} {why}" in md
    # Coverage is what was executed: nothing when every pass was refused before the robot moved.
    executed = any(p.get("execution_s") for p in passes)
    assert (sum(state["sides"]["left"]["coverage"].values()) > 0) == executed

    # Resume: every recorded pass is kept, the undone ones too (they would be refused again).
    rc, _, err = run_cli(capsys, *argv, "--resume")
    said = " ".join(err.split())  # progress lines are wrapped to the terminal
    assert rc == 1 and [line for line in err.splitlines() if line.startswith("error:")] == errors
    assert "interpreting and planning" not in said and said.count("not retried") == len(undone)
    assert json.loads((out / "exam.json").read_text())["sides"]["left"]["passes"] == passes
