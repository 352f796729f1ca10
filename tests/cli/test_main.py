import subprocess
import sys

from endonav.cli.main import main


def test_unknown_command_is_one_line_error(capsys):
    assert main(["no-such-command"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and err.count("\n") == 1


def test_console_script_reports_version():
    out = subprocess.run([sys.executable, "-m", "endonav.cli.main", "version"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == "0.1.0"
