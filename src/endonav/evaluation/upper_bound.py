"""The visibility upper bound: what any feasible endoscope pose could see.

Tip positions through the approach side's reachable free space, each with
its nostril-pivot shafts (straight through the nostril opening shrunk by the
scope radius, with clearance along their whole length, the face check and
the tilt limit of :func:`~endonav.access.shafts.shaft_proposals_batch`), are
observed against the surface samples; the union is the most any examination
through that nostril could cover. Reporting an examination's coverage against
it separates "the examination missed it" from "no rigid scope through this
nostril can see it".

The search (:func:`upper_bound_search`)
---------------------------------------
The bound is a supremum over a continuum of poses, so a sparse search
reports it too low: in a narrow nose the deep airway is reached by thin
bundles of shafts that a coarse lattice steps over, a deep tip has one to
three shafts that a few nostril points miss, and much of what a scope sees
there it sees at grazing angles from tips that hug a wall. The search goes in
stages, each adding tip positions with all their shafts:

1. **lattice**: every point of a ``step_mm`` lattice (aligned with the voxel
   grid) in the side's airway with tip clearance ``φ ≥ d_min``, all samples;
2. **boundary**: tips hugging the wall, on the iso-surfaces
   ``φ = d_min + ε`` for ε in :data:`BOUNDARY_OFFSETS_MM` (their
   marching-cubes vertices, thinned to one per ``step_mm`` cube);
3. **refine**: around every tip that sees a *rare* sample (seen from at most
   :data:`REFINE_RARE` tips: the edge of what the search sees) or saw a sample
   first in the stage before, its 26 neighbours at half the step (a wall tip's
   moved back onto its layer) with twice the nostril points (at most
   :data:`REFINE_PROPOSALS_FACTOR` × ``n_proposals``). A step is repeated
   from the new finds while it keeps finding (:data:`REFINE_ROUNDS_PER_STEP`),
   then halved; the search stops when a new step adds less than
   :data:`REFINE_MIN_GAIN` percentage points to every structure (or after
   :data:`REFINE_LEVELS` halvings);
4. **near misses**: a structure the search has not found yet (less than
   :data:`NEAR_MISS_FOUND` of it seen) is also refined around its own near
   misses, the tips (:data:`NEAR_MISS_SEEDS` per structure and stage) that have
   most of its unseen samples facing them inside a pose's aperture yet do not
   see them (occluded, or only through refused shafts), casting to those
   near-missed samples only, down to :data:`NEAR_MISS_LEVELS` halvings even when
   the refinement around finds stops sooner. Its views may lie in slivers along
   the clearance limit that neither the lattice nor the boundary layers hold, and
   refinement around finds reaches them only when another structure's finds
   happen to pass by: without this the bound of a structure would depend on
   which others are searched with it.

Stages after the lattice cast only to the samples they can still change: the
unseen ones within :data:`FRONTIER_MM` of a seen one (newly revealed surface
borders surface already seen) and the rare ones; the boundary stage also to the
near-missed samples of the structures not found yet.

Nostril points: ``n_proposals`` stands for the opening points of
:func:`~endonav.access.shafts.opening_samples` for ``n``, ``n/2``, ``n/4`` …
together, so that doubling it tests every shaft the smaller count did.

Feasibility and visibility are the project's own
-----------------------------------------------
A candidate shaft is a direction from the tip to an opening point within the
tilt limit that the tip sees past the airway wall (the proposals' ray test)
and that passes a conservative ray-cast prescreen (the segment, continued by
the outer shaft the face check judges, does not cross the iso-surface
``φ = d_min − PRESCREEN_SLACK_MM``). A pose counts only once its shaft is
certified by :func:`~endonav.access.clearance.shaft_clearance`, the
viewpoint stage's certification (clearance along the shaft, the crossing
inside the shrunk opening, the face); shafts are certified lazily, most
central view first, only for the observations that need them. A tip whose
prescreened opening points the airway wall all hides gets the proposals' own
periphery-plane answer.

An observation is exact for the poses searched: the sample faces the tip,
lies within range, Embree's any-hit query finds the segment to it free
(:meth:`~endonav.camera.rays.RayCaster.unoccluded`, the tolerance of
:func:`~endonav.evaluation.visibility.observed_batch`), and it projects into
the aperture of the pose (:meth:`~endonav.endoscope.calibration.CameraIntrinsics.project`).
All poses of a tip share the camera centre, so each (tip, sample) pair is cast
once whatever the number of shafts; a float32 product of every pose's optical
axis with the samples picks the pairs worth casting.

Convergence
-----------
:func:`bound_convergence` runs the search at the defaults and at half the
step with twice the nostril points and reports, per structure, both bounds
and their difference: the bound has converged when no structure moves by
more than :data:`CONVERGENCE_TOLERANCE` (1 point). ``benchmarks/bench_upper_bound.py``
prints that check for a head.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from endonav.anatomy.ontology import Side
from endonav.camera.rays import caster_for
from endonav.evaluation.coverage import CoverageMap
from endonav.evaluation.visibility import observation_weight

#: Spacing of the lattice of tip positions (and of the boundary layers' thinning), mm.
DEFAULT_STEP_MM = 1.0
#: Nostril opening points of the lattice and boundary stages (:func:`_opening_points`).
DEFAULT_PROPOSALS = 64
#: Most halvings of the refinement step.
REFINE_LEVELS = 8
#: Rounds at one refinement step while they keep finding samples (the search spreads from the finds).
REFINE_ROUNDS_PER_STEP = 3
#: A sample seen from at most this many positions marks its observers for refinement. It was 4 until the
#: convergence check failed on the demo head's right side with the 2.7 mm scope (2026-12-18): the Eustachian
#: tube 72.9 % at the defaults, 74.3 % at half the step and twice the points, the choana 75.9 / 77.1 %. With 6
#: the defaults give 74.3 % (denser 75.0 %) and every structure moves by at most 0.69 points, in the same time
#: (18.5 s); 8 gave 75.0 % too but took 60 % longer.
REFINE_RARE = 6
#: Refinement stops when a round adds less than this many percentage points to every structure.
REFINE_MIN_GAIN = 0.25
#: Nostril points double with every halving of the refinement step, up to this factor times ``n_proposals``.
REFINE_PROPOSALS_FACTOR = 4
#: Per structure and stage, this many tips with the most near misses of it seed the refinement (see
#: :func:`_near_miss_seeds`): on the demo head's right side (4 mm 0° scope) the middle turbinate is seen only
#: from tips 0.44–0.71 mm off the 1 mm lattice, within 0.02 mm of the clearance limit, while the nearest
#: lattice tip has 55 % of it in its aperture, all occluded.
NEAR_MISS_SEEDS = 4
#: A tip near-misses a structure when it has at least this fraction of its samples in view but does not see them.
NEAR_MISS_MIN_FRACTION = 0.05
#: Near misses seed a structure's refinement (and its near-missed samples join the frontier) while the search
#: sees less than this fraction of it: once found, the refinement spreads from its finds (seeding from every
#: structure's near misses tripled the rays of the demo head's bound, 23 → 70 s, for no structure's gain).
NEAR_MISS_FOUND = 0.05
#: Near misses seed the refinement down to this many halvings of the step (finer, only finds do).
NEAR_MISS_LEVELS = 3
#: Stages after the lattice cast to the unseen samples within this distance of a seen one (and the rare ones), mm.
FRONTIER_MM = 4.0
#: The prescreen's iso-surface lies this far below ``d_min``: a shaft the exact test accepts never crosses it.
PRESCREEN_SLACK_MM = 0.1
#: Rolls per shaft for angled optics (roll turns the view of an angled scope; 0° optics need one).
ANGLED_ROLLS = 12
#: Offsets of the boundary layers above ``φ = d_min``, mm: tips hugging the wall see along it at grazing angles.
BOUNDARY_OFFSETS_MM = (0.02, 0.1, 0.2, 0.35)
#: Thinning of each boundary layer: one vertex per cube of this fraction of the lattice step.
BOUNDARY_SPACING = 1.0
#: The nostril point sets of the halvings of ``n_proposals`` are joined down to this count.
OPENING_MIN_POINTS = 16
#: Convergence tolerance of :func:`bound_convergence`, percentage points.
CONVERGENCE_TOLERANCE = 1.0

_MAX_DEPTH_MM = 120.0  # as observed_batch
_TOLERANCE_MM = 0.25  # as observed_batch
_CHUNK_POSES = 768  # padded poses per visibility batch (bounded memory: poses × samples float32)
_CHUNK_POSITIONS = 48


# ---------------------------------------------------------------- the sparse lattice (inspection's candidates)
def _shaft_lattice(anatomy, side: Side, scope, step_mm: float, n_proposals: int, d_min: float,
                   inside_nose_mm: float | None):
    """Cache key, lattice tip positions of the reachable free space and their shaft proposals (held by the anatomy).

    The shafts through the nostril at a tip do not depend on the caller, so
    the lattice is built once per head, side and setting and then filtered.
    """
    from endonav.access.context import side_context
    from endonav.access.freespace import free_space
    from endonav.access.shafts import shaft_proposals_batch

    key = ("shaft_lattice", side, scope.radius_mm, scope.working_length_mm, round(d_min, 6), float(step_mm),
           int(n_proposals), inside_nose_mm)

    def build():
        nodes = free_space(anatomy, side, d_min).nodes_mm
        if inside_nose_mm is not None:
            nostril = anatomy.nostrils[side]
            nodes = nodes[(nodes - nostril.center_mm) @ nostril.normal < -inside_nose_mm]
        if not len(nodes):
            return np.zeros((0, 3)), []
        _, first = np.unique(np.floor(nodes / step_mm).astype(np.int64), axis=0, return_index=True)
        positions = nodes[np.sort(first)]
        return positions, shaft_proposals_batch(side_context(anatomy, side, scope, d_min), positions, n_proposals)

    # held by the anatomy; the key is also how the poses made from these shafts are found again
    return key, *anatomy.derived(key, build)


def feasible_poses(anatomy, side: Side, scope, step_mm: float = 3.0, n_proposals: int = 12, margin_mm: float = 0.5,
                   max_per_position: int | None = 6, around_mm=None, radius_mm: float | None = None,
                   max_positions: int | None = None, inside_nose_mm: float | None = None, up=None):
    """Feasible scope poses on a lattice of the reachable free space (the inspection's candidates).

    Not the upper bound's search (:func:`upper_bound_search` is denser and
    refined); kept for :mod:`endonav.exam.inspection`, which picks extra views
    among these.

    Parameters
    ----------
    step_mm : float
        Lattice spacing: one tip position per ``step_mm`` cube of free-space nodes.
    n_proposals : int
        Nostril opening points tested per position.
    max_per_position : int, optional
        Keep at most this many shafts per position, evenly spread (None: all).
    around_mm, radius_mm : optional
        Only positions within ``radius_mm`` of the point ``around_mm``.
    max_positions : int, optional
        Evenly thin the positions to at most this many.
    inside_nose_mm : float, optional
        Only tips at least this far inside the nostril plane.
    up : array_like, shape (3,), optional
        The anatomy's up for the image-up roll convention.

    Returns
    -------
    list of ScopePose
    """
    from endonav.access.shafts import poses_from_shafts

    d_min = scope.radius_mm + margin_mm
    key, positions, shafts = _shaft_lattice(anatomy, side, scope, step_mm, n_proposals, d_min, inside_nose_mm)
    pick = np.arange(len(positions))
    if around_mm is not None:
        pick = pick[np.linalg.norm(positions - np.asarray(around_mm), axis=1) <= radius_mm]
    if max_positions is not None and len(pick) > max_positions:
        pick = pick[np.linspace(0, len(pick) - 1, max_positions).round().astype(int)]
    kw = {} if up is None else {"up": up}
    # The poses of a lattice tip depend only on its shafts, the optics and the roll convention: made once.
    made = anatomy.derived(("lattice_poses", key, scope.optics_deg, max_per_position,
                            None if up is None else tuple(np.round(up, 9))), dict)
    poses = []
    for i in pick:
        if i not in made:
            props = shafts[i]
            if max_per_position is not None and len(props) > max_per_position:
                # Keep a spread of shaft directions: evenly thinned proposals.
                keep = np.linspace(0, len(props) - 1, max_per_position).round().astype(int)
                props = type(props)(props.p_tip_mm, props.shaft_axes[keep], props.crossing_mm[keep],
                                    props.clearance_mm[keep], props.source, props.n_tested)
            made[i] = poses_from_shafts(props, scope, **kw) if len(props) else []
        poses += made[i]
    return poses


# ---------------------------------------------------------------- tip positions
def lattice_positions(anatomy, side: Side, d_min: float, step_mm: float) -> np.ndarray:
    """Points of a ``step_mm`` lattice (aligned with the voxel grid) in ``side``'s airway with ``φ ≥ d_min``.

    The airway is the voxel labels the free space uses (:meth:`Anatomy.air_mask`,
    nearest voxel); ``φ`` is the trilinear SDF. On a step that is a multiple of
    the voxel spacing these are the free-space nodes of that step before the
    connectivity test (a tip a clear straight shaft reaches is connected to the
    nostril along that shaft).

    Returns
    -------
    ndarray, shape (M, 3)
    """
    air = anatomy.air_mask(side)
    free_vox = np.argwhere((anatomy.sdf >= d_min - 1e-6) & air)
    if not len(free_vox):
        return np.zeros((0, 3))
    lo, hi = free_vox.min(0) - 1, free_vox.max(0) + 1
    stride = float(step_mm) / np.asarray(anatomy.spacing_mm, dtype=float)  # voxels per step, per axis
    grids = [np.arange(math.ceil(lo_ / s - 1e-9), math.floor(hi_ / s + 1e-9) + 1) * s
             for lo_, hi_, s in zip(lo, hi, stride)]
    jj, kk = np.meshgrid(grids[1], grids[2], indexing="ij")
    jj, kk = jj.ravel(), kk.ravel()
    out = []
    for i in grids[0]:  # slab by slab: bounded memory on fine steps
        p = anatomy.voxel_to_world(np.stack([np.full(len(jj), i), jj, kk], axis=1))
        p = p[_in_airway(anatomy, side, p)]
        out.append(p[anatomy.sdf_at(p) >= d_min])
    return np.concatenate(out) if out else np.zeros((0, 3))


def _in_airway(anatomy, side: Side, p: np.ndarray) -> np.ndarray:
    """Whether points lie in ``side``'s airway labels (nearest voxel)."""
    ijk = np.rint(anatomy.world_to_voxel(p)).astype(np.int64)
    ok = np.all((ijk >= 0) & (ijk < np.array(anatomy.labels.shape)), axis=1)
    ok[ok] = anatomy.air_mask(side)[tuple(ijk[ok].T)]
    return ok


