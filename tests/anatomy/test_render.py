"""The anatomy picture is written, has the documented size and shows the structures."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from endonav.anatomy.render import FIGURE_SIZE_PX, lateral_wall_view, render_anatomy
from endonav.errors import EndoNavError
from tests.conftest import phantom_head


def test_render_writes_a_png_of_the_expected_size(tmp_path):
    out = render_anatomy(phantom_head(0), tmp_path / "sub" / "head.png", side="right")
    assert out.exists() and out.stat().st_size > 20_000
    with Image.open(out) as im:
        assert im.size == FIGURE_SIZE_PX
        px = np.asarray(im.convert("RGB"))
    assert len(np.unique(px.reshape(-1, 3), axis=0)) > 30  # a picture, not a blank canvas


def test_the_lateral_wall_view_shows_both_turbinates_and_the_tubal_torus():
    head = phantom_head(0)
    lab, lateral = lateral_wall_view(head, "left")
    seen = set(np.unique(lab))
    for structure in ("inferior_turbinate", "middle_turbinate", "eustachian_tube"):
        assert head.entry(structure, "left").id in seen
    # The turbinates bulge medially: they lie nearer the midline than the wall around them.
    it = lab == head.entry("inferior_turbinate", "left").id
    bg = lab == 0
    assert np.nanmedian(lateral[it]) < np.nanmedian(lateral[bg])


def test_render_rejects_bad_arguments(tmp_path):
    with pytest.raises(EndoNavError, match="side"):
        render_anatomy(phantom_head(0), tmp_path / "x.png", side="up")
    with pytest.raises(EndoNavError, match=".png"):
        render_anatomy(phantom_head(0), tmp_path / "x.jpg")
