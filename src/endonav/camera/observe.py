"""What a sequence of endoscope poses observed: surface points, per pixel.

``observe`` renders the geometry (no shading) of each pose and keeps, for
every aperture pixel that hits the airway wall from the airway side, the
surface point, its structure and face, the view depth and the pixel's
distance from the image centre. Coverage evaluation accumulates these (the
paper's heatmaps weight by image-plane centreness and depth).

Only aperture pixels are ever cast, so nothing outside the circular field
stop is reported.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from endonav.camera.rays import caster_for
from endonav.endoscope.calibration import CameraIntrinsics
from endonav.endoscope.scope import ScopePose, as_pose
from endonav.errors import EndoNavError


@dataclass(frozen=True, eq=False)
class Observations:
    """Surface observations of a list of poses (one row per observed pixel).

    Attributes
    ----------
    keys : tuple of str
        Structure keys; ``structure`` indexes this.
    point_mm : ndarray of float32, shape (K, 3)
        Observed surface point (world mm).
    structure : ndarray of int16, shape (K,)
    face : ndarray of int32, shape (K,)
        Face of the caster's mesh (the airway wall for an anatomy).
    depth_mm : ndarray of float32, shape (K,)
        Distance from the tip along the pixel ray.
    z_depth_mm : ndarray of float32, shape (K,)
        Depth along the optical axis.
    radius_norm : ndarray of float32, shape (K,)
        Pixel distance from the image centre / aperture radius, in [0, 1].
    cos_incidence : ndarray of float32, shape (K,)
        Cosine between the surface normal and the direction back to the tip.
    pose_index : ndarray of int32, shape (K,)
        Which pose (index into ``poses``) made the observation.
    poses : tuple of ScopePose
    intrinsics : CameraIntrinsics
    """

    keys: tuple[str, ...]
    point_mm: np.ndarray
    structure: np.ndarray
    face: np.ndarray
    depth_mm: np.ndarray
    z_depth_mm: np.ndarray
    radius_norm: np.ndarray
    cos_incidence: np.ndarray
    pose_index: np.ndarray
    poses: tuple[ScopePose, ...]
    intrinsics: CameraIntrinsics

    def __len__(self) -> int:
        return len(self.face)

    def of_pose(self, i: int) -> np.ndarray:
        """Row indices of pose ``i``, shape (k,)."""
        return np.flatnonzero(self.pose_index == i)

    def of_structure(self, key: str) -> np.ndarray:
        """Row indices observing a structure, shape (k,)."""
        if key not in self.keys:
            return np.zeros(0, dtype=int)
        return np.flatnonzero(self.structure == self.keys.index(key))

    def faces_seen(self) -> np.ndarray:
        """Distinct faces observed by any pose, sorted, shape (F_seen,)."""
        return np.unique(self.face)

    def pixel_counts(self) -> dict[str, int]:
        """Observed pixels per structure (all poses)."""
        c = np.bincount(self.structure.astype(np.int64) + 1, minlength=len(self.keys) + 1)
        return {k: int(c[i + 1]) for i, k in enumerate(self.keys) if c[i + 1]}

    def to_json(self) -> dict:
        """Summary per pose and per structure (the rows themselves go to :meth:`save`)."""
        per_pose = np.bincount(self.pose_index, minlength=len(self.poses))
        return {
            "n_poses": len(self.poses),
            "n_observations": len(self),
            "intrinsics": self.intrinsics.to_json(),
            "pixels_per_structure": self.pixel_counts(),
            "faces_seen": int(len(self.faces_seen())),
            "per_pose": [{"pose": p.to_json(), "n_observations": int(per_pose[i])} for i, p in enumerate(self.poses)],
            "depth_mm": ({"min": float(self.depth_mm.min()), "median": float(np.median(self.depth_mm)),
                          "max": float(self.depth_mm.max())} if len(self) else None),
        }

    def save(self, path) -> None:
        """All rows, keys, poses (as 4×4 camera matrices + optics) and intrinsics, as ``.npz``."""
        np.savez_compressed(
            path, keys=np.array(self.keys), point_mm=self.point_mm, structure=self.structure, face=self.face,
            depth_mm=self.depth_mm, z_depth_mm=self.z_depth_mm, radius_norm=self.radius_norm,
            cos_incidence=self.cos_incidence, pose_index=self.pose_index,
            world_T_tip=np.array([p.world_T_tip for p in self.poses]).reshape(-1, 4, 4),
            optics_deg=np.array([p.optics_deg for p in self.poses], dtype=float),
            intrinsics=np.array([getattr(self.intrinsics, k) for k in
                                 ("fx", "fy", "cx", "cy", "width", "height", "aperture_radius_px")], dtype=float))

    @staticmethod
    def load(path) -> "Observations":
        """Read what :meth:`save` wrote."""
        try:
            z = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise EndoNavError(f"cannot read observations {path}: {exc}") from None
        fx, fy, cx, cy, w, h, r = z["intrinsics"]
        K = CameraIntrinsics(fx, fy, cx, cy, int(w), int(h), r)
        poses = tuple(ScopePose.from_matrix(T, float(a)) for T, a in zip(z["world_T_tip"], z["optics_deg"]))
        return Observations(tuple(str(k) for k in z["keys"]), z["point_mm"], z["structure"], z["face"],
                            z["depth_mm"], z["z_depth_mm"], z["radius_norm"], z["cos_incidence"],
                            z["pose_index"], poses, K)

    def concatenated(self, other: "Observations") -> "Observations":
        """Observations of both lists of poses (pose indices of ``other`` shifted after ours)."""
        if tuple(other.keys) != tuple(self.keys):
            raise EndoNavError("observations over different structure keys cannot be concatenated")
        cat = lambda a, b: np.concatenate([a, b])  # noqa: E731
        return Observations(self.keys, cat(self.point_mm, other.point_mm), cat(self.structure, other.structure),
                            cat(self.face, other.face), cat(self.depth_mm, other.depth_mm),
                            cat(self.z_depth_mm, other.z_depth_mm), cat(self.radius_norm, other.radius_norm),
                            cat(self.cos_incidence, other.cos_incidence),
                            cat(self.pose_index, other.pose_index + len(self.poses)).astype(np.int32),
                            self.poses + other.poses, self.intrinsics)


def observe(scene, poses, intrinsics: CameraIntrinsics | None = None, max_depth_mm: float | None = None,
            front_only: bool = True) -> Observations:
    """Observed surface points of a list of poses.

    Parameters
    ----------
    scene : RayCaster, Anatomy, AirwayWall or mesh
        An anatomy is observed through its airway wall.
    poses : sequence of ScopePose or of ndarray (4, 4) ``world_T_camera``
    intrinsics : CameraIntrinsics, optional
        Default :meth:`CameraIntrinsics.default`; pass ``.scaled(0.25)`` for
        cheap, coarser accumulation.
    max_depth_mm : float, optional
        Ignore hits farther than this (beyond the light's useful reach).
    front_only : bool
        Drop hits on the back of faces (a ray that left the airway).

    Returns
    -------
    Observations
    """
    caster = caster_for(scene)
    K = intrinsics or CameraIntrinsics.default()
    poses = tuple(as_pose(p) for p in poses)
    rays_cam = K.pixel_rays()
    rho_px = K.pixel_radius_norm
    # Each column starts with an empty array of its dtype, so an empty pose list concatenates too.
    cols: dict[str, list] = {
        "point": [np.zeros((0, 3), np.float32)], "structure": [np.zeros(0, np.int16)], "face": [np.zeros(0, np.int32)],
        "depth": [np.zeros(0, np.float32)], "z": [np.zeros(0, np.float32)], "rho": [np.zeros(0, np.float32)],
        "cos": [np.zeros(0, np.float32)], "pose": [np.zeros(0, np.int32)]}
    for i, pose in enumerate(poses):
        p, d, fh = caster.camera_hits(pose.world_T_camera, rays_cam)
        cos = -np.einsum("ij,ij->i", caster.face_normals[fh.face], d[fh.ray])
        keep = np.ones(len(fh.ray), dtype=bool)
        if front_only:
            keep &= cos > 0
        if max_depth_mm is not None:
            keep &= fh.distance_mm <= max_depth_mm
        ray, face, t = fh.ray[keep], fh.face[keep], fh.distance_mm[keep]
        cols["point"].append((p + t[:, None] * d[ray]).astype(np.float32))
        cols["structure"].append(caster.face_structure[face].astype(np.int16))
        cols["face"].append(face.astype(np.int32))
        cols["depth"].append(t.astype(np.float32))
        cols["z"].append((t * rays_cam[ray, 2]).astype(np.float32))
        cols["rho"].append(rho_px[ray].astype(np.float32))
        cols["cos"].append(np.abs(cos[keep]).astype(np.float32))
        cols["pose"].append(np.full(len(ray), i, dtype=np.int32))
    a = {k: np.concatenate(v) for k, v in cols.items()}
    return Observations(tuple(caster.keys), a["point"], a["structure"], a["face"], a["depth"], a["z"], a["rho"],
                        a["cos"], a["pose"], poses, K)