def _side_box(anatomy, side: Side, pad: int = 3) -> tuple:
    """Voxel slices of the bounding box of ``side``'s airway, padded."""
    idx = np.argwhere(anatomy.air_mask(side))
    shape = np.array(anatomy.labels.shape)
    lo = np.maximum(idx.min(0) - pad, 0) if len(idx) else np.zeros(3, int)
    hi = np.minimum(idx.max(0) + pad + 1, shape) if len(idx) else shape
    return tuple(slice(int(a), int(b)) for a, b in zip(lo, hi))


def _iso_surface(anatomy, level: float, box=None):
    """Vertices (world mm) and faces of the iso-surface ``φ = level`` (marching cubes), None when not crossed."""
    from skimage.measure import marching_cubes

    sdf = anatomy.sdf if box is None else anatomy.sdf[box]
    if not (float(sdf.min()) < level < float(sdf.max())):
        return None
    verts, faces, _, _ = marching_cubes(sdf, level=level)
    if not len(faces):
        return None
    if box is not None:
        verts = verts + np.array([b.start for b in box], dtype=float)
    return anatomy.voxel_to_world(verts), faces


def boundary_positions(anatomy, side: Side, d_min: float, offset_mm: float, spacing_mm: float) -> np.ndarray:
    """Tip positions hugging the free space's boundary: the iso-surface ``φ = d_min + offset`` thinned to ``spacing``.

    The vertices of the marching-cubes surface lie on voxel edges, where the
    trilinear SDF is the linear interpolation marching cubes used: exactly at
    the level. Kept: in ``side``'s airway with ``φ ≥ d_min``, one per
    ``spacing_mm`` cube.
    """
    box = _side_box(anatomy, side)

    def build():
        surf = _iso_surface(anatomy, d_min + offset_mm, box)
        if surf is None:
            return np.zeros((0, 3))
        v = surf[0]
        v = v[_in_airway(anatomy, side, v)]
        return v[anatomy.sdf_at(v) >= d_min]

    v = anatomy.derived(("upper_bound_boundary", side, round(d_min, 6), round(float(offset_mm), 6)), build)
    if not len(v):
        return v
    _, first = np.unique(np.floor(v / spacing_mm).astype(np.int64), axis=0, return_index=True)
    return v[np.sort(first)]


