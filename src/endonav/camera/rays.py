"""Ray casting against the anatomy meshes: one interface, swappable backends.

``RayCaster`` concatenates the structure meshes into one scene and answers
first-hit queries. The default backend is Embree (``embreex``) through
trimesh, about 5 M rays/s on one core; trimesh's pure-numpy backend is the
fallback where embreex is not installed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh


@dataclass(frozen=True)
class RayHits:
    """First hits of a batch of rays.

    Attributes
    ----------
    hit : ndarray of bool, shape (N,)
    distance_mm : ndarray, shape (N,)
        Distance along the (unit) ray to the hit; ``inf`` where nothing was hit.
    point_mm : ndarray, shape (N, 3)
        Hit point (NaN where nothing was hit).
    normal : ndarray, shape (N, 3)
        Unit face normal at the hit, as stored in the mesh (facing the airway).
    structure : ndarray of int, shape (N,)
        Index into ``RayCaster.keys`` of the structure hit, −1 for none.
    face : ndarray of int, shape (N,)
        Index of the triangle hit in the combined mesh, −1 for none.
    """

    hit: np.ndarray
    distance_mm: np.ndarray
    point_mm: np.ndarray
    normal: np.ndarray
    structure: np.ndarray
    face: np.ndarray


class RayCaster:
    """First-hit ray queries over a set of meshes.

    Parameters
    ----------
    meshes : dict of key -> trimesh.Trimesh
        Surfaces to intersect (world mm).
    backend : {"auto", "embree", "numpy"}
    """

    def __init__(self, meshes: dict[str, trimesh.Trimesh], backend: str = "auto"):
        self.keys: list[str] = list(meshes)
        parts = [meshes[k] for k in self.keys]
        self.mesh = trimesh.util.concatenate(parts) if len(parts) > 1 else parts[0].copy()
        counts = np.array([len(m.faces) for m in parts])
        self.face_structure = np.repeat(np.arange(len(parts)), counts)
        self.face_normals = np.asarray(self.mesh.face_normals)
        self.backend = backend
        if backend in ("auto", "embree"):
            try:
                from trimesh.ray.ray_pyembree import RayMeshIntersector

                self._intersector = RayMeshIntersector(self.mesh, scale_to_box=False)
                self.backend = "embree"
            except Exception:  # embreex missing
                if backend == "embree":
                    raise
                self.backend = "numpy"
        if self.backend == "numpy":
            from trimesh.ray.ray_triangle import RayMeshIntersector

            self._intersector = RayMeshIntersector(self.mesh)

    @staticmethod
    def from_anatomy(anatomy, keys: list[str] | None = None, backend: str = "auto") -> "RayCaster":
        """Ray caster over an anatomy's meshes (all, or only ``keys``)."""
        meshes = {k: m for k, m in anatomy.meshes.items() if keys is None or k in keys}
        return RayCaster(meshes, backend=backend)

    def cast(self, origins_mm: np.ndarray, directions: np.ndarray) -> RayHits:
        """First hit of each ray.

        Parameters
        ----------
        origins_mm : ndarray, shape (N, 3)
        directions : ndarray, shape (N, 3)
            Need not be unit; distances are reported along the unit direction.
        """
        o = np.ascontiguousarray(np.atleast_2d(origins_mm), dtype=np.float64)
        d = np.atleast_2d(np.asarray(directions, dtype=np.float64))
        d = np.ascontiguousarray(d / np.linalg.norm(d, axis=1, keepdims=True))
        if len(o) == 1 and len(d) > 1:
            o = np.ascontiguousarray(np.repeat(o, len(d), axis=0))
        n = len(d)
        face = np.full(n, -1, dtype=np.int64)
        point = np.full((n, 3), np.nan)
        if n:
            tri, ray, loc = self._intersector.intersects_id(o, d, multiple_hits=False, return_locations=True)
            face[ray] = tri
            point[ray] = loc
        hit = face >= 0
        dist = np.full(n, np.inf)
        dist[hit] = np.einsum("ij,ij->i", point[hit] - o[hit], d[hit])
        normal = np.full((n, 3), np.nan)
        normal[hit] = self.face_normals[face[hit]]
        structure = np.full(n, -1, dtype=np.int64)
        structure[hit] = self.face_structure[face[hit]]
        return RayHits(hit, dist, point, normal, structure, face)
