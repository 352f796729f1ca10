"""Inspecting a structure: the target viewpoint plus a few views that add what it misses.

A surgeon asked to inspect a turbinate does not stop at one picture: from
the best view they pivot and edge the scope to see the parts it hid. The
same here: after the target viewpoint (the paper's single best pose), a
greedy next-best-view step adds up to ``n_extra`` feasible poses near it,
each the one that newly shows the most of the target's surface samples
(occlusion-aware ray casts), until the gain drops below ``min_gain``. The
extra poses are ordered as a short tour from the viewpoint. Every pose comes
from the nostril-pivot proposals, so it is as feasible as the viewpoint.
"""

from __future__ import annotations

import numpy as np

from endonav.endoscope.scope import ScopePose, world_T_cameras
from endonav.evaluation.visibility import observe_samples, observed_batch


def candidate_poses(anatomy, side: str, around_mm: np.ndarray, scope, radius_mm: float = 18.0,
                    step_mm: float = 2.5, n_proposals: int = 12, max_positions: int = 150, margin_mm: float = 0.5,
                    up=None) -> list[ScopePose]:
    """Feasible poses at free-space lattice positions within ``radius_mm`` of a point."""
    from endonav.planning.freespace import free_space
    from endonav.viewpoint.orientations import poses_from_shafts, shaft_proposals_batch

    d_min = scope.radius_mm + margin_mm
    fs = free_space(anatomy, side, d_min)
    near = fs.nodes_mm[np.linalg.norm(fs.nodes_mm - around_mm, axis=1) <= radius_mm]
    # Only tips inside the nose: a view from the exterior slab shows nothing new.
    nostril = anatomy.nostrils[side]
    near = near[(near - nostril.center_mm) @ nostril.normal < -2.0]
    if not len(near):
        return []
    cell = np.floor(near / step_mm).astype(np.int64)
    _, first = np.unique(cell, axis=0, return_index=True)
    pos = near[np.sort(first)]
    if len(pos) > max_positions:
        pos = pos[np.linspace(0, len(pos) - 1, max_positions).round().astype(int)]
    poses = []
    kw = {} if up is None else {"up": up}
    for props in shaft_proposals_batch(anatomy, side, pos, scope, d_min, n_proposals):
        if len(props):
            poses += poses_from_shafts(props, scope, **kw)
    return poses


def extra_views(anatomy, side: str, target, first: ScopePose, scope, caster, intrinsics, n_extra: int = 2,
                min_gain: float = 0.04, radius_mm: float = 18.0, up=None) -> list[ScopePose]:
    """Up to ``n_extra`` poses that add the most unseen target surface to the view from ``first``.

    Parameters
    ----------
    target : TargetSurface
        Samples of the structure (``endonav.viewpoint.scoring.target_surface``).
    first : ScopePose
        The target viewpoint.
    min_gain : float
        Stop when the best pose adds less than this fraction of the samples.
    """
    if n_extra <= 0:
        return []
    pts, nrm = target.points_mm, target.normals
    seen = observe_samples(caster, pts, nrm, first.world_T_camera, intrinsics).observed
    cands = candidate_poses(anatomy, side, first.position_mm, scope, radius_mm, up=up)
    if not cands:
        return []
    vis, _ = observed_batch(caster, pts, nrm, world_T_cameras(cands), intrinsics)
    chosen = []
    for _ in range(n_extra):
        gain = (vis & ~seen).sum(1)
        i = int(np.argmax(gain))
        if gain[i] < min_gain * len(pts):
            break
        chosen.append(cands[i])
        seen |= vis[i]
    # A short tour from the viewpoint: nearest next.
    tour, here = [], first.position_mm
    while chosen:
        j = int(np.argmin([np.linalg.norm(p.position_mm - here) for p in chosen]))
        here = chosen[j].position_mm
        tour.append(chosen.pop(j))
    return tour
