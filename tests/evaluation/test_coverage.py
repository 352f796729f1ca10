"""Coverage and agreement on a hand-made scene with known answers.

A 20 × 20 mm square wall at z = 50 mm faces two cameras; a thin occluder at
z = 25 mm covering x ∈ [0, 5] hides x ∈ [0, 10] of the wall from the camera
at the origin and x ∈ [−10, 0] from the camera at x = 10 mm. So each camera
sees half, together they see all, and they share nothing.
"""

import numpy as np
import pytest
import trimesh

from endonav.camera.rays import RayCaster
from endonav.endoscope.calibration import CameraIntrinsics
from endonav.evaluation.agreement import agreement
from endonav.evaluation.coverage import CoverageMap, soft_coverage
from endonav.evaluation.samples import SurfaceSamples, sample_mesh_even
from endonav.evaluation.visibility import observe_samples

INTRINSICS = CameraIntrinsics(fx=100.0, fy=100.0, cx=128.0, cy=128.0, width=256, height=256,
                              aperture_radius_px=125.0)


def square(x0, x1, y0, y1, z, facing_minus_z=True):
    v = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], float)
    f = np.array([[0, 2, 1], [0, 3, 2]]) if facing_minus_z else np.array([[0, 1, 2], [0, 2, 3]])
    return trimesh.Trimesh(v, f, process=False)


def camera_at(x):
    T = np.eye(4)  # OpenCV frame aligned with world: looks along +z
    T[0, 3] = x
    return T


@pytest.fixture(scope="module")
def scene():
    target = trimesh.util.concatenate([square(-10, 10, -10, 10, 50.0).subdivide().subdivide().subdivide()])
    occluder = square(0, 5, -30, 30, 25.0)
    caster = RayCaster({"target": target, "occluder": occluder})
    pts, faces = sample_mesh_even(target, 0.5, seed=1)
    normals = np.asarray(target.face_normals)[faces]
    samples = SurfaceSamples(pts, normals, np.zeros(len(pts), int), ("target",), 0.5)
    return caster, samples


def test_wall_normals_face_cameras(scene):
    _, samples = scene
    assert np.allclose(samples.normals, [0, 0, -1])


def test_each_camera_sees_its_half(scene):
    caster, s = scene
    a = observe_samples(caster, s.points_mm, s.normals, camera_at(0.0), INTRINSICS)
    b = observe_samples(caster, s.points_mm, s.normals, camera_at(10.0), INTRINSICS)
    x = s.points_mm[:, 0]
    far_from_edge = np.abs(x) > 0.3
    assert np.all(a.observed[far_from_edge] == (x[far_from_edge] < 0))
    assert np.all(b.observed[far_from_edge] == (x[far_from_edge] > 0))
    assert 100 * a.observed.mean() == pytest.approx(50, abs=3)
    # Depth is along the optical axis: 50 mm for every observed sample.
    assert np.allclose(a.depth_mm[a.observed], 50.0)
    # Centreness weight falls off away from the image centre.
    near = a.observed & (np.hypot(x, s.points_mm[:, 1]) < 2)
    far = a.observed & (np.hypot(x, s.points_mm[:, 1]) > 12)
    assert a.weight[near].min() > a.weight[far].max()


def test_coverage_union_and_agreement(scene):
    caster, s = scene
    one, two, both = CoverageMap(s), CoverageMap(s), CoverageMap(s)
    one.add_views(caster, [camera_at(0.0)], INTRINSICS)
    two.add_views(caster, [camera_at(10.0)], INTRINSICS)
    both.add_views(caster, [camera_at(0.0), camera_at(10.0)], INTRINSICS)
    assert one.coverage()["target"] == pytest.approx(50, abs=3)
    assert both.coverage()["target"] == pytest.approx(100, abs=0.5)
    assert np.array_equal(both.observed, one.observed | two.observed)
    disjoint = agreement(s, one.observed, two.observed)
    assert disjoint.iou["target"] == pytest.approx(0, abs=2)
    nested = agreement(s, one.observed, both.observed)
    assert nested.iou["target"] == pytest.approx(50, abs=3)
    assert nested.recall["target"] == pytest.approx(100)
    m = agreement(s, both.observed, both.observed).macro
    assert m["iou_mean"] == 100 and m["iou_sd"] == 0


def test_outside_aperture_is_never_observed(scene):
    caster, s = scene
    narrow = CameraIntrinsics(100.0, 100.0, 128.0, 128.0, 256, 256, aperture_radius_px=10.0)  # ~5.7° half-angle
    obs = observe_samples(caster, s.points_mm, s.normals, camera_at(-5.0), narrow)
    r = np.hypot(s.points_mm[:, 0] + 5.0, s.points_mm[:, 1])
    assert obs.observed.any()
    assert not obs.observed[r > 50 * 10 / 100 + 1e-6].any()


def test_soft_coverage_gaussian_falloff():
    pts = np.array([[0.0, 0, 0], [3.0, 0, 0]])
    s = SurfaceSamples(pts, np.tile([0, 0, 1.0], (2, 1)), np.zeros(2, int), ("k",), 1.0)
    # One observed point at the first sample: that sample counts 1, the other exp(-½(3/σ)²).
    got = soft_coverage(s, pts[:1], sigma_mm=1.5)["k"]
    assert got == pytest.approx(100 * (1 + np.exp(-0.5 * 4)) / 2)
    assert soft_coverage(s, np.zeros((0, 3)))["k"] == 0.0


def test_coverage_map_round_trip(tmp_path, scene):
    caster, s = scene
    m = CoverageMap(s)
    m.add_views(caster, [camera_at(0.0)], INTRINSICS)
    m.save(tmp_path / "cov.npz")
    back = CoverageMap.load(tmp_path / "cov.npz")
    assert np.array_equal(back.observed, m.observed) and np.allclose(back.weight, m.weight)
    assert back.coverage() == m.coverage()
