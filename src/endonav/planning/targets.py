"""Stand-in goal poses in front of a structure (until the viewpoint stage answers commands).

The tip goal is the structure's wall centroid on the approach side, pulled
into free space along the SDF gradient until ``φ ≥ d_min + extra`` (else the
nearest such free-space node from which a straight shaft reaches the nostril); the
orientation is the nostril-pivot proposal there whose view points most
directly at the centroid. Benchmarks and tests use it to aim at every
structure; the CLI uses it for ``--target`` and ``--goal``.
"""

from __future__ import annotations

import numpy as np

from endonav.access.context import side_context
from endonav.access.shafts import orientation_proposals
from endonav.anatomy.ontology import Side
from endonav.endoscope.frames import ROOF_UP
from endonav.endoscope.scope import Endoscope, ScopePose
from endonav.errors import EndoNavError


def wall_centroid(anatomy, side: Side, key: str) -> np.ndarray:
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
        if float(anatomy.sdf_at(p[None])[0]) >= clearance_mm:
            return p
        g = anatomy.sdf_gradient_at(p[None])[0]
        if not np.any(g):
            break
        p = p + step_mm * g
    raise EndoNavError(f"no point with clearance {clearance_mm:.2f} mm near ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm")


def look_at_goal(anatomy, side: Side, p_tip_mm, look_at_mm, scope: Endoscope, clearance_mm: float,
                 n_max: int = 64, up=ROOF_UP) -> ScopePose:
    """The feasible pose at ``p_tip_mm`` whose optical forward points most directly at ``look_at_mm``.

    Raises
    ------
    EndoNavError
        When no straight shaft through the nostril reaches the tip with clearance.
    """
    p = np.asarray(p_tip_mm, dtype=float).reshape(3)
    poses = orientation_proposals(side_context(anatomy, side, scope, clearance_mm), p, n_max, None, up)
    if not poses:
        raise EndoNavError(
            f"no straight shaft through the {side} nostril reaches ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm "
            f"with clearance {clearance_mm:.2f} mm")
    return _most_facing(poses, p, look_at_mm)


def _most_facing(poses: list[ScopePose], p_tip_mm: np.ndarray, look_at_mm) -> ScopePose:
    """The pose whose optical forward points most directly from the tip at ``look_at_mm``."""
    d = np.asarray(look_at_mm, dtype=float).reshape(3) - p_tip_mm
    d = d / max(np.linalg.norm(d), 1e-9)
    return poses[int(np.argmax([q.forward @ d for q in poses]))]


def standin_goal(anatomy, side: Side, key: str, scope: Endoscope, clearance_mm: float,
                 extra_mm: float = 1.0, n_max: int = 64, grid_step_mm: float = 1.0) -> ScopePose:
    """Goal pose in front of structure ``key`` (see module docstring).

    The centroid is walked up the SDF gradient; where that stalls below
    ``d_min + extra`` (a narrow meatus) or the point has no straight shaft
    through the nostril, the nearest free-space nodes with ``φ ≥ d_min + extra``
    that do have one are taken instead (nearest first, tested in one batch).
    """
    from scipy.spatial import cKDTree

    from endonav.access.freespace import free_space
    from endonav.access.shafts import poses_from_shafts, shaft_proposals_batch

    c = wall_centroid(anatomy, side, key)
    try:
        p = pull_to_clearance(anatomy, c, clearance_mm + extra_mm)
    except EndoNavError:
        p = c
    fs = free_space(anatomy, side, clearance_mm, grid_step_mm)
    phi = anatomy.sdf_at(fs.nodes_mm)
    roomy = np.flatnonzero(phi >= clearance_mm + extra_mm)
    if len(roomy) == 0:
        raise EndoNavError(f"no point with clearance {clearance_mm + extra_mm:.2f} mm on the {side} side")
    tree = cKDTree(fs.nodes_mm[roomy])
    first = [p] if float(anatomy.sdf_at(p[None])[0]) >= clearance_mm + extra_mm else []
    for k0 in (0, 64, 256):
        _, idx = tree.query(p, k=min(len(roomy), max(64, 4 * k0)))
        idx = np.atleast_1d(idx)[k0:]
        cands = np.concatenate([np.array(first).reshape(-1, 3), fs.nodes_mm[roomy[idx]]])
        props = shaft_proposals_batch(side_context(anatomy, side, scope, clearance_mm), cands, n_max)
        for q, pr in zip(cands, props):
            if len(pr):  # the proposals at q are known: pose them instead of asking again
                return _most_facing(poses_from_shafts(pr, scope, None, ROOF_UP), q, c)
        first = []
    raise EndoNavError(f"no reachable viewpoint in front of {key} on the {side} side")
