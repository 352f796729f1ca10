"""Camera intrinsics: aperture, projection, pixel rays, JSON calibration."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from endonav.endoscope.calibration import MAX_IMAGE_SIDE_PX, CameraIntrinsics
from endonav.errors import EndoNavError


def test_default_is_a_sinus_scope():
    K = CameraIntrinsics.default()
    assert (K.width, K.height) == (256, 256)
    assert 70 <= K.fov_deg <= 90
    # A circular field stop inside the image: the corners are dark.
    m = K.aperture_mask
    assert not m[0, 0] and not m[-1, -1] and m[128, 128]
    assert m.sum() == pytest.approx(np.pi * K.aperture_radius_px**2, rel=0.01)


def test_pixel_rays_are_unit_and_project_back_to_their_pixels():
    K = CameraIntrinsics.default()
    d = K.pixel_rays()
    assert d.shape == (K.aperture_mask.sum(), 3)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    uv, inside = K.project(5.0 * d)
    assert inside.all()
    assert np.allclose(uv, K.pixel_uv, atol=1e-9)
    # The central ray is the optical axis.
    c = np.argmin(K.pixel_radius_norm)
    assert np.degrees(np.arccos(d[c, 2])) < 0.5


def test_edge_of_field_of_view_is_the_aperture_edge():
    K = CameraIntrinsics.default()
    half = np.deg2rad(K.fov_deg / 2)
    inside = [np.sin(half - 1e-3), 0, np.cos(half - 1e-3)]
    outside = [np.sin(half + 1e-3), 0, np.cos(half + 1e-3)]
    behind = [0, 0, -1]
    _, m = K.project(np.array([inside, outside, behind]))
    assert m.tolist() == [True, False, False]


@settings(max_examples=200, deadline=None)
@given(st.floats(-50, 50), st.floats(-50, 50), st.floats(-50, 50))
def test_projection_agrees_with_the_aperture_mask(x, y, z):
    """A point is in the aperture exactly when it lands on an aperture pixel centre's circle."""
    K = CameraIntrinsics.default()
    uv, m = K.project(np.array([[x, y, z]]))
    if z <= 1e-9:
        assert not m[0]
        return
    r = np.hypot(uv[0, 0] - K.cx, uv[0, 1] - K.cy)
    assert m[0] == (r <= K.aperture_radius_px)
    if m[0]:
        assert 0 <= K.radius_norm(uv)[0] <= 1


def test_json_round_trip_and_nested_camera_key(tmp_path):
    K = CameraIntrinsics(300.0, 310.0, 200.0, 150.0, 400, 300, 140.0)
    p = tmp_path / "cal.json"
    K.save(p)
    assert CameraIntrinsics.from_json(p) == K
    nested = tmp_path / "scope.json"
    nested.write_text(json.dumps({"scope": {"optics_deg": 30}, "camera": json.loads(p.read_text())}))
    assert CameraIntrinsics.from_json(nested) == K


@pytest.mark.parametrize("content, msg", [
    ("{not json", "not valid JSON"),
    ('{"fx": 1}', "lacks fy"),
    ('{"fx": -1, "fy": 1, "cx": 1, "cy": 1, "width": 4, "height": 4, "aperture_radius_px": 2}', "positive"),
    ('{"fx": 1, "fy": 1, "cx": 9, "cy": 1, "width": 4, "height": 4, "aperture_radius_px": 2}', "outside"),
    # int() used to truncate a fractional size and raise OverflowError (a traceback) on an infinite one.
    ('{"fx": 1, "fy": 1, "cx": 1, "cy": 1, "width": 4.5, "height": 4, "aperture_radius_px": 2}', "integers"),
    ('{"fx": 1, "fy": 1, "cx": 1, "cy": 1, "width": 1e999, "height": 4, "aperture_radius_px": 2}', "integers"),
])
def test_bad_calibration_files_are_user_errors(tmp_path, content, msg):
    p = tmp_path / "cal.json"
    p.write_text(content)
    with pytest.raises(EndoNavError, match=msg):
        CameraIntrinsics.from_json(p)
    with pytest.raises(EndoNavError, match="does not exist"):
        CameraIntrinsics.from_json(tmp_path / "missing.json")


def test_scaled_keeps_the_field_of_view():
    K = CameraIntrinsics.default()
    k = K.scaled(0.25)
    assert (k.width, k.height) == (64, 64)
    assert k.fov_deg == pytest.approx(K.fov_deg, abs=1e-9)
    assert k.aperture_mask.sum() == pytest.approx(K.aperture_mask.sum() / 16, rel=0.05)


def test_normalized_span_of_a_target_filling_the_aperture_is_one():
    K = CameraIntrinsics.default()
    half = np.tan(np.deg2rad(K.fov_deg / 2)) * 10.0  # at 10 mm, the aperture edge
    pts = np.array([[-half, 0, 10], [half, 0, 10], [0, -half / 2, 10], [0, half / 2, 10], [0, 0, -5]])
    dx, dy = K.normalized_span(pts)
    assert dx == pytest.approx(1.0) and dy == pytest.approx(0.5)
    assert K.normalized_span(np.array([[0, 0, -1.0]])) == (float("inf"), float("inf"))


@pytest.mark.parametrize("width, height", [(100000, 100000), (MAX_IMAGE_SIDE_PX + 1, 16), (16, 10**12)])
def test_absurd_image_size_is_refused_before_allocating(tmp_path, width, height):
    p = tmp_path / "cal.json"
    p.write_text(json.dumps({"fx": 100.0, "fy": 100.0, "cx": 8.0, "cy": 8.0, "width": width, "height": height,
                             "aperture_radius_px": 8.0}))
    # Raised by the constructor, before aperture_mask or pixel_rays could allocate width×height arrays.
    with pytest.raises(EndoNavError) as exc:
        CameraIntrinsics.from_json(p)
    msg = str(exc.value)
    assert msg.startswith(f"{p}: image size {width}×{height} px")
    assert f"{MAX_IMAGE_SIDE_PX}×{MAX_IMAGE_SIDE_PX}" in msg and "\n" not in msg
    with pytest.raises(EndoNavError, match="beyond the limit"):
        CameraIntrinsics(100.0, 100.0, 8.0, 8.0, width, height, 8.0)


def test_largest_allowed_image_side_is_accepted():
    K = CameraIntrinsics(100.0, 100.0, 8.0, 8.0, MAX_IMAGE_SIDE_PX, 16, 8.0)
    assert K.width == MAX_IMAGE_SIDE_PX
