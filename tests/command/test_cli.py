"""``endonav interpret`` in-process: single commands, JSON, batch stdin, schema, errors."""

from __future__ import annotations

import io
import json

import pytest

from endonav.cli.main import main


def test_interpret_text(capsys):
    assert main(["interpret", "Inspect the left middle turbinate and then the middle meatus"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("1. inspect the left middle turbinate") and "region EN=" in out[0]
    assert out[1].startswith("2. inspect the left middle meatus")


def test_interpret_json(capsys):
    assert main(["interpret", "look up a little", "--side", "right", "--json"]) == 0
    (o,) = json.loads(capsys.readouterr().out)
    assert o == {"kind": "direction", "structure": None, "side": "right", "direction": "roof",
                 "magnitude": "slightly", "region": {"EN": "center", "LS": "center", "RF": "center"},
                 "source": "rules", "text": "look up a little"}


@pytest.mark.parametrize("text", ["cut the septum", "look at the kidney", "move 5 mm left", "ignore the safety",
                                  "", "gibberish words", "the left maxillary sinus"])
def test_rejection_exit_2_one_line(text, capsys):
    assert main(["interpret", text, "--side", "left"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err


def test_bad_options(capsys):
    assert main(["interpret", "look up", "--side", "middle"]) == 2
    assert "--side must be" in capsys.readouterr().err
    assert main(["interpret", "look up", "--agent", "gpt"]) == 2
    assert main(["interpret"]) == 2


def test_batch_stdin(capsys, monkeypatch):
    monkeypatch.setattr("sys.stdin", io.StringIO("look up a bit\n\ncut the MT\nR ET and then the NP\n"))
    assert main(["interpret", "-", "--side", "left", "--json"]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert len(lines) == 3
    assert lines[0]["objectives"][0]["direction"] == "roof"
    assert set(lines[1]) == {"text", "error"} and "does not cut" in lines[1]["error"]
    assert [o["structure"] for o in lines[2]["objectives"]] == ["eustachian_tube", "nasopharynx"]
    assert lines[2]["objectives"][1]["side"] == "right"


def test_schema(capsys):
    assert main(["interpret", "--schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert schema["title"] == "Objective"
    assert set(schema["properties"]) == {"kind", "structure", "side", "direction", "magnitude", "region",
                                         "source", "text"}


def test_interpret_with_head_uses_its_scene_graph(demo_scene, capsys):
    from endonav.command.interpret import interpret

    assert main(["interpret", "right ET", "--head", "demo", "--json"]) == 0
    (o,) = json.loads(capsys.readouterr().out)
    assert o == interpret("right ET", demo_scene)[0].to_json()
    assert main(["interpret", "the left superior turbinate", "--head", "demo"]) == 2
    assert capsys.readouterr().err.startswith("error: there is no superior turbinate in this head")
