"""Running the CLI in-process from tests, and the shape every user-mistake error must have."""

from __future__ import annotations

from endonav.cli.main import main


def run_cli(capsys, *argv):
    """``(exit code, stdout, stderr)`` of ``endonav ARGV`` run in this process."""
    rc = main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def one_line_error(rc, err, *fragments):
    """Exit code 2 and one ``error: ...`` line on stderr, no traceback, naming every fragment."""
    assert rc == 2, err
    assert err.startswith("error:") and err.count("\n") == 1 and "Traceback" not in err, err
    for f in fragments:
        assert f in err, err
