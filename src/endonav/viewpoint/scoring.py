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

from endonav.evaluation.samples import sample_mesh_even
from endonav.evaluation.visibility import observe_samples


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


def target_surface(anatomy, key: str, facing: np.ndarray, n_samples: int = 400, seed: int = 0) -> TargetSurface:
    """Even samples of a structure's wall surface (about ``n_samples`` of them)."""
    from endonav.errors import EndoNavError

    wall = anatomy.wall
    faces = wall.faces_of(key)
    if not len(faces):
        raise EndoNavError(f"{key} has no surface facing the airway in this anatomy, so it cannot be viewed")
    sub = wall.mesh.submesh([faces], append=True, repair=False)
    spacing = max(float(np.sqrt(sub.area / n_samples)), 0.3)
    pts, f = sample_mesh_even(sub, spacing, seed=seed)
    return TargetSurface(key, pts, np.asarray(sub.face_normals)[f], np.asarray(facing, float))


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
    rel = target.points_mm[None] - positions_mm[:, None]  # (K, N, 3)
    p_cam = np.einsum("kni,kij->knj", rel, world_R_cameras)
    uv, inside = intrinsics.project(p_cam.reshape(-1, 3))
    uv = uv.reshape(K, -1, 2)
    inside = inside.reshape(K, -1)
    facing = np.einsum("knj,nj->kn", -rel, target.normals) > 0
    mask = inside & facing
    forward = world_R_cameras[:, :, 2]
    s_align = forward @ (-target.facing)
    s_framing = 1.0 / (1.0 + _spans(uv, mask, 2.0 * intrinsics.aperture_radius_px))
    return CandidateScores(s_align, s_framing, mask.mean(1))


def visible_terms(caster, world_T_camera: np.ndarray, target: TargetSurface, intrinsics) -> tuple[float, float]:
    """Occlusion-aware (visible fraction, S_framing) of one pose."""
    obs = observe_samples(caster, target.points_mm, target.normals, world_T_camera, intrinsics)
    vis = obs.observed
    if not vis.any():
        return 0.0, 0.0
    R, c = world_T_camera[:3, :3], world_T_camera[:3, 3]
    uv, _ = intrinsics.project((target.points_mm[vis] - c) @ R)
    span = _spans(uv[None], np.ones((1, len(uv)), bool), 2.0 * intrinsics.aperture_radius_px)[0]
    return float(vis.mean()), float(1.0 / (1.0 + span))
