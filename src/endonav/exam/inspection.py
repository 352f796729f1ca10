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

The dense view search adds deep candidates (:func:`dense_candidates`). In an
examination they are the witness poses of the side's visibility-upper-bound
search, and the views are scored on the samples coverage is counted on (each
has its witness there): every surface sample the bound counts can be seen
from a candidate, so what the examination misses of the bound it misses in
choosing, not in searching.
"""

from __future__ import annotations

import numpy as np

from endonav.anatomy.ontology import Side
from endonav.endoscope.scope import ScopePose, world_T_cameras
from endonav.errors import NotVisibleError
from endonav.evaluation.upper_bound import feasible_poses, upper_bound_search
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

DENSE_SEARCH = {"step_mm": 1.5, "n_proposals": 64, "levels": 1, "boundary": True}
"""Settings of the dense view search (:func:`dense_candidates`): the upper bound's search, lighter.

In a nose narrower than the scope is comfortable in, the tips that see the back
of the nose lie in slits a few tenths of a millimetre wider than the scope, and
their shafts pass the nostril at only a few of its points: the viewpoint
stage's lattice (2 mm, 32 nostril points per free-space node) steps over them
and reports that no pose sees 5 % of the nasopharynx, while the bound's search
finds poses that see half of it. The bound's own settings (1 mm, 64 points, 8
refinements) take 10–20 s per side; these a third to a half of that, one search
for all of a side's targets (:func:`prepare_dense_candidates`), for most of what
they find. The wall-hugging tips (``boundary``) are what finds the views on
phantom 2: without them 3 %.

The lattice step was 2 mm until the share of each target that some found pose
sees was measured against 1.5 mm (2026-12-17, union of the search's poses,
CPU seconds on a shared machine): on phantom 1 left with the 30° scope the
Eustachian tube 52 → 68 %, the nasopharynx 68 → 89 %, the nasal cavity 45 → 66 %
(21.8 → 36.4 s); phantom 3 left, 30°, the tube 34 → 70 % with two refinements (the
bound: 68.5 %); demo right, 4 mm 0°, the tube 49 → 60 % (4.5 → 4.3 s). A 2 mm
lattice steps over the slits the views of the back of the nose come from; a
second refinement (0.375 mm) added 0–4 points at 1.2–2.6× the time.

By default the examination takes the witness poses of the side's upper-bound search
instead (:func:`use_side_search`, ``ExamConfig.view_search="bound"``), which has the bound's
settings: with this light search its candidates fell short of the bound (the demo head's left
middle turbinate with the 2.7 mm scope: 27.1 % seen by every candidate together against a
bound of 30.8 %, the examination 26.1 %), and those cells stayed under 90 % of it however
many next-best views a pass took (16 views: 27.4 %).

