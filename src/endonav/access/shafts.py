"""Nostril-pivot orientation proposals: which shaft directions a tip position allows.

The scope is rigid and straight, so with the tip at ``p`` the shaft is the
segment from ``p`` back through the nostril opening. The paper finds the
possible shafts with a backward-facing depth camera at the tip that looks
toward the nostril and back-projects the visible opening into shaft
directions. This module computes the geometric equivalent directly:

1. sample points ``q`` of the nostril opening shrunk by the scope radius
   (its shrunk outline and a sunflower spiral filling it, in the opening plane);
2. cast rays from the tip toward each ``q`` against the airway wall
   (``anatomy.wall.mesh``, Embree); an unobstructed ray is a *visible*
   opening point and its reverse ``(p − q)/|p − q|`` a candidate shaft axis
   (distal, nostril → tip);
3. when no opening point is visible (the smoothed wall mesh can cut a corner
   the voxel SDF leaves open), fall back to the *periphery plane*: a dense
   grid over the nostril plane inside the shrunk opening, judged by the SDF
   alone;
4. keep only candidates whose shaft segment from the tip to its nostril-plane
   crossing keeps SDF clearance ≥ ``d_min`` everywhere (one batched trilinear
   SDF sample for all candidates, refined to ¼ voxel where the coarse samples
   cannot certify the interval, using that the trilinear SDF changes by at
   most √3 mm per mm);
5. and whose first ``FACE_CHECK_MM`` of shaft outside the nostril plane keep
   ``d_min`` from the face (nose tip, columella, lip), where the anatomy labels
   the air in front of the face (``exterior``): a steeply tilted scope passes
   the nostril but its outer shaft can lie on the upper lip.

A tip outside the nostril plane (entry and exit, in the exterior slab) has
one proposal: the shaft along the inward nostril axis, kept when its
crossing lies in the shrunk opening and the segment from the tip to that
crossing keeps ``d_min`` (the same certified test).

:func:`camera_shaft_proposals` takes the paper's route literally with the
backward fisheye depth camera of :mod:`endonav.camera.backward` (one image
per tip, slower); both routes apply the same shaft clearance test.

Roll is resolved by continuity with a previous ``roll_up`` when given, else
by the image-up convention (``roll_up`` as close as possible to the anatomy's
up, the roof, +z superior in RAS); for an angled (30°) scope a few rolls
around that are enumerated because roll then changes the view direction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from endonav.access.clearance import certified_min_sdf, face_clear
from endonav.access.context import SideContext
from endonav.anatomy.ontology import Side
from endonav.endoscope.frames import ROOF_UP, roll_candidates
from endonav.endoscope.scope import Endoscope, ScopePose
from endonav.errors import EndoNavError



@dataclass(frozen=True)
class ShaftProposals:
    """Feasible shaft axes at one tip position.

    Attributes
    ----------
    p_tip_mm : ndarray, shape (3,)
    shaft_axes : ndarray, shape (K, 3)
        Unit distal shaft directions (nostril → tip).
    crossing_mm : ndarray, shape (K, 3)
        Where each shaft crosses the nostril plane.
    clearance_mm : ndarray, shape (K,)
        Minimum SDF sampled along each shaft from the tip to its crossing.
    source : {"boundary", "periphery", "camera", "outside", "none"}
        How they were found: visible nostril opening (ray cast), the
        periphery-plane fallback, the backward depth camera
        (:func:`camera_shaft_proposals`), the tip outside the nostril, or nothing feasible.
    n_tested : int
        Candidate directions examined.
    """

    p_tip_mm: np.ndarray
    shaft_axes: np.ndarray
    crossing_mm: np.ndarray
    clearance_mm: np.ndarray
    source: str
    n_tested: int

    def __len__(self) -> int:
        return len(self.shaft_axes)

    def to_json(self) -> dict:
        return {
            "p_tip_mm": [float(v) for v in self.p_tip_mm],
            "shaft_axes": np.round(self.shaft_axes, 6).tolist(),
            "crossing_mm": np.round(self.crossing_mm, 4).tolist(),
            "clearance_mm": np.round(self.clearance_mm, 4).tolist(),
            "source": self.source,
            "n_tested": self.n_tested,
        }


def opening_samples(anatomy, side: Side, margin_mm: float, n_max: int = 64,
                    periphery: bool = False) -> np.ndarray:
    """Points of the nostril opening shrunk by ``margin_mm``, in its plane, shape (S, 3).

    ``periphery=False``: the shrunk outline (the boundary the backward camera
    sees, ¼ of the points) and a sunflower spiral filling it, ``n_max`` in all.
    ``periphery=True``: a dense square grid over the plane kept inside the
    shrunk opening (the fallback).
    """
    key = ("nostril_opening_samples", side, round(margin_mm, 6), n_max, periphery)
    return anatomy.derived(key, lambda: _opening_samples(anatomy.nostrils[side], margin_mm, n_max, periphery))


def _opening_samples(nostril, margin_mm: float, n_max: int, periphery: bool) -> np.ndarray:
    """:func:`opening_samples` of one nostril (uncached)."""
    c = nostril.center_mm
    u, v = nostril.plane_basis()
    rel = nostril.outline_mm - c
    rim2 = np.stack([rel @ u, rel @ v], axis=1)  # outline in plane coordinates
    if not periphery:
        # The shrunk rim (the boundary the backward camera sees) and a sunflower
        # spiral filling the shrunk opening evenly, scaled to the rim at each angle.
        r = np.linalg.norm(rim2, axis=1)
        ang = np.arctan2(rim2[:, 1], rim2[:, 0])
        order = np.argsort(ang)
        ang, r = ang[order], r[order]
        n_rim = max(8, n_max // 4)
        n_in = max(1, n_max - n_rim)
        a_rim = np.linspace(-np.pi, np.pi, n_rim, endpoint=False)
        k = np.arange(n_in)
        a_in = np.mod(k * np.pi * (3.0 - math.sqrt(5.0)), 2 * np.pi) - np.pi
        f_in = np.sqrt((k + 0.5) / n_in)
        a = np.concatenate([a_rim, a_in])
        f = np.concatenate([np.ones(n_rim), f_in])
        rad = np.maximum(np.interp(a, ang, r, period=2 * np.pi) - margin_mm, 0.0) * f
        pts2 = np.stack([rad * np.cos(a), rad * np.sin(a)], axis=1)
    else:
        ext = np.abs(rim2).max()
        g = np.linspace(-ext, ext, 25)
        pts2 = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    pts = c + pts2[:, :1] * u + pts2[:, 1:] * v
    inside = nostril.contains(pts, margin_mm)
    return pts[inside] if inside.any() else c[None]


def shaft_proposals_batch(ctx: SideContext, p_tips_mm: np.ndarray, n_max: int = 64,
                          max_tilt_deg: float = 80.0) -> list[ShaftProposals]:
    """:func:`shaft_proposals` for many tip positions with one ray cast and one SDF batch.

    Parameters
    ----------
    ctx : SideContext
        Anatomy, side, scope and clearance ``d_min``.
    p_tips_mm : ndarray, shape (N, 3)
    max_tilt_deg : float
        Largest angle between the shaft and the inward nostril axis (the face
        limits how far a straight scope can tilt in the nostril).

    Returns
    -------
    list of ShaftProposals, length N
    """
    anatomy, side, scope, clearance_mm = ctx.anatomy, ctx.side, ctx.scope, ctx.clearance_mm
    if side not in anatomy.nostrils:
        raise EndoNavError(f"this anatomy has no {side} nostril; it has: {', '.join(anatomy.nostrils) or 'none'}")
    nostril = anatomy.nostrils[side]
    P = np.atleast_2d(np.asarray(p_tips_mm, dtype=float))
    inward = -nostril.normal
    heights = (P - nostril.center_mm) @ nostril.normal
    phi_tip = anatomy.sdf_at(P)
    results: list[ShaftProposals | None] = [None] * len(P)
    empty3 = np.zeros((0, 3))

    def _none(i, n_tested=0):
        return ShaftProposals(P[i].copy(), empty3, empty3, np.zeros(0), "none", n_tested)

    # Tips outside the opening plane: the shaft lies along the nostril axis,
    # certified like the inside ones on the segment from the tip to its crossing.
    clear = phi_tip >= clearance_mm
    outside = np.flatnonzero(clear & (heights >= -1e-6))
    for i in np.flatnonzero(~clear):
        results[i] = _none(i)
    if len(outside):
        Q = P[outside] - heights[outside, None] * nostril.normal
        passes = nostril.contains(Q, scope.radius_mm)
        mins, ok = certified_min_sdf(anatomy, P[outside], Q, clearance_mm)
        ok &= face_clear(ctx, P[outside], np.repeat(inward[None], len(outside), 0))
        for i, q, m, good in zip(outside, Q, mins, passes & ok):
            results[i] = (ShaftProposals(P[i].copy(), inward[None].copy(), q[None], np.array([m]), "outside", 1)
                          if good else _none(i, 1))
    inside_idx = np.flatnonzero(clear & (heights < -1e-6)).tolist()
    if not inside_idx:
        return results  # type: ignore[return-value]

    cos_tilt = math.cos(math.radians(max_tilt_deg))

    def _evaluate(idx: list[int], samples: np.ndarray, cast: bool):
        """Candidates tip × sample → (tip index, axis, crossing, clearance) that pass."""
        T = P[idx]
        d = T[:, None, :] - samples[None, :, :]  # crossing → tip: the distal axis
        dist = np.linalg.norm(d, axis=2)
        axes = d / np.maximum(dist, 1e-12)[..., None]
        tip_i = np.repeat(np.arange(len(idx)), len(samples))
        axes_f = axes.reshape(-1, 3)
        q_f = np.broadcast_to(samples[None], d.shape).reshape(-1, 3)
        dist_f = dist.reshape(-1)
        keep = (axes_f @ inward) >= cos_tilt
        visible = keep.copy()
        if cast and keep.any():
            from endonav.camera.rays import caster_for  # lazily: trimesh/Embree

            hits = caster_for(anatomy).cast(T[tip_i[keep]], -axes_f[keep])
            vis = hits.distance_mm >= dist_f[keep] - 1e-3
            visible[np.flatnonzero(keep)] = vis
        cand = np.flatnonzero(visible)
        mins, ok = certified_min_sdf(anatomy, T[tip_i[cand]], q_f[cand], clearance_mm)
        ok[ok] = face_clear(ctx, q_f[cand[ok]], axes_f[cand[ok]])
        good = cand[ok]
        return tip_i, axes_f, q_f, visible, good, dict(zip(cand[ok].tolist(), mins[ok].tolist()))

    samples = opening_samples(anatomy, side, scope.radius_mm, n_max)
    tip_i, axes_f, q_f, visible, good, mins = _evaluate(inside_idx, samples, cast=True)
    any_visible = np.zeros(len(inside_idx), dtype=bool)
    any_visible[np.unique(tip_i[visible])] = True
    fallback = []
    for j, i in enumerate(inside_idx):
        sel = good[tip_i[good] == j]
        if any_visible[j]:
            results[i] = ShaftProposals(P[i].copy(), axes_f[sel], q_f[sel], np.array([mins[s] for s in sel]),
                                        "boundary" if len(sel) else "none", len(samples))
        else:
            fallback.append(i)
    if fallback:
        plane = opening_samples(anatomy, side, scope.radius_mm, n_max, periphery=True)
        tip_i, axes_f, q_f, _, good, mins = _evaluate(fallback, plane, cast=False)
        for j, i in enumerate(fallback):
            sel = good[tip_i[good] == j]
            if len(sel) > n_max:  # evenly thinned, keeping the spread of directions
                sel = sel[np.linspace(0, len(sel) - 1, n_max).round().astype(int)]
            results[i] = ShaftProposals(P[i].copy(), axes_f[sel], q_f[sel], np.array([mins[s] for s in sel]),
                                        "periphery" if len(sel) else "none", len(plane))
    return results  # type: ignore[return-value]


def camera_shaft_proposals(ctx: SideContext, p_tip_mm, n_max: int = 64, fov_deg: float = 150.0,
                           resolution: int = 48) -> ShaftProposals:
    """The paper's route: back-project the backward depth camera's view of the nostril.

    The fisheye camera at the tip (:func:`endonav.camera.backward.backward_view`)
    marks the pixels whose ray leaves through the opening (by the scope
    radius) before meeting tissue; their reversed rays are candidate shaft
    axes, thinned evenly to ``n_max``, and kept when the SDF along the shaft
    keeps ``clearance_mm``. When no pixel sees the opening, the
    periphery-plane fallback of :func:`shaft_proposals` is used. Slower than
    the batched geometric route (one image per tip), so the planner uses that.
    """
    anatomy, side, scope, clearance_mm = ctx.anatomy, ctx.side, ctx.scope, ctx.clearance_mm
    from endonav.camera.backward import backward_view

    p = np.asarray(p_tip_mm, dtype=float).reshape(3)
    nostril = anatomy.nostrils[side]
    if float(anatomy.sdf_at(p[None])[0]) < clearance_mm or (p - nostril.center_mm) @ nostril.normal >= 0:
        return shaft_proposals(ctx, p, n_max)
    view = backward_view(anatomy, p, nostril, fov_deg=fov_deg, resolution=resolution, margin_mm=scope.radius_mm)
    axes, q = view.shaft_axes(), view.crossings_mm()
    if len(axes) == 0:
        return shaft_proposals(ctx, p, n_max)
    if len(axes) > n_max:
        keep = np.linspace(0, len(axes) - 1, n_max).round().astype(int)
        axes, q = axes[keep], q[keep]
    mins, ok = certified_min_sdf(anatomy, np.repeat(p[None], len(q), 0), q, clearance_mm)
    ok &= face_clear(ctx, q, axes)
    return ShaftProposals(p.copy(), axes[ok], q[ok], mins[ok], "camera" if ok.any() else "none", len(q))


def shaft_proposals(ctx: SideContext, p_tip_mm, n_max: int = 64, max_tilt_deg: float = 80.0) -> ShaftProposals:
    """Feasible shaft axes through the ``side`` nostril for a tip at ``p_tip_mm``.

    Parameters
    ----------
    ctx : SideContext
        The anatomy, the nostril (side), the scope (its radius shrinks the opening) and ``d_min``,
        the SDF required along the whole shaft inside the anatomy.
    p_tip_mm : array_like, shape (3,)
    n_max : int
        About how many opening points to test (the most proposals returned).
    """
    return shaft_proposals_batch(ctx, np.asarray(p_tip_mm, dtype=float).reshape(1, 3), n_max, max_tilt_deg)[0]


def poses_from_shafts(props: ShaftProposals, scope: Endoscope, prev_roll_up=None, up=ROOF_UP,
                      n_rolls: int | None = None) -> list[ScopePose]:
    """Scope poses for each proposed shaft axis (several rolls each for angled optics)."""
    if n_rolls is None:
        n_rolls = 1 if scope.optics_deg == 0 else 6
    axes, rolls = roll_candidates(props.shaft_axes, n_rolls, prev_roll_up, up)
    return [ScopePose(props.p_tip_mm.copy(), z, r, scope.optics_deg) for z, r in zip(axes, rolls)]


def orientation_proposals(ctx: SideContext, p_tip_mm, n_max: int = 64, prev_roll_up=None, up=ROOF_UP,
                          n_rolls: int | None = None) -> list[ScopePose]:
    """Feasible scope poses at a tip position: shaft through the nostril with clearance, roll resolved.

    Parameters
    ----------
    prev_roll_up : array_like, shape (3,), optional
        Roll of the previous pose, carried over for continuity.
    up : array_like, shape (3,)
        The anatomy's up (roof) for the image-up convention when there is no previous roll.
    n_rolls : int, optional
        Rolls enumerated per shaft (default 1 for 0° optics, 6 for angled optics).

    Returns
    -------
    list of ScopePose
        Empty when no straight shaft through the nostril reaches the tip with clearance.
    """
    scope = ctx.scope
    props = shaft_proposals(ctx, p_tip_mm, n_max)
    return poses_from_shafts(props, scope, prev_roll_up, up, n_rolls)


def probe_nodes(ctx: SideContext, nodes: np.ndarray, n_proposals: int) -> None:
    """Find out, for the free-space nodes not yet known, whether any straight shaft through the nostril reaches them.

    The answers go into ``ctx.shaft_status(n_proposals)`` (1 reached, −1 not).

    Parameters
    ----------
    ctx : SideContext
    nodes : ndarray of int, shape (M,)
    n_proposals : int
        Opening points tested per node.
    """
    status = ctx.shaft_status(n_proposals)
    unknown = nodes[status[nodes] == 0]
    if len(unknown):
        props = shaft_proposals_batch(ctx, ctx.free_space.nodes_mm[unknown], n_proposals)
        status[unknown] = np.where([len(p) > 0 for p in props], 1, -1)


def node_shafts(ctx: SideContext, nodes, n_proposals: int) -> list[np.ndarray]:
    """Feasible shaft axes at free-space nodes, computed once per node and kept in the context.

    Parameters
    ----------
    ctx : SideContext
    nodes : array_like of int, shape (M,)
    n_proposals : int
        Opening points tested per node.

    Returns
    -------
    list of ndarray, each shape (K_i, 3)
    """
    per = ctx.shaft_axes_cache.setdefault(int(n_proposals), {})
    nodes = [int(n) for n in nodes]
    todo = sorted({n for n in nodes if n not in per})
    if todo:
        props = shaft_proposals_batch(ctx, ctx.free_space.nodes_mm[todo], n_proposals)
        status = ctx.shaft_status(n_proposals)
        for n, pr in zip(todo, props):
            per[n] = pr.shaft_axes
            if len(pr):  # what is known is shared with the planner's lazy reachability
                status[n] = 1
    return [per[n] for n in nodes]
