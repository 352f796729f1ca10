"""Find the nostril openings of a segmentation that does not label them.

Public CT segmentations (NasalSeg, TotalSegmentator) label each nasal cavity
but not its naris. The naris is the anterior opening of the cavity: we take
the cavity's cross-section ``depth_mm`` behind its most anterior air voxel
(where the section is representative of the opening rather than the tip of
the vestibule), its convex hull as the outline, the section's centroid as the
centre and world anterior (+y in RAS) as the outward normal.

When the segmentation labels the nostrils (``nostril_<side>``, or nostril
meshes in a mesh directory), the opening is fitted to those points instead
(:func:`opening_from_points`).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage
from scipy.spatial import ConvexHull, QhullError

from endonav.anatomy.model import LabelEntry, Nostril, plane_basis
from endonav.anatomy.ontology import SIDES, Side
from endonav.errors import EndoNavError

ANTERIOR = np.array([0.0, 1.0, 0.0])  # RAS +y


def _hull_polygon(q: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """Ordered convex hull of 2-D points (N, 2): (polygon (M, 2), area, area centroid (2,))."""
    try:
        hull = ConvexHull(q)
    except (QhullError, ValueError):
        return q[:0], 0.0, q.mean(0) if len(q) else np.zeros(2)
    poly = q[hull.vertices]  # counter-clockwise in 2-D
    x, y = poly[:, 0], poly[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cross = x * y1 - x1 * y
    area = 0.5 * cross.sum()
    cx = ((x + x1) * cross).sum() / (6 * area)
    cy = ((y + y1) * cross).sum() / (6 * area)
    return poly, float(abs(area)), np.array([cx, cy])


def opening_from_points(side: Side, points_mm: np.ndarray, outward_hint: np.ndarray,
                        normal: np.ndarray | None = None) -> Nostril:
    """Fit a nostril opening to points on or near it.

    Parameters
    ----------
    side : {"left", "right"}
    points_mm : ndarray, shape (N, 3)
        Points of the opening (voxel corners of a section, vertices of a nostril patch).
    outward_hint : ndarray, shape (3,)
        Any vector pointing out of the nose; orients the normal.
    normal : ndarray, shape (3,), optional
        Plane normal; by default the least-variance direction of the points.

    Returns
    -------
    Nostril
        Centre = area centroid of the hull, outline = convex hull in the plane.
    """
    p = np.asarray(points_mm, dtype=float).reshape(-1, 3)
    if len(p) < 3:
        raise EndoNavError(f"no nostril found on the {side} side: the opening has fewer than 3 points")
    mean = p.mean(0)
    if normal is None:
        _, _, vt = np.linalg.svd(p - mean, full_matrices=False)
        normal = vt[-1]
    normal = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    if normal @ np.asarray(outward_hint, dtype=float) < 0:
        normal = -normal
    u, v = plane_basis(normal)
    q = np.stack([(p - mean) @ u, (p - mean) @ v], axis=1)
    poly, _, c2 = _hull_polygon(q)
    if len(poly) < 3:
        raise EndoNavError(f"no nostril found on the {side} side: the opening points are collinear")
    offset = float(np.mean((p - mean) @ normal))
    base = mean + offset * normal
    outline = base + poly[:, :1] * u + poly[:, 1:] * v
    center = base + c2[0] * u + c2[1] * v
    return Nostril(side, center, normal, outline)


def _voxel_corner_offsets(affine: np.ndarray) -> np.ndarray:
    """World offsets of a voxel's 8 corners from its centre, shape (8, 3)."""
    signs = np.array(np.meshgrid([-0.5, 0.5], [-0.5, 0.5], [-0.5, 0.5], indexing="ij")).reshape(3, -1).T
    return signs @ np.asarray(affine)[:3, :3].T


def _opening_of_nostril_label(nmask: np.ndarray, cavity: np.ndarray, affine: np.ndarray, side: Side,
                              depth_mm: float, exterior: np.ndarray | None = None) -> Nostril:
    """Opening of a labelled nostril (vestibule) region: its end away from the cavity.

    With a labelled exterior (air outside the face), the opening is the
    vestibule's interface with it. Otherwise the vestibule's axis runs from
    where it meets the cavity to its centroid, and the opening is the section
    ``depth_mm`` thick at the far end of that axis.
    """
    to_world = lambda ijk: ijk @ affine[:3, :3].T + affine[:3, 3]  # noqa: E731
    pts = to_world(np.argwhere(nmask).astype(float))
    if exterior is not None and exterior.any():
        rim = nmask & ndimage.binary_dilation(exterior)
        if rim.sum() >= 3:
            rim_pts = to_world(np.argwhere(rim).astype(float))
            return opening_from_points(side, rim_pts, rim_pts.mean(0) - pts.mean(0))
    contact = nmask & ndimage.binary_dilation(cavity, structure=np.ones((3, 3, 3), bool))
    if contact.any():
        axis = pts.mean(0) - to_world(np.argwhere(contact).astype(float)).mean(0)
    else:
        axis = ANTERIOR.copy()
    if np.linalg.norm(axis) < 1e-6:
        axis = ANTERIOR.copy()
    axis /= np.linalg.norm(axis)
    s = pts @ axis
    distal = pts[s >= s.max() - depth_mm]
    corners = (distal[:, None, :] + _voxel_corner_offsets(affine)[None]).reshape(-1, 3)
    corners = corners - np.outer(corners @ axis - (s.max() - 0.5 * depth_mm), axis)  # onto the plane
    return opening_from_points(side, corners, axis, normal=axis)


