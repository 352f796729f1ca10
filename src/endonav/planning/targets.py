"""Stand-in goal poses in front of a structure (until the viewpoint stage answers commands).

The tip goal is the structure's wall centroid on the approach side, pulled
into free space along the SDF gradient until ``φ ≥ d_min + extra``; the
orientation is the nostril-pivot proposal there whose view points most
directly at the centroid. Benchmarks and tests use it to aim at every
structure; the CLI uses it for ``--target`` and ``--goal``.
"""

from __future__ import annotations

import numpy as np

from endonav.endoscope.scope import Endoscope, ScopePose
from endonav.errors import EndoNavError
from endonav.viewpoint.orientations import ROOF_UP, orientation_proposals, sdf_at


def wall_centroid(anatomy, side: str, key: str) -> np.ndarray:
    """Area-weighted centroid of the structure's airway-wall faces that face the ``side`` airway, (3,)."""
    wall = anatomy.wall
    faces = wall.faces_of(key)
    if len(faces) == 0:
        raise EndoNavError(f"{key} has no airway wall in this anatomy; it cannot be a target")
    c = wall.mesh.triangles_center[faces]
    n = wall.mesh.face_normals[faces]
    h = 1.5 * float(anatomy.spacing_mm.min())
    side_air = anatomy.air_mask(side)
    ijk = np.rint(anatomy.world_to_voxel(c + h * n)).astype(int)
    ijk = np.clip(ijk, 0, np.array(anatomy.labels.shape) - 1)
    ours = side_air[tuple(ijk.T)]
    if not ours.any():
        raise EndoNavError(f"{key} is not seen from the {side} airway")
    w = wall.mesh.area_faces[faces][ours]
    return (c[ours] * w[:, None]).sum(0) / w.sum()


def pull_to_clearance(anatomy, p_mm: np.ndarray, clearance_mm: float, step_mm: float = 0.25,
                      max_mm: float = 40.0) -> np.ndarray:
    """Walk up the SDF gradient from ``p_mm`` until ``φ ≥ clearance_mm``.

    Raises
    ------
    EndoNavError
        When no such point is within ``max_mm`` of walking.
    """
    p = np.asarray(p_mm, dtype=float).reshape(3).copy()
    for _ in range(int(max_mm / step_mm)):
        if float(sdf_at(anatomy, p[None])[0]) >= clearance_mm:
            return p
        g = anatomy.sdf_gradient_at(p[None])[0]
        if not np.any(g):
            break
        p = p + step_mm * g
    raise EndoNavError(f"no point with clearance {clearance_mm:.2f} mm near ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm")


def look_at_goal(anatomy, side: str, p_tip_mm, look_at_mm, scope: Endoscope, clearance_mm: float,
                 n_max: int = 64, up=ROOF_UP) -> ScopePose:
    """The feasible pose at ``p_tip_mm`` whose optical forward points most directly at ``look_at_mm``.

    Raises
    ------
    EndoNavError
        When no straight shaft through the nostril reaches the tip with clearance.
    """
    p = np.asarray(p_tip_mm, dtype=float).reshape(3)
    poses = orientation_proposals(anatomy, side, p, scope, clearance_mm, n_max, None, up)
    if not poses:
        raise EndoNavError(
            f"no straight shaft through the {side} nostril reaches ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm "
            f"with clearance {clearance_mm:.2f} mm")
    d = np.asarray(look_at_mm, dtype=float).reshape(3) - p
    d = d / max(np.linalg.norm(d), 1e-9)
    return poses[int(np.argmax([q.forward @ d for q in poses]))]


def standin_goal(anatomy, side: str, key: str, scope: Endoscope, clearance_mm: float,
                 extra_mm: float = 1.0, n_max: int = 64) -> ScopePose:
    """Goal pose in front of structure ``key`` (see module docstring).

    When the pulled point has no straight shaft through the nostril, points
    further along the centroid → nostril line are tried (up to 15 mm closer).
    """
    c = wall_centroid(anatomy, side, key)
    p = pull_to_clearance(anatomy, c, clearance_mm + extra_mm)
    nostril = anatomy.nostrils[side].center_mm
    last = None
    for f in np.linspace(0.0, 1.0, 16):
        q = p + f * min(15.0, float(np.linalg.norm(nostril - p))) * (nostril - p) / max(np.linalg.norm(nostril - p), 1e-9)
        if float(sdf_at(anatomy, q[None])[0]) < clearance_mm + extra_mm:
            continue
        try:
            return look_at_goal(anatomy, side, q, c, scope, clearance_mm, n_max)
        except EndoNavError as exc:
            last = exc
    raise EndoNavError(f"no reachable viewpoint in front of {key} on the {side} side ({last})")
