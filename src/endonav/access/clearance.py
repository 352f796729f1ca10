"""Clearance of the whole shaft: certified SDF minima, the face outside the nostril, pose certification.

The scope is judged whole: inside the nose the shaft from the tip back to its
nostril-plane crossing keeps ``φ ≥ d_min`` (certified between samples by the
SDF's Lipschitz bound), the crossing lies inside the nostril opening shrunk by
the scope radius, and the first :data:`FACE_CHECK_MM` of shaft outside the
nostril keep ``d_min`` from the face where the anatomy labels the air in
front of it. The orientation proposals, the planner's transition test and the
viewpoint certification all use these functions; the independent safety check
(:mod:`endonav.planning.safety`) and the execution monitor do not.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from endonav.access.freespace import segment_clearance
from endonav.endoscope.scope import ScopePose
from endonav.errors import InternalCheckError

if TYPE_CHECKING:
    from endonav.access.context import SideContext

__all__ = ["FACE_CHECK_MM", "certified_min_sdf", "certify_pose", "face_clear", "shaft_clearance"]

#: Length of shaft outside the nostril plane kept clear of the face, mm (the nose tip and the lip lie
#: within it; the execution monitor checks the same length).
FACE_CHECK_MM = 20.0


def certified_min_sdf(anatomy, a_mm: np.ndarray, b_mm: np.ndarray, clearance_mm: float,
                       coarse_mm: float = 1.0, screen: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Minimum sampled SDF on segments ``a → b`` and whether ``φ ≥ clearance`` holds all along.

    Coarse samples every ``coarse_mm``; an interval between two coarse samples
    is refined at ¼ voxel only when the Lipschitz bound ``(φ_i + φ_j − √3 h)/2``
    cannot certify it. Of many segments, those a sparse screen already finds below
    ``clearance_mm`` are not sampled further: their ``min_mm`` is the screen's (still
    below the clearance, possibly above the true minimum).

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
    if screen and m > 256:
        # In a narrow nose most candidate shafts fail: one sample below the clearance settles a segment,
        # so sparse screens (every 8, then 4 coarse steps) reject them at a fraction of the cost first.
        out = np.full(m, np.inf)
        keep = np.arange(m)
        for step in (8.0 * coarse_mm, 4.0 * coarse_mm):  # sparse screens, each on what the last let through
            out[keep] = segment_clearance(anatomy, a[keep], b[keep], step)
            keep = keep[out[keep] >= clearance_mm]
        ok = np.zeros(m, dtype=bool)
        if len(keep):
            out[keep], ok[keep] = certified_min_sdf(anatomy, a[keep], b[keep], clearance_mm, coarse_mm, False)
        return out, ok
    length = np.linalg.norm(b - a, axis=1)
    n = np.maximum(1, np.ceil(length / coarse_mm).astype(int))
    seg = np.repeat(np.arange(m), n + 1)
    first = np.concatenate([[0], np.cumsum(n + 1)[:-1]])
    k = np.arange(len(seg)) - np.repeat(first, n + 1)
    t = k / np.repeat(n, n + 1)
    # np.repeat of the rows (not a gather by ``seg``): the same values, twice as fast
    pts = np.repeat(a, n + 1, axis=0) + t[:, None] * np.repeat(b - a, n + 1, axis=0)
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


def face_clear(ctx: SideContext, crossing_mm: np.ndarray, shaft_axes: np.ndarray, slack_mm: float = 0.0,
               length_mm: float = FACE_CHECK_MM) -> np.ndarray:
    """Whether the shaft outside the nostril plane keeps ``ctx.clearance_mm`` from the face.

    Parameters
    ----------
    ctx : SideContext
        The anatomy, the nostril the shaft leaves through and the clearance it keeps.
    crossing_mm : ndarray, shape (M, 3)
        Where each shaft leaves the nose (its nostril-plane crossing, or the
        tip itself when the tip is outside).
    shaft_axes : ndarray, shape (M, 3)
        Unit distal axes (nostril → tip); the outer shaft runs along ``−axis``.
    slack_mm : float
        Judged against ``clearance_mm − slack_mm`` (a re-check's rounding allowance).
    length_mm : float
        Length of outer shaft judged.

    Returns
    -------
    ndarray of bool, shape (M,)
        All true when the anatomy has no ``exterior`` label (its outside then
        reads as tissue and cannot be judged). The segment stops where it
        leaves the volume (away from the head).
    """
    anatomy = ctx.anatomy
    a = np.atleast_2d(np.asarray(crossing_mm, dtype=float))
    if not len(a) or not anatomy.has("exterior", ctx.side):
        return np.ones(len(a), dtype=bool)
    d = -np.atleast_2d(np.asarray(shaft_axes, dtype=float))
    lo, hi = anatomy.bounds_mm()
    with np.errstate(divide="ignore", invalid="ignore"):  # slab exit of each ray from the volume
        t_hi = np.where(d > 1e-12, (hi - a) / d, np.where(d < -1e-12, (lo - a) / d, np.inf)).min(axis=1)
    t = np.clip(t_hi, 0.0, length_mm)
    return certified_min_sdf(anatomy, a, a + t[:, None] * d, ctx.clearance_mm - slack_mm)[1]


def shaft_clearance(ctx: SideContext, positions_mm: np.ndarray,
                    shaft_axes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Independent re-check of poses: clearance along the shaft and passage through the nostril opening.

    The shaft is followed from the tip back to where it crosses the nostril
    plane (a tip outside the nose: its foot on the plane); the whole segment
    must keep ``φ ≥ ctx.clearance_mm``, the crossing must lie inside the
    opening shrunk by the scope radius, and the outer shaft must keep
    that clearance from the face (:func:`face_clear`).

    Parameters
    ----------
    ctx : SideContext
    positions_mm, shaft_axes : ndarray, shape (K, 3)

    Returns
    -------
    min_sdf_mm : ndarray, shape (K,)
        Smallest SDF along each shaft segment.
    ok : ndarray of bool, shape (K,)
    """
    anatomy, nostril = ctx.anatomy, ctx.anatomy.nostrils[ctx.side]
    p = np.atleast_2d(positions_mm)
    z = np.atleast_2d(shaft_axes)
    h = (p - nostril.center_mm) @ nostril.normal  # < 0: tip inside the nose
    zn = z @ nostril.normal
    through = (h < 0) & (zn < -1e-9)
    s = np.where(through, h / np.where(through, zn, -1.0), 0.0)
    q = np.where(through[:, None], p - s[:, None] * z, p - np.maximum(h, 0.0)[:, None] * nostril.normal)
    phi, ok = certified_min_sdf(anatomy, p, q, ctx.clearance_mm - 1e-6)
    ok &= nostril.contains(q, ctx.scope.radius_mm) & ((h >= 0) | through)
    ok &= face_clear(ctx, np.where(through[:, None], q, p), z, slack_mm=1e-6)
    return phi, ok


def certify_pose(ctx: SideContext, pose: ScopePose) -> float:
    """:func:`shaft_clearance` of one pose; raises rather than return an unsafe pose.

    Raises
    ------
    InternalCheckError
        When the shaft lacks clearance or misses the nostril opening (a bug: never expected).
    """
    phi, ok = shaft_clearance(ctx, pose.position_mm[None], pose.shaft_axis[None])
    if not ok[0]:
        raise InternalCheckError(f"the chosen {ctx.side} pose's shaft has {phi[0]:.2f} mm clearance "
                                 f"(needs {ctx.clearance_mm:.2f}) or misses the nostril opening; no pose is given")
    return float(phi[0])
