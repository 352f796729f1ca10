"""Which parts of a structure's surface the cavity sees, and where they face.

Paper criterion (Scene Graph Descriptor): surface sample ``m`` with point
``x_m`` and unit normal ``n_m`` is *exposed* to the cavity when, for some
``λ > 0``, ``φ_c(x_m + λ n_m) ≤ 0`` or ``φ_c(x_m − λ n_m) ≤ 0``, where ``φ_c``
is the cavity's signed distance field (negative inside the cavity, as in the
paper; :attr:`Anatomy.sdf` has the opposite sign). The exposed normals are
oriented toward the cavity and averaged.

What we evaluate, and why
-------------------------
* The cavity is the side's nasal fossa air (the region the frame is fitted
  to, :data:`endonav.scene.frames.CAVITY_STRUCTURES`) without the structure
  itself (a meatus must not see itself).
* We require the ray to reach the cavity's **open lumen**, ``φ_c ≤ −d`` with
  ``d`` = :data:`LUMEN_DEPTH_MM` (1 mm), not merely air: a turbinate's face
  that only touches a crevice thinner than 2 mm (the slit between the
  inferior turbinate and the lateral wall above it) is not what a surgeon
  means by "what it faces". With ``d = 0`` (the paper's literal test) the
  inferior turbinate of the phantom "faces the roof", because its broad upper
  surface touches a thin sheet of cavity air; with the lumen it faces the
  septum, as its free convex surface does.
* ``φ_c ≤ −d`` is read as: the voxel at the point has a label of the region
  and the region's inside distance (``edt`` of the fossa mask, on a crop) is
  at least ``d``. Excluding the structure's own label is then a table
  lookup, so no SDF is rebuilt per structure.
* ``λ`` runs over ``(0, d + λ_max]`` in half-voxel steps with ``λ_max`` =
  :data:`LAMBDA_MAX_MM`: a wall sees the lumen directly or through a thin
  sheet (the septum seen from the other side), not across the head. A normal
  is oriented along whichever sense reaches the lumen first.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

LAMBDA_MAX_MM = 3.0
"""How far beyond the lumen depth a surface sample may look along ± its normal."""

LUMEN_DEPTH_MM = 1.0
"""Depth inside the cavity that counts as its open lumen (``φ_c ≤ −d``)."""

MAX_SAMPLES = 2500
"""Surface samples per structure (faces are strided down to this many)."""


@dataclass(frozen=True)
class DepthField:
    """Inside distance of a region on a cropped grid: mm from the region's boundary, 0 outside.

    Attributes
    ----------
    depth : ndarray of float32, shape (I', J', K')
    world_T_crop : ndarray, shape (4, 4)
        Crop voxel index to world mm.
    """

    depth: np.ndarray
    world_T_crop: np.ndarray

    def at(self, p_mm: np.ndarray) -> np.ndarray:
        """Trilinear depth at world points (N, 3) → (N,); 0 outside the crop."""
        p = np.atleast_2d(np.asarray(p_mm, dtype=float))
        A = self.world_T_crop
        ijk = (p - A[:3, 3]) @ np.linalg.inv(A[:3, :3]).T
        return ndimage.map_coordinates(self.depth, ijk.T, order=1, mode="constant", cval=0.0)


def depth_field(labels: np.ndarray, affine: np.ndarray, ids: list[int], boxes: list | None = None,
                margin_vox: int = 2) -> DepthField | None:
    """Inside distance (``edt``) of the voxels whose label is in ``ids``, cropped to them.

    Parameters
    ----------
    labels : ndarray of int, shape (I, J, K)
    affine : ndarray, shape (4, 4)
    ids : list of int
    boxes : list of slice tuples, optional
        ``scipy.ndimage.find_objects(labels)``, when already computed.
    margin_vox : int
        Extra voxels around the region's bounding box.

    Returns
    -------
    DepthField or None
        None when the region is empty. The zero level sits on the voxel faces
        (half a voxel is removed), so ``depth ≥ d`` is ``φ_c ≤ −d``.
    """
    import edt

    if boxes is None:
        boxes = ndimage.find_objects(labels)
    sl = [boxes[i - 1] for i in ids if 0 < i <= len(boxes) and boxes[i - 1] is not None]
    if not sl:
        return None
    spacing = np.linalg.norm(np.asarray(affine)[:3, :3], axis=0)
    lo = np.maximum(np.min([[s.start for s in b] for b in sl], axis=0) - margin_vox, 0)
    hi = np.minimum(np.max([[s.stop for s in b] for b in sl], axis=0) + margin_vox, labels.shape)
    inside = np.isin(labels[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]], ids)
    d_in = edt.edt(inside, anisotropy=tuple(float(s) for s in spacing), black_border=False, parallel=1)
    depth = np.clip(d_in - 0.5 * float(spacing.min()), 0.0, None).astype(np.float32)
    T = np.array(affine, dtype=float)
    T[:3, 3] = T[:3, :3] @ lo + T[:3, 3]
    return DepthField(depth, T)


@dataclass(frozen=True)
class CavityRegion:
    """The region a surface must see: some labels, optionally only deeper than ``min_depth_mm``.

    Attributes
    ----------
    anatomy : Anatomy
        For the label lookup (nearest voxel).
    lut : ndarray of bool, shape (max_id + 1,)
        Which label ids belong to the region.
    depth : DepthField or None
        Inside distance of the region (None: no depth requirement).
    min_depth_mm : float
    """

    anatomy: object
    lut: np.ndarray
    depth: DepthField | None = None
    min_depth_mm: float = 0.0

    @staticmethod
    def of(anatomy, ids, depth: DepthField | None = None, min_depth_mm: float = 0.0) -> "CavityRegion":
        top = max([e.id for e in anatomy.label_table] + [0])
        lut = np.zeros(top + 1, dtype=bool)
        lut[[i for i in ids if 0 < i <= top]] = True
        return CavityRegion(anatomy, lut, depth, min_depth_mm)

    @property
    def empty(self) -> bool:
        return not self.lut.any()

    def contains(self, p_mm: np.ndarray) -> np.ndarray:
        """Whether world points (N, 3) are in the region: ``φ_c ≤ −min_depth``, shape (N,) bool."""
        lab = self.anatomy.label_at(p_mm).astype(np.int64)
        ok = (lab < len(self.lut)) & self.lut[np.clip(lab, 0, len(self.lut) - 1)]
        if self.depth is not None and self.min_depth_mm > 0:
            idx = np.flatnonzero(ok)
            ok[idx] = self.depth.at(np.atleast_2d(p_mm)[idx]) >= self.min_depth_mm
        return ok


@dataclass(frozen=True)
class SurfaceSamples:
    """Surface points with unit normals and area weights.

    Attributes
    ----------
    points_mm : ndarray, shape (M, 3)
    normals : ndarray, shape (M, 3)
    weights : ndarray, shape (M,)
        Face areas (mm²), scaled by the stride so they sum to about the surface area.
    """

    points_mm: np.ndarray
    normals: np.ndarray
    weights: np.ndarray

    @staticmethod
    def from_mesh(mesh, max_samples: int = MAX_SAMPLES) -> "SurfaceSamples":
        """Face centres and normals of a mesh, every ``k``-th face (at most ``max_samples``)."""
        faces = np.asarray(mesh.faces)
        stride = max(1, int(np.ceil(len(faces) / max_samples)))
        tri = np.asarray(mesh.vertices)[faces[::stride]]  # (M, 3, 3)
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # trimesh's winding → normal
        twice_area = np.linalg.norm(cross, axis=1)
        keep = twice_area > 1e-12
        normals = cross[keep] / twice_area[keep, None]
        return SurfaceSamples(tri[keep].mean(axis=1), normals, 0.5 * twice_area[keep] * stride)

    @property
    def area_mm2(self) -> float:
        return float(self.weights.sum())


def exposed_orientation(samples: SurfaceSamples, region: CavityRegion, step_mm: float,
                        lambda_max_mm: float) -> np.ndarray:
    """Per sample: +1 / −1 when ``x ± λn`` reaches the region first, 0 when not exposed.

    Parameters
    ----------
    samples : SurfaceSamples
    region : CavityRegion
    step_mm : float
        March step.
    lambda_max_mm : float
        Longest march.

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
        hit = region.contains(p.reshape(-1, 3)).reshape(M, K)
        first[sign] = np.where(hit.any(axis=1), hit.argmax(axis=1), K)  # first λ index reaching the region
    out = np.zeros(M)
    plus, minus = first[+1.0], first[-1.0]
    out[(plus < K) & (plus <= minus)] = 1.0
    out[(minus < K) & (minus < plus)] = -1.0
    return out


def facing_vector(samples: SurfaceSamples, region: CavityRegion, step_mm: float,
                  lambda_max_mm: float) -> tuple[np.ndarray, float]:
    """Area-weighted mean of the exposed normals, oriented toward the region.

    Returns
    -------
    g : ndarray, shape (3,)
        Mean oriented normal (not normalized; zero when nothing is exposed).
    exposed_area_mm2 : float
    """
    o = exposed_orientation(samples, region, step_mm, lambda_max_mm)
    w = samples.weights * np.abs(o)
    if w.sum() <= 0:
        return np.zeros(3), 0.0
    g = ((o * samples.weights)[:, None] * samples.normals).sum(axis=0) / w.sum()
    return g, float(w.sum())
