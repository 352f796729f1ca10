"""`endonav serve` rejects bad input with one line and exit code 2."""

from __future__ import annotations

from endonav.cli.main import main


def test_serve_rejects_a_bad_port(capsys):
    assert main(["serve", "--port", "70000"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: port 70000 is out of range")


def test_serve_rejects_a_missing_head(capsys, tmp_path):
    assert main(["serve", "--head", str(tmp_path / "nope")]) == 2
    assert capsys.readouterr().err.startswith("error:")


def test_serve_rejects_a_missing_protocol(capsys, tmp_path):
    assert main(["serve", "--protocol", str(tmp_path / "p.yaml")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_serve_is_listed_in_help(capsys):
    assert main(["serve", "--help"]) == 0
    out = capsys.readouterr().out
    assert "--head" in out and "--port" in out and "127.0.0.1" in out
