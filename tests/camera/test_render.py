"""Rendered endoscope views against scenes of known geometry."""

import functools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from endonav.camera.rays import RayCaster
from endonav.camera.render import Shading, render_view, structure_colors
from endonav.endoscope.calibration import CameraIntrinsics
from endonav.endoscope.scope import ScopePose

from tests.camera.camera_scenes import box_hit_distance, inward_sphere, two_boxes

K = CameraIntrinsics.default()


@pytest.fixture(scope="module")
def sphere():
    return RayCaster({"sphere": inward_sphere(10.0, 6)})


def test_depth_image_inside_sphere_matches_analytic_distance(sphere):
    R = 10.0
    o = np.array([1.0, -2.0, 0.5])
    pose = ScopePose.looking_at(o, [3, 4, -5], roll_deg=20)
    v = render_view(sphere, pose, K)
    m = K.aperture_mask
    assert v.hit[m].all() and not v.hit[~m].any()
    d = v.point_mm[m] - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    od = d @ o
    t_sphere = -od + np.sqrt(od**2 - o @ o + R**2)
    assert np.abs(v.depth_mm[m] - t_sphere).max() < 1e-3
    # and exactly (float32 storage) the distance to the plane of the facet seen
    f = v.face[m]
    n, p0 = sphere.face_normals[f], sphere.mesh.triangles[f, 0]
    d_pix = K.pixel_rays() @ pose.world_T_camera[:3, :3].T
    t_plane = np.einsum("ij,ij->i", n, p0 - o) / np.einsum("ij,ij->i", n, d_pix)
    assert np.abs(v.depth_mm[m] - t_plane).max() < 1e-5
    # z-depth is the depth times the cosine to the optical axis
    assert np.allclose(v.z_depth_mm[m], v.depth_mm[m] * K.pixel_rays()[:, 2], atol=1e-4)


def test_label_image_matches_the_structure_hit():
    scene = two_boxes()
    c = RayCaster(scene)
    v = render_view(c, np.eye(4), K)  # camera at the origin looking along +z (OpenCV frame = world)
    m = K.aperture_mask
    d = K.pixel_rays()
    t = {k: box_hit_distance(b.bounds[0], b.bounds[1], np.zeros(3), d) for k, b in scene.items()}
    truth = np.where(np.isfinite(t["left_box"]) | np.isfinite(t["right_box"]),
                     np.where(t["left_box"] <= t["right_box"], 0, 1), -1)
    assert np.array_equal(v.structure[m], truth)
    assert (v.structure[~m] == -1).all() and np.isnan(v.depth_mm[~m]).all()
    assert v.keys == ("left_box", "right_box")
    # The left box (x < 0) is on the image's left (OpenCV x right).
    cols = np.nonzero(v.structure == 0)[1]
    assert cols.max() < K.cx < np.nonzero(v.structure == 1)[1].min()
    both = truth >= 0
    assert np.allclose(v.depth_mm[m][both], np.minimum(t["left_box"], t["right_box"])[both], atol=1e-4)
    frac = v.pixel_fraction()
    assert frac["left_box"] == pytest.approx((truth == 0).mean()) and frac["none"] > 0.5


def test_30_degree_scope_centre_pixel_looks_30_degrees_off_the_shaft(sphere):
    for roll in (0.0, 90.0, 200.0):
        pose = ScopePose.looking_at([0, 0, 0], [0, -1, 0], roll_deg=roll, optics_deg=30)
        v = render_view(sphere, pose, K, shade_image=False)
        c = int(np.argmin(K.pixel_radius_norm))
        p = v.point_mm.reshape(-1, 3)[K.pixel_index[c]]
        ang = np.degrees(np.arccos(p @ pose.shaft_axis / np.linalg.norm(p)))
        assert ang == pytest.approx(30.0, abs=0.6)  # the centre pixel is within half a pixel of the axis
        assert np.allclose(p / np.linalg.norm(p), pose.forward, atol=0.01)


