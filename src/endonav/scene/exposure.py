"""Which parts of a structure's surface the cavity sees, and where they face.

Paper criterion (Scene Graph Descriptor): surface sample ``m`` with point
``x_m`` and unit normal ``n_m`` is *exposed* to the cavity when, for some
``λ > 0``, ``φ_c(x_m + λ n_m) ≤ 0`` or ``φ_c(x_m − λ n_m) ≤ 0``, where ``φ_c``
is the cavity's signed distance field (negative inside the cavity, as in the
paper; note that :attr:`Anatomy.sdf` has the opposite sign, positive in air).
The exposed normals are oriented toward the cavity and averaged.

We march ``λ`` over ``(0, λ_max]`` in half-voxel steps with ``λ_max`` a few
millimetres: a wall sees the cavity directly, or through a thin sheet (a
turbinate's lateral face through the turbinate, the septum seen from the
other side), but not across the head. A normal is oriented along whichever
sense reaches the cavity first.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

LAMBDA_MAX_MM = 3.0
"""How far along ± the normal a surface sample may look for the cavity."""

MAX_SAMPLES = 4000
"""Surface samples per structure (faces are strided down to this many)."""


@dataclass(frozen=True)
class RegionSDF:
    """Signed distance field of one region on a cropped grid (paper sign: ≤ 0 inside).

    Attributes
    ----------
    sdf : ndarray of float32, shape (I', J', K')
        mm, negative inside the region, zero on the voxel faces.
    world_T_crop : ndarray, shape (4, 4)
        Crop voxel index to world mm.
    """

    sdf: np.ndarray
    world_T_crop: np.ndarray

    def at(self, p_mm: np.ndarray) -> np.ndarray:
        """Trilinear φ at world points (N, 3) → (N,); +inf-like (1e3 mm) outside the crop."""
        p = np.atleast_2d(np.asarray(p_mm, dtype=float))
        A = self.world_T_crop
        ijk = (p - A[:3, 3]) @ np.linalg.inv(A[:3, :3]).T
        return ndimage.map_coordinates(self.sdf, ijk.T, order=1, mode="constant", cval=1e3)


def region_sdf(labels: np.ndarray, affine: np.ndarray, ids: list[int], margin_mm: float,
               boxes: list | None = None) -> RegionSDF | None:
    """SDF of the voxels whose label is in ``ids``, cropped to them plus a margin.

    Parameters
    ----------
    labels : ndarray of int, shape (I, J, K)
    affine : ndarray, shape (4, 4)
    ids : list of int
        Label ids forming the region.
    margin_mm : float
        Extra room around the region's bounding box (at least the march length).
    boxes : list of slice tuples, optional
        ``scipy.ndimage.find_objects(labels)``, when already computed.

    Returns
    -------
    RegionSDF or None
        None when the region is empty.
    """
    import edt

    if boxes is None:
        boxes = ndimage.find_objects(labels)
    sl = [boxes[i - 1] for i in ids if 0 < i <= len(boxes) and boxes[i - 1] is not None]
    if not sl:
        return None
    spacing = np.linalg.norm(np.asarray(affine)[:3, :3], axis=0)
    pad = np.ceil(margin_mm / spacing).astype(int) + 2
    lo = np.maximum(np.min([[s.start for s in b] for b in sl], axis=0) - pad, 0)
    hi = np.minimum(np.max([[s.stop for s in b] for b in sl], axis=0) + pad, labels.shape)
    crop = labels[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
    inside = np.isin(crop, ids)
    aniso = tuple(float(s) for s in spacing)
    d_in = edt.edt(inside, anisotropy=aniso, black_border=False, parallel=1)
    d_out = edt.edt(~inside, anisotropy=aniso, black_border=False, parallel=1)
    half = 0.5 * float(spacing.min())
    phi = np.where(inside, -(d_in - half), d_out - half).astype(np.float32)
    T = np.array(affine, dtype=float)
    T[:3, 3] = T[:3, :3] @ lo + T[:3, 3]
    return RegionSDF(phi, T)


@dataclass(frozen=True)
class SurfaceSamples:
    """Surface points with unit normals and area weights.

    Attributes
    ----------
    points_mm : ndarray, shape (M, 3)
    normals : ndarray, shape (M, 3)
    weights : ndarray, shape (M,)
        Face areas (mm²).
    """

    points_mm: np.ndarray
    normals: np.ndarray
    weights: np.ndarray

    @staticmethod
    def from_mesh(mesh, max_samples: int = MAX_SAMPLES) -> "SurfaceSamples":
        """Face centres and normals of a mesh, strided to at most ``max_samples`` (area-rescaled)."""
        stride = max(1, int(np.ceil(len(mesh.faces) / max_samples)))
        c = np.asarray(mesh.triangles_center)[::stride]
        n = np.asarray(mesh.face_normals)[::stride]
        w = np.asarray(mesh.area_faces)[::stride]
        return SurfaceSamples(c, n, w)


def exposed_orientation(samples: SurfaceSamples, phi: RegionSDF, step_mm: float,
                        lambda_max_mm: float = LAMBDA_MAX_MM) -> np.ndarray:
    """Per sample: +1 / −1 when ``x ± λn`` reaches the region first, 0 when not exposed.

    Parameters
    ----------
    samples : SurfaceSamples
    phi : RegionSDF
    step_mm : float
        March step (half a voxel).
    lambda_max_mm : float

    Returns
    -------
    ndarray of float, shape (M,)
    """
    lam = np.arange(step_mm, lambda_max_mm + 1e-9, step_mm)
    x, n = samples.points_mm, samples.normals
    M, K = len(x), len(lam)
    first = {}
    for sign in (+1.0, -1.0):
        p = x[:, None, :] + sign * lam[None, :, None] * n[:, None, :]
        hit = (phi.at(p.reshape(-1, 3)) <= 0.0).reshape(M, K)
        k = np.where(hit.any(axis=1), hit.argmax(axis=1), K)  # first λ index reaching the region
        first[sign] = k
    out = np.zeros(M)
    plus, minus = first[+1.0], first[-1.0]
    out[(plus < K) & (plus <= minus)] = 1.0
    out[(minus < K) & (minus < plus)] = -1.0
    return out


def facing_vector(samples: SurfaceSamples, phi: RegionSDF, step_mm: float,
                  lambda_max_mm: float = LAMBDA_MAX_MM) -> tuple[np.ndarray, float]:
    """Area-weighted mean of the exposed normals, oriented toward the region.

    Returns
    -------
    g : ndarray, shape (3,)
        Mean oriented normal (not normalized; zero when nothing is exposed).
    exposed_area_mm2 : float
    """
    o = exposed_orientation(samples, phi, step_mm, lambda_max_mm)
    w = samples.weights * np.abs(o)
    if w.sum() <= 0:
        return np.zeros(3), 0.0
    g = ((o * samples.weights)[:, None] * samples.normals).sum(axis=0) / w.sum()
    return g, float(w.sum())
