"""Shortcut smoothing of a tip path under the clearance constraint, and resampling.

A shortcut replaces a stretch of the polyline by the straight segment between
its ends, and is taken only when the trilinear SDF sampled along the segment
at ≤ ¼ voxel stays ≥ ``d_min``. A straight segment is never longer than the
stretch it replaces (triangle inequality), so smoothing never lengthens a path.

On a tissue view (the planner's anatomy under the safety model) a shortcut must
also press the mucosa no more than the stretch it replaces: the tip's integrated
indentation ``∫ max(0, r − φ_real) ds`` along it (``r`` the scope radius, ``φ_real``
the real anatomy's SDF) may exceed the stretch's by at most
:data:`PRESSING_TOLERANCE_MM2`, so the contact-avoiding route A* found is kept.
"""

from __future__ import annotations

import numpy as np

from endonav.access.freespace import segment_clearance, segment_samples


def polyline_length(points_mm: np.ndarray) -> float:
    """Length of a polyline (M, 3) in mm."""
    p = np.asarray(points_mm, dtype=float)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


#: How much more a shortcut may press the mucosa than the stretch it replaces (mm · mm of travel).
PRESSING_TOLERANCE_MM2 = 0.25


def pressing_integral(anatomy, a_mm: np.ndarray, b_mm: np.ndarray, clearance_mm: float,
                      step_mm: float | None = None) -> np.ndarray | None:
    """Integrated tip indentation ``∫ max(0, r − φ_real) ds`` along segments (mm²), shape (M,); None off a tissue view.

    ``r`` is the scope radius, ``clearance_mm`` less the standard planning margin
    (:data:`endonav.access.tissue.PLANNER_MARGIN_MM`); ``φ_real`` is read on the real anatomy.
    """
    tissue = getattr(anatomy, "tissue_of", None)
    if tissue is None:
        return None
    from endonav.access.tissue import PLANNER_MARGIN_MM

    base, radius = tissue[0], clearance_mm - PLANNER_MARGIN_MM
    a = np.atleast_2d(np.asarray(a_mm, dtype=float))
    b = np.atleast_2d(np.asarray(b_mm, dtype=float))
    if len(a) == 0:
        return np.zeros(0)
    pts, start, n = segment_samples(a, b, float(step_mm or 0.25 * base.spacing_mm.min()), midpoints=True)
    depth = np.clip(radius - base.sdf_at(pts), 0.0, None)
    return np.add.reduceat(depth, start) * (np.linalg.norm(b - a, axis=1) / n)  # midpoint rule


def _farthest_visible(anatomy, pts: np.ndarray, i: int, clearance_mm: float, step_mm: float | None,
                      pressed: np.ndarray | None = None) -> int:
    """Largest ``j > i`` whose segment ``pts[i] → pts[j]`` keeps clearance (at least ``i + 1``).

    ``pressed`` (cumulative pressing integral along ``pts``, shape (M,)), on a tissue view: the
    segment must also press no more than the stretch ``i .. j`` it replaces (within the tolerance).
    """
    cand = np.arange(i + 2, len(pts))
    if len(cand) == 0:
        return i + 1
    a = np.repeat(pts[i][None], len(cand), 0)
    ok = segment_clearance(anatomy, a, pts[cand], step_mm) >= clearance_mm
    if pressed is not None and ok.any():
        short = pressing_integral(anatomy, a[ok], pts[cand[ok]], clearance_mm, step_mm)
        ok[ok] = short <= pressed[cand[ok]] - pressed[i] + PRESSING_TOLERANCE_MM2
    good = cand[ok]
    return int(good.max()) if len(good) else i + 1


