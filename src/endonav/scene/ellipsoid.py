"""Ellipsoid fits of labelled regions: centre, principal axes, semi-axis lengths.

Estimator
---------
We fit each region by its **volume moments**: the mean and covariance of the
centres of its voxels (each voxel counted as a small uniform box, which adds
``spacing²/12`` to the variance along each voxel axis). A solid ellipsoid of
semi-axes ``r`` has covariance eigenvalues ``r²/5``, so the semi-axis lengths
are ``r = sqrt(5 λ)`` of the covariance eigenvalues ``λ``.

Why volume moments rather than surface moments (of a mesh):

* they have that closed form for a solid ellipsoid (surface moments do not),
  so a region that *is* an ellipsoid gets its own centre, axes and radii back;
* they do not depend on meshing: marching-cubes smoothing, staircase artefacts
  and wrinkled walls (turbinate scrolls) change a surface's area weighting but
  not the voxels it encloses;
* they are additive, so the moments of a union of labels (a cavity made of
  nasal cavity, meatuses, choana and nostril) are sums of per-label sums, and
  all labels are fitted in one pass over the volume (the scene graph must be
  built in well under a second);
* they are exactly equivariant under a rigid motion or a mirroring of the
  affine, because they are computed in voxel index space and mapped through it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from endonav.errors import EndoNavError


@dataclass(frozen=True)
class Ellipsoid:
    """An ellipsoid ``(μ, A, r)`` in world mm.

    Attributes
    ----------
    center_mm : ndarray, shape (3,)
        Centre μ (the region's centroid).
    axes : ndarray, shape (3, 3)
        Principal axes as rows (unit vectors), longest first. Their signs are
        arbitrary here; the cavity frame and the scene graph sign them.
    radii_mm : ndarray, shape (3,)
        Semi-axis lengths r, descending, matching the rows of ``axes``.
    """

    center_mm: np.ndarray
    axes: np.ndarray
    radii_mm: np.ndarray

    def to_json(self) -> dict:
        return {
            "center_mm": [float(v) for v in self.center_mm],
            "axes": [[float(v) for v in a] for a in self.axes],
            "radii_mm": [float(v) for v in self.radii_mm],
        }

@dataclass(frozen=True)
class VoxelMoments:
    """Zeroth, first and second raw moments of a voxel set in index space.

    Additive: the moments of a union of disjoint sets are the sums
    (:meth:`__add__`). ``count`` is the voxel count, ``first`` the sum of
    indices (3,), ``second`` the sum of index outer products (3, 3).
    """

    count: float
    first: np.ndarray
    second: np.ndarray

    def __add__(self, other: "VoxelMoments") -> "VoxelMoments":
        return VoxelMoments(self.count + other.count, self.first + other.first, self.second + other.second)

    def ellipsoid(self, affine: np.ndarray) -> Ellipsoid:
        """The volume-moment ellipsoid in world mm (see module docstring).

        Raises
        ------
        EndoNavError
            When the set is empty.
        """
        if self.count <= 0:
            raise EndoNavError("cannot fit an ellipsoid to an empty region")
        mu = self.first / self.count
        cov = self.second / self.count - np.outer(mu, mu) + np.eye(3) / 12.0  # voxel = uniform unit box
        A = np.asarray(affine, dtype=float)[:3, :3]
        center = A @ mu + np.asarray(affine, dtype=float)[:3, 3]
        cov_w = A @ cov @ A.T
        lam, vec = np.linalg.eigh(0.5 * (cov_w + cov_w.T))
        order = np.argsort(lam)[::-1]
        lam = np.clip(lam[order], 0.0, None)
        return Ellipsoid(center, vec[:, order].T.copy(), np.sqrt(5.0 * lam))


def label_moments(labels: np.ndarray, ids=None) -> dict[int, VoxelMoments]:
    """Moments of every non-zero label (or of the given ids), in one pass over the volume.

    Parameters
    ----------
    labels : ndarray of int, shape (I, J, K)
    ids : iterable of int, optional
        Only these labels (skipping big unneeded ones, such as the air outside the face).

    Returns
    -------
    dict of label id -> VoxelMoments
    """
    flat = labels.ravel()
    nz = np.flatnonzero(flat)
    lab = flat[nz].astype(np.int64)
    if len(lab) and lab.min() < 0:
        raise EndoNavError("label ids must be non-negative")
    if ids is not None and len(lab):
        wanted = np.zeros(int(lab.max()) + 1, dtype=bool)
        wanted[[i for i in ids if 0 < i < len(wanted)]] = True
        keep = wanted[lab]
        nz, lab = nz[keep], lab[keep]
    if len(nz) == 0:
        return {}
    n = int(lab.max()) + 1  # label ids are small integers: bin by id directly
    ijk = np.unravel_index(nz, labels.shape)
    count = np.bincount(lab, minlength=n).astype(float)
    coords = [c.astype(np.float64) for c in ijk]
    first = np.stack([np.bincount(lab, weights=c, minlength=n) for c in coords], axis=1)
    second = np.zeros((n, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            s = np.bincount(lab, weights=coords[a] * coords[b], minlength=n)
            second[:, a, b] = s
            second[:, b, a] = s
    return {i: VoxelMoments(count[i], first[i], second[i]) for i in np.flatnonzero(count)}


def fit_ellipsoid(mask: np.ndarray, affine: np.ndarray) -> Ellipsoid:
    """Volume-moment ellipsoid of one boolean mask (convenience for a single region).

    Parameters
    ----------
    mask : ndarray of bool, shape (I, J, K)
    affine : ndarray, shape (4, 4)
        Voxel to world mm.
    """
    m = label_moments(np.asarray(mask).astype(np.int8))
    if 1 not in m:
        raise EndoNavError("cannot fit an ellipsoid to an empty mask")
    return m[1].ellipsoid(affine)
