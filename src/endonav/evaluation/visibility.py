"""Which surface samples a camera pose observes, and with what weight.

A sample is observed from a pose when it projects inside the circular
aperture, faces the camera, and the ray from the camera centre to it reaches
it unoccluded (the first hit of that ray lies at the sample, within a small
tolerance). Each observation is weighted by image-plane centreness and depth
preference, as in the paper's heatmaps:

    w = exp(−½ (ρ / σ_ρ)²) · exp(−d / d₀),

with ρ the distance from the image centre divided by the aperture radius
(σ_ρ = 0.5) and d the depth along the optical axis (d₀ = 30 mm).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CENTRENESS_SIGMA = 0.5
DEPTH_SCALE_MM = 30.0


@dataclass(frozen=True)
class SampleObservation:
    """What one pose saw of a sample set.

    Attributes
    ----------
    observed : ndarray of bool, shape (N,)
    weight : ndarray, shape (N,)
        Observation weight (0 where not observed).
    depth_mm : ndarray, shape (N,)
        Depth along the optical axis (NaN where not observed).
    radius_norm : ndarray, shape (N,)
        Image-plane distance from the centre / aperture radius (NaN where not observed).
    """

    observed: np.ndarray
    weight: np.ndarray
    depth_mm: np.ndarray
    radius_norm: np.ndarray


def observe_samples(caster, points_mm: np.ndarray, normals: np.ndarray, world_T_camera: np.ndarray, intrinsics,
                    tolerance_mm: float = 0.25, max_depth_mm: float = 120.0) -> SampleObservation:
    """Samples observed from one camera pose.

    Parameters
    ----------
    caster : RayCaster
        Over the airway wall (the surface that occludes).
    points_mm, normals : ndarray, shape (N, 3)
        Samples and their airway-facing normals.
    world_T_camera : ndarray, shape (4, 4)
    intrinsics : CameraIntrinsics
        Pinhole intrinsics with the circular aperture.
    tolerance_mm : float
        How far before the sample the first hit may be and still count as the sample.
    """
    n = len(points_mm)
    c = world_T_camera[:3, 3]
    R = world_T_camera[:3, :3]
    p_cam = (points_mm - c) @ R
    _, inside = intrinsics.project(p_cam)
    to_cam = c - points_mm
    dist = np.linalg.norm(to_cam, axis=1)
    facing = np.einsum("ij,ij->i", normals, to_cam) > 0
    cand = np.flatnonzero(inside & facing & (dist < max_depth_mm) & (dist > 1e-6))
    observed = np.zeros(n, dtype=bool)
    if len(cand):
        hits = caster.cast(np.repeat(c[None], len(cand), axis=0), points_mm[cand] - c)
        first = np.where(hits.hit, hits.distance_mm, np.inf)
        observed[cand] = first >= dist[cand] - tolerance_mm
    depth = np.full(n, np.nan)
    rho = np.full(n, np.nan)
    weight = np.zeros(n)
    if observed.any():
        pc = p_cam[observed]
        depth[observed] = pc[:, 2]
        fx, fy = intrinsics.fx, intrinsics.fy
        r_px = np.hypot(fx * pc[:, 0] / pc[:, 2], fy * pc[:, 1] / pc[:, 2])
        rho[observed] = r_px / intrinsics.aperture_radius_px
        weight[observed] = np.exp(-0.5 * (rho[observed] / CENTRENESS_SIGMA) ** 2) * np.exp(
            -depth[observed] / DEPTH_SCALE_MM)
    return SampleObservation(observed, weight, depth, rho)
