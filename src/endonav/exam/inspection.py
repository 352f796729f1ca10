"""Inspecting a structure: the target viewpoint plus a few views that add what it misses.

A surgeon asked to inspect a turbinate does not stop at one picture: from
the best view they pivot and edge the scope to see the parts it hid. The
same here: after the target viewpoint (the paper's single best pose), a
greedy next-best-view step adds up to ``n_extra`` feasible poses near it,
each the one that newly shows the most of the target's surface samples
(occlusion-aware ray casts), until the gain drops below ``min_gain``. The
extra poses are ordered as a short tour from the viewpoint. Every pose comes
from the nostril-pivot proposals, so it is as feasible as the viewpoint.
Candidates are the tips of a 2 mm lattice of the reachable free space within
``radius_mm`` of the viewpoint with all their shafts; that lattice is built
once per head and side (:func:`~endonav.evaluation.upper_bound.feasible_poses`
caches it), so choosing views costs one batched ray cast per structure, to
the samples the viewpoint missed only and from the poses that have enough of
them in view.
"""

from __future__ import annotations

import numpy as np

from endonav.anatomy.ontology import Side
from endonav.endoscope.scope import ScopePose, world_T_cameras
from endonav.evaluation.upper_bound import feasible_poses
from endonav.evaluation.visibility import (
    in_view_batch,
    observe_samples,
    unoccluded_in_view,
)

SELECTION_SAMPLES = 400
"""Most target samples the greedy choice is scored on (a structure's whole target set: on the
~100 a thinner set keeps of a small structure, one sample is 1 % and the choice follows noise)."""

CANDIDATE_STEP_MM = 2.0
"""Spacing of the tip lattice the extra views are chosen from (built once per head and side)."""


def candidate_poses(anatomy, side: Side, scope, up=None, around_mm=None, radius_mm: float | None = None):
    """Feasible poses of the candidate lattice (tips inside the nose, every shaft), cached per head and side.

    Only tips at least 2 mm inside the nostril plane: a view from the exterior slab shows nothing new.
    """
    return feasible_poses(anatomy, side, scope, step_mm=CANDIDATE_STEP_MM, n_proposals=12, max_per_position=None,
                          around_mm=around_mm, radius_mm=radius_mm, inside_nose_mm=2.0, up=up)


def extra_views(anatomy, side: Side, target, first: ScopePose, scope, caster, intrinsics, n_extra: int = 2,
                min_gain: float = 0.01, radius_mm: float = 22.0, up=None, reachable=None) -> list[ScopePose]:
    """Up to ``n_extra`` poses that add the most unseen target surface to the view from ``first``.

    Parameters
    ----------
    target : TargetSurface
        Samples of the structure (``endonav.viewpoint.scoring.target_surface``).
    first : ScopePose
        The target viewpoint.
    min_gain : float
        Stop when the best pose adds less than this fraction of the samples.
    reachable : callable, optional
        ``ScopePose -> bool``: a pose the arm cannot hold is passed over for the next best.
    """
    if n_extra <= 0:
        return []
    sub = target.thinned(SELECTION_SAMPLES)
    pts, nrm = sub.points_mm, sub.normals
    seen = observe_samples(caster, pts, nrm, first.world_T_camera, intrinsics).observed
    need = min_gain * len(pts)  # samples a view must add
    if (~seen).sum() < need:
        return []
    cands = candidate_poses(anatomy, side, scope, up, around_mm=first.position_mm, radius_mm=radius_mm)
    if not cands:
        return []
    # Only what the viewpoint missed can be gained, and a pose observes no more than it has in view:
    # cast rays to the unseen samples, from the poses that have enough of them in view (same choice).
    T = world_T_cameras(cands)
    unseen = np.flatnonzero(~seen)
    in_view, _ = in_view_batch(pts[unseen], nrm[unseen], T, intrinsics)
    useful = np.flatnonzero(in_view.sum(1) >= need)
    vis = unoccluded_in_view(caster, pts[unseen], T[useful], in_view[useful])
    got = np.zeros(len(unseen), dtype=bool)
    chosen = []
    held = np.ones(len(useful), dtype=bool)  # not yet found out of the arm's reach
    while len(chosen) < n_extra:
        gain = np.where(held, (vis & ~got).sum(1), -1)
        if not len(gain):
            break
        i = int(np.argmax(gain))
        if gain[i] < need:
            break
        if reachable is not None and not reachable(cands[int(useful[i])]):
            held[i] = False
            continue
        chosen.append(cands[int(useful[i])])
        got |= vis[i]
    # A short tour from the viewpoint: nearest next.
    tour, here = [], first.position_mm
    while chosen:
        j = int(np.argmin([np.linalg.norm(p.position_mm - here) for p in chosen]))
        here = chosen[j].position_mm
        tour.append(chosen.pop(j))
    return tour
