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
import weakref
from dataclasses import dataclass

import numpy as np

from endonav.endoscope.scope import Endoscope, ScopePose
from endonav.errors import EndoNavError

ROOF_UP = np.array([0.0, 0.0, 1.0])  # RAS superior: the image-up convention's reference

#: Length of shaft outside the nostril plane kept clear of the face, mm (the nose tip and the lip lie
#: within it; the execution monitor checks the same length).
FACE_CHECK_MM = 20.0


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


# ----------------------------------------------------------------- caches
_SAMPLES: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def opening_samples(anatomy, side: str, margin_mm: float, n_max: int = 64,
                    periphery: bool = False) -> np.ndarray:
    """Points of the nostril opening shrunk by ``margin_mm``, in its plane, shape (S, 3).

    ``periphery=False``: the shrunk outline (the boundary the backward camera
    sees, ¼ of the points) and a sunflower spiral filling it, ``n_max`` in all.
    ``periphery=True``: a dense square grid over the plane kept inside the
    shrunk opening (the fallback).
    """
    key = (side, round(margin_mm, 6), n_max, periphery)
    per = _SAMPLES.setdefault(anatomy, {})
    if key in per:
        return per[key]
    nostril = anatomy.nostrils[side]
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
    pts = pts[inside] if inside.any() else c[None]
    per[key] = pts
    return pts


