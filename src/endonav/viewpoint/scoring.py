"""Scoring candidate viewpoints: alignment, framing, visibility (paper, "Target Viewpoint Optimization").

For a candidate pose with optical forward ``f̂`` and a target structure with
cavity-facing direction ``g`` (scene graph), the score is

    S = ½ S_align + ½ S_framing,   S_align = f̂ᵀ(−g),   S_framing = 1 / (1 + Δx + Δy),

with ``Δx, Δy`` the target's projected spans along the image axes divided by
the aperture diameter. A candidate is feasible only when enough of the
target's surface samples are visible: inside the aperture, facing the camera,
and not hidden behind other anatomy (a ray cast to each sample).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from endonav.anatomy.contact import tissue_base
from endonav.anatomy.ontology import Side
from endonav.evaluation.samples import sample_mesh_even
from endonav.evaluation.visibility import observed_batch_uv


@dataclass(frozen=True)
class TargetSurface:
    """Surface samples of the structure to be viewed.

    Attributes
    ----------
    key : str
        Structure key, e.g. ``"middle_turbinate_left"``.
    points_mm, normals : ndarray, shape (N, 3)
        Samples of its airway-wall surface and their airway-facing normals.
    facing : ndarray, shape (3,)
        Cavity-facing direction ``g`` (unit, world).
    """

    key: str
    points_mm: np.ndarray
    normals: np.ndarray
    facing: np.ndarray

    def thinned(self, n_max: int) -> "TargetSurface":
        """Every k-th sample, at most ``n_max`` of them (for fast occlusion-free ranking)."""
        step = max(1, int(np.ceil(len(self.points_mm) / n_max)))
        return TargetSurface(self.key, self.points_mm[::step], self.normals[::step], self.facing)


def target_surface(anatomy, key: str, facing: np.ndarray, n_samples: int = 400, seed: int = 0,
                   side: Side | None = None) -> TargetSurface:
    """Even samples of a structure's wall surface (about ``n_samples`` of them), cached per anatomy.

    With ``side``, only the part of the surface that faces that side's
    airway is kept (a shared structure seen through one nostril: the septum
    approached from the right is its right face); a sample belongs to it
    when the air 1 mm off the surface along its normal is in
    ``anatomy.air_mask(side)``. Sided structures are unaffected.
    """
    shared = not key.endswith(("_left", "_right"))
    if not shared:
        side = None  # a sided structure's samples are the same whichever side asks: one cache entry
    # A planner's tissue view shares the labels and the wall of its base anatomy (only its ``sdf``
    # differs, which sampling does not read): its samples are the base's, cached there once.
    base = tissue_base(anatomy)[0]
    pts, nrm = base.derived(("target_surface", key, int(n_samples), int(seed), side),
                            lambda: _surface_samples(base, key, n_samples, seed, side))
    return TargetSurface(key, pts, nrm, np.asarray(facing, float))


def _surface_samples(anatomy, key: str, n_samples: int, seed: int, side: Side | None):
    """Points (S, 3) and normals (S, 3) of :func:`target_surface` (uncached)."""
    from endonav.errors import EndoNavError

    wall = anatomy.wall
    faces = wall.faces_of(key)
    if not len(faces):
        raise EndoNavError(f"{key} has no surface facing the airway in this anatomy, so it cannot be viewed")
    sub = wall.mesh.submesh([faces], append=True, repair=False)
    spacing = max(float(np.sqrt(sub.area / n_samples)), 0.3)
    pts, f = sample_mesh_even(sub, spacing, seed=seed)
    nrm = np.asarray(sub.face_normals)[f]
    if side is not None:
        mine = anatomy.faces_airway(pts, nrm, side)
        if mine.any():
            pts, nrm = pts[mine], nrm[mine]
    return pts, nrm


@dataclass(frozen=True)
class CandidateScores:
    """Score terms of candidate poses, shape (K,) each."""

    s_align: np.ndarray
    s_framing: np.ndarray
    in_view: np.ndarray  # fraction of samples inside the aperture and facing (no occlusion test)

    @property
    def score(self) -> np.ndarray:
        return 0.5 * self.s_align + 0.5 * self.s_framing


def _spans(uv: np.ndarray, mask: np.ndarray, diameter_px: float) -> np.ndarray:
    """Δx + Δy of the masked pixels of each candidate; uv (K, N, 2), mask (K, N) → (K,)."""
    big = 1e9
    u, v = uv[..., 0], uv[..., 1]
    dx = np.where(mask, u, -big).max(1) - np.where(mask, u, big).min(1)
    dy = np.where(mask, v, -big).max(1) - np.where(mask, v, big).min(1)
    any_ = mask.any(1)
    return np.where(any_, (dx + dy) / diameter_px, np.inf)


def score_candidates(positions_mm: np.ndarray, world_R_cameras: np.ndarray, target: TargetSurface,
                     intrinsics) -> CandidateScores:
    """Occlusion-free score terms of many candidates at once.

    Parameters
    ----------
    positions_mm : ndarray, shape (K, 3)
        Camera centres (tip positions).
    world_R_cameras : ndarray, shape (K, 3, 3)
        Camera rotations (columns x right, y down, z forward).
    target : TargetSurface
    intrinsics : CameraIntrinsics
    """
    K = len(positions_mm)
    # p_cam = (x − c) R, laid out as batched 3×3 matmuls (much faster than einsum here).
    p_cam = np.matmul(target.points_mm[None], world_R_cameras) - np.matmul(positions_mm[:, None], world_R_cameras)
    uv, inside = intrinsics.project(p_cam.reshape(-1, 3))
    uv = uv.reshape(K, -1, 2)
    inside = inside.reshape(K, -1)
    # Sample faces the camera: nᵀ(c − x) > 0, with the per-sample nᵀx computed once.
    facing = positions_mm @ target.normals.T > np.einsum("ni,ni->n", target.normals, target.points_mm)[None]
    mask = inside & facing
    forward = world_R_cameras[:, :, 2]
    s_align = forward @ (-target.facing)
    s_framing = 1.0 / (1.0 + _spans(uv, mask, 2.0 * intrinsics.aperture_radius_px))
    return CandidateScores(s_align, s_framing, mask.mean(1))


def visible_fractions(caster, positions_mm: np.ndarray, world_R_cameras: np.ndarray, target: TargetSurface,
                      intrinsics, tolerance_mm: float = 0.25,
                      max_depth_mm: float = 120.0) -> tuple[np.ndarray, np.ndarray]:
    """Occlusion-aware visible fraction and ``S_framing`` of many poses with one batched ray cast.

    A sample is visible from a pose when it projects inside the aperture,
    faces the camera, and the ray from the camera centre reaches it unoccluded
    (the same test as :func:`endonav.evaluation.visibility.observe_samples`).

    Parameters
    ----------
    caster : RayCaster
        Over the airway wall.
    positions_mm : ndarray, shape (K, 3)
    world_R_cameras : ndarray, shape (K, 3, 3)
    target : TargetSurface
    intrinsics : CameraIntrinsics

    Returns
    -------
    visible : ndarray, shape (K,)
        Fraction of the target's samples visible.
    s_framing : ndarray, shape (K,)
        ``1 / (1 + Δx + Δy)`` of the visible samples (0 where none is visible).
    """
    K = len(positions_mm)
    if K == 0:
        return np.zeros(0), np.zeros(0)
    world_T_cameras = np.tile(np.eye(4), (K, 1, 1))
    world_T_cameras[:, :3, :3] = world_R_cameras
    world_T_cameras[:, :3, 3] = positions_mm
    observed, _, uv = observed_batch_uv(caster, target.points_mm, target.normals, world_T_cameras, intrinsics,
                                        tolerance_mm, max_depth_mm)
    span = _spans(uv, observed, 2.0 * intrinsics.aperture_radius_px)
    return observed.mean(1), np.where(np.isfinite(span), 1.0 / (1.0 + span), 0.0)
