"""The airway wall: the one surface the endoscope actually sees.

Per-structure meshes are closed, so air structures that touch (cavity and
meatus, cavity and choana) share internal faces that are not anatomy. The
camera, coverage and visibility must see only the air–tissue interface. The
wall is that interface as one mesh, each face labelled with the structure it
belongs to: the named tissue behind it (turbinate, septum, Eustachian tube)
where there is one, otherwise the air structure in front of it (nasal cavity
walls, meatus walls, nasopharynx walls).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from endonav.anatomy.meshing import mask_surface


@dataclass(frozen=True)
class AirwayWall:
    """Air–tissue interface with a structure label per face.

    Attributes
    ----------
    mesh : trimesh.Trimesh
        World mm; face normals point into the air.
    face_structure : ndarray of int, shape (F,)
        Index into ``keys`` per face (−1: unnamed, e.g. background tissue seen
        from air that has no structure, which does not happen in a labelled head).
    keys : tuple of str
        Structure keys, e.g. ``("nasal_cavity_left", ..., "septum")``.
    """

    mesh: trimesh.Trimesh
    face_structure: np.ndarray
    keys: tuple[str, ...]

    def faces_of(self, key: str) -> np.ndarray:
        """Indices of the faces belonging to a structure key, shape (F_k,)."""
        if key not in self.keys:
            return np.zeros(0, dtype=int)
        return np.flatnonzero(self.face_structure == self.keys.index(key))

    def submesh(self, key: str) -> trimesh.Trimesh:
        """The part of the wall belonging to one structure (open surface)."""
        faces = self.faces_of(key)
        return self.mesh.submesh([faces], append=True, repair=False) if len(faces) else trimesh.Trimesh()

    def area_mm2(self, key: str) -> float:
        return float(self.mesh.area_faces[self.faces_of(key)].sum())


def airway_wall(anatomy, smooth_sigma_vox: float = 0.6, probe_mm: float | None = None) -> AirwayWall:
    """Build the labelled airway wall of an anatomy.

    Parameters
    ----------
    anatomy : Anatomy
    smooth_sigma_vox : float
        Smoothing before marching cubes (voxels), as for structure meshes.
    probe_mm : float, optional
        How far behind / in front of each face to read the label (default 1.5 voxels).
    """
    air = anatomy.air_mask(None)
    mesh = mask_surface(air, anatomy.affine, faces_air=True, smooth_sigma_vox=smooth_sigma_vox)
    h = float(probe_mm or 1.5 * anatomy.spacing_mm.min())
    c = mesh.triangles_center
    n = mesh.face_normals  # into the air
    entries = {e.id: e for e in anatomy.label_table}
    keys = tuple(e.key for e in anatomy.label_table)
    index = {e.id: keys.index(e.key) for e in anatomy.label_table}
    behind = anatomy.label_at(c - h * n)
    front = anatomy.label_at(c + h * n)
    # Read a little deeper where the first probe missed (thin structures, staircase corners).
    behind2 = anatomy.label_at(c - 2 * h * n)
    front2 = anatomy.label_at(c + 2 * h * n)
    out = np.full(len(c), -1, dtype=np.int64)
    for lab_b, lab_f in ((behind2, front2), (behind, front)):  # the nearer probe wins
        for lid, e in entries.items():
            if e.kind == "tissue":
                out[lab_b == lid] = index[lid]
        unset = out < 0
        for lid, e in entries.items():
            if e.kind == "air":
                out[unset & (lab_f == lid)] = index[lid]
    return AirwayWall(mesh, out, keys)
