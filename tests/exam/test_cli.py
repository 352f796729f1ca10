"""The examination CLI: user mistakes are one-line errors with exit code 2, a short exam writes its report."""

import json

import pytest
import yaml

from endonav.cli.main import main


@pytest.mark.parametrize("args, match", [
    (["exam", "--out", "{tmp}/x", "--sides", "up"], "--sides 'up'"),
    (["exam", "--out", "{tmp}/x", "--scope", "45"], "--scope 45"),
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
    proto.write_text(yaml.safe_dump({"name": "short", "passes": [{"name": "choana", "commands": ["go to the choana"]}]}))
    out = tmp_path / "exam"
    assert main(["exam", "--head", "demo", "--out", str(out), "--sides", "right", "--protocol", str(proto),
                 "--no-upper-bound", "--json"]) == 0
    state = json.loads(capsys.readouterr().out)
    p = state["sides"]["right"]["passes"][0]
    assert p["safety"]["ok"] and p["safety"]["min_shaft_clearance_mm"] >= p["safety"]["required_clearance_mm"] - 0.01
    # The demo head labels the air in front of the face, so the outer shaft is judged against the face.
    assert p["safety"]["required_clearance_mm"] - 0.01 <= p["safety"]["min_face_clearance_mm"] < 1e9
    assert state["sides"]["right"]["coverage"]["choana"] > 50
    assert p["viewpoints"][0]["visible_fraction"] >= 0.3  # the viewpoint stage's own threshold, where it can be met
    html = (out / "report.html").read_text()
    assert "Coverage by structure" in html and "data:image/png;base64," in html
    md = (out / "report.md").read_text()
    assert "| middle turbinate |" in md  # the coverage table lists the paper's structures
    assert "| right | choana | " in md  # the pass's timing row
    prep = state["sides"]["right"]["preparation_s"]
    assert prep > 0 and f"| right | (preparation) | {prep:.2f} |" in md  # once-per-side work, reported apart