def detect_nostril(labels: np.ndarray, affine: np.ndarray, label_table, side: Side, *,
                   depth_mm: float = 3.0, min_area_mm2: float = 7.0) -> Nostril:
    """The anterior opening of one side's nasal cavity.

    Parameters
    ----------
    labels : ndarray of int, shape (I, J, K)
    affine : ndarray, shape (4, 4)
        Voxel to RAS mm.
    label_table : sequence of LabelEntry
    side : {"left", "right"}
    depth_mm : float
        How far behind the most anterior cavity voxel the opening section is taken.
    min_area_mm2 : float
        Smallest plausible opening (a 3 mm disk is 7 mm²).

    Raises
    ------
    EndoNavError
        "no nostril found" when the side has no cavity or its anterior section is too small.
    """
    table = list(label_table)
    nostril_ids = [e.id for e in table if e.structure == "nostril" and e.side == side]
    cavity_ids = [e.id for e in table if e.structure == "nasal_cavity" and e.side == side]
    affine = np.asarray(affine, dtype=float)
    cavity = np.isin(labels, cavity_ids) if cavity_ids else np.zeros(labels.shape, bool)
    if nostril_ids:
        nmask = np.isin(labels, nostril_ids)
        if nmask.any():
            ext_ids = [e.id for e in table if e.structure == "exterior" and e.side in (side, None)]
            exterior = np.isin(labels, ext_ids) if ext_ids else None
            return _opening_of_nostril_label(nmask, cavity, affine, side, depth_mm=min(depth_mm, 1.5),
                                             exterior=exterior)
    if not cavity.any():
        raise EndoNavError(f"no nostril found on the {side} side: the volume has no {side} nasal cavity label")
    idx = np.argwhere(cavity)
    world = idx @ affine[:3, :3].T + affine[:3, 3]
    y = world[:, 1]
    half_y = 0.5 * float(np.abs(affine[1, :3]).sum())  # half the voxel's extent along y
    y_front = float(y.max())
    length = y_front - float(y.min())
    if length < 20.0:
        raise EndoNavError(
            f"no nostril found on the {side} side: the {side} cavity is only {length:.0f} mm long "
            "front to back (expected 50-120 mm)"
        )
    y_cut = y_front - depth_mm
    sel = np.abs(y - y_cut) <= half_y + 1e-6
    if not sel.any():  # depth between voxel layers: take the layer nearest the cut
        y_cut = float(y[np.argmin(np.abs(y - y_cut))])
        sel = np.abs(y - y_cut) <= half_y + 1e-6
    # keep the largest connected piece of the section (one naris, not stray voxels)
    sec = np.zeros(labels.shape, bool)
    sec[tuple(idx[sel].T)] = True
    comp, n = ndimage.label(sec, structure=np.ones((3, 3, 3), bool))
    if n > 1:
        sizes = np.bincount(comp[sec])
        keep = comp[tuple(idx[sel].T)] == int(np.argmax(sizes[1:]) + 1)
        sel_idx = np.flatnonzero(sel)[keep]
    else:
        sel_idx = np.flatnonzero(sel)
    pts = world[sel_idx]
    corners = (pts[:, None, :] + _voxel_corner_offsets(affine)[None]).reshape(-1, 3)
    corners[:, 1] = y_cut  # flatten onto the section plane
    u, v = plane_basis(ANTERIOR)
    q = np.stack([corners @ u, corners @ v], axis=1)
    _, area, _ = _hull_polygon(q)
    if area < min_area_mm2:
        raise EndoNavError(
            f"no nostril found on the {side} side: the cavity's anterior opening is {area:.1f} mm², "
            f"smaller than a plausible naris ({min_area_mm2:.0f} mm²)"
        )
    return opening_from_points(side, corners, ANTERIOR, normal=ANTERIOR)


def detect_nostrils(labels: np.ndarray, affine: np.ndarray, label_table: tuple[LabelEntry, ...],
                    **kw) -> dict[str, Nostril]:
    """Both nostrils (see :func:`detect_nostril`), keyed by side."""
    return {side: detect_nostril(labels, affine, label_table, side, **kw) for side in SIDES}
