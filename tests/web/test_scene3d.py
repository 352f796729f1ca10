"""Drawing helpers: display decimation, scope geometry, heatmap colours."""

from __future__ import annotations

import numpy as np
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from endonav.endoscope.scope import ScopePose
from endonav.web.scene3d import SHAFT_DRAWN_MM, cluster_decimate, heat_colors, polyline_segments, shaft_segment, wxyz_of


def test_decimation_keeps_the_shape_with_fewer_faces():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=20.0)  # ~0.7 mm edges
    v, f = cluster_decimate(sphere.vertices, sphere.faces, cell_mm=2.0)
    assert len(f) < len(sphere.faces) / 4
    r = np.linalg.norm(v, axis=1)
    assert np.all(np.abs(r - 20.0) < 2.0)  # every vertex within a cell of the surface
    assert f.max() < len(v) and np.all((f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2]))
    # winding is kept: the decimated sphere still has outward normals
    mesh = trimesh.Trimesh(v, f, process=False)
    centers = mesh.triangles_center
    assert np.mean(np.einsum("ij,ij->i", mesh.face_normals, centers) > 0) > 0.99


def test_decimation_on_the_demo_wall_is_about_ten_times_lighter(demo_head):
    wall = demo_head.wall
    m = wall.submesh("middle_turbinate_left")
    v, f = cluster_decimate(m.vertices, m.faces, 1.5)
    assert len(f) < len(m.faces) / 4
    lo, hi = m.bounds
    assert np.all(v.min(0) > lo - 1.5) and np.all(v.max(0) < hi + 1.5)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=3, max_size=3).filter(lambda a: np.linalg.norm(a) > 0.1),
       st.lists(st.floats(-50, 50), min_size=3, max_size=3))
def test_shaft_runs_back_from_the_tip(axis, p):
    pose = ScopePose.from_axis(np.array(p), np.array(axis))
    seg = shaft_segment(pose)
    assert seg.shape == (1, 2, 3)
    np.testing.assert_allclose(seg[0, 1], pose.position_mm)
    back = seg[0, 0] - seg[0, 1]
    assert np.isclose(np.linalg.norm(back), SHAFT_DRAWN_MM)
    assert np.dot(back, pose.shaft_axis) < -0.999 * SHAFT_DRAWN_MM  # proximal: against the distal axis


def test_camera_quaternion_reproduces_the_frame():
    from scipy.spatial.transform import Rotation

    pose = ScopePose.looking_at([0, 0, 0], [10, -30, 5], roll_deg=20.0, optics_deg=30.0)
    w, x, y, z = wxyz_of(pose.world_T_camera)
    np.testing.assert_allclose(Rotation.from_quat([x, y, z, w]).as_matrix(), pose.world_T_camera[:3, :3], atol=1e-9)


def test_polyline_and_heat_colors():
    p = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0.0]])
    seg = polyline_segments(p)
    assert seg.shape == (2, 2, 3) and np.array_equal(seg[1], p[1:])
    observed = np.array([False, True, True])
    c = heat_colors(np.array([0.0, 1.0, 10.0]), observed)
    assert c.dtype == np.uint8 and np.all(c[0] == 90)
    assert c[2, 1] < c[1, 1]  # more weight: redder (less green)
