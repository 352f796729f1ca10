"""Ray casting against the anatomy surface: one interface, swappable backends.

``RayCaster`` holds one triangle mesh with a structure label per face and
answers first-hit queries. The default backend calls Embree (``embreex``)
directly, about 5 M coherent rays/s on one core; trimesh's pure-numpy
backend is the fallback where embreex is not installed.

Embree works in float32; it only decides *which* triangle a ray hits. The
distance is then recomputed in float64 as the exact ray–plane distance to
that triangle, so depths are exact for the mesh (not rounded to float32 at
~100 mm from the origin).

What to cast against: the anatomy's renderable surface is the airway wall
(``anatomy.wall``, the air–tissue interface, normals into the air), not the
closed per-structure meshes, which share internal air–air faces that a
camera in the airway must not see. :meth:`RayCaster.from_anatomy` uses the
wall by default; :func:`caster_for` builds (and caches) the right caster for
an anatomy, a wall, a mesh or a dict of meshes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from endonav.anatomy.contact import tissue_base
from endonav.errors import EndoNavError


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
        Unit face normal at the hit, as stored in the mesh (facing the airway);
        NaN where nothing was hit.
    structure : ndarray of int, shape (N,)
        Index into ``RayCaster.keys`` of the structure hit, −1 for none.
    face : ndarray of int, shape (N,)
        Index of the triangle hit in ``RayCaster.mesh``, −1 for none.
    front : ndarray of bool, shape (N,) or None
        The ray met the face from its front (airway) side.
    """

    hit: np.ndarray
    distance_mm: np.ndarray
    point_mm: np.ndarray
    normal: np.ndarray
    structure: np.ndarray
    face: np.ndarray
    front: np.ndarray | None = None


@dataclass(frozen=True)
class FirstHits:
    """Raw first hits of rays that hit (the renderer's fast path).

    Attributes
    ----------
    ray : ndarray of int, shape (H,)
        Index of each hitting ray in the input batch.
    face : ndarray of int, shape (H,)
    distance_mm : ndarray, shape (H,)
        Exact (float64) distance to the face plane along the unit ray.
    bary_uv : ndarray of float32, shape (H, 2) or None
        Embree barycentric (u, v): point = (1−u−v)·v0 + u·v1 + v·v2.
    """

    ray: np.ndarray
    face: np.ndarray
    distance_mm: np.ndarray
    bary_uv: np.ndarray | None


