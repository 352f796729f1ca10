"""Rigid registration: fiducial least-squares fit, then ICP to the anatomy surface.

Both are trimesh's implementations (``trimesh.registration.procrustes`` and
``icp``); this module fixes their use for tracked examinations: no scaling,
no reflection, and an ICP that only accepts a refinement that moves little
(a tracked examination's fiducial fit is already close; ICP on a partial
view of a tube-like cavity can slide along it otherwise).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from endonav.errors import EndoNavError


@dataclass(frozen=True)
class Registration:
    """A rigid transform and how well it fits.

    Attributes
    ----------
    target_T_source : ndarray, shape (4, 4)
    rms_mm : float
        Root-mean-square residual of the points it was fitted on.
    """

    target_T_source: np.ndarray
    rms_mm: float

    def to_json(self) -> dict:
        return {"target_T_source": self.target_T_source.tolist(), "rms_mm": self.rms_mm}


def fit_fiducials(source_mm: np.ndarray, target_mm: np.ndarray) -> Registration:
    """Least-squares rigid transform mapping fiducials ``source`` onto ``target``.

    Parameters
    ----------
    source_mm, target_mm : ndarray, shape (K, 3)
        Corresponding fiducial positions (K ≥ 3, not collinear).
    """
    a = np.asarray(source_mm, dtype=float)
    b = np.asarray(target_mm, dtype=float)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3:
        raise EndoNavError(f"fiducials must be two (K, 3) lists of equal length, got {a.shape} and {b.shape}")
    if len(a) < 3 or np.linalg.matrix_rank(a - a.mean(0), tol=1e-6) < 2:
        raise EndoNavError("need at least 3 non-collinear fiducials for a rigid fit")
    T, _, cost = trimesh.registration.procrustes(a, b, reflection=False, translation=True, scale=False,
                                                 return_cost=True)
    rms = float(np.sqrt(np.mean(np.sum((trimesh.transform_points(a, T) - b) ** 2, axis=1))))
    return Registration(np.asarray(T), rms)


def refine_icp(points_mm: np.ndarray, surface: trimesh.Trimesh, initial: np.ndarray, max_iterations: int = 30,
               max_correction_mm: float = 5.0) -> Registration:
    """Refine ``initial`` by ICP of a point cloud to a surface.

    Parameters
    ----------
    points_mm : ndarray, shape (N, 3)
        Observed points in the source frame.
    surface : trimesh.Trimesh
        Anatomy surface in the target frame.
    initial : ndarray, shape (4, 4)
        Starting target_T_source (from :func:`fit_fiducials`).
    max_correction_mm : float
        A refinement that moves the cloud's centroid farther than this is
        rejected and ``initial`` kept.
    """
    from scipy.spatial import cKDTree

    pts = np.asarray(points_mm, dtype=float)
    if len(pts) < 10:
        return Registration(np.asarray(initial, float), float("nan"))
    # Dense surface points with a k-d tree: as accurate as mesh proximity at the
    # sampling density, and orders of magnitude faster on a large wall mesh.
    target = np.asarray(surface.vertices) if len(surface.vertices) > 20000 else \
        np.asarray(trimesh.sample.sample_surface(surface, 20000, seed=0)[0])
    T, moved, cost = trimesh.registration.icp(pts, target, initial=np.asarray(initial, float),
                                              threshold=1e-7, max_iterations=max_iterations, reflection=False,
                                              scale=False)
    start = trimesh.transform_points(pts, initial)
    shift = float(np.linalg.norm(moved.mean(0) - start.mean(0)))
    if shift > max_correction_mm:
        T, moved = np.asarray(initial, float), start
    dist, _ = cKDTree(target).query(moved)
    return Registration(np.asarray(T), float(np.sqrt(np.mean(dist**2))))
