"""The tip search region B: bucket intervals scaled by the cavity semi-axes, in the cavity frame."""

from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from endonav.errors import EndoNavError
from endonav.scene.buckets import MAGNITUDES
from endonav.viewpoint.region import search_region


def _cavity(angle=0.3):
    c, s = np.cos(angle), np.sin(angle)
    axes = np.array([[0.0, -c, -s], [1.0, 0.0, 0.0], [0.0, s, -c]])  # rows EN, LS, RF (orthonormal)
    return SimpleNamespace(side="left", center_mm=np.array([-10.0, 20.0, 5.0]), axes=axes,
                           radii_mm=np.array([40.0, 8.0, 20.0]))


def test_bounds_are_bucket_intervals_times_radii():
    cav = _cavity()
    r = search_region({"EN": "moderately_nasopharynx", "LS": "center", "RF": "slightly_roof"}, cav)
    lo, hi = MAGNITUDES["moderately"]
    assert r.lo_mm[0] == pytest.approx(lo * 40) and r.hi_mm[0] == pytest.approx(hi * 40)
    assert r.lo_mm[1] == pytest.approx(-MAGNITUDES["center"][1] * 8) and r.hi_mm[1] == pytest.approx(0.15 * 8)
    lo, hi = MAGNITUDES["slightly"]  # roof is the negative end of RF
    assert r.lo_mm[2] == pytest.approx(-hi * 20) and r.hi_mm[2] == pytest.approx(-lo * 20)


def test_corners_lie_on_the_box_and_centre_point_is_inside():
    cav = _cavity()
    r = search_region({"EN": "slightly_entry", "LS": "moderately_septal", "RF": "center"}, cav)
    c = r.coordinates(r.corners_mm())
    assert np.allclose(np.sort(np.unique(np.round(c[:, 0], 9))), [r.lo_mm[0], r.hi_mm[0]])
    assert r.contains(r.corners_mm()).all()
    mid = cav.center_mm + (0.5 * (r.lo_mm + r.hi_mm)) @ cav.axes
    assert r.contains(mid[None])[0]
    assert not r.contains(cav.center_mm[None])[0]  # the centre is not "moderately septal"
    g = r.grown(5.0)
    assert np.allclose(g.lo_mm, r.lo_mm - 5) and np.allclose(g.hi_mm, r.hi_mm + 5)
    assert r.to_json()["buckets"]["LS"] == "moderately_septal"


@settings(max_examples=40, deadline=None)
@given(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1))
def test_contains_agrees_with_frame_coordinates(a, b, c):
    cav = _cavity()
    r = search_region({"EN": "considerably_nasopharynx", "LS": "slightly_lateral", "RF": "moderately_floor"}, cav)
    p = cav.center_mm + np.array([a * 40, b * 8, c * 20]) @ cav.axes
    d = np.array([a * 40, b * 8, c * 20])
    inside = bool(np.all((d >= r.lo_mm - 1e-9) & (d <= r.hi_mm + 1e-9)))
    assert r.contains(p[None])[0] == inside


def test_bucket_on_the_wrong_axis_is_an_error():
    with pytest.raises(EndoNavError, match="not on axis"):
        search_region({"EN": "slightly_roof", "LS": "center", "RF": "center"}, _cavity())