def shortcut_indices(anatomy, points_mm: np.ndarray, clearance_mm: float, step_mm: float | None = None,
                     passes: int = 3) -> np.ndarray:
    """Greedy farthest-visible shortcutting, repeated until nothing changes.

    Parameters
    ----------
    points_mm : ndarray, shape (M, 3)
        Collision-free polyline (e.g. the A* path).
    clearance_mm : float
        ``d_min``.
    step_mm : float, optional
        Sampling step for segment checks (default ¼ voxel).

    Returns
    -------
    ndarray of int, shape (M',)
        Increasing indices of the kept vertices (first and last included).
    """
    pts = np.asarray(points_mm, dtype=float)
    idx = np.arange(len(pts))
    for _ in range(passes):
        if len(idx) <= 2:
            break
        sub = pts[idx]
        pieces = pressing_integral(anatomy, sub[:-1], sub[1:], clearance_mm, step_mm)
        pressed = None if pieces is None else np.concatenate([[0.0], np.cumsum(pieces)])
        keep = [0]
        while keep[-1] < len(sub) - 1:
            keep.append(_farthest_visible(anatomy, sub, keep[-1], clearance_mm, step_mm, pressed))
        if len(keep) == len(sub):
            break
        idx = idx[keep]
    return idx


def shortcut(anatomy, points_mm: np.ndarray, clearance_mm: float, step_mm: float | None = None,
             passes: int = 3) -> np.ndarray:
    """The shortcut polyline (a sub-sequence of the vertices, same ends, never longer), shape (M', 3)."""
    pts = np.asarray(points_mm, dtype=float)
    return pts[shortcut_indices(anatomy, pts, clearance_mm, step_mm, passes)]


def refine_corners(anatomy, points_mm: np.ndarray, clearance_mm: float, step_mm: float | None = None,
                   rounds: int = 2) -> np.ndarray:
    """Cut each interior corner ``b`` of ``a-b-c`` toward the chord when that stays clear and shortens.

    The new corner ``b' = b + λ (m − b)`` (``m`` the chord's midpoint, λ from
    ½ down to ⅛) is taken only when both new segments keep clearance; by the
    triangle inequality the path gets no longer.
    """
    pts = np.asarray(points_mm, dtype=float).copy()
    for _ in range(rounds):
        changed = False
        for k in range(1, len(pts) - 1):
            a, b, c = pts[k - 1], pts[k], pts[k + 1]
            m = 0.5 * (a + c)
            for lam in (0.5, 0.25, 0.125):
                nb = b + lam * (m - b)
                ok = segment_clearance(anatomy, np.stack([a, nb]), np.stack([nb, c]), step_mm).min() >= clearance_mm
                if ok and np.linalg.norm(nb - a) + np.linalg.norm(c - nb) < np.linalg.norm(b - a) + np.linalg.norm(c - b):
                    pts[k] = nb
                    changed = True
                    break
        if not changed:
            break
    return pts


def resample(points_mm: np.ndarray, spacing_mm: float = 1.0, return_segments: bool = False):
    """Waypoints along a polyline at (at most) ``spacing_mm`` arc length, ends and corners kept.

    Each segment is split evenly into ``ceil(len / spacing)`` pieces, so every
    waypoint lies on the (already cleared) polyline.

    Returns
    -------
    ndarray, shape (N + 1, 3)
    segments : ndarray of int, shape (N + 1,)
        Only with ``return_segments``: the polyline segment each waypoint lies on
        (its end vertex belongs to the segment it ends; the first point to segment 0).
    """
    p = np.asarray(points_mm, dtype=float)
    if len(p) < 2:
        return (p.copy(), np.zeros(len(p), dtype=int)) if return_segments else p.copy()
    out = [p[:1]]
    seg = [np.zeros(1, dtype=int)]
    for k, (a, b) in enumerate(zip(p[:-1], p[1:])):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing_mm - 1e-9)))
        t = np.arange(1, n + 1) / n
        out.append(a + t[:, None] * (b - a))
        seg.append(np.full(n, k))
    w = np.concatenate(out)
    return (w, np.concatenate(seg)) if return_segments else w
