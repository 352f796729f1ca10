"""Surface samples per structure, evenly spread by area, on the airway wall.

Coverage is measured on these samples: a structure is covered in proportion
to how many of its samples a camera observed. Sampling the wall (the
air–tissue interface, :mod:`endonav.anatomy.wall`) rather than the closed
per-structure meshes keeps internal air–air faces out of the denominator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh


@dataclass(frozen=True)
class SurfaceSamples:
    """Points on the anatomy surface, grouped by structure.

    Attributes
    ----------
    points_mm : ndarray, shape (N, 3)
    normals : ndarray, shape (N, 3)
        Unit normals facing the airway.
    structure : ndarray of int, shape (N,)
        Index into ``keys``.
    keys : tuple of str
        Structure keys, e.g. ``"middle_turbinate_left"``.
    spacing_mm : float
        Nominal spacing between neighbouring samples.
    """

    points_mm: np.ndarray
    normals: np.ndarray
    structure: np.ndarray
    keys: tuple[str, ...]
    spacing_mm: float

    def of(self, key: str) -> np.ndarray:
        """Indices of the samples of one structure, shape (N_k,)."""
        if key not in self.keys:
            return np.zeros(0, dtype=int)
        return np.flatnonzero(self.structure == self.keys.index(key))

    def __len__(self) -> int:
        return len(self.points_mm)

    def subset(self, keep: np.ndarray) -> "SurfaceSamples":
        """The samples where ``keep`` (bool (N,)) holds, with the same keys."""
        keep = np.asarray(keep, dtype=bool)
        return SurfaceSamples(self.points_mm[keep], self.normals[keep], self.structure[keep], self.keys,
                              self.spacing_mm)


def sample_mesh_even(mesh: trimesh.Trimesh, spacing_mm: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Roughly evenly spaced points on a mesh: about one per ``spacing_mm²`` of area.

    Returns
    -------
    points : ndarray, shape (N, 3)
    faces : ndarray of int, shape (N,)
        Face of each point.
    """
    import logging

    count = max(int(np.ceil(mesh.area / spacing_mm**2)), 1)
    log = logging.getLogger("trimesh")
    level = log.level
    log.setLevel(logging.ERROR)  # rejection sampling warns when it returns fewer points: expected here
    try:
        # Oversample, then reject close pairs (trimesh's Poisson-disk style thinning).
        pts, faces = trimesh.sample.sample_surface_even(mesh, count * 2, radius=0.7 * spacing_mm, seed=seed)
    finally:
        log.setLevel(level)
    return np.asarray(pts), np.asarray(faces)


def wall_samples(wall, keys: list[str] | tuple[str, ...] | None = None, spacing_mm: float = 1.0,
                 seed: int = 0) -> SurfaceSamples:
    """Even samples of the labelled airway wall, per structure.

    Parameters
    ----------
    wall : AirwayWall
        From ``anatomy.wall``.
    keys : sequence of str, optional
        Structures to sample (default all on the wall).
    spacing_mm : float
        Target spacing (1 mm gives ~1 sample per mm²).
    seed : int
        Sampling seed: the same seed gives the same samples.
    """
    keys = tuple(k for k in (keys if keys is not None else wall.keys) if len(wall.faces_of(k)))
    pts, nrm, idx = [], [], []
    for i, key in enumerate(keys):
        faces = wall.faces_of(key)
        sub = wall.mesh.submesh([faces], append=True, repair=False)
        p, f = sample_mesh_even(sub, spacing_mm, seed=seed + i)
        pts.append(p)
        nrm.append(np.asarray(sub.face_normals)[f])
        idx.append(np.full(len(p), i))
    if not pts:
        return SurfaceSamples(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, int), keys, spacing_mm)
    return SurfaceSamples(np.concatenate(pts), np.concatenate(nrm), np.concatenate(idx), keys, spacing_mm)
