"""Shortcut smoothing of a tip path under the clearance constraint, and resampling.

A shortcut replaces a stretch of the polyline by the straight segment between
its ends, and is taken only when the trilinear SDF sampled along the segment
at ≤ ¼ voxel stays ≥ ``d_min``. A straight segment is never longer than the
stretch it replaces (triangle inequality), so smoothing never lengthens a path.
"""

from __future__ import annotations

import numpy as np

from endonav.access.freespace import segment_clearance


def polyline_length(points_mm: np.ndarray) -> float:
    """Length of a polyline (M, 3) in mm."""
    p = np.asarray(points_mm, dtype=float)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def _farthest_visible(anatomy, pts: np.ndarray, i: int, clearance_mm: float, step_mm: float | None) -> int:
    """Largest ``j > i`` whose segment ``pts[i] → pts[j]`` keeps clearance (at least ``i + 1``)."""
    cand = np.arange(i + 2, len(pts))
    if len(cand) == 0:
        return i + 1
    ok = segment_clearance(anatomy, np.repeat(pts[i][None], len(cand), 0), pts[cand], step_mm) >= clearance_mm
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
        keep = [0]
        while keep[-1] < len(sub) - 1:
            keep.append(_farthest_visible(anatomy, sub, keep[-1], clearance_mm, step_mm))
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
