import numpy as np
import pytest

from endonav.errors import EndoNavError
from endonav.scene.ellipsoid import fit_ellipsoid, label_moments


def _rotation(rx, ry, rz):
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def test_voxelized_ellipsoid_gets_its_own_centre_axes_and_radii_back():
    R = _rotation(0.3, -0.5, 0.9)
    radii = np.array([20.0, 11.0, 6.0])
    c = np.array([40.0, 37.0, 33.0])
    spacing = 0.8
    ijk = np.stack(np.meshgrid(*[np.arange(100)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    p = ijk * spacing
    local = (p - c) @ R  # columns of R are the axes
    inside = ((local / radii) ** 2).sum(1) <= 1
    mask = inside.reshape(100, 100, 100)
    affine = np.diag([spacing] * 3 + [1.0])
    ell = fit_ellipsoid(mask, affine)
    np.testing.assert_allclose(ell.center_mm, c, atol=0.08)
    np.testing.assert_allclose(ell.radii_mm, radii, rtol=0.03)
    for k in range(3):
        assert abs(ell.axes[k] @ R[:, k]) > 0.999


def test_moments_are_additive_and_follow_the_affine():
    rng = np.random.default_rng(0)
    labels = rng.integers(0, 3, size=(12, 14, 10)).astype(np.int16)
    m = label_moments(labels)
    both = (labels > 0).astype(np.int8)
    affine = np.eye(4)
    affine[:3, :3] = _rotation(0.2, 0.4, -1.0) * 0.7
    affine[:3, 3] = [5, -3, 2]
    union = (m[1] + m[2]).ellipsoid(affine)
    direct = fit_ellipsoid(both, affine)
    np.testing.assert_allclose(union.center_mm, direct.center_mm, atol=1e-9)
    np.testing.assert_allclose(union.radii_mm, direct.radii_mm, atol=1e-9)


def test_one_voxel_thick_sheet_has_a_finite_thickness():
    mask = np.zeros((20, 20, 5), bool)
    mask[:, :, 2] = True
    ell = fit_ellipsoid(mask, np.eye(4))
    assert 0.5 < ell.radii_mm[2] < 0.8  # sqrt(5/12) voxel: the voxel is a box, not a point


def test_empty_mask_is_a_clear_error():
    with pytest.raises(EndoNavError, match="empty"):
        fit_ellipsoid(np.zeros((3, 3, 3), bool), np.eye(4))