class RayCaster:
    """First-hit ray queries over a labelled triangle surface.

    Parameters
    ----------
    meshes : dict of key -> trimesh.Trimesh
        Surfaces to intersect (world mm); each face is labelled with its key.
    backend : {"auto", "embree", "numpy"}

    Attributes
    ----------
    mesh : trimesh.Trimesh
        The combined surface.
    keys : list of str
        Structure keys; ``structure`` values index this list.
    face_structure : ndarray of int, shape (F,)
        Structure index per face (−1: unlabelled).
    face_normals : ndarray, shape (F, 3)
    """

    def __init__(self, meshes: dict[str, trimesh.Trimesh], backend: str = "auto"):
        if not meshes:
            raise EndoNavError("a ray caster needs at least one mesh")
        keys = list(meshes)
        parts = [meshes[k] for k in keys]
        mesh = trimesh.util.concatenate(parts) if len(parts) > 1 else parts[0].copy()
        counts = np.array([len(m.faces) for m in parts])
        self._setup(mesh, np.repeat(np.arange(len(parts)), counts), keys, backend)

    @classmethod
    def from_labelled_mesh(cls, mesh: trimesh.Trimesh, face_structure: np.ndarray, keys,
                           backend: str = "auto") -> "RayCaster":
        """Ray caster over one mesh with a structure index per face (into ``keys``)."""
        self = cls.__new__(cls)
        self._setup(mesh, np.asarray(face_structure, dtype=np.int64), list(keys), backend)
        return self

    @classmethod
    def from_wall(cls, wall, keys=None, backend: str = "auto") -> "RayCaster":
        """Ray caster over an :class:`~endonav.anatomy.wall.AirwayWall` (optionally only some structures' faces)."""
        fs = np.asarray(wall.face_structure)
        if keys is None:
            return cls.from_labelled_mesh(wall.mesh, fs, wall.keys, backend)
        unknown = [k for k in keys if k not in wall.keys]
        if unknown:
            raise EndoNavError(f"{', '.join(unknown)} not in this wall; it has: {', '.join(wall.keys)}")
        keep = np.isin(fs, [wall.keys.index(k) for k in keys])
        sub = wall.mesh.submesh([np.flatnonzero(keep)], append=True, repair=False)
        return cls.from_labelled_mesh(sub, fs[keep], wall.keys, backend)

    @staticmethod
    def from_anatomy(anatomy, keys: list[str] | None = None, backend: str = "auto",
                     surface: str = "wall") -> "RayCaster":
        """Ray caster over an anatomy.

        Parameters
        ----------
        keys : list of str, optional
            Only these structures (their wall faces, or their meshes).
        surface : {"wall", "meshes"}
            ``"wall"`` (default): the airway wall, what a camera in the airway
            sees. ``"meshes"``: the closed per-structure meshes.
        """
        if surface == "wall":
            return RayCaster.from_wall(anatomy.wall, keys, backend)
        if surface != "meshes":
            raise EndoNavError(f"surface must be 'wall' or 'meshes', got {surface!r}")
        meshes = {k: m for k, m in anatomy.meshes.items() if keys is None or k in keys}
        return RayCaster(meshes, backend=backend)

    def _setup(self, mesh: trimesh.Trimesh, face_structure: np.ndarray, keys: list[str], backend: str) -> None:
        if len(mesh.faces) == 0:
            raise EndoNavError("cannot cast rays against an empty mesh")
        self.mesh = mesh
        self.keys = keys
        self.face_structure = face_structure
        self.face_normals = np.ascontiguousarray(mesh.face_normals, dtype=np.float64)
        # Plane offsets n·v0: the hit distance from origin o along unit d is (off − n·o) / (n·d).
        self._plane_offset = np.einsum("ij,ij->i", self.face_normals, mesh.triangles[:, 0, :])
        self._faces = np.ascontiguousarray(mesh.faces, dtype=np.int64)
        self.backend = backend
        if backend not in ("auto", "embree", "numpy"):
            raise EndoNavError(f"ray backend must be auto, embree or numpy, got {backend!r}")
        self._scene = None
        if backend in ("auto", "embree"):
            try:
                from embreex import mesh_construction, rtcore_scene

                self._scene = rtcore_scene.EmbreeScene()
                mesh_construction.TriangleMesh(self._scene, np.ascontiguousarray(mesh.vertices, dtype=np.float32),
                                               np.ascontiguousarray(mesh.faces, dtype=np.int32))
                # Embree builds its acceleration structure when the scene is first queried: one ray now, so
                # that the build is part of making the caster (once per head), not of whichever query comes first.
                self._scene.run(np.zeros((1, 3), dtype=np.float32), np.array([[0.0, 0.0, 1.0]], dtype=np.float32))
                self.backend = "embree"
            except ImportError:
                if backend == "embree":
                    raise
                self.backend = "numpy"
        if self.backend == "numpy":
            from trimesh.ray.ray_triangle import RayMeshIntersector

            self._intersector = RayMeshIntersector(mesh)

    @property
    def n_faces(self) -> int:
        return len(self._faces)

    # ------------------------------------------------------------------ core
    def first_hits(self, origins_mm: np.ndarray, directions: np.ndarray, barycentric: bool = False) -> FirstHits:
        """First hits of unit rays, only for the rays that hit (no per-ray NaN arrays).

        Parameters
        ----------
        origins_mm : ndarray, shape (3,) or (N, 3)
            One origin for all rays, or one per ray.
        directions : ndarray, shape (N, 3)
            UNIT directions (not re-normalized here).
        barycentric : bool
            Also return Embree's barycentric coordinates (for smooth normals).
        """
        d = np.asarray(directions, dtype=np.float64)
        o = np.asarray(origins_mm, dtype=np.float64)
        n = len(d)
        single = o.ndim == 1
        if n == 0:
            return FirstHits(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 2), np.float32))
        uv = None
        if self._scene is not None:
            d32 = np.ascontiguousarray(d, dtype=np.float32)
            if single:
                o32 = np.empty((n, 3), dtype=np.float32)
                o32[:] = o
            else:
                o32 = np.ascontiguousarray(o, dtype=np.float32)
            if barycentric:
                res = self._scene.run(o32, d32, output=1)
                prim = res["primID"]
            else:
                prim = self._scene.run(o32, d32)
            ray = np.flatnonzero(prim >= 0)
            face = prim[ray].astype(np.int64)
            if barycentric:
                uv = np.stack([res["u"][ray], res["v"][ray]], axis=1)
        else:
            oo = np.broadcast_to(o, (n, 3)) if single else o
            tri = self._intersector.intersects_first(np.ascontiguousarray(oo), d)
            ray = np.flatnonzero(tri >= 0)
            face = tri[ray].astype(np.int64)
        nf = np.take(self.face_normals, face, axis=0)
        d_hit = d if len(ray) == n else np.take(d, ray, axis=0)
        denom = np.einsum("ij,ij->i", nf, d_hit)
        if single:
            num = np.take(self._plane_offset, face) - nf @ o
        else:
            num = np.take(self._plane_offset, face) - np.einsum("ij,ij->i", nf, np.take(o, ray, axis=0))
        with np.errstate(divide="ignore", invalid="ignore"):
            t = num / denom
        # Grazing hits (denominator ~0) keep a finite, non-negative distance.
        np.maximum(t, 0.0, out=t)
        bad = ~np.isfinite(t)
        if bad.any():
            t[bad] = 0.0
        if barycentric and uv is None:
            p = (o if single else o[ray]) + t[:, None] * d[ray]
            bc = trimesh.triangles.points_to_barycentric(self.mesh.triangles[face], p)
            uv = bc[:, 1:].astype(np.float32)
        return FirstHits(ray, face, t, uv)

    def unoccluded(self, origins_mm: np.ndarray, targets_mm: np.ndarray, tolerance_mm: float = 0.0) -> np.ndarray:
        """Whether the straight segment from each origin to its target is free of the surface.

        The segment ends ``tolerance_mm`` before the target, so a target on the
        surface itself counts as reached. Embree answers this as an any-hit
        (occlusion) query, about twice as fast as first hits.

        Parameters
        ----------
        origins_mm, targets_mm : ndarray, shape (N, 3)

        Returns
        -------
        ndarray of bool, shape (N,)
        """
        o = np.atleast_2d(np.asarray(origins_mm, dtype=np.float64))
        v = np.atleast_2d(np.asarray(targets_mm, dtype=np.float64)) - o
        dist = np.linalg.norm(v, axis=1)
        if not len(o):
            return np.zeros(0, dtype=bool)
        if np.any(dist < 1e-12):
            raise EndoNavError("a visibility segment needs distinct origin and target points")
        d = v / dist[:, None]
        reach = dist - tolerance_mm
        if self._scene is not None:
            occluded = self._scene.run(np.ascontiguousarray(o, dtype=np.float32), np.ascontiguousarray(d, dtype=np.float32),
                                       dists=np.ascontiguousarray(np.maximum(reach, 0.0), dtype=np.float32),
                                       query="OCCLUDED")
            return (np.asarray(occluded) < 0) | (reach <= 0)
        fh = self.first_hits(o, d)
        free = np.ones(len(o), dtype=bool)
        free[fh.ray] = fh.distance_mm >= reach[fh.ray]
        return free

    def camera_hits(self, world_T_camera: np.ndarray, rays_cam: np.ndarray,
                    barycentric: bool = False) -> tuple[np.ndarray, np.ndarray, FirstHits]:
        """First hits of a camera's unit pixel rays, cast from its centre.

        Parameters
        ----------
        world_T_camera : ndarray, shape (4, 4)
        rays_cam : ndarray, shape (M, 3)
            UNIT directions in the camera frame.
        barycentric : bool
            As in :meth:`first_hits`.

        Returns
        -------
        origin_mm : ndarray, shape (3,)
            The camera centre.
        directions : ndarray, shape (M, 3)
            The rays in the world.
        hits : FirstHits
        """
        T = np.asarray(world_T_camera)
        origin = T[:3, 3]
        d = rays_cam @ T[:3, :3].T
        return origin, d, self.first_hits(origin, d, barycentric=barycentric)

    def cast(self, origins_mm: np.ndarray, directions: np.ndarray) -> RayHits:
        """First hit of each ray.

        Parameters
        ----------
        origins_mm : ndarray, shape (N, 3) or (3,)
            Per-ray origins, or one origin for all rays.
        directions : ndarray, shape (N, 3)
            Need not be unit; distances are reported along the unit direction.
        """
        d = np.atleast_2d(np.asarray(directions, dtype=np.float64))
        norm = np.linalg.norm(d, axis=1, keepdims=True)
        if np.any(~np.isfinite(norm)) or np.any(norm < 1e-12):
            raise EndoNavError("ray directions must be finite non-zero vectors")
        d = d / norm
        o = np.asarray(origins_mm, dtype=np.float64)
        if o.ndim == 2 and len(o) == 1:
            o = o[0]
        if o.ndim == 2 and o.shape != d.shape:
            raise EndoNavError(f"{len(o)} ray origins for {len(d)} directions")
        n = len(d)
        fh = self.first_hits(o, d)
        hit = np.zeros(n, dtype=bool)
        hit[fh.ray] = True
        dist = np.full(n, np.inf)
        dist[fh.ray] = fh.distance_mm
        point = np.full((n, 3), np.nan)
        point[fh.ray] = (o if o.ndim == 1 else o[fh.ray]) + fh.distance_mm[:, None] * d[fh.ray]
        normal = np.full((n, 3), np.nan)
        normal[fh.ray] = self.face_normals[fh.face]
        structure = np.full(n, -1, dtype=np.int64)
        structure[fh.ray] = self.face_structure[fh.face]
        face = np.full(n, -1, dtype=np.int64)
        face[fh.ray] = fh.face
        front = np.zeros(n, dtype=bool)
        front[fh.ray] = np.einsum("ij,ij->i", normal[fh.ray], d[fh.ray]) < 0
        return RayHits(hit, dist, point, normal, structure, face, front)


