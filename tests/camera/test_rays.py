"""Ray caster: exact depths against known geometry, both backends."""

import numpy as np
import pytest

from endonav.camera.rays import RayCaster, caster_for
from endonav.errors import EndoNavError

from tests.camera.camera_scenes import box_hit_distance, inward_sphere, two_boxes


@pytest.fixture(scope="module")
def sphere_caster():
    return RayCaster({"sphere": inward_sphere(10.0, 6)})


def test_depth_inside_sphere_is_exact_for_the_facet_and_within_sagitta_of_the_sphere(sphere_caster):
    c = sphere_caster
    R = 10.0
    rng = np.random.default_rng(1)
    d = rng.normal(size=(5000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    tris = c.mesh.triangles
    n = c.face_normals
    # How far a facet dips inside the sphere: the sphere radius minus the closest facet plane.
    h_min = np.abs(np.einsum("ij,ij->i", n, tris[:, 0])).min()
    for o in (np.zeros(3), np.array([2.0, -1.5, 1.0])):
        h = c.cast(o, d)
        assert h.hit.all()
        f = h.face
        # 1) Analytic distance to the plane of the facet hit, and the hit lies inside that facet.
        t_plane = np.einsum("ij,ij->i", n[f], tris[f, 0] - o) / np.einsum("ij,ij->i", n[f], d)
        assert np.abs(h.distance_mm - t_plane).max() < 1e-9
        bc = np.linalg.solve(np.transpose(tris[f] - 0, (0, 2, 1)), h.point_mm[..., None])[..., 0]
        assert bc.sum(1) == pytest.approx(1.0, abs=1e-9) and bc.min() > -1e-6
        # 2) Analytic distance to the sphere itself, within the facet sagitta along the ray.
        od = d @ o
        t_sphere = -od + np.sqrt(od**2 - o @ o + R**2)
        cos_radial = np.einsum("ij,ij->i", (o + t_sphere[:, None] * d) / R, d)
        bound = (R - h_min) / cos_radial.min()
        assert np.all(h.distance_mm <= t_sphere + 1e-9)
        assert np.abs(h.distance_mm - t_sphere).max() <= bound
        assert bound < 1e-3  # so the depth matches the analytic sphere to 1e-3 mm
        assert h.front.all()  # inverted sphere: the inward normals face the camera


def test_boxes_depth_and_structure_match_the_analytic_slab_intersection():
    scene = two_boxes()
    rng = np.random.default_rng(2)
    d = np.column_stack([rng.uniform(-0.4, 0.4, 4000), rng.uniform(-0.3, 0.3, 4000), np.ones(4000)])
    o = np.zeros(3)
    for backend in ("embree", "numpy"):
        c = RayCaster(scene, backend=backend)
        assert c.backend == backend
        h = c.cast(o, d)
        du = d / np.linalg.norm(d, axis=1, keepdims=True)
        t = {k: box_hit_distance(m.bounds[0], m.bounds[1], o, du) for k, m in scene.items()}
        truth = np.where(np.isfinite(t["left_box"]) | np.isfinite(t["right_box"]),
                         np.where(t["left_box"] <= t["right_box"], 0, 1), -1)
        assert np.array_equal(h.structure, truth)
        hit = truth >= 0
        assert np.allclose(h.distance_mm[hit], np.minimum(t["left_box"], t["right_box"])[hit], atol=1e-9)
        assert np.all(np.isinf(h.distance_mm[~hit])) and np.isnan(h.point_mm[~hit]).all()
        assert (h.face[~hit] == -1).all() and h.front[hit].all()


@pytest.mark.parametrize("backend", ["embree", "numpy"])
def test_unoccluded_segments_match_the_analytic_box_hits(backend):
    """A segment is free exactly when the analytic first hit along it lies beyond its end (minus the tolerance)."""
    scene = two_boxes()
    c = RayCaster(scene, backend=backend)
    rng = np.random.default_rng(3)
    o = np.zeros((3000, 3))
    d = np.column_stack([rng.uniform(-0.4, 0.4, 3000), rng.uniform(-0.3, 0.3, 3000), np.ones(3000)])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    first = np.minimum(*(box_hit_distance(m.bounds[0], m.bounds[1], np.zeros(3), d) for m in scene.values()))
    length = rng.uniform(10.0, 120.0, 3000)
    tol = 0.25
    free = c.unoccluded(o, o + length[:, None] * d, tol)
    clear_cut = np.abs(first - (length - tol)) > 1e-3  # away from the boundary case
    assert np.array_equal(free[clear_cut], (first >= length - tol)[clear_cut])
    assert free.any() and (~free).any()
    # A target on the surface is reached with the tolerance, and hidden without a little of it.
    on = np.isfinite(first)
    hit_pts = first[on, None] * d[on]
    assert c.unoccluded(o[on], hit_pts, tol).all()
    assert not c.unoccluded(o[on], hit_pts + 1.0 * d[on], tol).any()
    with pytest.raises(EndoNavError, match="distinct"):
        c.unoccluded(np.zeros((1, 3)), np.zeros((1, 3)))


def test_per_ray_origins_and_bad_input():
    c = RayCaster(two_boxes())
    o = np.array([[-10.0, 0, 0], [10.0, 2, 0], [0, 0, 0]])
    h = c.cast(o, [[0, 0, 1], [0, 0, 2], [0, 0, 1]])
    assert h.structure.tolist() == [0, 1, -1]
    assert h.distance_mm[:2] == pytest.approx([48.0, 58.0])
    with pytest.raises(EndoNavError, match="non-zero"):
        c.cast(np.zeros(3), [[0, 0, 0]])
    with pytest.raises(EndoNavError, match="origins"):
        c.cast(np.zeros((2, 3)), np.ones((3, 3)))


def test_caster_for_builds_once_per_mesh_and_accepts_a_labelled_wall():
    m = inward_sphere(5.0, 2)
    assert caster_for(m) is caster_for(m)
    c = RayCaster.from_labelled_mesh(m, np.arange(len(m.faces)) % 2, ["a", "b"])
    h = c.cast(np.zeros(3), np.eye(3))
    assert set(h.structure.tolist()) <= {0, 1} and h.hit.all()
