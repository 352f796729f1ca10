"""The narrowest point on the way from a nostril to a goal: the bottleneck of the airway.

A ball of radius ``ρ`` (a scope's tip) can move from the nostril to the goal
when a chain of 26-adjacent voxels of the side's airway joins them on which
the signed distance stays ``≥ ρ``. The largest such ``ρ`` is the *maximin*
(bottleneck, widest-path) value of the distance field between the two: the
passage's free radius at its narrowest point, the radius of the largest
sphere that passes. :func:`narrowest_passage` computes it on the voxels and
names the voxel where it is attained.

Method
------
The value is found by a binary search over the field's distinct values in the
side's airway: at a threshold ``t`` the voxels with ``field ≥ t`` are labelled
(:func:`scipy.ndimage.label`, 26-connectivity) and the nostril and the goal
are joined when they share a label. That is exact on the voxels (the
maximin between two voxels is one of the field's values) and takes
``log₂(#values)`` labellings, about 12 on a 5 M-voxel head. At the maximin
``t*`` the voxels ``> t*`` no longer join the ends; the voxels ``= t*`` form
clusters, and the clusters a route from the nostril to the goal must cross
are the bottleneck. The route is the fewest-hops chain of ``> t*`` components
and ``= t*`` clusters from the nostril to the goal; the point reported is
the voxel nearest the centroid of the first cluster on it (the first
narrowing the scope meets; in a uniform tube, the middle of the tube).

Two fields
----------
``free_radius_mm`` is the maximin of the *real* airway distance
(:attr:`Anatomy.sdf` of the head, or of the base of a tissue view): how wide
the passage is. ``navigable_mm`` is the maximin of the field the planner
tests, the ``sdf`` of the anatomy handed in (on a planner's tissue view
:func:`~endonav.access.tissue.tissue_view`, the navigable field ψ + 0.4 of
the safety model; on a plain anatomy the real distance again). A scope of
radius ``r`` planned with margin ``m`` passes the narrowest point, at the
voxels, exactly when ``r + m ≤ navigable_mm``: the planner's rule
``sdf ≥ radius + margin``. (The planner's lattice subsamples the voxels, so
this is necessary for a plan, not sufficient; the refusal messages of
:mod:`~endonav.access.freespace` check the scope they name on the lattice.)

The way
-------
From the nostril: the airway voxel on the nostril's outward axis, 10 mm in
front of the opening's centre (or nearer, down to the centre itself, when that
is not the side's air). To the goal: the voxel under ``goal_mm``; without a
goal, through the nose: to any voxel of the shared ``nasopharynx`` when the
head has one, else to any airway voxel within 5 mm of the side's deepest
point behind the nostril (along the inward normal).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse import csgraph

from endonav.access.tissue import PLANNER_MARGIN_MM
from endonav.anatomy.contact import tissue_base
from endonav.anatomy.ontology import Side
from endonav.endoscope.catalogue import DIAMETERS_MM
from endonav.errors import EndoNavError

__all__ = ["Bottleneck", "narrowest_passage"]

_S26 = np.ones((3, 3, 3), dtype=bool)
_OFFSETS26 = np.array([o for o in np.ndindex(3, 3, 3) if o != (1, 1, 1)]) - 1
_SEED_DISTANCES_MM = (10.0, 5.0, 2.0, 0.5, 0.0)  # in front of the nostril centre, first one in the airway
_DEEPEST_MM = 5.0  # without a nasopharynx: the target is the airway this close to the deepest point


@dataclass(frozen=True, eq=False)
class Bottleneck:
    """The narrowest point on the way from a nostril to a goal.

    Attributes
    ----------
    side : {"left", "right"}
    position_mm : ndarray, shape (3,)
        World (RAS) mm of the narrowest point of the real airway (a voxel centre).
    free_radius_mm : float
        The passage's free radius there: the maximin of the real airway distance between the
        nostril and the goal (the largest sphere that passes).
    navigable_mm : float
        The maximin of the planner's field (``anatomy.sdf`` of the anatomy given); equal to
        ``free_radius_mm`` for a plain anatomy.
    navigable_position_mm : ndarray, shape (3,)
        Where the planner's field attains it (``position_mm`` for a plain anatomy).
    goal_mm : ndarray, shape (3,), or None
        The goal asked for (None: through the nose).
    target_mm : ndarray, shape (3,)
        Where the way ends: the goal's voxel, or the best-placed voxel of the target region.
    tissue : bool
        Whether the planner's field is a tissue view's (the safety model's navigable field).
    compute_s : float
        Time taken, seconds.
    """

    side: Side
    position_mm: np.ndarray
    free_radius_mm: float
    navigable_mm: float
    navigable_position_mm: np.ndarray
    goal_mm: np.ndarray | None
    target_mm: np.ndarray
    tissue: bool
    compute_s: float = 0.0

    def largest_radius_mm(self, margin_mm: float = PLANNER_MARGIN_MM) -> float:
        """Largest scope radius that passes the narrowest point with ``margin_mm`` (may be < 0)."""
        return float(self.navigable_mm - margin_mm)

    def fits(self, radius_mm: float, margin_mm: float = PLANNER_MARGIN_MM) -> bool:
        """Whether a ``radius_mm`` scope with ``margin_mm`` passes at the voxels (``r + m ≤ navigable``)."""
        return float(radius_mm) + float(margin_mm) <= self.navigable_mm + 1e-6

    def fitting_diameters_mm(self, margin_mm: float = PLANNER_MARGIN_MM) -> tuple[float, ...]:
        """The catalogue's diameters (:data:`~endonav.endoscope.catalogue.DIAMETERS_MM`) that pass, largest first."""
        return tuple(sorted((d for d in DIAMETERS_MM if self.fits(0.5 * d, margin_mm)), reverse=True))

    def describe(self, margin_mm: float = PLANNER_MARGIN_MM) -> str:
        """One clause naming the point, its free radius and the largest scope radius the way lets through."""
        p = self.position_mm
        s = (f"the narrowest point on the way is at ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm (RAS), "
             f"where the passage's free radius is {self.free_radius_mm:.2f} mm")
        q = self.navigable_position_mm
        where = "" if np.linalg.norm(q - p) <= 1.5 else \
            f" (its tightest point for the planner is at ({q[0]:.1f}, {q[1]:.1f}, {q[2]:.1f}) mm)"
        model = " under the safety model" if self.tissue else ""
        return s + (f"; with a margin of {margin_mm:.2f} mm{model} it lets a scope radius of at most "
                    f"{self.largest_radius_mm(margin_mm):.2f} mm through{where}")

    def to_json(self) -> dict:
        return {"side": self.side, "position_mm": [float(v) for v in self.position_mm],
                "free_radius_mm": float(self.free_radius_mm), "navigable_mm": float(self.navigable_mm),
                "navigable_position_mm": [float(v) for v in self.navigable_position_mm],
                "goal_mm": None if self.goal_mm is None else [float(v) for v in self.goal_mm],
                "target_mm": [float(v) for v in self.target_mm], "tissue": bool(self.tissue),
                "compute_s": float(self.compute_s)}


def narrowest_passage(anatomy, side: Side, goal_mm=None) -> Bottleneck:
    """The narrowest point of the ``side`` airway on the way from its nostril to ``goal_mm``.

    Parameters
    ----------
    anatomy : Anatomy
        A head, or a planner's tissue view of one (then the real distance is read on its base and
        the planner's field on the view).
    side : {"left", "right"}
    goal_mm : array_like, shape (3,), optional
        World (RAS) mm of the goal; None for the way through the nose (see the module docstring).

    Returns
    -------
    Bottleneck
        Built once per anatomy, side and goal (held by the anatomy).

    Raises
    ------
    EndoNavError
        The side has no nostril, the goal is not in the side's airway, or no chain of the side's air
        joins the nostril to the goal.
    """
    goal = None if goal_mm is None else np.asarray(goal_mm, dtype=float).reshape(3)
    key = ("narrowest_passage", side, None if goal is None else tuple(np.round(goal, 6)))
    return anatomy.derived(key, lambda: _narrowest_passage(anatomy, side, goal))


def _narrowest_passage(anatomy, side: Side, goal: np.ndarray | None) -> Bottleneck:
    t0 = time.perf_counter()
    base = tissue_base(anatomy)[0]
    if side not in base.nostrils:
        raise EndoNavError(f"this anatomy has no {side} nostril; it has: {', '.join(base.nostrils) or 'none'}")
    region = base.air_mask(side)
    if not region.any():
        raise EndoNavError(f"this anatomy has no {side} airway")
    # Work inside the airway's bounding box (one voxel of padding keeps 26-neighbours in range).
    nz = np.argwhere(region)
    lo = np.maximum(nz.min(axis=0) - 1, 0)
    hi = np.minimum(nz.max(axis=0) + 2, region.shape)
    box = tuple(slice(int(a), int(b)) for a, b in zip(lo, hi))
    region = region[box]
    shape = np.array(region.shape)

    def voxel(p_mm) -> tuple | None:
        ijk = np.rint(base.world_to_voxel(np.asarray(p_mm, dtype=float)[None])[0]).astype(np.int64) - lo
        if np.any(ijk < 0) or np.any(ijk >= shape) or not region[tuple(ijk)]:
            return None
        return tuple(int(v) for v in ijk)

    nos = base.nostrils[side]
    c, n = np.asarray(nos.center_mm, dtype=float), np.asarray(nos.normal, dtype=float)
    seed = next((v for v in (voxel(c + d * n) for d in _SEED_DISTANCES_MM) if v is not None), None)
    if seed is None:
        raise EndoNavError(f"the {side} nostril's centre is not in the {side} airway")
    target = np.zeros(region.shape, dtype=bool)
    if goal is not None:
        g = voxel(goal)
        if g is None:
            raise EndoNavError(f"({goal[0]:.1f}, {goal[1]:.1f}, {goal[2]:.1f}) mm is not in the {side} airway")
        target[g] = True
    elif base.has("nasopharynx"):
        target = region & base.mask("nasopharynx")[box]
    if not target.any():
        idx = np.argwhere(region)
        depth = -(base.voxel_to_world(idx + lo) - c) @ n
        deep = idx[depth >= depth.max() - _DEEPEST_MM]
        target[tuple(deep.T)] = True

    def world(ijk) -> np.ndarray:
        return base.voxel_to_world(np.asarray(ijk, dtype=float)[None] + lo)[0]

    what = f"the {side} nostril and " + ("the goal" if goal is not None else "the back of the nose")
    real_v, real_at, real_end = _maximin(base.sdf[box], region, seed, target, what)
    tissue = anatomy is not base
    if tissue:
        nav_v, nav_at, _ = _maximin(anatomy.sdf[box], region, seed, target, what)
    else:
        nav_v, nav_at = real_v, real_at
    return Bottleneck(side, world(real_at), real_v, nav_v, world(nav_at), goal, world(real_end), tissue,
                      time.perf_counter() - t0)


def _maximin(field: np.ndarray, region: np.ndarray, seed: tuple, target: np.ndarray, what: str
             ) -> tuple[float, tuple, tuple]:
    """Maximin value of ``field`` over 26-connected chains of ``region`` from ``seed`` to any ``target`` voxel.

    Returns
    -------
    value : float
    at : tuple of int
        The bottleneck voxel (see the module docstring).
    end : tuple of int
        The target voxel the way reaches with the most room.
    """
    f = np.asarray(field, dtype=np.float32)
    reach = target & region
    values = np.unique(f[region])
    top = min(float(f[seed]), float(f[reach].max()))
    values = values[values <= top]

    def joined(t) -> np.ndarray | None:
        lab, _ = ndimage.label(region & (f >= t), _S26)
        a = lab[seed]
        if a == 0:
            return None
        hit = reach & (lab == a)
        return hit if hit.any() else None

    if len(values) == 0 or joined(values[0]) is None:
        raise EndoNavError(f"no chain of airway voxels joins {what}")
    lo, hi = 0, len(values) - 1  # joined at values[lo]; find the largest joined index
    if joined(values[hi]) is not None:
        lo = hi
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if joined(values[mid]) is not None:
            lo = mid
        else:
            hi = mid
    t = values[lo]
    hit = joined(t)
    hit_idx = np.argwhere(hit)
    end = tuple(int(v) for v in hit_idx[int(np.argmax(f[tuple(hit_idx.T)]))])
    return float(t), _bridge(f, region, seed, hit, t), end


def _bridge(f: np.ndarray, region: np.ndarray, seed: tuple, reach: np.ndarray, t: np.float32) -> tuple:
    """The bottleneck voxel at the maximin ``t``: centre of the first ``= t`` cluster a route must cross."""
    up_lab, n_up = ndimage.label(region & (f > t), _S26)
    s_mask = region & (f == t)
    s_lab, n_s = ndimage.label(s_mask, _S26)
    s_idx = np.argwhere(s_mask)
    shape = np.array(f.shape)
    # Which > t components each = t cluster touches (26-neighbours of its voxels).
    pairs = []
    for o in _OFFSETS26:
        q = s_idx + o
        ok = np.all((q >= 0) & (q < shape), axis=1)
        u = up_lab[tuple(q[ok].T)]
        keep = u > 0
        pairs.append(np.stack([s_lab[tuple(s_idx[ok][keep].T)], u[keep]], axis=1))
    pairs = np.unique(np.concatenate(pairs), axis=0) if pairs else np.zeros((0, 2), np.int64)
    # Nodes: > t components 0 … n_up − 1, clusters n_up … n_up + n_s − 1, source, sink.
    src, snk = n_up + n_s, n_up + n_s + 1
    rows = [n_up + pairs[:, 0] - 1]
    cols = [pairs[:, 1] - 1]
    start = up_lab[seed] - 1 if up_lab[seed] > 0 else n_up + s_lab[seed] - 1
    rows.append(np.array([src]))
    cols.append(np.array([start]))
    ends = np.unique(np.concatenate([up_lab[reach][up_lab[reach] > 0] - 1,
                                     n_up + s_lab[reach][s_lab[reach] > 0] - 1]))
    rows.append(np.full(len(ends), snk))
    cols.append(ends)
    r, c = np.concatenate(rows).astype(np.int64), np.concatenate(cols).astype(np.int64)
    g = sparse.coo_matrix((np.ones(len(r)), (r, c)), shape=(snk + 1, snk + 1)).tocsr()
    _, pred = csgraph.breadth_first_order(g, src, directed=False, return_predecessors=True)
    route = [snk]
    while route[-1] != src:
        route.append(int(pred[route[-1]]))
        if route[-1] < 0:  # cannot happen at the maximin: the ends are joined through ≥ t voxels
            raise EndoNavError("bottleneck: the route through the narrowest clusters was lost")
    clusters = [k - n_up + 1 for k in route[::-1] if n_up <= k < n_up + n_s]
    members = np.argwhere(s_lab == clusters[0])
    centre = members.mean(axis=0)
    return tuple(int(v) for v in members[int(np.argmin(np.linalg.norm(members - centre, axis=1)))])