A target the search has not found is refined around its near misses below the one
level (:data:`~endonav.evaluation.upper_bound.NEAR_MISS_LEVELS`): on the demo head's
right side with the 4 mm scope that finds the middle turbinate's views, in slivers along
the clearance limit (no candidate → one pose that sees 5.2 % of it; 5.5 → 7.3 s CPU for
the side's search, 2026-12-17)."""


INSIDE_NOSE_MM = 2.0
"""Candidate tips lie at least this far inside the nostril plane."""


def candidate_poses(anatomy, side: Side, scope, up=None, around_mm=None, radius_mm: float | None = None):
    """Feasible poses of the candidate lattice (tips inside the nose, every shaft), cached per head and side.

    Only tips at least 2 mm inside the nostril plane: a view from the exterior slab shows nothing new.
    """
    return feasible_poses(anatomy, side, scope, step_mm=CANDIDATE_STEP_MM, n_proposals=12, max_per_position=None,
                          around_mm=around_mm, radius_mm=radius_mm, inside_nose_mm=INSIDE_NOSE_MM, up=up)


LIGHT = "light"
"""The ``source`` of :func:`dense_candidates` that is the lighter search of :data:`DENSE_SEARCH` on the target's
own samples (run when first asked); any other source names a side search registered by :func:`use_side_search`."""


def _dense_key(side: Side, key: str, scope, source) -> tuple:
    # by structure: the extra views of a structure look up the candidates its viewpoint's search found
    return ("dense_candidates", side, round(float(scope.radius_mm), 6), float(scope.optics_deg), key, source)


def _share_key(side: Side, key: str, scope, source) -> tuple:
    # beside a structure's candidates: the share of it the side search sees (its bound)
    return ("side_search_share", *_dense_key(side, key, scope, source))


def _seen_key(side: Side, key: str, scope, source) -> tuple:
    # beside the share: which of the structure's coverage samples the side search sees
    return ("side_search_seen", *_dense_key(side, key, scope, source))


def dense_candidates(anatomy, side: Side, target, scope, intrinsics, source=LIGHT) -> list[ScopePose]:
    """Feasible poses that see ``target``, from an upper-bound search: witness poses of its seen samples.

    Every pose is one the bound counts: its shaft certified by the viewpoint stage's
    own test (clearance along it, the nostril crossing, the face), the target sample it
    witnesses seen by the project's visibility code. Cached on the anatomy per side,
    scope, target and source.

    Parameters
    ----------
    target : TargetSurface
        Cached by its structure key: a light search runs on the samples of the first target asked.
    source : str or tuple
        The name of a side's search registered with :func:`use_side_search`, or :data:`LIGHT` (the
        search of :data:`DENSE_SEARCH` on the target's samples, run here once). Where no such side
        search was registered (a caller outside an examination, or a search that found no feasible
        pose), the light search.

    Returns
    -------
    list of ScopePose
        The distinct witness poses (empty when no feasible pose sees any sample).
    """
    held = anatomy.__dict__.get("_derived", {})
    key = _dense_key(side, target.key, scope, source)
    if source != LIGHT and key in held:
        return held[key]
    prepare_dense_candidates(anatomy, side, [target], scope, intrinsics)  # a search of its own, once
    return anatomy.__dict__["_derived"][_dense_key(side, target.key, scope, LIGHT)]


def side_search_share(anatomy, side: Side, key: str, scope, source) -> float | None:
    """The share of structure ``key`` that the side search registered under ``source`` sees: its bound.

    The fraction of the structure's coverage samples some pose of the side's
    visibility-upper-bound search sees (:func:`use_side_search` records it); no pose sees
    more of the structure, to within the search's convergence. None when no such search
    is registered (a light search is not run for this).
    """
    return anatomy.__dict__.get("_derived", {}).get(_share_key(side, key, scope, source))


def side_search_seen(anatomy, side: Side, key: str, scope, source) -> np.ndarray | None:
    """The coverage samples of structure ``key`` that some pose of the side search under ``source`` sees.

    Indices into the samples the search ran on (the examination's coverage samples of the
    side), shape (M,), read-only; None when no such search is registered. The rest of the
    structure no feasible pose sees, to within the search's convergence: no view can gain it.
    """
    return anatomy.__dict__.get("_derived", {}).get(_seen_key(side, key, scope, source))


def use_side_search(anatomy, side: Side, targets, scope, found, source) -> None:
    """Register a side's own search as the :func:`dense_candidates` of ``targets`` under ``source``.

    The examination's search is the visibility upper bound's, on its coverage samples
    (:mod:`endonav.exam.run`): one search gives both the bound and the views to choose
    from, so every sample the bound counts has a witness pose the examination may take.
    A target's candidates are the distinct witness poses of its structure's seen samples
    (tips inside the nose only, as :func:`prepare_dense_candidates`'s).

    Parameters
    ----------
    targets : sequence of TargetSurface
    found : BoundSearch
        From :func:`~endonav.evaluation.upper_bound.upper_bound_search`, on samples whose
        structure keys are the targets' keys.
    source : hashable
        What the search was (the examination uses its settings); not :data:`LIGHT`.
    """
    samples, observed = found.coverage.samples, found.coverage.observed
    held = anatomy.__dict__.setdefault("_derived", {})
    for t in targets:
        idx = samples.of(t.key)
        seen = idx[observed[idx]]
        seen.setflags(write=False)
        held[_dense_key(side, t.key, scope, source)] = _witnesses(anatomy, side, found, seen)
        held[_seen_key(side, t.key, scope, source)] = seen
        if len(idx):
            held[_share_key(side, t.key, scope, source)] = float(observed[idx].mean())


def prepare_dense_candidates(anatomy, side: Side, targets, scope, intrinsics) -> None:
    """:func:`dense_candidates` of several targets from one search on all their samples (a side's preparation).

    The search's cost is mostly per tip (its shafts through the nostril), so one search for
    every target of a side costs little more than one for a single target; each target then
    has the witness poses of its own samples, cached as :func:`dense_candidates` returns them.
    """
    from endonav.evaluation.samples import SurfaceSamples

    held = anatomy.__dict__.get("_derived", {})
    todo = [t for t in targets if _dense_key(side, t.key, scope, LIGHT) not in held]
    if not todo:
        return
    structure = np.concatenate([np.full(len(t.points_mm), j) for j, t in enumerate(todo)])
    samples = SurfaceSamples(np.concatenate([t.points_mm for t in todo]), np.concatenate([t.normals for t in todo]),
                             structure, tuple(t.key for t in todo), 0.0)
    found = upper_bound_search(anatomy, side, samples, scope, intrinsics, **DENSE_SEARCH)
    for j, t in enumerate(todo):
        seen = np.flatnonzero(found.coverage.observed & (structure == j))
        anatomy.derived(_dense_key(side, t.key, scope, LIGHT), lambda seen=seen: _witnesses(anatomy, side, found, seen))


def _witnesses(anatomy, side: Side, found, seen: np.ndarray) -> list[ScopePose]:
    """The distinct witness poses of samples ``seen`` of a bound search, tips inside the nose only."""
    nostril = anatomy.nostrils[side]
    # Tips inside the nose only, as the lattice's candidates: a tip in the exterior slab is
    # not a view of the inside (and no leg from inside the nostril goes back out to it).
    poses = [p for p in (found.witness_pose(int(i)) for i in seen)
             if (p.position_mm - nostril.center_mm) @ nostril.normal < -INSIDE_NOSE_MM]
    if not poses:
        return []
    _, first = np.unique(np.round([np.concatenate([p.position_mm, p.shaft_axis, p.roll_up]) for p in poses], 9)
                         .reshape(-1, 9), axis=0, return_index=True)
    return [poses[i] for i in np.sort(first)]


def dense_viewpoint(anatomy, side: Side, objective, target, scope, caster, intrinsics, min_fraction: float,
                    reachable=None, source=LIGHT):
    """The best view of ``target`` among :func:`dense_candidates`, as a :class:`~endonav.viewpoint.select.Viewpoint`.

    The pose that sees the largest fraction of the target's samples (the viewpoint
    stage's own visibility: unoccluded, inside the aperture), the first the arm holds
    when ``reachable`` is given. Its score terms are NaN: it is chosen by what it shows.

    Raises
    ------
    NotVisibleError
        No candidate sees ``min_fraction`` of the target (or none the arm holds does).
    """
    import time

    from endonav.access.clearance import certify_pose
    from endonav.access.context import side_context
    from endonav.viewpoint.select import Viewpoint, ViewpointConfig

    t0 = time.perf_counter()
    cands = dense_candidates(anatomy, side, target, scope, intrinsics, source)
    fraction = np.zeros(0)
    if cands:
        T = world_T_cameras(cands)
        in_view, _ = in_view_batch(target.points_mm, target.normals, T, intrinsics)
        fraction = unoccluded_in_view(caster, target.points_mm, T, in_view).mean(axis=1)
    passed = 0
    for i in np.argsort(-fraction, kind="stable"):
        if fraction[i] < min_fraction:
            break
        if reachable is not None and not reachable(cands[i]):
            passed += 1
            continue
        ctx = side_context(anatomy, side, scope, ViewpointConfig().clearance_mm(scope))  # the stage's own
        notes = (f"found by the dense view search ({len(cands)} feasible poses that see it; the viewpoint "
                 "stage's lattice found no better)",)
        setting = DENSE_SEARCH if source == LIGHT else {"search": "the upper bound's", **dict(source[1:])}
        if passed:
            notes += (f"{passed} better views out of the arm's reach passed over",)
        nan = float("nan")
        return Viewpoint(cands[i], objective.to_json(), nan, nan, nan, float(fraction[i]), len(cands), len(cands),
                         {"kind": "dense view search", **setting}, certify_pose(ctx, cands[i]),
                         time.perf_counter() - t0, notes, len(cands))
    best = 100 * float(fraction.max()) if len(fraction) else 0.0
    raise NotVisibleError(f"the dense view search finds no pose that sees {100 * min_fraction:.0f}% of "
                          f"{target.key.replace('_', ' ')} (best {best:.1f}%"
                          + (f"; {passed} that do are out of the arm's reach)" if passed else ")"))


def extra_views(anatomy, side: Side, target, first: ScopePose, scope, caster, intrinsics, n_extra: int = 2,
                min_gain: float = 0.01, radius_mm: float = 22.0, up=None, reachable=None,
                more=(), enough: float = 1.0) -> list[ScopePose]:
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
    more : sequence of ScopePose
        Candidates beyond the lattice's (the examination passes the dense view search's).
    enough : float
        Stop once ``first`` and the poses chosen show this fraction of the samples (1: only
        ``n_extra`` and ``min_gain`` stop).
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
    cands = cands + list(more)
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
    have = int(seen.sum())
    while len(chosen) < n_extra and have + int(got.sum()) < enough * len(pts):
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