# ---------------------------------------------------------------- candidate shafts (certified lazily)
def _blocked_caster(anatomy, level: float):
    """Ray caster over the iso-surface ``φ = level``, or None when the field never crosses it."""
    def build():
        import trimesh

        from endonav.camera.rays import RayCaster

        surf = _iso_surface(anatomy, level)
        if surf is None:
            return None
        return RayCaster({"blocked": trimesh.Trimesh(surf[0], surf[1], process=False)})

    return anatomy.derived(("upper_bound_blocked_surface", round(float(level), 6)), build)


@dataclass
class _Shafts:
    """Candidate shafts of tip positions, certified when a view needs them.

    Attributes
    ----------
    positions : ndarray, shape (M, 3)
        Tips with at least one candidate.
    owner : ndarray of int, shape (K,)
        Position of each candidate shaft (sorted).
    axes : ndarray, shape (K, 3)
        Unit distal axes (nostril → tip).
    status : ndarray of int8, shape (K,)
        1 certified, −1 refused, 0 not yet judged.
    source : ndarray of int, shape (M,)
        Index of each position in the tips asked about.
    """

    positions: np.ndarray
    owner: np.ndarray
    axes: np.ndarray
    status: np.ndarray
    source: np.ndarray


def _candidate_shafts(anatomy, side: Side, scope, d_min: float, P: np.ndarray, n_proposals: int,
                      max_tilt_deg: float = 80.0, chunk_rays: int = 1_000_000) -> _Shafts:
    """The shafts :func:`~endonav.access.shafts.shaft_proposals_batch` would test, before its clearance test.

    Inside the nose: the opening points (:func:`~endonav.access.shafts.opening_samples`)
    within the tilt limit that the tip sees past the airway wall (the proposals'
    ray test), whose segment to the tip, continued by the outer shaft the face
    check judges, does not cross the iso-surface ``φ = d_min − PRESCREEN_SLACK_MM``
    (a shaft the exact test accepts never does). A tip whose prescreened opening
    points the wall all hides gets the proposals' own answer (their
    periphery-plane fallback), already certified. Outside the nose: the inward nostril axis when its foot lies in the
    opening shrunk by the scope radius. The clearance itself is judged later, by
    :func:`~endonav.access.clearance.shaft_clearance` (the viewpoint stage's
    certification), and only for shafts whose view counts.
    """
    from endonav.access.clearance import FACE_CHECK_MM
    from endonav.access.context import side_context
    from endonav.access.shafts import shaft_proposals_batch

    P = np.asarray(P, dtype=float).reshape(-1, 3)
    nostril = anatomy.nostrils[side]
    inward = -np.asarray(nostril.normal, dtype=float)
    h = (P - nostril.center_mm) @ nostril.normal
    owners, axes, status = [], [], []
    out = np.flatnonzero(h >= -1e-6)
    if len(out):
        good = out[nostril.contains(P[out] - h[out, None] * nostril.normal, scope.radius_mm)]
        owners.append(good)
        axes.append(np.repeat(inward[None], len(good), axis=0))
        status.append(np.zeros(len(good), dtype=np.int8))
    inside = np.flatnonzero(h < -1e-6)
    if len(inside):
        blocked = _blocked_caster(anatomy, d_min - PRESCREEN_SLACK_MM)
        wall = caster_for(anatomy)
        Q = _opening_points(anatomy, side, scope.radius_mm, n_proposals)
        cos_tilt = math.cos(math.radians(max_tilt_deg))
        face = anatomy.has("exterior", side)
        lo, hi = anatomy.bounds_mm()
        fallback = []
        per = max(1, chunk_rays // len(Q))
        for a in range(0, len(inside), per):
            idx = inside[a:a + per]
            d = P[idx][:, None, :] - Q[None]  # opening point → tip: the distal axis
            dist = np.linalg.norm(d, axis=2)
            ti, qi = np.nonzero((d @ inward) >= cos_tilt * dist)
            if not len(ti):
                continue
            u = d[ti, qi] / dist[ti, qi, None]
            tips, q = P[idx][ti], Q[qi]
            if blocked is not None:
                ends = q
                if face:  # the outer shaft, as far as the face check looks (inside the volume)
                    with np.errstate(divide="ignore", invalid="ignore"):
                        t_out = np.where(-u > 1e-12, (hi - q) / -u, np.where(-u < -1e-12, (lo - q) / -u, np.inf))
                    ends = q - np.clip(t_out.min(axis=1), 0.0, FACE_CHECK_MM)[:, None] * u
                passed = blocked.unoccluded(tips, ends, 0.0)
            else:
                passed = np.ones(len(ti), dtype=bool)
            seen = np.zeros(len(ti), dtype=bool)
            seen[passed] = wall.unoccluded(tips[passed], q[passed], 1e-3)  # the proposals' "tip sees the opening"
            # a tip that sees no opening point at all: the proposals fall back on the periphery plane
            any_pass = np.zeros(len(idx), dtype=bool)
            any_pass[ti[passed]] = True
            any_seen = np.zeros(len(idx), dtype=bool)
            any_seen[ti[seen]] = True
            fallback.append(idx[any_pass & ~any_seen])
            owners.append(idx[ti[seen]])
            axes.append(u[seen])
            status.append(np.zeros(int(seen.sum()), dtype=np.int8))
        fallback = np.concatenate(fallback) if fallback else np.zeros(0, dtype=np.int64)
        if len(fallback):
            props = shaft_proposals_batch(side_context(anatomy, side, scope, d_min), P[fallback], n_proposals)
            for i, pr in zip(fallback, props):
                if pr.source == "periphery" and len(pr):
                    owners.append(np.full(len(pr), i))
                    axes.append(pr.shaft_axes)
                    status.append(np.ones(len(pr), dtype=np.int8))  # certified by the proposals
    if not owners:
        return _no_shafts()
    owner = np.concatenate(owners)
    order = np.argsort(owner, kind="stable")
    owner, ax, st = owner[order], np.concatenate(axes)[order], np.concatenate(status)[order]
    used, owner = np.unique(owner, return_inverse=True)
    return _Shafts(P[used], owner.astype(np.int64), ax, st, used)


def _no_shafts() -> _Shafts:
    return _Shafts(np.zeros((0, 3)), np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros(0, dtype=np.int8),
                   np.zeros(0, dtype=np.int64))


def _opening_points(anatomy, side: Side, radius_mm: float, n_proposals: int) -> np.ndarray:
    """Nostril opening points for ``n_proposals``: those of ``n``, ``n/2``, ``n/4`` … (down to 16) together.

    :func:`~endonav.access.shafts.opening_samples` of different counts are
    different spirals; their union over the halvings makes the sets nested, so
    twice the nostril points tests every shaft the default does (a search with
    denser settings contains the sparser one's lattice and boundary stages).
    """
    from endonav.access.shafts import opening_samples

    def build():
        sets, n = [], int(n_proposals)
        while True:
            sets.append(opening_samples(anatomy, side, radius_mm, n))
            if n // 2 < OPENING_MIN_POINTS:
                break
            n //= 2
        pts = np.concatenate(sets)
        return pts[np.sort(np.unique(np.round(pts, 9), axis=0, return_index=True)[1])]

    return anatomy.derived(("upper_bound_opening", side, round(float(radius_mm), 6), int(n_proposals)), build)


def _camera_axes(shafts: _Shafts, scope, n_rolls: int):
    """Every pose of the candidate shafts: its shaft index, roll_up and camera x, y, z (world)."""
    from endonav.endoscope.frames import ROOF_UP, optics_forward, optics_up, roll_candidates

    shaft, roll = roll_candidates(shafts.axes, n_rolls, None, ROOF_UP)
    z = optics_forward(shaft, roll, scope.optics_deg)
    y = -optics_up(shaft, roll, scope.optics_deg)
    return np.repeat(np.arange(len(shafts.axes)), n_rolls), roll, np.cross(y, z), y, z


# ---------------------------------------------------------------- batched visibility
class _Observations:
    """Per sample: how many positions observe it (counted up to ``cap``), who, and one witness pose."""

    def __init__(self, caster, samples, intrinsics, cap: int, certify):
        self.caster, self.samples, self.intrinsics, self.cap = caster, samples, intrinsics, cap
        self.certify = certify  # (positions (K, 3), axes (K, 3)) -> ok (K,)
        self.pts = np.asarray(samples.points_mm, dtype=float)
        self.nrm = np.asarray(samples.normals, dtype=float)
        n = len(self.pts)
        self.count = np.zeros(n, dtype=np.int64)
        self.observers = np.full((n, cap), -1, dtype=np.int64)  # global position ids, the first ``cap``
        self.weight = np.zeros(n)
        self.w_pos = np.full((n, 3), np.nan)  # the witness pose of each seen sample
        self.w_shaft = np.full((n, 3), np.nan)
        self.w_roll = np.full((n, 3), np.nan)
        self.w_id = np.full(n, -1, dtype=np.int64)  # its position's global id
        self.sn = np.einsum("ij,ij->i", self.pts, self.nrm)
        self.s2 = np.einsum("ij,ij->i", self.pts, self.pts)
        # Permissive angular prefilter; the exact test is intrinsics.project on the pairs the rays keep.
        f = min(intrinsics.fx, intrinsics.fy)
        self.cos_prefilter = math.cos(min(math.atan((intrinsics.aperture_radius_px + 1e-3) / f), math.pi / 2)) - 1e-5
        # In-aperture depends on the angle from the optical axis alone (square pixels, aperture inside the image).
        K = intrinsics
        r = K.aperture_radius_px
        self.radial = (abs(K.fx - K.fy) <= 1e-9 * K.fx and K.cx - r >= -0.5 and K.cx + r < K.width - 0.5
                       and K.cy - r >= -0.5 and K.cy + r < K.height - 0.5)
        self.rays = 0
        self.certified = 0
        self.refused = 0
        # Near misses: an unseen sample a tip faces within range and has inside a pose's aperture (the
        # cone prefilter) that it does not see: occluded, outside every exact aperture or behind refused shafts.
        self.structure = np.asarray(samples.structure, dtype=np.int64)
        self.n_structures = max(len(samples.keys), int(self.structure.max(initial=-1)) + 1)
        self.missed = np.zeros(n, dtype=bool)  # near-missed by some tip and not seen then
        self._misses = []  # per chunk: keys ``gid * n_structures + structure`` and their near-missed samples

    @property
    def observed(self) -> np.ndarray:
        return self.count > 0

    def _near(self, gid: np.ndarray, bi: np.ndarray, si: np.ndarray) -> None:
        """Record near misses: position ``gid[bi]`` did not see unseen sample ``si``.

        Parameters
        ----------
        gid : ndarray of int, shape (B,)
            Global ids of the chunk's positions.
        bi, si : ndarray of int, shape (V,)
            Position in the chunk and sample of each pair not seen (distinct pairs).
        """
        keep = self.count[si] == 0
        if not keep.any():
            return
        bi, si = bi[keep], si[keep]
        self.missed[si] = True
        S = self.n_structures
        n = np.bincount(bi * S + self.structure[si], minlength=len(gid) * S)  # linear in the pairs
        k = np.flatnonzero(n)
        self._misses.append((gid[k // S] * S + k % S, n[k]))

    def take_near_misses(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The near misses recorded since the last call, per (position, structure).

        Returns
        -------
        gid, structure, n : ndarray of int, shape (R,)
            Global position id, structure index, its unseen samples that position near-missed.
        """
        if not self._misses:
            z = np.zeros(0, dtype=np.int64)
            return z, z, z
        keys = np.concatenate([k for k, _ in self._misses])
        n = np.concatenate([c for _, c in self._misses])
        self._misses = []
        keys, inv = np.unique(keys, return_inverse=True)
        n = np.bincount(inv, weights=n).astype(np.int64)
        return keys // self.n_structures, keys % self.n_structures, n

    def add(self, shafts: _Shafts, scope, n_rolls: int, pos_base: int, todo_mask: np.ndarray | None = None) -> None:
        """Observe the samples still counted under ``cap`` (and in ``todo_mask``) from every candidate pose.

        A (position, sample) pair counts when some pose of the position sees the
        sample and its shaft is certified; shafts are certified, most central
        view first, only for the pairs that need them.
        """
        if not len(shafts.positions):
            return
        pose_shaft, roll, X, Y, Z = _camera_axes(shafts, scope, n_rolls)
        pose_owner = shafts.owner[pose_shaft]
        per = np.bincount(pose_owner, minlength=len(shafts.positions))
        starts = np.concatenate([[0], np.cumsum(per)])
        order = np.argsort(-per, kind="stable")  # similar pose counts batch together (little padding)
        a = 0
        while a < len(order):
            kmax = int(per[order[a]])
            b = min(len(order), a + max(1, min(_CHUNK_POSITIONS, _CHUNK_POSES // max(kmax, 1))))
            self._chunk(shafts, order[a:b], starts, kmax, pose_shaft, roll, X, Y, Z, pos_base, todo_mask)
            a = b

    def _chunk(self, shafts, pos, starts, kmax, pose_shaft, roll, X, Y, Z, pos_base, todo_mask):
        todo = self.count < self.cap
        if todo_mask is not None:
            todo &= todo_mask
        todo = np.flatnonzero(todo)
        if not len(todo):
            return
        S = self.pts[todo]
        Pc = shafts.positions[pos]
        B = len(pos)
        # Pose table, padded with each position's first pose (a repeat changes no maximum).
        k = np.arange(kmax)
        cnt = starts[pos + 1] - starts[pos]
        table = starts[pos][:, None] + np.where(k[None] < cnt[:, None], k[None], 0)  # (B, kmax)
        d2 = self.s2[todo][None] - 2.0 * (Pc @ S.T) + np.einsum("ij,ij->i", Pc, Pc)[:, None]
        dist = np.sqrt(np.maximum(d2, 0.0))
        ok = (self.sn[todo][None] - Pc @ self.nrm[todo].T < 0) & (dist < _MAX_DEPTH_MM) & (dist > 1e-6)
        # (s − p)·z of every pose of the batch: one float32 product, then the max over each position's poses.
        Zt = Z[table].reshape(-1, 3)
        c = np.einsum("ij,ij->i", np.repeat(Pc, kmax, axis=0), Zt)
        G = Zt.astype(np.float32) @ np.ascontiguousarray(S.T, dtype=np.float32) - c.astype(np.float32)[:, None]
        ok &= G.reshape(B, kmax, len(todo)).max(axis=1) >= self.cos_prefilter * dist
        del G
        bi, mi = np.nonzero(ok)
        if not len(bi):
            return
        free = self.caster.unoccluded(Pc[bi], S[mi], _TOLERANCE_MM)
        self.rays += len(bi)
        self._near(pos_base + pos, bi[~free], todo[mi[~free]])  # in view but occluded
        bi, mi = bi[free], mi[free]
        if not len(bi):
            return
        # The most central pose of the position first: the exact aperture test (the camera's own projection,
        # float64) and, if it passes, its shaft's certification; a refused shaft or a pose outside the aperture
        # hands the pair to the next most central pose.
        rel = S[mi] - Pc[bi]
        poses = table[bi]  # (V, kmax)
        cosv = np.einsum("vi,vki->vk", rel, Z[poses]) / np.linalg.norm(rel, axis=1)[:, None]
        status = shafts.status
        rows = np.arange(len(bi))
        avail = np.ones(cosv.shape, dtype=bool)
        done = np.zeros(len(bi), dtype=bool)
        best = np.zeros(len(bi), dtype=np.int64)
        cam = np.zeros((len(bi), 3))
        while True:
            score = np.where(avail & (status[pose_shaft[poses]] >= 0), cosv, -np.inf)
            kb = np.argmax(score, axis=1)
            live = np.flatnonzero(~done & np.isfinite(score[rows, kb]))
            if not len(live):
                break
            pz = poses[live, kb[live]]
            r = rel[live]
            pc = np.stack([np.einsum("vi,vi->v", r, X[pz]), np.einsum("vi,vi->v", r, Y[pz]),
                           np.einsum("vi,vi->v", r, Z[pz])], axis=1)
            _, ins = self.intrinsics.project(pc)
            out = live[~ins]
            if self.radial:  # the aperture depends on the angle alone: if the most central pose misses, all do
                avail[out] = False
            else:
                avail[out, kb[out]] = False
            live, pz, pc = live[ins], pz[ins], pc[ins]
            sh = pose_shaft[pz]
            judge = np.unique(sh[status[sh] == 0])
            if len(judge):
                ok = self.certify(shafts.positions[shafts.owner[judge]], shafts.axes[judge])
                status[judge] = np.where(ok, 1, -1)
                self.certified += int(ok.sum())
                self.refused += int((~ok).sum())
            good = status[sh] == 1
            done[live[good]], best[live[good]], cam[live[good]] = True, kb[live[good]], pc[good]
        self._near(pos_base + pos, bi[~done], todo[mi[~done]])  # unoccluded, but outside the apertures or refused
        bi, mi, poses, cam, best = bi[done], mi[done], poses[done], cam[done], best[done]
        if not len(bi):
            return
        si = todo[mi]
        gid = pos_base + pos[bi]
        pose = poses[np.arange(len(bi)), best]
        new = self.count[si] == 0
        if new.any():
            sel = np.flatnonzero(new)[np.unique(si[new], return_index=True)[1]]
            s_new = si[sel]
            self.weight[s_new] = observation_weight(cam[sel], self.intrinsics)[0]
            self.w_pos[s_new] = shafts.positions[pos[bi[sel]]]
            self.w_shaft[s_new] = shafts.axes[pose_shaft[pose[sel]]]
            self.w_roll[s_new] = roll[pose[sel]]
            self.w_id[s_new] = gid[sel]
        order = np.argsort(si, kind="stable")
        si, gid = si[order], gid[order]
        slot = self.count[si] + np.arange(len(si)) - np.searchsorted(si, si)
        fits = slot < self.cap
        self.observers[si[fits], slot[fits]] = gid[fits]
        self.count += np.bincount(si, minlength=len(self.count))


# ---------------------------------------------------------------- the search
@dataclass
class BoundSearch:
    """The result of :func:`upper_bound_search`.

    Attributes
    ----------
    coverage : CoverageMap
        ``observed``: seen from some pose searched; ``weight``: the observation
        weight from the witness pose (one feasible pose that sees the sample; a
        bound is a union, so weights are not summed over the search);
        ``n_views``: the certified poses.
    stages : list of dict
        Per stage (``lattice``, ``boundary``, ``refine``): ``step_mm``,
        ``n_proposals``, ``candidates`` (tips tried), ``positions`` (tips with a
        candidate shaft), ``shafts`` (candidates), ``rays``, ``gain_pts``
        (largest gain of a structure, percentage points), ``search_seconds``
        (positions and candidate shafts) and ``visibility_seconds`` (casts and
        certification).
    seconds : float
        Wall time, one-off work included (free space, casters, iso-surfaces).
    step_mm, n_proposals : float, int
        The lattice settings.
    certified, refused : int
        Shafts certified (:func:`~endonav.access.clearance.shaft_clearance`) and refused.
    """

    coverage: CoverageMap
    stages: list
    seconds: float
    step_mm: float
    n_proposals: int
    certified: int
    refused: int
    optics_deg: float = 0.0
    _w_pos: np.ndarray = field(repr=False, default=None)
    _w_shaft: np.ndarray = field(repr=False, default=None)
    _w_roll: np.ndarray = field(repr=False, default=None)

    @property
    def n_positions(self) -> int:
        return int(sum(s["positions"] for s in self.stages))

    def by_structure(self) -> dict[str, float]:
        """Bound per structure key, percent."""
        return self.coverage.coverage()

    def witness_pose(self, sample: int):
        """The certified :class:`~endonav.endoscope.scope.ScopePose` the bound counts sample ``sample`` with (None: unseen)."""
        from endonav.endoscope.scope import ScopePose

        if not self.coverage.observed[sample]:
            return None
        return ScopePose(self._w_pos[sample].copy(), self._w_shaft[sample].copy(), self._w_roll[sample].copy(),
                         self.optics_deg)


def _settings(step_mm, n_proposals) -> tuple[float, int]:
    step = DEFAULT_STEP_MM if step_mm is None else float(step_mm)
    n = DEFAULT_PROPOSALS if n_proposals is None else int(n_proposals)
    if not (step > 0 and n >= 1):
        from endonav.errors import EndoNavError

        raise EndoNavError(f"the bound needs a positive step and nostril points, got {step_mm} mm and {n_proposals}")
    return step, n


def upper_bound_search(anatomy, side: Side, samples, scope, intrinsics, step_mm: float | None = None,
                       n_proposals: int | None = None, *, levels: int | None = None, boundary: bool = True,
                       margin_mm: float = 0.5, progress=None) -> BoundSearch:
    """Search the feasible poses of ``side`` for what they see of ``samples`` (see module docstring).

    Parameters
    ----------
    anatomy : Anatomy
        What the scope plans in (the examination's tissue view); its airway wall occludes.
    samples : SurfaceSamples
    scope : Endoscope
    intrinsics : CameraIntrinsics
    step_mm, n_proposals : optional
        Lattice spacing and nostril opening points (default
        :data:`DEFAULT_STEP_MM`, :data:`DEFAULT_PROPOSALS`).
    levels : int, optional
        Most halvings of the refinement step (default :data:`REFINE_LEVELS`; 0: no refinement).
    boundary : bool
        Search the boundary layers (:data:`BOUNDARY_OFFSETS_MM`).
    margin_mm : float
        Clearance beyond the scope radius (``d_min = radius + margin``), as the planner's.
    progress : callable, optional
        Called with one line per stage.

    Returns
    -------
    BoundSearch

    Raises
    ------
    EndoNavError
        When the side is unknown or the scope does not fit (no free space; from
        :func:`~endonav.access.freespace.free_space`).
    """
    from endonav.access.clearance import shaft_clearance
    from endonav.access.context import side_context
    from endonav.access.freespace import free_space

    t0 = time.perf_counter()
    step, n0 = _settings(step_mm, n_proposals)
    levels = REFINE_LEVELS if levels is None else int(levels)
    d_min = scope.radius_mm + margin_mm
    free_space(anatomy, side, d_min, radius_mm=scope.radius_mm)  # the planner's refusal when the scope cannot enter
    ctx = side_context(anatomy, side, scope, d_min)
    n_rolls = 1 if scope.optics_deg == 0 else ANGLED_ROLLS
    obs = _Observations(caster_for(anatomy), samples, intrinsics, REFINE_RARE + 1,
                        lambda p, z: shaft_clearance(ctx, p, z)[1])
    structure = np.asarray(samples.structure)
    n_per = np.maximum(np.bincount(structure, minlength=len(samples.keys)), 1)
    all_pos = []  # tip of every global position id
    all_level = []  # its boundary layer (NaN: a lattice tip)
    stages = []

    def stage(kind, s, n, P, todo, level):
        """Search tips ``P`` (on the boundary layer ``φ = d_min + level``, NaN: anywhere) with ``n`` nostril points.

        Casts to the samples ``todo`` names (:func:`_frontier`; None: all). Returns the seeds of
        the next refinement: around finds, and around near misses (:func:`_near_miss_seeds`).
        """
        t_search = time.perf_counter()
        shafts = _candidate_shafts(anatomy, side, scope, d_min, P, n) if len(P) else _no_shafts()
        all_level.append(np.asarray(level, dtype=float)[shafts.source])
        t_vis = time.perf_counter()
        before, rays0, base = obs.observed.copy(), obs.rays, sum(len(a) for a in all_pos)
        obs.add(shafts, scope, n_rolls, base, None if todo is None else _frontier(samples, obs, todo))
        all_pos.append(shafts.positions)
        new = obs.observed & ~before
        gained = np.bincount(structure[new], minlength=len(n_per)) / n_per * 100.0
        stages.append({"stage": kind, "step_mm": s, "n_proposals": n, "candidates": len(P),
                       "positions": len(shafts.positions), "shafts": len(shafts.axes), "rays": obs.rays - rays0,
                       "gain_pts": float(gained.max()), "search_seconds": round(t_vis - t_search, 3),
                       "visibility_seconds": round(time.perf_counter() - t_vis, 3)})
        if progress is not None:
            r = stages[-1]
            progress(f"{side} bound, {kind} (step {s:.3g} mm, {n} nostril points): {r['positions']} tips, "
                     f"{r['shafts']} shafts, largest gain {r['gain_pts']:.2f} points, "
                     f"{r['search_seconds']:.1f} + {r['visibility_seconds']:.1f} s")
        # Seeds: this stage's tips that see a rare sample (at the edge of what the search sees), and,
        # after the lattice, the tips that saw a sample first.
        rare = np.flatnonzero((obs.count > 0) & (obs.count <= REFINE_RARE))
        ids = obs.observers[rare].ravel()
        if kind != "lattice":
            ids = np.concatenate([ids, obs.w_id[new]])
        return np.unique(ids[ids >= base]), _near_miss_seeds(obs, n_per, base)

    L = lattice_positions(anatomy, side, d_min, step)
    seeds, near = map(list, zip(stage("lattice", step, n0, L, None, np.full(len(L), np.nan))))
    if boundary:
        B = [boundary_positions(anatomy, side, d_min, e, step * BOUNDARY_SPACING) for e in BOUNDARY_OFFSETS_MM]
        levels_b = np.concatenate([np.full(len(b), e) for b, e in zip(B, BOUNDARY_OFFSETS_MM)])
        found, found_near = stage("boundary", step * BOUNDARY_SPACING, n0, np.concatenate(B), "boundary", levels_b)
        seeds.append(found)
        near.append(found_near)
    searched = set()
    # A structure the search has not found is searched for around its near misses, down to
    # NEAR_MISS_LEVELS halvings even when the refinement itself stops sooner: its views may lie in
    # slivers along the clearance limit that no lattice and no refinement from other finds reaches.
    near_levels = NEAR_MISS_LEVELS if levels > 0 else 0
    unit = step / 2 ** (max(levels, near_levels) + 3)
    none = np.zeros(0, dtype=np.int64)
    lev, rounds, at_step, near_step = 1, 0, [], []
    while lev <= max(levels, near_levels):
        h = step / 2 ** lev
        n_lev = min(n0 * REFINE_PROPOSALS_FACTOR, n0 * 2 ** lev)
        gain, found, found_near, searched_any = 0.0, [none], [none], False
        # the refinement around finds (frontier samples), then around near misses (their near-missed samples)
        for todo, from_ids in (("frontier", seeds if lev <= levels else []),
                               ("near", near if lev <= near_levels else [])):
            ids = np.unique(np.concatenate([none, *from_ids]))
            if not len(ids):
                continue
            tips, tip_level = np.concatenate(all_pos)[ids], np.concatenate(all_level)[ids]
            C, C_level = _children(anatomy, side, d_min, tips, tip_level, h)
            keys = [(k, n_lev) for k in map(tuple, np.round(C / unit).astype(np.int64))]
            fresh = [i for i, key in enumerate(keys) if key not in searched]
            searched.update(keys)
            if not fresh:
                continue
            f, f_near = stage("refine", h, n_lev, C[fresh], todo, C_level[fresh])
            gain, searched_any = max(gain, stages[-1]["gain_pts"]), True
            found.append(f)
            found_near.append(f_near)
        if not searched_any and not at_step:
            break
        found, found_near = np.unique(np.concatenate(found)), np.unique(np.concatenate(found_near))
        at_step.append(found)
        near_step.append(found_near)
        rounds += 1
        if gain >= REFINE_MIN_GAIN and rounds < REFINE_ROUNDS_PER_STEP and len(found) + len(found_near):
            seeds, near = [found], [found_near]  # spread at this step from the tips that found something
            continue
        descend = lev < near_levels and any(len(x) for x in near_step)
        if gain < REFINE_MIN_GAIN and rounds == 1 and not descend:
            break  # a finer step found nothing (and no near miss is left to descend from): converged
        # refine around every tip that found something, and the best near misses
        seeds, near, lev, rounds, at_step, near_step = at_step, near_step, lev + 1, 0, [], []
    cov = CoverageMap(samples, obs.observed.copy(), obs.weight.copy(), obs.certified * n_rolls)
    return BoundSearch(cov, stages, time.perf_counter() - t0, step, n0, obs.certified, obs.refused,
                       float(scope.optics_deg), obs.w_pos, obs.w_shaft, obs.w_roll)


def _unfound(obs: _Observations, n_per: np.ndarray) -> np.ndarray:
    """Per structure (shape (S,)): the search sees less than :data:`NEAR_MISS_FOUND` of its samples."""
    return np.bincount(obs.structure[obs.observed], minlength=len(n_per)) < NEAR_MISS_FOUND * n_per


def _near_miss_seeds(obs: _Observations, n_per: np.ndarray, base: int) -> np.ndarray:
    """Global ids of the tips (from ``base`` on) with the most near misses of each structure (refinement seeds).

    Per structure, the :data:`NEAR_MISS_SEEDS` tips that near-missed the most of its
    unseen samples, at least :data:`NEAR_MISS_MIN_FRACTION` of them (see :class:`_Observations`).

    Parameters
    ----------
    obs : _Observations
        Its near misses since the last call are taken.
    n_per : ndarray of int, shape (S,)
        Samples per structure.
    """
    gid, st, n = obs.take_near_misses()
    keep = (gid >= base) & (n >= NEAR_MISS_MIN_FRACTION * n_per[st]) & _unfound(obs, n_per)[st]
    gid, st, n = gid[keep], st[keep], n[keep]
    order = np.lexsort((-n, st))  # by structure, most near misses first
    gid, st = gid[order], st[order]
    rank = np.arange(len(st)) - np.searchsorted(st, st)
    return np.unique(gid[rank < NEAR_MISS_SEEDS])


def _frontier(samples, obs: _Observations, kind: str = "frontier") -> np.ndarray:
    """Samples a later stage can change, shape (N,) bool.

    ``frontier``: the unseen within :data:`FRONTIER_MM` of a seen one and the rare seen
    ones; ``near``: the unseen near-missed samples of the structures not found yet (what a
    tip had in view: a neighbour of it may see them); ``boundary``: both.
    """
    from scipy.spatial import cKDTree

    seen = obs.observed
    near = obs.missed & ~seen & _unfound(obs, np.maximum(np.bincount(obs.structure, minlength=obs.n_structures), 1))[
        obs.structure]
    if kind == "near":
        return near
    mask = (obs.count > 0) & (obs.count <= REFINE_RARE)
    if kind == "boundary":
        mask |= near
    unseen = np.flatnonzero(~seen)
    if seen.any() and len(unseen):
        d, _ = cKDTree(samples.points_mm[seen]).query(samples.points_mm[unseen], distance_upper_bound=FRONTIER_MM)
        mask[unseen[np.isfinite(d)]] = True
    return mask


_OFFSETS = np.array(list(np.ndindex(3, 3, 3)), dtype=float) - 1.0  # the tip itself and its 26 neighbours


def _children(anatomy, side: Side, d_min: float, seeds_mm: np.ndarray, seed_level: np.ndarray,
              h_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """The ``h_mm`` neighbourhoods of the seeds that lie in the side's airway with tip clearance.

    A seed on a boundary layer (``seed_level`` finite) has its neighbours moved
    back onto that layer along the SDF gradient: the search spreads along the
    wall it hugs.

    Returns
    -------
    tips : ndarray, shape (C, 3)
    level : ndarray, shape (C,)
        The layer of each (NaN: none).
    """
    if not len(seeds_mm):
        return np.zeros((0, 3)), np.zeros(0)
    C = (seeds_mm[:, None, :] + h_mm * _OFFSETS[None]).reshape(-1, 3)
    lev = np.repeat(seed_level, len(_OFFSETS))
    on = np.flatnonzero(np.isfinite(lev))
    for _ in range(2):
        if len(on):
            g = anatomy.sdf_gradient_at(C[on])
            C[on] -= (anatomy.sdf_at(C[on]) - (d_min + lev[on]))[:, None] * g
    keep = np.sort(np.unique(np.round(C / (h_mm / 4)).astype(np.int64), axis=0, return_index=True)[1])
    C, lev = C[keep], lev[keep]
    ok = _in_airway(anatomy, side, C)
    ok[ok] = anatomy.sdf_at(C[ok]) >= d_min
    return C[ok], lev[ok]


def visibility_upper_bound(anatomy, side: Side, samples, scope, intrinsics, step_mm: float | None = None,
                           n_proposals: int | None = None, *, levels: int | None = None) -> CoverageMap:
    """Coverage map of the union of every feasible pose's view (see module docstring).

    Parameters
    ----------
    step_mm, n_proposals : optional
        Lattice spacing and nostril points (default :data:`DEFAULT_STEP_MM`,
        :data:`DEFAULT_PROPOSALS`, the settings :func:`bound_convergence`
        checks; a sparser search reports the bound too low).
    levels : int, optional
        Most halvings of the refinement step (default :data:`REFINE_LEVELS`).

    Returns
    -------
    CoverageMap
        ``observed`` per sample; ``weight`` the witness pose's observation weight;
        ``n_views`` the certified poses.
    """
    return upper_bound_search(anatomy, side, samples, scope, intrinsics, step_mm, n_proposals, levels=levels).coverage


def bound_convergence(anatomy_view, side: Side, samples, scope, intrinsics, step_mm: float | None = None,
                      n_proposals: int | None = None, *, levels: int | None = None,
                      tolerance_pts: float = CONVERGENCE_TOLERANCE, progress=None) -> dict:
    """The convergence check: the bound at ``(step, n)`` and at ``(step / 2, 2 n)``, per structure.

    Parameters
    ----------
    anatomy_view : Anatomy
        What the bound is computed on (the examination's tissue view).
    side, samples, scope, intrinsics
        As :func:`upper_bound_search`.
    step_mm, n_proposals : optional
        The settings checked (default :data:`DEFAULT_STEP_MM`, :data:`DEFAULT_PROPOSALS`).
    levels : int, optional
        Most refinement halvings (default :data:`REFINE_LEVELS`).
    tolerance_pts : float
        Largest allowed move of a structure's bound, percentage points.
    progress : callable, optional
        Called with one line per stage of either search.

    Returns
    -------
    dict
        ``structures``: per structure key ``{"default", "denser", "difference", "union", "raise"}``
        (percent): the bound at the settings, at the denser ones, denser − default, the
        bound of both searches' poses together and how much the denser search raises
        the default's (union − default, ≥ 0); ``max_abs_difference`` and ``max_raise``;
        ``converged``: no structure's bound moves by more than ``tolerance_pts``
        (``|difference|``, either way); ``converged_union``: the denser poses raise no
        structure by more than ``tolerance_pts``; ``default`` and ``denser``: the
        settings, ``seconds`` (wall), ``positions`` (tips with a candidate shaft),
        ``certified_shafts`` and the ``stages`` of :class:`BoundSearch`.
    """
    step, n = _settings(step_mm, n_proposals)
    runs = {}
    for tag, (s, k) in (("default", (step, n)), ("denser", (step / 2.0, 2 * n))):
        runs[tag] = upper_bound_search(anatomy_view, side, samples, scope, intrinsics, s, k, levels=levels,
                                       progress=progress)
    a, b = runs["default"].by_structure(), runs["denser"].by_structure()
    u = CoverageMap(samples, runs["default"].coverage.observed | runs["denser"].coverage.observed).coverage()
    structures = {key: {"default": round(a[key], 3), "denser": round(b[key], 3), "difference": round(b[key] - a[key], 3),
                        "union": round(u[key], 3), "raise": round(u[key] - a[key], 3)} for key in a}
    worst = max((abs(v["difference"]) for v in structures.values()), default=0.0)
    worst_raise = max((v["raise"] for v in structures.values()), default=0.0)
    return {
        "side": side,
        "structures": structures,
        "max_abs_difference": worst,
        "max_raise": worst_raise,
        "converged": bool(worst <= tolerance_pts),
        "converged_union": bool(worst_raise <= tolerance_pts),
        "tolerance_pts": tolerance_pts,
        **{tag: {"step_mm": r.step_mm, "n_proposals": r.n_proposals, "seconds": round(r.seconds, 2),
                 "positions": r.n_positions, "certified_shafts": r.certified, "stages": r.stages}
           for tag, r in runs.items()},
    }


__all__ = ["DEFAULT_STEP_MM", "DEFAULT_PROPOSALS", "BoundSearch", "bound_convergence", "boundary_positions",
           "feasible_poses", "lattice_positions", "upper_bound_search", "visibility_upper_bound"]
