"""The report's contact map: the wall coloured where the scope pressed, grey elsewhere, per side."""

from __future__ import annotations

import json

import matplotlib.pyplot as plt
import numpy as np
import pytest

from endonav.evaluation.pictures import contact_map, side_wall_points, wall_indentation
from endonav.sim.monitor import ContactPoints

PNG = b"\x89PNG\r\n\x1a\n"


def coloured_pixels(png) -> int:
    """Pixels with a clearly saturated colour (the wall's grey, white, black and their blends have none)."""
    rgb = plt.imread(str(png))[..., :3].astype(float)
    return int(((rgb.max(axis=-1) - rgb.min(axis=-1)) > 0.15).sum())


@pytest.fixture(scope="module")
def floor_contact(demo_head):
    """A made-up press on the left wall: 60 wall vertices near the lowest part of the passage, 0.1 to 0.6 mm."""
    wall = side_wall_points(demo_head, "left")
    floor = wall[wall[:, 2] < np.percentile(wall[:, 2], 3)]
    pick = floor[np.linspace(0, len(floor) - 1, 60).round().astype(int)]
    n = len(pick)
    z = np.zeros(n, np.int64)
    return wall, ContactPoints(pick, np.tile([0.0, 0.0, 1.0], (n, 1)), np.linspace(0.1, 0.6, n), z,
                               ("unlabelled tissue",), np.arange(n), np.arange(n))


def test_side_wall_is_the_sides_own_and_shared_structures(demo_head):
    left, right = side_wall_points(demo_head, "left"), side_wall_points(demo_head, "right")
    assert len(left) > 1000 and len(right) > 1000
    assert np.median(left[:, 0]) < 0 < np.median(right[:, 0])  # RAS: the left cavity at −x


def test_each_wall_point_takes_the_deepest_press_within_a_millimetre():
    wall = np.array([[0, 0, 0], [0.9, 0, 0], [1.5, 0, 0], [10, 0, 0.0]])
    got = wall_indentation(wall, [[0, 0, 0], [0.2, 0, 0]], [0.3, 0.5], within_mm=1.0)
    np.testing.assert_allclose(got, [0.5, 0.5, 0.0, 0.0])  # 1.5 is 1.3 mm from the nearer press
    assert not wall_indentation(wall, np.zeros((0, 3)), np.zeros(0)).any()


def test_the_map_is_coloured_only_where_the_scope_pressed(floor_contact, tmp_path):
    wall, c = floor_contact
    pressed = contact_map(wall, c.points_mm, c.indentation_mm, "left", tmp_path / "pressed.png",
                          max_indentation_mm=1.0, summary="deepest 0.60 mm")
    untouched = contact_map(wall, np.zeros((0, 3)), np.zeros(0), "left", tmp_path / "untouched.png",
                            max_indentation_mm=1.0)
    for png in (pressed, untouched):
        assert png.is_file() and png.stat().st_size > 1000 and png.read_bytes()[:8] == PNG
    assert coloured_pixels(untouched) == 0  # all grey wall, no colour bar, "no contact"
    assert coloured_pixels(pressed) > 200  # the pressed stripe and the colour bar
    # the colours are the contact colour map's (plasma: no green-dominant pixel, unlike the jet heatmap)
    rgb = plt.imread(str(pressed))[..., :3]
    sat = (rgb.max(-1) - rgb.min(-1)) > 0.15
    assert not ((rgb[..., 1] > rgb[..., 0] + 0.1) & (rgb[..., 1] > rgb[..., 2] + 0.1) & sat).any()


def _exam_dir(out, contact_by_side: dict):
    state = {"head": "demo", "anatomy": "0123", "protocol": {"passes": [{"name": "first"}]},
             "safety": {"max_indentation_mm": 1.0}, "complete": True,
             "sides": {s: {"passes": [{"name": "first", "status": "done", "execution_s": 3.0}], "coverage": {}}
                       for s in contact_by_side}}
    out.mkdir()
    (out / "exam.json").write_text(json.dumps(state))
    for side, c in contact_by_side.items():
        (out / side / "pass_1").mkdir(parents=True)
        (out / side / "pass_1" / "execution.npz").write_bytes(b"")  # executed (the report reads no more of it)
        c.save(out / side / "pass_1" / "contact_map.npz")
    return out


def test_the_report_shows_a_contact_map_per_side(floor_contact, demo_head, tmp_path):
    from endonav.exam.reporting import make_report

    _, c = floor_contact
    out = _exam_dir(tmp_path / "E", {"left": c, "right": ContactPoints.empty()})
    md, html = make_report(out, demo_head)
    text = md.read_text()
    for side in ("left", "right"):
        assert f"### {side} side contact map" in text and f"(contact_map_{side}.png)" in text
        assert (out / f"contact_map_{side}.png").is_file()
    assert coloured_pixels(out / "contact_map_left.png") > 200
    assert coloured_pixels(out / "contact_map_right.png") == 0  # a side that touched nothing: "no contact"
    assert html.read_text().count("contact map") >= 2