def certified_min_sdf(anatomy, a_mm: np.ndarray, b_mm: np.ndarray, clearance_mm: float,
                       coarse_mm: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Minimum sampled SDF on segments ``a → b`` and whether ``φ ≥ clearance`` holds all along.

    Coarse samples every ``coarse_mm``; an interval between two coarse samples
    is refined at ¼ voxel only when the Lipschitz bound ``(φ_i + φ_j − √3 h)/2``
    cannot certify it.

    Returns
    -------
    min_mm : ndarray, shape (M,)
    ok : ndarray of bool, shape (M,)
    """
    a = np.atleast_2d(a_mm)
    b = np.atleast_2d(b_mm)
    m = len(a)
    if m == 0:
        return np.zeros(0), np.zeros(0, dtype=bool)
    length = np.linalg.norm(b - a, axis=1)
    n = np.maximum(1, np.ceil(length / coarse_mm).astype(int))
    seg = np.repeat(np.arange(m), n + 1)
    first = np.concatenate([[0], np.cumsum(n + 1)[:-1]])
    k = np.arange(len(seg)) - first[seg]
    t = k / n[seg]
    pts = a[seg] + t[:, None] * (b - a)[seg]
    phi = anatomy.sdf_at(pts)
    out = np.minimum.reduceat(phi, first)  # each segment's samples are one contiguous run
    ok = out >= clearance_mm
    # Intervals (sample s, s+1 of the same segment) the bound cannot certify.
    h = (length / n)[seg[:-1]]
    same = seg[1:] == seg[:-1]
    lb = 0.5 * (phi[:-1] + phi[1:] - math.sqrt(3.0) * h)
    unsure = np.flatnonzero(same & (lb < clearance_mm) & ok[seg[:-1]])
    if len(unsure):
        fine = 0.25 * float(anatomy.spacing_mm.min())
        q = max(2, int(math.ceil(float(h[unsure].max()) / fine)))
        tt = np.arange(1, q) / q
        p0, p1 = pts[unsure], pts[unsure + 1]
        fpts = p0[:, None, :] + tt[None, :, None] * (p1 - p0)[:, None, :]
        fphi = anatomy.sdf_at(fpts.reshape(-1, 3)).reshape(len(unsure), -1).min(axis=1)
        # ``unsure`` is sorted, so each segment's refined intervals are contiguous too.
        owners, starts = np.unique(seg[unsure], return_index=True)
        out[owners] = np.minimum(out[owners], np.minimum.reduceat(fphi, starts))
        ok = out >= clearance_mm
    return out, ok


def face_clear(anatomy, side: str, crossing_mm: np.ndarray, shaft_axes: np.ndarray, clearance_mm: float,
               length_mm: float = FACE_CHECK_MM) -> np.ndarray:
    """Whether the shaft outside the nostril plane keeps ``clearance_mm`` from the face.

    Parameters
    ----------
    crossing_mm : ndarray, shape (M, 3)
        Where each shaft leaves the nose (its nostril-plane crossing, or the
        tip itself when the tip is outside).
    shaft_axes : ndarray, shape (M, 3)
        Unit distal axes (nostril → tip); the outer shaft runs along ``−axis``.

    Returns
    -------
    ndarray of bool, shape (M,)
        All true when the anatomy has no ``exterior`` label (its outside then
        reads as tissue and cannot be judged). The segment stops where it
        leaves the volume (away from the head).
    """
    a = np.atleast_2d(np.asarray(crossing_mm, dtype=float))
    if not len(a) or not anatomy.has("exterior", side):
        return np.ones(len(a), dtype=bool)
    d = -np.atleast_2d(np.asarray(shaft_axes, dtype=float))
    lo, hi = anatomy.bounds_mm()
    with np.errstate(divide="ignore", invalid="ignore"):  # slab exit of each ray from the volume
        t_hi = np.where(d > 1e-12, (hi - a) / d, np.where(d < -1e-12, (lo - a) / d, np.inf)).min(axis=1)
    t = np.clip(t_hi, 0.0, length_mm)
    return certified_min_sdf(anatomy, a, a + t[:, None] * d, clearance_mm)[1]


def shaft_proposals_batch(anatomy, side: str, p_tips_mm: np.ndarray, scope: Endoscope, clearance_mm: float,
                          n_max: int = 64, max_tilt_deg: float = 80.0) -> list[ShaftProposals]:
    """:func:`shaft_proposals` for many tip positions with one ray cast and one SDF batch.

    Parameters
    ----------
    p_tips_mm : ndarray, shape (N, 3)
    max_tilt_deg : float
        Largest angle between the shaft and the inward nostril axis (the face
        limits how far a straight scope can tilt in the nostril).

    Returns
    -------
    list of ShaftProposals, length N
    """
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
        ok &= face_clear(anatomy, side, P[outside], np.repeat(inward[None], len(outside), 0), clearance_mm)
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
        ok[ok] = face_clear(anatomy, side, q_f[cand[ok]], axes_f[cand[ok]], clearance_mm)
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


def camera_shaft_proposals(anatomy, side: str, p_tip_mm, scope: Endoscope, clearance_mm: float,
                           n_max: int = 64, fov_deg: float = 150.0, resolution: int = 48) -> ShaftProposals:
    """The paper's route: back-project the backward depth camera's view of the nostril.

    The fisheye camera at the tip (:func:`endonav.camera.backward.backward_view`)
    marks the pixels whose ray leaves through the opening (by the scope
    radius) before meeting tissue; their reversed rays are candidate shaft
    axes, thinned evenly to ``n_max``, and kept when the SDF along the shaft
    keeps ``clearance_mm``. When no pixel sees the opening, the
    periphery-plane fallback of :func:`shaft_proposals` is used. Slower than
    the batched geometric route (one image per tip), so the planner uses that.
    """
    from endonav.camera.backward import backward_view

    p = np.asarray(p_tip_mm, dtype=float).reshape(3)
    nostril = anatomy.nostrils[side]
    if float(anatomy.sdf_at(p[None])[0]) < clearance_mm or (p - nostril.center_mm) @ nostril.normal >= 0:
        return shaft_proposals(anatomy, side, p, scope, clearance_mm, n_max)
    view = backward_view(anatomy, p, nostril, fov_deg=fov_deg, resolution=resolution, margin_mm=scope.radius_mm)
    axes, q = view.shaft_axes(), view.crossings_mm()
    if len(axes) == 0:
        return shaft_proposals(anatomy, side, p, scope, clearance_mm, n_max)
    if len(axes) > n_max:
        keep = np.linspace(0, len(axes) - 1, n_max).round().astype(int)
        axes, q = axes[keep], q[keep]
    mins, ok = certified_min_sdf(anatomy, np.repeat(p[None], len(q), 0), q, clearance_mm)
    ok &= face_clear(anatomy, side, q, axes, clearance_mm)
    return ShaftProposals(p.copy(), axes[ok], q[ok], mins[ok], "camera" if ok.any() else "none", len(q))


def shaft_proposals(anatomy, side: str, p_tip_mm, scope: Endoscope, clearance_mm: float,
                    n_max: int = 64, max_tilt_deg: float = 80.0) -> ShaftProposals:
    """Feasible shaft axes through the ``side`` nostril for a tip at ``p_tip_mm``.

    Parameters
    ----------
    anatomy : Anatomy
    side : {"left", "right"}
    p_tip_mm : array_like, shape (3,)
    scope : Endoscope
        Its radius shrinks the nostril opening.
    clearance_mm : float
        ``d_min``: SDF required along the whole shaft inside the anatomy.
    n_max : int
        About how many opening points to test (the most proposals returned).
    """
    return shaft_proposals_batch(anatomy, side, np.asarray(p_tip_mm, dtype=float).reshape(1, 3), scope,
                                 clearance_mm, n_max, max_tilt_deg)[0]


def roll_for(shaft_axis: np.ndarray, prev_roll_up: np.ndarray | None = None,
             up: np.ndarray = ROOF_UP) -> np.ndarray:
    """``roll_up`` for a shaft: the previous one carried over (continuity), else image-up.

    Both are the reference projected onto the plane perpendicular to the shaft
    (the smallest roll change); a reference parallel to the shaft falls back
    to the other one, then to the anterior axis.
    """
    z = np.asarray(shaft_axis, dtype=float)
    for ref in ((prev_roll_up, up, np.array([0.0, 1.0, 0.0])) if prev_roll_up is not None
                else (up, np.array([0.0, 1.0, 0.0]))):
        if ref is None:
            continue
        r = np.asarray(ref, dtype=float) - (np.asarray(ref, dtype=float) @ z) * z
        n = np.linalg.norm(r)
        if n > 1e-6:
            return r / n
    x = np.cross(z, [1.0, 0.0, 0.0])
    return x / np.linalg.norm(x)


def rotate_about(v: np.ndarray, axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rodrigues rotation of ``v`` (3,) about unit ``axis`` (3,)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return v * c + np.cross(axis, v) * s + axis * (axis @ v) * (1 - c)


def roll_candidates(shaft_axes: np.ndarray, n_rolls: int = 1, prev_roll_up=None,
                    up=ROOF_UP) -> tuple[np.ndarray, np.ndarray]:
    """Shaft axes repeated per roll and their ``roll_up`` vectors, vectorized.

    Roll ``r`` of ``n_rolls`` is the reference roll (continuity or image-up,
    see :func:`roll_for`) turned by ``2π r / n_rolls`` about the shaft.

    Returns
    -------
    axes : ndarray, shape (K · n_rolls, 3)
    roll_up : ndarray, shape (K · n_rolls, 3)
        Grouped by shaft: rows ``k·n_rolls … k·n_rolls + n_rolls − 1`` belong to shaft ``k``.
    """
    z = np.asarray(shaft_axes, dtype=float).reshape(-1, 3)
    refs = [r for r in (prev_roll_up, up) if r is not None] + [np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])]
    base = np.zeros_like(z)
    todo = np.ones(len(z), dtype=bool)
    for ref in refs:
        ref = np.asarray(ref, dtype=float)
        r = ref[None] - (z @ ref)[:, None] * z
        n = np.linalg.norm(r, axis=1)
        ok = todo & (n > 1e-6)
        base[ok] = r[ok] / n[ok, None]
        todo &= ~ok
    if n_rolls <= 1:
        return z.copy(), base
    ang = 2 * np.pi * np.arange(n_rolls) / n_rolls
    c, s_ = np.cos(ang)[None, :, None], np.sin(ang)[None, :, None]
    side = np.cross(z, base)[:, None, :]  # rotation about z of a vector ⊥ z
    rolls = c * base[:, None, :] + s_ * side
    return np.repeat(z, n_rolls, axis=0), rolls.reshape(-1, 3)


def poses_from_shafts(props: ShaftProposals, scope: Endoscope, prev_roll_up=None, up=ROOF_UP,
                      n_rolls: int | None = None) -> list[ScopePose]:
    """Scope poses for each proposed shaft axis (several rolls each for angled optics)."""
    if n_rolls is None:
        n_rolls = 1 if scope.optics_deg == 0 else 6
    axes, rolls = roll_candidates(props.shaft_axes, n_rolls, prev_roll_up, up)
    return [ScopePose(props.p_tip_mm.copy(), z, r, scope.optics_deg) for z, r in zip(axes, rolls)]


def orientation_proposals(anatomy, side: str, p_tip_mm, scope: Endoscope, clearance_mm: float,
                          n_max: int = 64, prev_roll_up=None, up=ROOF_UP,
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
    props = shaft_proposals(anatomy, side, p_tip_mm, scope, clearance_mm, n_max)
    return poses_from_shafts(props, scope, prev_roll_up, up, n_rolls)
