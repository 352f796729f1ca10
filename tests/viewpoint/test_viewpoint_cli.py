"""``endonav viewpoint``: JSON output, the rendered view, and one-line errors for bad input."""

import json

import numpy as np
import pytest
from PIL import Image

from endonav.cli.main import main


def test_viewpoint_json_and_png(capsys, tmp_path):
    png = tmp_path / "vp.png"
    assert main(["viewpoint", "inspect the left choana", "--head", "demo", "--json", "--png", str(png)]) in (0, None)
    out = json.loads(capsys.readouterr().out)
    (vp,) = out["viewpoints"]
    assert set(vp["pose"]) >= {"position_mm", "forward", "up", "shaft_axis"}
    assert vp["visible_fraction"] >= 0.3 and vp["n_candidates"] > 0 and vp["time_s"] > 0
    assert {"score", "s_align", "s_framing", "clearance_mm"} <= set(vp)
    img = np.asarray(Image.open(png))
    assert img.shape[:2] == (256, 256) and img[128, 128].sum() > 0  # something lit in the aperture


def test_viewpoint_direction_from_a_point(capsys):
    assert main(["viewpoint", "look up", "--head", "demo", "--side", "left", "--from", "-8,-20,10",
                 "--json"]) in (0, None)
    (vp,) = json.loads(capsys.readouterr().out)["viewpoints"]
    assert vp["objective"]["direction"] == "roof" and vp["s_align"] > 0


@pytest.mark.parametrize("args,msg", [
    (["look up", "--side", "middle"], "--side"),
    (["inspect the choana", "--side", "left", "--scope", "45"], "--scope"),
    (["look up", "--side", "left", "--from", "1,2"], "--from"),
    (["inspect the choana", "--side", "left", "--png", "x.jpg"], "--png"),
    (["inspect the choana", "--side", "left", "--margin", "12"], "clearance"),
])
def test_viewpoint_user_errors(capsys, args, msg):
    assert main(["viewpoint", *args, "--head", "demo"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and msg in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("png, msg", [
    ("afile/v.png", "afile is a file, not a folder"),  # an unwritable place, even for root
    ("dir.png", "dir.png is a folder; expected a file name"),
])
def test_viewpoint_png_is_checked_before_the_search(capsys, tmp_path, png, msg):
    (tmp_path / "afile").write_text("not a folder")
    (tmp_path / "dir.png").mkdir()
    # A missing head: a --png checked only after the search would fail on the head first.
    assert main(["viewpoint", "inspect the choana", "--side", "left", "--head", str(tmp_path / "nohead"),
                 "--png", str(tmp_path / png)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: --png {tmp_path / png}") and msg in err and len(err.strip().splitlines()) == 1
