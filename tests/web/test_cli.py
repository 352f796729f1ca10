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


def test_serve_prints_the_token_url_beyond_loopback(viewer, remote_viewer):
    from endonav.web.commands import access_lines

    assert access_lines(viewer) == [f"EndoNav viewer of head demo at {viewer.url} (Ctrl-C to stop)"]
    lines = access_lines(remote_viewer)
    token = remote_viewer.guard.token
    assert lines[0].endswith(f"at http://127.0.0.1:{remote_viewer.port}/?token={token} (Ctrl-C to stop)")
    assert lines[1].strip().startswith("from other machines: http://") and lines[1].endswith(f"/?token={token}")
    assert "anyone with this URL" in lines[2]
