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


def observed_batch(caster, points_mm: np.ndarray, normals: np.ndarray, world_T_cameras: np.ndarray, intrinsics,
                   tolerance_mm: float = 0.25, max_depth_mm: float = 120.0) -> tuple[np.ndarray, np.ndarray]:
    """Which samples each of many camera poses observes, with one batched ray cast.

    Parameters
    ----------
    caster : RayCaster
        Over the airway wall (the surface that occludes).
    points_mm, normals : ndarray, shape (N, 3)
        Samples and their airway-facing normals.
    world_T_cameras : ndarray, shape (K, 4, 4)
    intrinsics : CameraIntrinsics
        Pinhole intrinsics with the circular aperture.
    tolerance_mm : float
        How far before the sample the first hit may be and still count as the sample.

    Returns
    -------
    observed : ndarray of bool, shape (K, N)
    p_cam : ndarray, shape (K, N, 3)
        Samples in each camera frame (for depth, image position and framing).
    """
    observed, p_cam, _ = observed_batch_uv(caster, points_mm, normals, world_T_cameras, intrinsics, tolerance_mm,
                                           max_depth_mm)
    return observed, p_cam


def observed_batch_uv(caster, points_mm: np.ndarray, normals: np.ndarray, world_T_cameras: np.ndarray, intrinsics,
                      tolerance_mm: float = 0.25, max_depth_mm: float = 120.0
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`observed_batch` and the samples' pixel coordinates, ``uv`` shape (K, N, 2) (projected once)."""
    T = np.asarray(world_T_cameras, dtype=float).reshape(-1, 4, 4)
    in_view, p_cam, uv = _in_view_uv(points_mm, normals, T, intrinsics, max_depth_mm)
    return unoccluded_in_view(caster, points_mm, T, in_view, tolerance_mm), p_cam, uv


def unoccluded_in_view(caster, points_mm: np.ndarray, world_T_cameras: np.ndarray, in_view: np.ndarray,
                       tolerance_mm: float = 0.25) -> np.ndarray:
    """The occlusion half of :func:`observed_batch`: which in-view samples the camera rays reach.

    Parameters
    ----------
    world_T_cameras : ndarray, shape (K, 4, 4)
    in_view : ndarray of bool, shape (K, N)
        From :func:`in_view_batch`; only these pairs are ray cast.

    Returns
    -------
    observed : ndarray of bool, shape (K, N)
    """
    T = np.asarray(world_T_cameras, dtype=float).reshape(-1, 4, 4)
    observed = np.zeros(in_view.shape, dtype=bool)
    if not in_view.any():
        return observed
    # Whether a sample is occluded depends on the camera centre alone, not on where the camera looks:
    # poses sharing a centre (the orientations of one tip position) cast each of their rays once.
    centres, owner = np.unique(T[:, :3, 3], axis=0, return_inverse=True)
    owner = owner.reshape(-1)
    if len(centres) == len(T):
        k, n = np.nonzero(in_view)
        observed[k, n] = caster.unoccluded(T[k, :3, 3], points_mm[n], tolerance_mm)
        return observed
    wanted = np.zeros((len(centres), in_view.shape[1]), dtype=bool)
    np.logical_or.at(wanted, owner, in_view)
    c, n = np.nonzero(wanted)
    reached = np.zeros(wanted.shape, dtype=bool)
    reached[c, n] = caster.unoccluded(centres[c], points_mm[n], tolerance_mm)
    return reached[owner] & in_view


def in_view_batch(points_mm: np.ndarray, normals: np.ndarray, world_T_cameras: np.ndarray, intrinsics,
                  max_depth_mm: float = 120.0) -> tuple[np.ndarray, np.ndarray]:
    """Which samples each pose could observe before occlusion: inside the aperture, facing, in range.

    No rays are cast, so this is an upper bound of :func:`observed_batch`
    (the samples it keeps are the ones that one then casts to).

    Returns
    -------
    in_view : ndarray of bool, shape (K, N)
    p_cam : ndarray, shape (K, N, 3)
        Samples in each camera frame.
    """
    in_view, p_cam, _ = _in_view_uv(points_mm, normals, world_T_cameras, intrinsics, max_depth_mm)
    return in_view, p_cam


def _in_view_uv(points_mm: np.ndarray, normals: np.ndarray, world_T_cameras: np.ndarray, intrinsics,
                max_depth_mm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`in_view_batch` and the pixel coordinates of the samples, shape (K, N, 2)."""
    T = np.asarray(world_T_cameras, dtype=float).reshape(-1, 4, 4)
    K, N = len(T), len(points_mm)
    c = T[:, :3, 3]
    rel = points_mm[None] - c[:, None]  # camera → sample, (K, N, 3)
    p_cam = np.matmul(rel, T[:, :3, :3])
    uv, inside = intrinsics.project(p_cam.reshape(-1, 3))
    dist = np.linalg.norm(rel, axis=2)
    facing = np.einsum("kni,ni->kn", rel, normals) < 0
    return inside.reshape(K, N) & facing & (dist < max_depth_mm) & (dist > 1e-6), p_cam, uv.reshape(K, N, 2)


def observation_weight(p_cam: np.ndarray, intrinsics) -> np.ndarray:
    """Centreness × depth-preference weight and normalized image radius of camera-frame points (see module doc).

    Returns
    -------
    weight, radius_norm : ndarray, shape (...,)
    """
    z = p_cam[..., 2]
    zs = np.where(z > 1e-9, z, 1.0)
    r_px = np.hypot(intrinsics.fx * p_cam[..., 0] / zs, intrinsics.fy * p_cam[..., 1] / zs)
    rho = r_px / intrinsics.aperture_radius_px
    return np.exp(-0.5 * (rho / CENTRENESS_SIGMA) ** 2) * np.exp(-z / DEPTH_SCALE_MM), rho


def observe_samples(caster, points_mm: np.ndarray, normals: np.ndarray, world_T_camera: np.ndarray, intrinsics,
                    tolerance_mm: float = 0.25, max_depth_mm: float = 120.0) -> SampleObservation:
    """Samples observed from one camera pose, with depth, image radius and weight.

    Parameters as :func:`observed_batch`, with a single ``world_T_camera`` (4, 4).
    """
    obs, p_cam = observed_batch(caster, points_mm, normals, world_T_camera, intrinsics, tolerance_mm, max_depth_mm)
    observed, pc = obs[0], p_cam[0]
    n = len(points_mm)
    depth = np.full(n, np.nan)
    rho = np.full(n, np.nan)
    weight = np.zeros(n)
    if observed.any():
        depth[observed] = pc[observed, 2]
        weight[observed], rho[observed] = observation_weight(pc[observed], intrinsics)
    return SampleObservation(observed, weight, depth, rho)