def test_colour_image_is_lit_from_the_tip_and_dark_outside_the_aperture(tmp_path):
    c = RayCaster({"sphere": inward_sphere(10.0, 4)})
    near = render_view(c, ScopePose.looking_at([0, 0, 7], [0, 0, 10]), K)
    m = K.aperture_mask
    assert near.color.dtype == np.uint8 and near.color.shape == (256, 256, 3)
    assert (near.color[~m] == 0).all()
    px = near.color[m].astype(float)
    assert (px[:, 0] > px[:, 1]).mean() > 0.95  # mucosa is red-dominant
    # Brightness falls with distance: the wall straight ahead (3 mm) outshines the far wall seen behind.
    far = render_view(c, ScopePose.looking_at([0, 0, 7], [0, 0, -10]), K, style=Shading(exposure_mm=5.0))
    near5 = render_view(c, ScopePose.looking_at([0, 0, 7], [0, 0, 10]), K, style=Shading(exposure_mm=5.0))
    assert near5.color[m].mean() > 2 * far.color[m].mean()
    # PNG exports
    near.save_png(tmp_path / "c.png")
    near.save_png(tmp_path / "l.png", labels=True)
    near.save_depth_png(tmp_path / "d.png")
    near.save_labels_png(tmp_path / "s.png")
    assert Image.open(tmp_path / "c.png").size == (256, 256)
    assert Image.open(tmp_path / "l.png").size[0] > 256  # with the legend panel
    d16 = np.asarray(Image.open(tmp_path / "d.png"))
    assert d16[m].min() > 0 and d16[~m].max() == 0
    assert np.allclose(d16[m] * 0.01, near.depth_mm[m], atol=0.006)
    assert near.to_json()["pixel_fraction"] == {"sphere": 1.0}


def test_structure_colours_are_distinct_and_shared_between_sides():
    pal = structure_colors(["middle_turbinate_left", "middle_turbinate_right", "septum", "inferior_turbinate_left"])
    assert (pal[0] == pal[1]).all()
    assert len({tuple(p) for p in pal}) == 3


def test_numpy_backend_renders_the_same_labels_and_depths():
    k = K.scaled(0.25)
    a = render_view(RayCaster(two_boxes(), backend="embree"), np.eye(4), k)
    b = render_view(RayCaster(two_boxes(), backend="numpy"), np.eye(4), k)
    assert np.array_equal(a.structure, b.structure)
    assert np.allclose(a.depth_mm, b.depth_mm, equal_nan=True, atol=1e-5)
    assert np.abs(a.color.astype(int) - b.color.astype(int)).max() <= 2


@settings(max_examples=25, deadline=None)
@given(st.floats(30, 120), st.integers(16, 64), st.integers(16, 64), st.floats(0.2, 0.7),
       st.floats(-180, 180), st.sampled_from([0.0, 30.0]))
def test_nothing_outside_the_aperture_for_any_calibration(fov, w, h, r_frac, roll, optics):
    k = CameraIntrinsics.from_fov(fov, w, h, aperture_radius_px=r_frac * min(w, h))
    c = _small_sphere()
    v = render_view(c, ScopePose.looking_at([1, 0, 0], [0, 1, -1], roll_deg=roll, optics_deg=optics), k)
    m = k.aperture_mask
    assert v.hit[m].all() and not v.hit[~m].any()
    assert np.isnan(v.depth_mm[~m]).all() and (v.structure[~m] == -1).all() and (v.color[~m] == 0).all()
    T = v.pose.world_T_camera
    uv, inside = k.project((v.point_mm[m] - T[:3, 3]) @ T[:3, :3])
    assert inside.all()
    assert np.allclose(uv, k.pixel_uv, atol=1e-2)


@functools.lru_cache(maxsize=1)
def _small_sphere():
    return RayCaster({"sphere": inward_sphere(10.0, 3)})
