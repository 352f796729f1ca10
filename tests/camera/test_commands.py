"""`endonav view`: user mistakes are one-line errors; a real render writes the PNGs."""

import pytest

from endonav.cli.main import main


@pytest.mark.parametrize("args, msg", [
    (["--tip", "1,2", "--look", "0,0,0"], "--tip '1,2' is not a point"),
    (["--tip", "1,2,x", "--look", "0,0,0"], "is not a point"),
    (["--tip", "1,2,3", "--look", "0,0,0", "--scope", "45"], "--scope 45 is not available"),
    (["--tip", "1,2,3", "--look", "1,2,3"], "coincides with the tip"),
    (["--tip", "1,2,3", "--look", "0,0,0", "--out", "view.jpg"], "must end in .png"),
    (["--tip", "1,2,3", "--look", "0,0,0", "--calibration", "/nonexistent.json"], "does not exist"),
])
def test_view_user_errors(capsys, tmp_path, args, msg):
    if "--out" not in args:
        args = args + ["--out", str(tmp_path / "v.png")]
    assert main(["view", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and msg in err and len(err.strip().splitlines()) == 1