# ---------------------------------------------------------------- scene cache
#: Attribute under which a scene object holds its caster (on the object, as trimesh keeps a mesh's
#: ray intersector on the mesh): it lives and dies with what it casts against.
_HELD = "_endonav_ray_caster"


def caster_for(scene) -> RayCaster:
    """The ray caster for a scene, built once per object.

    Parameters
    ----------
    scene : RayCaster, Anatomy, AirwayWall, trimesh.Trimesh or dict of key -> Trimesh
        An anatomy is cast against its airway wall.
    """
    if isinstance(scene, RayCaster):
        return scene
    held = getattr(scene, "__dict__", None)  # a plain dict of meshes has none: built each time
    if held is not None and isinstance(held.get(_HELD), RayCaster):
        return held[_HELD]
    if hasattr(scene, "wall") and hasattr(scene, "labels"):
        base = tissue_base(scene)[0]
        # A planner's tissue view shares its base anatomy's labels and wall (only its sdf differs):
        # it casts against the base's caster rather than building a second one over the same surface.
        caster = caster_for(base) if base is not scene else RayCaster.from_anatomy(scene)
    elif hasattr(scene, "face_structure") and hasattr(scene, "mesh"):
        caster = RayCaster.from_wall(scene)
    elif isinstance(scene, trimesh.Trimesh):
        caster = RayCaster({"surface": scene})
    elif isinstance(scene, dict):
        caster = RayCaster(scene)
    else:
        raise EndoNavError(f"cannot cast rays against a {type(scene).__name__}; expected an anatomy, wall or mesh")
    if held is not None:
        held[_HELD] = caster  # written into __dict__: frozen dataclasses (the wall) hold it too
    return caster
