"""Backward depth camera: which rays leave through the nostril."""

import numpy as np
import pytest

from endonav.anatomy.model import Nostril
from endonav.camera.backward import backward_view, fisheye_rays
from endonav.camera.rays import RayCaster
from endonav.errors import EndoNavError

from tests.camera.camera_scenes import open_tube


def circle_nostril(radius=5.0, y=30.0):
    a = np.linspace(0, 2 * np.pi, 96, endpoint=False)
    outline = np.stack([radius * np.cos(a), np.full_like(a, y), radius * np.sin(a)], 1)
    return Nostril("left", np.array([0.0, y, 0.0]), np.array([0.0, 1.0, 0.0]), outline)


@pytest.fixture(scope="module")
def tube():
    return RayCaster({"nasal_cavity_left": open_tube(5.0, 0.0, 30.0)})


def test_fisheye_is_equidistant_and_covers_the_field():
    valid, rays = fisheye_rays(150.0, 64)
    assert np.allclose(np.linalg.norm(rays, axis=1), 1)
    ang = np.degrees(np.arccos(rays[:, 2]))
    assert ang.max() <= 75.0 + 1e-9 and ang.max() > 72
    assert valid.sum() == len(rays)


@pytest.mark.parametrize("margin", [0.0, 1.0])
def test_rays_through_the_opening_are_exactly_the_analytic_cone(tube, margin):
    tip = np.array([0.0, 5.0, 0.0])
    v = backward_view(tube, tip, circle_nostril(), fov_deg=120, resolution=96, margin_mm=margin)
    assert np.allclose(v.world_T_camera[:3, 2], [0, 1, 0])
    d = v.directions[v.valid]
    theta = np.degrees(np.arccos(np.clip(d[:, 1], -1, 1)))
    # Tube (radius 5) and outline (radius 5) coincide; the margin shrinks the usable opening.
    limit = np.degrees(np.arctan((5.0 - margin) / 25.0))
    through = v.through_nostril[v.valid]
    clear = np.abs(theta - limit) > 0.3
    assert np.array_equal(through[clear], (theta < limit)[clear])
    assert through.any()
    # Rays that do not pass hit the tube wall before the plane.
    blocked = theta > np.degrees(np.arctan(5.0 / 25.0)) + 0.3
    assert not through[blocked].any()
    assert np.all(v.depth_mm[v.valid][blocked] < v.nostril_distance_mm[v.valid][blocked])
    # Shaft axes point distally, from the nostril back toward the tip.
    axes = v.shaft_axes()
    assert np.all(axes[:, 1] < 0)
    x = v.crossings_mm()
    assert np.allclose(x[:, 1], 30.0) and np.hypot(x[:, 0], x[:, 2]).max() <= 5.0 - margin + 1e-9
    assert np.allclose(x, tip - v.nostril_distance_mm[v.through_nostril][:, None] * axes)
    js = v.to_json()
    assert js["n_through_nostril"] == int(through.sum()) and js["mean_shaft_axis"][1] < -0.99


def test_a_wall_closing_the_opening_at_the_plane_still_counts_as_open():
    import trimesh

    cap = trimesh.creation.box(extents=(20, 0.001, 20), transform=trimesh.transformations.translation_matrix(
        (0, 30.0005, 0)))
    c = RayCaster({"tube": open_tube(5.0, 0.0, 30.0), "skin": cap})
    v = backward_view(c, [0.0, 5.0, 0.0], circle_nostril(), resolution=48)
    assert v.through_nostril.sum() > 0
    tight = backward_view(c, [0.0, 5.0, 0.0], circle_nostril(5.0, y=32.0), resolution=48, tolerance_mm=0.0)
    assert tight.through_nostril.sum() == 0  # nostril behind a wall: nothing passes


def test_bad_backward_inputs(tube):
    with pytest.raises(EndoNavError, match="field of view"):
        backward_view(tube, [0, 5, 0], circle_nostril(), fov_deg=190)
    with pytest.raises(EndoNavError, match="nostril centre"):
        backward_view(tube, [0, 30, 0], circle_nostril())
